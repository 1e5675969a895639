"""`ego2map demo`: the whole pipeline on built-in procedural houses, ending in an HTML report.

At this stage of the project the pipeline is: generate houses, render them, measure the renderer. Each stage
prints its time; houses already on disk from an earlier run are reused.
"""

from __future__ import annotations

import html
import json
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ego2map.errors import SceneError
from ego2map.fileio import atomic_write
from ego2map.scenes import Scene, load_scene
from ego2map.scenes.procedural import HouseConfig, generate_house
from ego2map.sim.camera import CameraSpec, Pose
from ego2map.sim.preview import show_scene
from ego2map.sim.renderer import Renderer


def _house(seed: int, folder: Path, cfg: HouseConfig) -> Scene:
    try:
        return load_scene(folder)
    except SceneError:
        scene = generate_house(seed, cfg)
        scene.save(folder)
        return scene


def _throughput(scene: Scene, frames: int, seed: int = 0, batch: int = 32) -> float:
    """Frames/s of RGB + depth + semantics at 320×320 from random poses inside the house's rooms."""
    rng = np.random.default_rng(seed)
    rooms = [scene.regions[i] for i in rng.integers(len(scene.regions), size=frames)]
    poses = [Pose((rng.uniform(r.bounds[0] + 0.3, r.bounds[2] - 0.3), 0.0,
                   rng.uniform(r.bounds[1] + 0.3, r.bounds[3] - 0.3)), rng.uniform(-np.pi, np.pi)) for r in rooms]
    with Renderer(scene, CameraSpec()) as renderer:
        out = renderer.render_batch(poses[:batch])  # warm-up, and the buffers every batch reuses
        start = time.perf_counter()
        for i in range(0, frames, batch):
            chunk = poses[i : i + batch]
            renderer.render_batch(chunk, out=out[: len(chunk)])
        return frames / (time.perf_counter() - start)


def run_demo(out: Path, houses: int = 4, quick: bool = False) -> Path:
    """Run the demo into ``out``; returns the path of the report."""
    out.mkdir(parents=True, exist_ok=True)
    cfg = HouseConfig(rooms=(3, 5)) if quick else HouseConfig()
    n = 1 if quick else houses
    timings: dict[str, float] = {}

    t = time.perf_counter()
    scenes = [_house(seed, out / "scenes" / f"house_{seed}", cfg) for seed in tqdm(range(n), desc="houses")]
    timings["generate houses"] = time.perf_counter() - t
    print(f"[demo] generated {n} houses in {timings['generate houses']:.1f} s")

    t = time.perf_counter()
    spec = CameraSpec(width=160, height=160) if quick else CameraSpec()
    previews = []
    for scene in tqdm(scenes, desc="previews"):
        path = out / f"{scene.scene_id}.png"
        show_scene(scene, path, views=2 if quick else 4, spec=spec)
        previews.append(path)
    timings["render previews"] = time.perf_counter() - t
    print(f"[demo] rendered previews in {timings['render previews']:.1f} s")

    t = time.perf_counter()
    fps = _throughput(scenes[0], 60 if quick else 300)
    timings["renderer throughput"] = time.perf_counter() - t
    print(f"[demo] renderer: {fps:.0f} frames/s (RGB + depth + semantics, 320x320)")

    summary = {
        "houses": [{"id": s.scene_id, "rooms": [r.kind for r in s.regions], "instances": len(s.instances),
                    "triangles": len(s.faces)} for s in scenes],
        "render_fps_320": round(fps, 1),
        "stage_seconds": {k: round(v, 2) for k, v in timings.items()},
    }
    atomic_write(out / "summary.json", json.dumps(summary, indent=1).encode())
    report = out / "report.html"
    atomic_write(report, _report_html(summary, previews).encode())
    print(f"[demo] report: {report}")
    return report


def _report_html(summary: dict, previews: list[Path]) -> str:
    rows = "".join(
        f"<tr><td>{html.escape(h['id'])}</td><td>{len(h['rooms'])}</td><td>{html.escape(', '.join(h['rooms']))}"
        f"</td><td>{h['instances']}</td><td>{h['triangles']}</td></tr>" for h in summary["houses"]
    )
    stages = "".join(f"<tr><td>{html.escape(k)}</td><td>{v:.1f} s</td></tr>"
                     for k, v in summary["stage_seconds"].items())
    images = "".join(f'<figure><img src="{p.name}" width="100%"><figcaption>{html.escape(p.stem)}</figcaption>'
                     f"</figure>" for p in previews)
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>ego2map demo</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:4px 8px}}figure{{margin:1em 0}}</style></head><body>
<h1>ego2map demo</h1>
<p>Built-in procedural houses, rendered headless (RGB, z-depth, mpcat40 semantics).
Renderer throughput: <b>{summary['render_fps_320']} frames/s</b> at 320×320 with read-back.</p>
<h2>Houses</h2><table><tr><th>house</th><th>rooms</th><th>kinds</th><th>instances</th><th>triangles</th></tr>
{rows}</table>
<h2>Time per stage</h2><table>{stages}</table>
<h2>Plans and views</h2>{images}
</body></html>
"""
