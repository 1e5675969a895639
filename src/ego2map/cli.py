"""The ``ego2map`` command: ``scene generate``, ``scene show`` and ``demo``."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from ego2map.errors import Ego2MapError


def _range(text: str) -> tuple[int, int]:
    """``"5"`` -> (5, 5); ``"4-8"`` -> (4, 8)."""
    lo, _, hi = text.partition("-")
    try:
        return int(lo), int(hi or lo)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N or MIN-MAX, got {text!r}") from None


def _house_config(args: argparse.Namespace):
    from ego2map.config import load_config
    from ego2map.scenes.procedural import HouseConfig

    overrides = list(args.set or [])
    if args.rooms is not None:
        overrides.append(f"rooms=[{args.rooms[0]}, {args.rooms[1]}]")
    for key in ("size", "clutter"):
        if getattr(args, key) is not None:
            overrides.append(f"{key}={getattr(args, key)}")
    if args.no_windows:
        overrides.append("windows=false")
    return load_config(HouseConfig, args.config, overrides)


def cmd_scene_generate(args: argparse.Namespace) -> int:
    from ego2map.scenes.procedural import generate_house

    cfg = _house_config(args)
    scene = generate_house(args.seed, cfg)
    scene.save(args.out)
    kinds = ", ".join(r.kind for r in scene.regions)
    print(f"wrote {args.out}: {len(scene.regions)} rooms ({kinds}), {len(scene.instances)} instances, "
          f"{len(scene.faces)} triangles")
    return 0


def cmd_scene_show(args: argparse.Namespace) -> int:
    from ego2map.scenes import load_scene
    from ego2map.sim.camera import CameraSpec
    from ego2map.sim.preview import show_scene

    scene = load_scene(args.scene)
    out = Path(args.out or Path(args.scene) / "preview.png")
    out.parent.mkdir(parents=True, exist_ok=True)
    show_scene(scene, out, views=args.views, spec=CameraSpec(width=args.width, height=args.width))
    print(f"wrote {out}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from ego2map.demo import run_demo

    run_demo(Path(args.out), houses=args.houses, quick=args.quick)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ego2map", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    scene = sub.add_parser("scene", help="make and inspect scenes").add_subparsers(dest="scene_cmd", required=True)
    gen = scene.add_parser("generate", help="write a procedural house (scene.glb + scene.json) to a folder")
    gen.add_argument("--seed", type=int, required=True, help="the house's seed; the same seed gives the same house")
    gen.add_argument("--out", required=True, help="folder to write")
    gen.add_argument("--config", help="YAML file of HouseConfig fields")
    gen.add_argument("--rooms", type=_range, help="room count, N or MIN-MAX within 3-9 (default 4-8)")
    gen.add_argument("--size", type=float, help="scale of room areas, 0.6-2.5 (default 1)")
    gen.add_argument("--clutter", type=float, help="scale of optional furniture, 0-3 (default 1)")
    gen.add_argument("--no-windows", action="store_true", help="leave out windows")
    gen.add_argument("--set", action="append", metavar="KEY=VALUE", help="override any HouseConfig field")
    gen.set_defaults(func=cmd_scene_generate)

    show = scene.add_parser("show", help="plan + rendered RGB/depth/semantic views of a scene, as a PNG")
    show.add_argument("scene", help="scene folder")
    show.add_argument("--out", help="PNG to write (default SCENE/preview.png)")
    show.add_argument("--views", type=int, default=4, help="how many rooms to render views from")
    show.add_argument("--width", type=int, default=320, help="square view size in pixels")
    show.set_defaults(func=cmd_scene_show)

    demo = sub.add_parser("demo", help="the end-to-end demo on built-in procedural houses")
    demo.add_argument("--out", default="runs/demo", help="folder for the demo's outputs and report")
    demo.add_argument("--houses", type=int, default=4, help="how many houses to generate")
    demo.add_argument("--quick", action="store_true", help="a tiny version for CI (seconds)")
    demo.set_defaults(func=cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: problems with the user's input print one line and exit with status 2."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except Ego2MapError as exc:
        print(f"ego2map: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ego2map: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
