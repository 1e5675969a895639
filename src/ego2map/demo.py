"""`ego2map demo`: the pipeline on built-in procedural houses, ending in an HTML report.

Stages: generate houses, render them, measure the renderer, generate a small Ego²-Map train/val set and draw
its statistics and samples, train the ``cpu-small`` preset, evaluate it on the held-out house, and export its
RGBD encoder. Each stage prints its time; what an earlier run left on disk is reused (training resumes).
"""

from __future__ import annotations

import csv
import html
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np
from tqdm import tqdm

from ego2map.config import load_config
from ego2map.dataset.config import DataConfig
from ego2map.dataset.inspect import plot_samples, plot_statistics, statistics
from ego2map.dataset.pipeline import generate
from ego2map.errors import ConfigError, SceneError
from ego2map.evaluate import evaluate_checkpoint, format_table, plot_retrievals, to_markdown, write_report
from ego2map.fileio import atomic_write
from ego2map.hub import export_encoder
from ego2map.scenes import Scene, load_scene
from ego2map.scenes.procedural import generate_house
from ego2map.scenes.specs import SceneRef
from ego2map.sim.camera import CameraSpec, Pose
from ego2map.sim.preview import show_scene
from ego2map.sim.renderer import Renderer
from ego2map.train.config import TrainConfig
from ego2map.train.loop import Trainer

T = TypeVar("T")
PRESETS = Path(__file__).resolve().parents[2] / "configs"
# Training: cpu-small on the demo set, a fixed number of steps so that the demo's time is predictable; the quick
# version takes two steps of a small batch.
DEMO_TRAIN = ["steps=600"]
QUICK_TRAIN = ["steps=2", "data.batch_size=4", "data.workers=0", "log_every=1"]
VAL_SEED = 1000  # validation houses are numbered from here, apart from the training ones
PREVIEWS = 4  # houses drawn in the report

# The demo's dataset: the paper's rules with fewer viewpoints per house, views rendered at 128 px (cpu-small
# sees them at 64) and the map's frames at 64 px, which keeps data generation to a few minutes.
DEMO_DATA = ["viewpoints.max_points=100", "view_width=128", "map_frame_size=64"]
QUICK_DATA = ["viewpoints.max_points=8", "view_width=96", "map_frame_size=64", "house.rooms=[3, 5]"]


def _house(seed: int, folder: Path, data_cfg: DataConfig) -> Scene:
    try:
        return load_scene(folder)
    except SceneError:
        scene = generate_house(seed, data_cfg.house)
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


