"""Evaluating a pre-training checkpoint on held-out scenes, and its table as text, Markdown and JSON.

`evaluate_checkpoint` runs the model over a split (eval mode, no gradients, manifest order, no augmentation,
so the same checkpoint and data give the same numbers) and returns a JSON-ready dict; `format_table`,
`to_markdown` and `write_report` present it beside the trivial baselines and the paper's full model.
"""

from __future__ import annotations

import json
import pickle
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import torch
from tqdm import tqdm

from ego2map.config import from_dict
from ego2map.dataset.inspect import read_manifest, statistics
from ego2map.errors import ConfigError, Ego2MapError
from ego2map.evaluate.metrics import mean_absolute_error, retrieval_top1, top1_accuracy
from ego2map.fileio import atomic_write
from ego2map.model.ego2map import Ego2MapModel
from ego2map.train.config import TrainConfig
from ego2map.train.data import make_loader
from ego2map.train.loop import CHECKPOINT

PAPER_BATCH = 128
MISSING = "—"  # an objective the checkpoint did not train, as the paper marks it


@dataclass(frozen=True)
class Metric:
    """One row of the table: what it measures, in which unit, which objective trains it, the paper's figure."""

    key: str
    name: str
    unit: str
    objective: str
    paper: float  # full model, HM3D, batch 128 (appendix table)
    digits: int


METRICS = (
    Metric("delta_theta", "Δθ", "rad", "angular", 0.819, 3),
    Metric("delta_d", "Δd", "m", "explorable", 0.256, 3),
    Metric("i2m", "I→M", "%", "contrastive", 92.02, 2),
    Metric("m2i", "M→I", "%", "contrastive", 92.03, 2),
)


def checkpoint_file(run_or_checkpoint: str | Path) -> Path:
    """The checkpoint of a run folder (``checkpoints/last.pt``), or the file itself."""
    path = Path(run_or_checkpoint)
    file = path / "checkpoints" / CHECKPOINT if path.is_dir() else path
    if not file.is_file():
        raise Ego2MapError(f"no checkpoint at {file}; pass a run folder written by `ego2map train` or a .pt file "
                           "from its checkpoints/")
    return file


def train_mean_explorable(root: str | Path) -> float | None:
    """Mean explorable distance (m) over all four views of the train split, or None without training samples."""
    if "train" not in read_manifest(root)["splits"]:
        return None
    explorable = statistics(root, "train")["explorable"]
    return float(explorable.mean()) if len(explorable) else None


def _load(file: Path) -> tuple[TrainConfig, dict]:
    try:
        state = torch.load(file, map_location="cpu", weights_only=True)
        config = json.loads(state["config"])
    except (pickle.UnpicklingError, RuntimeError, EOFError, KeyError, TypeError, ValueError) as exc:
        # torch's own messages run over many lines and suggest weights_only=False, which is unsafe here.
        raise Ego2MapError(f"{file} is not a checkpoint written by `ego2map train` ({type(exc).__name__})") from None
    return from_dict(TrainConfig, config, f"{file} config"), state


def _keep(store: dict[str, list], name: str) -> Callable:
    """A forward hook that appends the module's output to ``store[name]``."""

    def hook(_module: torch.nn.Module, _inputs: tuple, output: torch.Tensor) -> None:
        store[name].append(output.float().cpu())

    return hook


