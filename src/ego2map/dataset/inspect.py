"""Looking at a generated dataset: the paper's Figure 5 statistics and a sheet of samples."""

from __future__ import annotations

import json
import math
import tarfile
from collections.abc import Iterator
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ego2map.dataset.semantic_map import draw_map
from ego2map.dataset.shards import decode_sample, read_tar
from ego2map.errors import Ego2MapError


def read_manifest(root: str | Path) -> dict:
    path = Path(root) / "manifest.json"
    if not path.is_file():
        raise Ego2MapError(f"no manifest.json in {root}: generate a dataset there first with `ego2map data generate`")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise Ego2MapError(f"malformed {path}: {exc}; regenerate the dataset") from None


def _shards(root: str | Path, split: str) -> list[Path]:
    manifest = read_manifest(root)
    if split not in manifest["splits"]:
        raise Ego2MapError(f"split {split!r} not in {root}; it has {', '.join(manifest['splits'])}")
    return [Path(root) / shard for shard in manifest["splits"][split]["shards"]]


def iter_samples(root: str | Path, split: str = "train") -> Iterator[tuple[str, dict[str, bytes]]]:
    """Raw samples of one split, shard by shard."""
    for shard in _shards(root, split):
        yield from read_tar(shard)


def iter_meta(root: str | Path, split: str = "train") -> Iterator[dict]:
    """The ``meta.json`` of every sample of a split; the images are skipped, not read (shards are plain tars)."""
    for shard in _shards(root, split):
        with tarfile.open(shard) as tar:
            for info in tar:
                if info.name.endswith(".meta.json"):
                    yield json.loads(tar.extractfile(info).read())


def statistics(root: str | Path, split: str = "train") -> dict:
    """Angular offsets (rad), explorable distances (m), path lengths (m) and action counts of a split."""
    offsets, explorable, lengths, actions = [], [], [], []
    for meta in iter_meta(root, split):
        offsets.append(meta["angular_offset"])
        explorable.extend(meta["explorable"].values())
        lengths.append(meta["path_length"])
        actions.append(meta["actions"])
    return {"angular_offset": np.array(offsets), "explorable": np.array(explorable),
            "path_length": np.array(lengths), "actions": np.array(actions)}


def plot_statistics(stats: dict, out: str | Path, title: str = "") -> dict:
    """Figure 5 of the paper as a PNG; returns the summary numbers."""
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    panels = [("angular_offset", "angular offset (°)", np.degrees(stats["angular_offset"]), np.linspace(-180, 180, 37)),
              ("explorable", "explorable distance (m)", stats["explorable"], np.linspace(0.5, 5.0, 19)),
              ("path_length", "path length (m)", stats["path_length"], 20)]
    summary = {"samples": len(stats["path_length"])}
    for ax, (key, label, values, bins) in zip(axes, panels):
        ax.hist(values, bins=bins, color="#4c72b0", edgecolor="white")
        ax.set_xlabel(label)
        ax.set_ylabel("count")
        if len(values):
            summary[f"{key}_mean"] = round(float(np.mean(stats[key])), 4)
            ax.set_title(f"mean {np.mean(values):.2f}, median {np.median(values):.2f}", fontsize=9)
    fig.suptitle(title or "dataset statistics")
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return summary


def plot_samples(root: str | Path, out: str | Path, n: int = 8, split: str = "train") -> int:
    """A sheet of ``n`` samples: source and target views, the map with its path, and the angular pair."""
    rows = []
    for _, members in iter_samples(root, split):
        rows.append(decode_sample(members))
        if len(rows) >= n:
            break
    if not rows:
        raise Ego2MapError(f"split {split!r} of {root} has no samples")
    fig, axes = plt.subplots(len(rows), 5, figsize=(13, 2.7 * len(rows)), squeeze=False)
    for ax_row, s in zip(axes, rows):
        meta = s["meta"]
        panels = [(s["src_rgb"], f"source (expl. {meta['explorable']['src']:.1f} m)"),
                  (s["tgt_rgb"], f"target (geodesic {meta['geodesic']:.1f} m)"),
                  (draw_map(s["map_labels"], np.array(meta["path"])), f"map ({meta['actions']} actions)"),
                  (s["ang0_rgb"], "angular pair: view 0"),
                  (s["ang1_rgb"], f"view 1: {math.degrees(meta['angular_offset']):+.0f}°")]
        for ax, (img, title) in zip(ax_row, panels):
            ax.imshow(img)
            ax.set_title(title, fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
        ax_row[0].set_ylabel(meta["scene"], fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return len(rows)