class _Stages:
    """Runs named stages, printing and recording the time of each."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    def __call__(self, name: str, fn: Callable[[], T]) -> T:
        start = time.perf_counter()
        result = fn()
        self.seconds[name] = time.perf_counter() - start
        print(f"[demo] {name}: {self.seconds[name]:.1f} s")
        return result


def run_demo(out: Path, houses: int = 12, val_houses: int = 4, quick: bool = False) -> Path:
    """Run the demo into ``out`` with ``houses`` training and ``val_houses`` held-out houses (one each when
    ``quick``); returns the path of the report."""
    if houses < 1 or val_houses < 1:
        raise ConfigError(f"the demo needs at least one training and one validation house, got {houses} and "
                          f"{val_houses}")
    out.mkdir(parents=True, exist_ok=True)
    n_train, n_val = (1, 1) if quick else (houses, val_houses)
    data_cfg = load_config(DataConfig, None, QUICK_DATA if quick else DEMO_DATA)
    stage = _Stages()

    train = [SceneRef("procedural", str(s)) for s in range(n_train)]
    val = [SceneRef("procedural", str(VAL_SEED + s)) for s in range(n_val)]
    scenes = stage("generate houses", lambda: [
        _house(int(r.arg), out / "scenes" / r.scene_id, data_cfg) for r in tqdm(train, desc="houses")])

    spec = CameraSpec(width=160, height=160) if quick else CameraSpec()
    shown = scenes[:PREVIEWS]
    previews = [out / f"{s.scene_id}.png" for s in shown]
    stage("render previews", lambda: [show_scene(s, p, views=2 if quick else 4, spec=spec)
                                      for s, p in zip(shown, tqdm(previews, desc="previews"))])
    fps = stage("renderer throughput", lambda: _throughput(scenes[0], 64 if quick else 320))
    print(f"[demo] renderer: {fps:.0f} frames/s (RGB + depth + semantics, 320x320)")

    data = out / ("data-quick" if quick else "data")
    manifest = stage("generate dataset", lambda: generate(data, train, val, data_cfg, workers=1 if quick else 2))
    counts = {k: v["samples"] for k, v in manifest["splits"].items()}
    print(f"[demo] dataset: {counts['train']} train and {counts['val']} val samples in {data}")

    def figures() -> dict:
        plot_samples(data, out / "data_samples.png", n=3 if quick else 6, split="val")
        title = "training set (Figure 5 of the paper)"
        return plot_statistics(statistics(data, "train"), out / "data_stats.png", title)

    summary_stats = stage("dataset figures", figures)

    preset = PRESETS / "cpu-small.yaml"
    if not preset.is_file():
        raise ConfigError(f"the demo needs {preset}: run it from a checkout of ego2map (scripts/demo)")
    train_cfg = load_config(TrainConfig, preset, QUICK_TRAIN if quick else DEMO_TRAIN)
    run = out / ("run-quick" if quick else "run")
    stage("train cpu-small", lambda: Trainer(train_cfg, data, run).fit())
    stage("loss curves", lambda: plot_losses(run / "metrics.csv", out / "losses.png"))
    val_samples = counts["val"]
    eval_batch = min(128, 2 ** int(np.log2(max(val_samples, 2))))
    # Every saved checkpoint, not only the last, so that the report shows how held-out results grow with training.
    checkpoints = sorted((run / "checkpoints").glob("step-*.pt"))
    results = stage("evaluate", lambda: [evaluate_checkpoint(c, data, "val", batch_size=eval_batch)
                                         for c in tqdm(checkpoints, desc="checkpoints")])
    result = results[-1]
    plot_heldout(results, out / "heldout.png")
    write_report(result, out)
    print(format_table(result))
    if result["retrieved"]:
        stage("retrieval figure", lambda: plot_retrievals(result, out / "retrievals.png", n=3 if quick else 6))
    stage("export encoder", lambda: export_encoder(run, out / "encoder"))

    summary = {
        "houses": [{"id": s.scene_id, "rooms": [r.kind for r in s.regions], "instances": len(s.instances),
                    "triangles": len(s.faces)} for s in scenes],
        "render_fps_320": round(fps, 1),
        "dataset": {"folder": str(data), "samples": counts, "statistics": summary_stats,
                    "skipped_scenes": manifest["skipped"]},
        "evaluation": {"batch": eval_batch, "metrics": result["metrics"],
                       "by_step": {r["step"]: {k: m["value"] for k, m in r["metrics"].items()} for r in results}},
        "stage_seconds": {k: round(v, 2) for k, v in stage.seconds.items()},
    }
    atomic_write(out / "summary.json", json.dumps(summary, indent=1).encode())
    report = out / "report.html"
    atomic_write(report, _report_html(summary, previews, to_markdown(result)).encode())
    print(f"[demo] report: {report} ({sum(stage.seconds.values()):.0f} s in all)")
    return report


def plot_losses(metrics_csv: Path, out: Path) -> None:
    """The three objectives' training losses against the step, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(metrics_csv, newline="") as fh:
        rows = list(csv.DictReader(fh))
    fig, ax = plt.subplots(figsize=(7, 3.5))
    curves = (("loss_contrastive", "contrastive (InfoNCE, both directions)"),
              ("loss_angular", "angular offset (MSE, rad²)"), ("loss_explorable", "explorable distance (MSE, m²)"))
    for key, label in curves:
        points = [(int(r["step"]), float(r[key])) for r in rows if r.get(key)]
        if points:
            ax.plot(*zip(*points), label=label)
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def plot_heldout(results: list[dict], out: Path) -> None:
    """Held-out retrieval accuracy and Δd of successive checkpoints against the step, beside their baselines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [r["step"] for r in results]
    fig, (acc, dist) = plt.subplots(1, 2, figsize=(9, 3.2))
    for key, label in (("i2m", "I→M"), ("m2i", "M→I")):
        acc.plot(steps, [r["metrics"][key]["value"] for r in results], marker="o", label=label)
    acc.axhline(results[-1]["metrics"]["i2m"]["baseline"], color="gray", ls="--", label="chance")
    acc.set_title(f"retrieval in batches of {results[-1]['batch_size']} (%)", fontsize=9)
    dist.plot(steps, [r["metrics"]["delta_d"]["value"] for r in results], marker="o", label="Δd")
    baseline = results[-1]["metrics"]["delta_d"]["baseline"]
    if baseline is not None:
        dist.axhline(baseline, color="gray", ls="--", label="train mean")
    dist.set_title("explorable-distance error (m)", fontsize=9)
    for ax in (acc, dist):
        ax.set_xlabel("step")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def _markdown_table(markdown: str) -> str:
    """The evaluation's Markdown (a headline, a pipe table, notes) as HTML."""
    lines = [line for line in markdown.splitlines() if line.strip()]
    table = [line for line in lines if line.startswith("|") and not set(line) <= set("|-: ")]
    cells = [[html.escape(c.strip()) for c in line.strip("|").split("|")] for line in table]
    rows = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in cells)
    text = "".join(f"<p>{html.escape(line.lstrip('- '))}</p>" for line in lines if not line.startswith("|"))
    return f"<table>{rows}</table>{text}"