def evaluate_checkpoint(run_or_checkpoint: str | Path, data_root: str | Path, split: str = "val",
                        batch_size: int = PAPER_BATCH, device: str | torch.device | None = None,
                        progress: bool = False) -> dict:
    """Δθ, Δd, I→M and M→I of a checkpoint on ``split``, with baselines and the paper's figures.

    Δθ and Δd average over every sample; retrieval runs within consecutive batches of ``batch_size`` triplets
    in manifest order, the last partial batch left out. A metric whose objective the checkpoint did not train
    has value None. ``retrieved`` lists, for each triplet of the first batch, its sample key and the keys of
    the map and of the views pair the model retrieved for it (empty without the contrastive objective). The
    result is JSON-ready: see `write_report`.
    """
    if batch_size < 1:
        raise ConfigError(f"the retrieval batch size must be ≥ 1, got {batch_size}")
    file = checkpoint_file(run_or_checkpoint)
    cfg, state = _load(file)
    loader = make_loader(data_root, split, replace(cfg.data, batch_size=batch_size), train=False, drop_last=False)
    samples = loader.samples
    triplets = samples // batch_size * batch_size
    if samples == 0:
        raise Ego2MapError(f"split {split!r} of {data_root} has no samples")
    if cfg.model.uses("contrastive") and triplets == 0:
        raise Ego2MapError(f"split {split!r} of {data_root} has {samples} samples, fewer than one retrieval batch "
                           f"of {batch_size}; pass a smaller --batch-size")
    device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    model = Ego2MapModel(cfg.model, load_weights=False)
    model.load_state_dict(state["model"])
    model.eval().to(device)

    columns: dict[str, list] = defaultdict(list)
    keys: list[str] = []
    # forward() turns c^I and c^M into the InfoNCE loss only; hooks on Π_i and Π_m keep the embeddings from
    # the same single encoder pass that gives the predictions.
    hooks = [model.views_head.register_forward_hook(_keep(columns, "views")),
             model.map_head.register_forward_hook(_keep(columns, "maps"))] if cfg.model.uses("contrastive") else []
    try:
        with torch.inference_mode():
            for batch in tqdm(loader, desc=f"eval {split}", disable=not progress):
                out = model({k: v.to(device) for k, v in batch.items() if torch.is_tensor(v)})
                keys += batch["key"]
                columns["angle"].append(batch["angle"])
                columns["explorable"].append(batch["explorable"])
                for key in ("pred_angle", "pred_explorable"):
                    if key in out:
                        columns[key].append(out[key].float().cpu())
    finally:
        for hook in hooks:
            hook.remove()
    cols = {k: torch.cat(v) for k, v in columns.items()}

    train_mean = train_mean_explorable(data_root)
    values: dict[str, float | None] = dict.fromkeys(m.key for m in METRICS)
    baselines = {"delta_theta": mean_absolute_error(torch.zeros_like(cols["angle"]), cols["angle"]),
                 "delta_d": None, "i2m": 100.0 / batch_size, "m2i": 100.0 / batch_size}
    baseline_is = {"delta_theta": "predicting offset 0", "delta_d": "predicting the train mean: no train split",
                   "i2m": f"chance 1/{batch_size}", "m2i": f"chance 1/{batch_size}"}
    if train_mean is not None:
        baselines["delta_d"] = mean_absolute_error(torch.full_like(cols["explorable"], train_mean), cols["explorable"])
        baseline_is["delta_d"] = f"predicting the train mean {train_mean:.3f} m"
    if "pred_angle" in cols:
        values["delta_theta"] = mean_absolute_error(cols["pred_angle"], cols["angle"])
    if "pred_explorable" in cols:
        values["delta_d"] = mean_absolute_error(cols["pred_explorable"], cols["explorable"])
    retrieved = []
    if "views" in cols:
        i2m, m2i = retrieval_top1(cols["views"], cols["maps"], batch_size)
        values["i2m"], values["m2i"] = 100.0 * top1_accuracy(i2m), 100.0 * top1_accuracy(m2i)
        retrieved = [{"key": keys[j], "map_retrieved": keys[i2m[j]], "view_retrieved": keys[m2i[j]]}
                     for j in range(batch_size)]
    run = file.parent.parent if file.parent.name == "checkpoints" else file.parent
    return {
        "checkpoint": str(file), "run": str(run), "step": int(state["step"]), "data": str(data_root),
        "split": split, "samples": samples, "batch_size": batch_size, "retrieval_triplets": triplets,
        "objectives": list(cfg.model.objectives), "device": str(device), "train_mean_explorable": train_mean,
        "metrics": {m.key: {"name": m.name, "unit": m.unit, "objective": m.objective, "value": values[m.key],
                            "baseline": baselines[m.key], "baseline_is": baseline_is[m.key], "paper": m.paper}
                    for m in METRICS},
        "retrieved": retrieved,
    }


# -- presentation ---------------------------------------------------------------------------------------------

HEADER = ("metric", "model", "trivial baseline", f"paper (HM3D, batch {PAPER_BATCH})")


def _number(value: float | None, digits: int) -> str:
    return MISSING if value is None else f"{value:.{digits}f}"


def _rows(result: dict) -> list[tuple[str, ...]]:
    rows = []
    for m in METRICS:
        r = result["metrics"][m.key]
        rows.append((f"{m.name} ({m.unit})", _number(r["value"], m.digits),
                     f"{_number(r['baseline'], m.digits)} ({r['baseline_is']})", _number(m.paper, m.digits)))
    return rows


def _headline(result: dict) -> str:
    left_out = result["samples"] - result["retrieval_triplets"]
    return (f"{result['checkpoint']} (step {result['step']}) on {result['data']}, split {result['split']}: "
            f"{result['samples']} samples; retrieval in batches of {result['batch_size']} over "
            f"{result['retrieval_triplets']} triplets ({left_out} in the last partial batch left out)")


NOTES = ("Δθ: mean |θ^p − θ| in radians, the plain absolute difference (the paper's averaged discrepancy), "
         "not wrapped at ±π; targets lie in [−π, π).",
         "Δd: mean |d^p − d| in metres over all four views (src, tgt, ang0, ang1).",
         f"I→M / M→I: top-1 accuracy within each batch; {MISSING}: objective not trained by this checkpoint.")


def format_table(result: dict) -> str:
    """The result as an aligned plain-text table for the terminal, with its headline and notes."""
    rows = [HEADER, *_rows(result)]
    widths = [max(len(row[i]) for row in rows) for i in range(len(HEADER))]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows]
    return "\n".join([_headline(result), *lines, *NOTES])


def to_markdown(result: dict) -> str:
    """The result as a Markdown section: headline, table and notes."""
    lines = ["# Pre-training validation", "", _headline(result), "",
             "| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(row) + " |" for row in _rows(result)]
    lines += ["", *(f"- {note}" for note in NOTES)]
    return "\n".join(lines) + "\n"


def write_report(result: dict, out: str | Path) -> list[Path]:
    """Write ``eval.md`` and ``eval.json`` (untrained metrics as null) into folder ``out``; returns the paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "eval.md", out / "eval.json"]
    atomic_write(paths[0], to_markdown(result).encode())
    atomic_write(paths[1], (json.dumps(result, indent=1, ensure_ascii=False) + "\n").encode())
    return paths
