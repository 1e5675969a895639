"""The ``ego2map`` command: scenes (``scene generate|show``), pre-training data (``data generate|stats|show``),
``train``, ``eval``, ``export``, downstream navigation (``nav episodes|compare``) and the end-to-end ``demo``."""

from __future__ import annotations

import argparse
import json
import os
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
    from ego2map.scenes.specs import SPEC_KINDS, parse_scenes
    from ego2map.sim.camera import CameraSpec
    from ego2map.sim.preview import show_scene

    # A spec (the first scene it names, previewed here); an unknown "kind:" that is no folder gets the spec error.
    if args.scene.partition(":")[0] in SPEC_KINDS or (":" in args.scene and not Path(args.scene).exists()):
        scene = parse_scenes([args.scene], split=args.split, category_map=args.category_map)[0].load()
        out = Path(args.out or f"{scene.scene_id}.png")
    else:
        scene = load_scene(args.scene)
        out = Path(args.out or Path(args.scene) / "preview.png")
    out.parent.mkdir(parents=True, exist_ok=True)
    show_scene(scene, out, views=args.views, spec=CameraSpec(width=args.width, height=args.width))
    print(f"wrote {out}")
    return 0


def _rank_from_env() -> tuple[int, int]:
    """(rank, world size) from SLURM array jobs, SLURM tasks or torchrun; (0, 1) when none is set."""
    for rank_var, size_var in (("SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT"), ("SLURM_PROCID", "SLURM_NTASKS"),
                               ("RANK", "WORLD_SIZE")):
        if rank_var in os.environ and size_var in os.environ:
            return int(os.environ[rank_var]), int(os.environ[size_var])
    return 0, 1


def cmd_data_generate(args: argparse.Namespace) -> int:
    from ego2map.config import load_config
    from ego2map.dataset.config import DataConfig
    from ego2map.dataset.pipeline import generate
    from ego2map.scenes.specs import parse_scenes

    cfg = load_config(DataConfig, args.config, args.set or [])
    # With --split, HM3D directory specs follow HM3D's numbering: --scenes from the split, --val-scenes from val.
    train = parse_scenes(args.scenes, split=args.split, category_map=args.category_map)
    val = parse_scenes(args.val_scenes or [], split="val" if args.split else None, category_map=args.category_map)
    env_rank, env_size = _rank_from_env()
    rank = env_rank if args.rank is None else args.rank
    world = env_size if args.world_size is None else args.world_size
    manifest = generate(Path(args.out), train, val, cfg, workers=args.workers, rank=rank, world_size=world,
                        progress=not args.no_progress, distributor=args.distributor, ray_address=args.ray_address)
    if manifest is None:
        print(f"rank {rank}/{world} done; the shards are assembled by the rank that finishes last")
        return 0
    for split, info in manifest["splits"].items():
        print(f"{split}: {info['samples']} samples in {len(info['shards'])} shards from "
              f"{info['scenes_used']}/{len(info['scenes'])} scenes")
    if manifest["skipped"]:
        print(f"warning: {len(manifest['skipped'])} scenes skipped: {manifest['skipped'][0]}"
              + (" …" if len(manifest["skipped"]) > 1 else ""))
    return 0


def _per_split(name: str, split: str) -> str:
    """``name`` for the train split, ``stem-split.png`` for another, so that figures of two splits coexist."""
    return name if split == "train" else f"{Path(name).stem}-{split}{Path(name).suffix}"


def cmd_data_stats(args: argparse.Namespace) -> int:
    from ego2map.dataset.inspect import plot_statistics, statistics

    out = Path(args.out or Path(args.data) / _per_split("stats.png", args.split))
    summary = plot_statistics(statistics(args.data, args.split), out, f"{args.data} ({args.split})")
    print(json.dumps(summary))
    print(f"wrote {out}")
    return 0