def _report_html(summary: dict, previews: list[Path], evaluation_md: str) -> str:
    rows = "".join(
        f"<tr><td>{html.escape(h['id'])}</td><td>{len(h['rooms'])}</td><td>{html.escape(', '.join(h['rooms']))}"
        f"</td><td>{h['instances']}</td><td>{h['triangles']}</td></tr>" for h in summary["houses"]
    )
    stages = "".join(f"<tr><td>{html.escape(k)}</td><td>{v:.1f} s</td></tr>"
                     for k, v in summary["stage_seconds"].items())
    images = "".join(f'<figure><img src="{p.name}" width="100%"><figcaption>{html.escape(p.stem)}</figcaption>'
                     f"</figure>" for p in previews)
    d = summary["dataset"]
    stats = ", ".join(f"{html.escape(k)} {v}" for k, v in d["statistics"].items())
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>ego2map demo</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:4px 8px}}figure{{margin:1em 0}}</style></head><body>
<h1>ego2map demo</h1>
<p>Built-in procedural houses, rendered headless (RGB, z-depth, mpcat40 semantics).
Renderer throughput: <b>{summary['render_fps_320']} frames/s</b> at 320×320 with read-back.</p>
<h2>Time per stage</h2><table>{stages}</table>
<h2>Pre-training data</h2>
<p>{d['samples']['train']} training and {d['samples']['val']} validation samples (one angular pair and one
(source, target, map) triplet each), following the paper's Appendix A. {stats}.</p>
<figure><img src="data_stats.png" width="100%"><figcaption>Angular offsets, explorable distances and path
lengths (the paper's Figure 5)</figcaption></figure>
<figure><img src="data_samples.png" width="100%"><figcaption>Validation samples: source and target views,
the semantic map with the path from blue (source) to red (target), and an angular pair</figcaption></figure>
<h2>Pre-training (cpu-small)</h2>
<figure><img src="losses.png" width="70%"><figcaption>Training losses of the three objectives</figcaption></figure>
<h2>Evaluation on held-out houses</h2>{_markdown_table(evaluation_md)}
<figure><img src="heldout.png" width="80%"><figcaption>Held-out results of the checkpoints saved during training
</figcaption></figure>
<figure><img src="retrievals.png" width="80%"><figcaption>Validation triplets: the source and target views,
their map, and the map the model retrieved for the two views among the maps of the first evaluation batch
</figcaption></figure>
<h2>Houses</h2><table><tr><th>house</th><th>rooms</th><th>kinds</th><th>instances</th><th>triangles</th></tr>
{rows}</table>
<h2>Plans and views</h2>{images}
</body></html>
"""
