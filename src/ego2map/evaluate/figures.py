"""What retrieval looks like: validation triplets beside the map the model retrieved for their views."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ego2map.dataset.inspect import iter_samples
from ego2map.dataset.semantic_map import draw_map
from ego2map.dataset.shards import decode_sample
from ego2map.errors import Ego2MapError


def plot_retrievals(result: dict, out: str | Path, n: int = 6) -> int:
    """A sheet of the first ``n`` triplets of the evaluation ``result`` (`evaluate_checkpoint`'s dict): source
    view, target view, their map, and the map the model retrieved for the views among the batch's maps.

    The samples are read back from the result's data folder and split. Returns the number of rows drawn.
    """
    rows = result["retrieved"][:n]
    if not rows:
        raise Ego2MapError("this evaluation has no retrievals to show: the checkpoint did not train the contrastive "
                           "objective")
    wanted = {r["key"] for r in rows} | {r["map_retrieved"] for r in rows}
    samples = {}
    for key, members in iter_samples(result["data"], result["split"]):
        if key in wanted:
            samples[key] = decode_sample(members)
            if len(samples) == len(wanted):
                break
    fig, axes = plt.subplots(len(rows), 4, figsize=(10, 2.7 * len(rows)), squeeze=False)
    for ax_row, r in zip(axes, rows):
        s, got = samples[r["key"]], samples[r["map_retrieved"]]
        correct = r["map_retrieved"] == r["key"]
        panels = [(s["src_rgb"], "source view", "black"), (s["tgt_rgb"], "target view", "black"),
                  (_map(s), "its map", "black"),
                  (_map(got), "retrieved: the right map" if correct else "retrieved: another triplet's map",
                   "green" if correct else "red")]
        for ax, (img, title, color) in zip(ax_row, panels):
            ax.imshow(img)
            ax.set_title(title, fontsize=8, color=color)
            ax.set_xticks([])
            ax.set_yticks([])
        ax_row[0].set_ylabel(s["meta"]["scene"], fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return len(rows)


def _map(sample: dict) -> np.ndarray:
    return draw_map(sample["map_labels"], np.asarray(sample["meta"]["path"], np.float64))