def cmd_data_show(args: argparse.Namespace) -> int:
    from ego2map.dataset.inspect import plot_samples

    out = Path(args.out or Path(args.data) / _per_split("samples.png", args.split))
    n = plot_samples(args.data, out, args.n, args.split)
    print(f"wrote {out} ({n} samples)")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from ego2map.config import load_config
    from ego2map.train.config import TrainConfig
    from ego2map.train.loop import Trainer

    cfg = load_config(TrainConfig, args.config, args.overrides)
    trainer = Trainer(cfg, args.data, args.out)
    last = trainer.fit(progress=not args.no_progress)
    if trainer.dist.is_main and not last:
        print(f"{args.out} already holds all {trainer.total_steps} steps of this run; nothing to do")
    elif trainer.dist.is_main:
        shown = {k: round(v, 4) for k, v in last.items() if k not in ("epoch",)}
        print(f"trained {trainer.step}/{trainer.total_steps} steps into {args.out}: {json.dumps(shown)}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from ego2map.evaluate import evaluate_checkpoint, format_table, plot_retrievals, write_report

    result = evaluate_checkpoint(args.checkpoint, args.data, args.split, args.batch_size, args.device,
                                 progress=not args.no_progress)
    print(format_table(result))
    out = Path(args.out or result["run"])
    paths = write_report(result, out)
    if result["retrieved"]:
        plot_retrievals(result, out / "retrievals.png")
        paths.append(out / "retrievals.png")
    for path in paths:
        print(f"wrote {path}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from ego2map.hub import export_encoder

    meta = export_encoder(args.run, args.out)
    size, train = meta["input"]["img_size"], meta["training"]
    print(f"wrote {args.out}: {meta['architecture']['rgbd_vit']} RGBD encoder, {meta['feature_dim']}-d features at "
          f"{size}×{size} px, step {train['step']}/{train['total_steps']} of {args.run}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from ego2map.demo import run_demo

    run_demo(Path(args.out), houses=args.houses, val_houses=args.val_houses, quick=args.quick)
    return 0


# -- nav: downstream navigation with frozen encoders (ego2map.nav) -------------------------------------------


def _nav_config(args: argparse.Namespace):
    """NavConfig from ``--config``, the command's flags and ``--set KEY=VALUE`` overrides (flags win over YAML)."""
    from ego2map.nav.config import load_nav_config

    overrides = list(args.set or [])
    for flag in ("task", "train_scenes", "val_scenes", "train_per_scene", "val_per_scene", "train_episodes",
                 "val_episodes", "seed"):
        value = getattr(args, flag, None)
        if value is not None:
            overrides.append(f"{flag}={json.dumps(value)}")
    return load_nav_config(args.config, overrides)


def cmd_nav_episodes(args: argparse.Namespace) -> int:
    from ego2map.nav.episodes import generate_episodes, save_episodes

    cfg = _nav_config(args)
    episodes = generate_episodes(args.scenes, cfg.task, args.per_scene, cfg.seed, cfg.env)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    save_episodes(args.out, episodes)
    print(f"wrote {args.out}: {len(episodes)} {cfg.task} episodes from {len({e.scene for e in episodes})} scenes")
    return 0


def cmd_nav_compare(args: argparse.Namespace) -> int:
    from ego2map.nav.benchmark import compare, format_table

    out = Path(args.out)
    table = compare(args.encoders, _nav_config(args), out, progress=not args.no_progress)
    print(format_table(table))
    for name in ("table.md", "table.json", "table.png"):
        print(f"wrote {out / name}")
    return 0


def _add_nav_parser(sub) -> None:
    nav = sub.add_parser("nav", help="downstream navigation with frozen encoders").add_subparsers(
        dest="nav_cmd", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--task", choices=("objectnav", "r2r"), help="the task (default: the config's, objectnav)")
    common.add_argument("--seed", type=int, help="seed of episodes, policy initialisation and shuffling")
    common.add_argument("--config", help="YAML file of NavConfig fields, e.g. configs/nav-cpu.yaml")
    common.add_argument("--set", action="append", metavar="KEY=VALUE",
                        help="override a NavConfig field, e.g. bc.epochs=10 or env.max_steps=300")

    eps = nav.add_parser("episodes", parents=[common], help="generate navigation episodes into a JSONL file")
    eps.add_argument("--scenes", nargs="+", required=True, help="scene specs, e.g. procedural:1000-1019")
    eps.add_argument("--per-scene", type=int, default=10, help="episodes per scene")
    eps.add_argument("--out", required=True, help="JSONL file to write")
    eps.set_defaults(func=cmd_nav_episodes)

    cmp = nav.add_parser("compare", parents=[common],
                         help="train and evaluate one agent per frozen encoder; write a table, JSON and a plot")
    cmp.add_argument("--encoders", nargs="+", required=True, metavar="SPEC",
                     help="[LABEL=]SPEC each: an export folder, random:FOLDER or timm:MODEL[@SIZE]:WEIGHTS")
    cmp.add_argument("--train-scenes", nargs="+", help="scenes of the training episodes")
    cmp.add_argument("--val-scenes", nargs="+", help="scenes of the validation episodes (unseen in training)")
    cmp.add_argument("--train-per-scene", type=int, help="training episodes per scene")
    cmp.add_argument("--val-per-scene", type=int, help="validation episodes per scene")
    cmp.add_argument("--train-episodes", help="JSONL file of training episodes (instead of --train-scenes)")
    cmp.add_argument("--val-episodes", help="JSONL file of validation episodes (instead of --val-scenes)")
    cmp.add_argument("--out", default="runs/nav", help="run folder; a rerun skips the encoders already done")
    cmp.add_argument("--no-progress", action="store_true", help="no progress bars")
    cmp.set_defaults(func=cmd_nav_compare)


# -- end of nav ------------------------------------------------------------------------------------------------


def _add_category_map(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--category-map", metavar="TSV",
                        help="raw-category -> mpcat40 table for HM3D (default $EGO2MAP_CATEGORY_MAP)")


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
    show.add_argument("scene", help="scene folder, or a spec: procedural:N, hm3d:PATH, mp3d:PATH (its first scene)")
    show.add_argument("--out", help="PNG to write (default SCENE/preview.png; SCENE_ID.png for a spec)")
    show.add_argument("--split", choices=("train", "val"), help="HM3D directory specs: folders of this split only")
    _add_category_map(show)
    show.add_argument("--views", type=int, default=4, help="how many rooms to render views from")
    show.add_argument("--width", type=int, default=320, help="square view size in pixels")
    show.set_defaults(func=cmd_scene_show)

    data = sub.add_parser("data", help="the Ego²-Map pre-training set").add_subparsers(dest="data_cmd",
                                                                                       required=True)
    dgen = data.add_parser("generate", help="generate WebDataset shards from scenes (resumable, parallel)")
    dgen.add_argument("--scenes", nargs="+", required=True,
                      help="train scenes: procedural:0-199, hm3d:PATH, mp3d:PATH or scene folders")
    dgen.add_argument("--split", choices=("train", "val"),
                      help="HM3D directory specs follow HM3D's numbering: --scenes take this split, --val-scenes val")
    _add_category_map(dgen)
    dgen.add_argument("--val-scenes", nargs="+", help="validation scenes (never shared with train)")
    dgen.add_argument("--out", required=True, help="output folder for shards, parts and manifest.json")
    dgen.add_argument("--workers", type=int, default=1, help="worker processes on this machine")
    dgen.add_argument("--rank", type=int, help="this machine's share (default: SLURM or torchrun variables, else 0)")
    dgen.add_argument("--world-size", type=int, help="how many machines or array jobs share the run")
    dgen.add_argument("--distributor", choices=("local", "ray"), default="local",
                      help="local worker processes, or a Ray cluster (pip install 'ego2map[ray]')")
    dgen.add_argument("--ray-address", help="address of a running Ray cluster (default: start a local one)")
    dgen.add_argument("--config", help="YAML file of DataConfig fields")
    dgen.add_argument("--set", action="append", metavar="KEY=VALUE",
                      help="override a field, e.g. paths.max_actions=100")
    dgen.add_argument("--no-progress", action="store_true", help="no progress bar")
    dgen.set_defaults(func=cmd_data_generate)
    dstats = data.add_parser("stats", help="the paper's Figure 5: angular offsets, explorable distance, path length")
    dstats.add_argument("data", help="dataset folder")
    dstats.add_argument("--out", help="PNG to write (default DATA/stats.png, DATA/stats-val.png for val)")
    dstats.add_argument("--split", default="train", help="split to describe (default train)")
    dstats.set_defaults(func=cmd_data_stats)
    dshow = data.add_parser("show", help="views and maps of a few samples, as a PNG")
    dshow.add_argument("data", help="dataset folder")
    dshow.add_argument("--n", type=int, default=8, help="how many samples (default 8)")
    dshow.add_argument("--out", help="PNG to write (default DATA/samples.png, DATA/samples-val.png for val)")
    dshow.add_argument("--split", default="train", help="split to show (default train)")
    dshow.set_defaults(func=cmd_data_show)

    train = sub.add_parser("train", help="pre-train the RGBD encoder (run under torchrun for several GPUs or nodes)")
    train.add_argument("--config", help="YAML preset, e.g. configs/cpu-small.yaml or configs/paper.yaml")
    train.add_argument("--data", required=True, help="dataset folder written by `ego2map data generate`")
    train.add_argument("--out", required=True, help="run folder: checkpoints, metrics.csv, tb/; resumes if present")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides, e.g. optim.lr=1e-4")
    train.set_defaults(func=cmd_train)

    ev = sub.add_parser("eval", help="validate the pre-training objectives on held-out scenes (Δθ, Δd, I→M, M→I)")
    ev.add_argument("--checkpoint", required=True, help="run folder (uses checkpoints/last.pt) or a checkpoint file")
    ev.add_argument("--data", required=True, help="dataset folder written by `ego2map data generate`")
    ev.add_argument("--split", default="val", help="split to evaluate on (default val: held-out scenes)")
    ev.add_argument("--batch-size", type=int, default=128, help="triplets per retrieval batch (paper: 128)")
    ev.add_argument("--out", help="folder for eval.md, eval.json and retrievals.png (default: the run folder)")
    ev.add_argument("--device", help="torch device, e.g. cpu or cuda:1 (default: cuda when available)")
    ev.add_argument("--no-progress", action="store_true", help="no progress bar")
    ev.set_defaults(func=cmd_eval)

    export = sub.add_parser("export", help="write a run's RGBD encoder alone (safetensors + JSON) for load_encoder")
    export.add_argument("run", help="run folder written by `ego2map train` (uses checkpoints/last.pt)")
    export.add_argument("--out", required=True, help="folder to write, e.g. encoders/e2m-small")
    export.set_defaults(func=cmd_export)

    demo = sub.add_parser("demo", help="the end-to-end demo on built-in procedural houses")
    demo.add_argument("--out", default="runs/demo", help="folder for the demo's outputs and report")
    demo.add_argument("--houses", type=int, default=12, help="training houses to generate")
    demo.add_argument("--val-houses", type=int, default=4, help="held-out houses for validation")
    demo.add_argument("--quick", action="store_true", help="a tiny version for CI (seconds)")
    demo.set_defaults(func=cmd_demo)

    _add_nav_parser(sub)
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
