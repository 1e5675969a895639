"""What a representation buys downstream: one agent per frozen encoder, same episodes, same seeds, one table.

`compare` (``ego2map nav compare``) writes into ``OUT``::

    config.json                  the NavConfig (a rerun must use the same one)
    episodes/{train,val}.jsonl   the episodes every encoder is trained and evaluated on
    cache/                       demonstration features per encoder (see `ego2map.nav.bc`)
    encoders/LABEL/              policy.safetensors + policy.json, train.csv, episodes.csv, result.json
                                 (result.json: metrics with intervals, training summary, seconds per phase:
                                 the shared demonstration pass, this encoder's share of it, BC, evaluation)
    table.md, table.json, table.png

Every encoder's agent starts from the same initial weights (where feature widths agree), sees the batches
in the same order and is evaluated on the same validation episodes; intervals are 95 % bootstrap intervals
over episodes. An encoder whose ``result.json`` exists (for the same weights) is not run again, so an
interrupted comparison resumes, and adding an encoder to the list runs only that one.
"""

from __future__ import annotations

import csv
import io
import json
import re
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import safetensors.torch
import torch

from ego2map.errors import ConfigError
from ego2map.fileio import atomic_write
from ego2map.nav import bc
from ego2map.nav.config import NavConfig
from ego2map.nav.encoders import FeatureExtractor, load_extractor
from ego2map.nav.episodes import Episode, generate_episodes, load_episodes, save_episodes
from ego2map.nav.metrics import summarize
from ego2map.nav.policy import GoalEncoder, NavPolicy

# Shown in percent, as the paper's tables do; TL and NE stay in metres.
PERCENT = ("OSR", "SR", "SPL", "nDTW", "SDTW", "collisions")
COLUMNS = {"objectnav": ("TL", "NE", "OSR", "SR", "SPL", "collisions"),
           "r2r": ("TL", "NE", "nDTW", "OSR", "SR", "SPL", "SDTW", "collisions")}
HEADERS = {"collisions": "Coll."}


def _write_json(path: Path, data: Any) -> None:
    atomic_write(path, (json.dumps(data, indent=1) + "\n").encode())


def _folder_name(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", label)


def _episodes(cfg: NavConfig, split: str, out: Path, resume: bool) -> list[Episode]:
    """The split's episodes: read from ``OUT/episodes`` when resuming, else from the configured file or
    generated, and written there."""
    path = out / "episodes" / f"{split}.jsonl"
    if resume and path.is_file():
        return load_episodes(path)
    source = getattr(cfg, f"{split}_episodes")
    if source:
        episodes = load_episodes(source)
    else:
        episodes = generate_episodes(list(getattr(cfg, f"{split}_scenes")), cfg.task,
                                     getattr(cfg, f"{split}_per_scene"), cfg.seed, cfg.env)
    wrong = [e.episode_id for e in episodes if e.task != cfg.task]
    if wrong:
        raise ConfigError(f"{split} episodes such as {wrong[0]} are for another task than {cfg.task}; "
                          f"generate them with `ego2map nav episodes --task {cfg.task}`")
    if not episodes:
        raise ConfigError(f"no {split} episodes; name scenes with --{split}-scenes or a file with --{split}-episodes")
    path.parent.mkdir(parents=True, exist_ok=True)
    save_episodes(path, episodes)
    # Read back, so that a first run and its resumption hash (and cache) exactly the same episodes.
    return load_episodes(path)


def _config_record(cfg: NavConfig, out: Path) -> dict[str, Any]:
    """What ``OUT/config.json`` holds for ``cfg``; refuses a folder that holds another configuration."""
    # Where the cache lives and how many threads run change no result: a resume may change them.
    data = json.loads(json.dumps({k: v for k, v in asdict(cfg).items() if k not in ("cache", "threads")}))
    path = out / "config.json"
    if path.is_file() and json.loads(path.read_text()) != data:
        raise ConfigError(f"{out} holds a comparison with another configuration; use a new --out to start "
                          "afresh (or the same settings to resume)")
    return data


def _csv(rows: Sequence[dict]) -> bytes:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue().encode()


def train_policy(extractor: FeatureExtractor, demos: list[bc.Demo], train_episodes: Sequence[Episode],
                 cfg: NavConfig, progress: bool = True) -> tuple[NavPolicy, list[dict], dict[str, Any]]:
    """BC (then DAgger) of a fresh policy on ``demos``; (policy, per-epoch log rows, training summary)."""
    usable = [d for d in demos if d.success]
    if not usable:
        raise ConfigError("the shortest-path follower reached the goal in none of the training episodes; "
                          "check the scenes and env settings (e.g. env.max_steps)")
    coefficient = bc.inflection_coefficient([d.labels.tolist() for d in usable]) if cfg.bc.inflection else 1.0
    torch.manual_seed(cfg.seed)
    policy = NavPolicy(extractor.dim, GoalEncoder.for_episodes(cfg.task, train_episodes, cfg.policy), cfg.policy)
    log: list[dict] = []
    bc.train_bc(policy, usable, cfg.bc, epochs=cfg.bc.epochs, coefficient=coefficient, seed=cfg.seed,
                progress=f"BC {extractor.label}" if progress else None,
                log=lambda row: log.append({"phase": "bc", **row}))
    data = usable
    if cfg.bc.dagger_rounds:
        data = bc.dagger(policy, usable, train_episodes, cfg.env, extractor, cfg.bc, coefficient=coefficient,
                         seed=cfg.seed, num_envs=cfg.num_envs, progress=progress,
                         log=lambda row: log.append({"phase": "dagger", **row}))
    summary = {"demos": len(usable), "demos_failed": len(demos) - len(usable),
               "steps": sum(len(d.labels) for d in usable), "dagger_steps": sum(len(d.labels) for d in data[
                   len(usable):]), "inflection_coefficient": coefficient}
    return policy, log, summary


def save_policy(policy: NavPolicy, folder: Path) -> None:
    """``folder/policy.safetensors`` (weights) and ``folder/policy.json`` (shape, goal vocabulary, settings)."""
    folder.mkdir(parents=True, exist_ok=True)
    state = {k: v.contiguous() for k, v in policy.state_dict().items()}
    atomic_write(folder / "policy.safetensors", safetensors.torch.save(state))
    _write_json(folder / "policy.json", policy.describe())


def load_policy(folder: str | Path) -> NavPolicy:
    """The policy `save_policy` wrote into ``folder``."""
    folder = Path(folder)
    policy = NavPolicy.from_description(json.loads((folder / "policy.json").read_text()))
    policy.load_state_dict(safetensors.torch.load_file(folder / "policy.safetensors"))
    return policy.eval()


def evaluate(policy: NavPolicy, extractor: FeatureExtractor, episodes: Sequence[Episode], cfg: NavConfig,
             progress: bool = True) -> list[dict]:
    """Per-episode metrics (with ``episode_id``) of ``policy`` rolled out online on ``episodes``."""
    trajs = bc.rollout(episodes, cfg.env, [extractor], policy=policy, num_envs=cfg.num_envs,
                       progress=f"eval {extractor.label}" if progress else None)
    return [{"episode_id": t.episode.episode_id, **t.metrics} for t in trajs]


def _result(extractor: FeatureExtractor, spec: str, rows: list[dict], training: dict, seconds: dict,
            cfg: NavConfig) -> dict[str, Any]:
    numeric = [{k: v for k, v in r.items() if k != "episode_id"} for r in rows]
    return {"encoder": extractor.label, "spec": spec, "key": extractor.key, "feature_dim": extractor.dim,
            "episodes": len(rows), "metrics": summarize(numeric, cfg.n_boot, cfg.seed), "training": training,
            "seconds": seconds}


def compare(specs: Sequence[str], cfg: NavConfig, out: str | Path, progress: bool = True) -> dict[str, Any]:
    """Train and evaluate one agent per encoder spec; writes the run folder and returns the table's JSON.

    Runs with ``cfg.threads`` torch threads and restores the caller's count afterwards: the count changes the
    order of float reductions, so leaving it changed would alter the numbers of later work in the process.
    """
    previous = torch.get_num_threads()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    try:
        return _compare(specs, cfg, Path(out), progress)
    finally:
        torch.set_num_threads(previous)


def _compare(specs: Sequence[str], cfg: NavConfig, out: Path, progress: bool) -> dict[str, Any]:
    if not specs:
        raise ConfigError("no encoders to compare; pass --encoders DIR [DIR ...]")
    # Every spec is checked before any work, so a typo costs seconds rather than the encoders before it.
    extractors = [load_extractor(s, seed=cfg.seed, image_size=cfg.env.image_size, device=cfg.device,
                                 batch=cfg.encoder_batch) for s in specs]
    labels = [x.label for x in extractors]
    if len(set(map(_folder_name, labels))) != len(labels):
        raise ConfigError(f"encoder labels {labels} repeat; name them apart with LABEL=SPEC")
    record = _config_record(cfg, out)
    resume = (out / "config.json").is_file()
    train_eps, val_eps = _episodes(cfg, "train", out, resume), _episodes(cfg, "val", out, resume)
    shared = sorted({e.scene for e in train_eps} & {e.scene for e in val_eps})
    if shared:
        print(f"warning: {len(shared)} validation scenes are training scenes too ({', '.join(shared[:3])}…); the "
              "results will not measure generalisation to unseen houses", file=sys.stderr)
    _write_json(out / "config.json", record)

    def finished(x: FeatureExtractor) -> dict | None:
        path = out / "encoders" / _folder_name(x.label) / "result.json"
        result = json.loads(path.read_text()) if path.is_file() else None
        return result if result and result.get("key") == x.key else None

    todo = [x for x in extractors if finished(x) is None]
    demo_start = time.perf_counter()
    demos = bc.collect_demos(train_eps, cfg.env, todo, cfg.cache or out / "cache", chunk=cfg.chunk_episodes,
                             num_envs=cfg.num_envs, progress=progress) if todo else {}
    demo_s = time.perf_counter() - demo_start
    encode_s = {x.key: x.seconds for x in todo}  # of the demonstrations, before evaluation adds to it
    for x, spec in zip(extractors, specs):
        if x not in todo:
            continue
        folder = out / "encoders" / _folder_name(x.label)
        start = time.perf_counter()
        policy, log, training = train_policy(x, demos[x.key], train_eps, cfg, progress)
        train_s = time.perf_counter() - start
        save_policy(policy, folder)
        atomic_write(folder / "train.csv", _csv([{"phase": r["phase"], "epoch": r.get("epoch", r.get("round")),
                                                  "loss": r["loss"]} for r in log]))
        start = time.perf_counter()
        rows = evaluate(policy, x, val_eps, cfg, progress)
        eval_s = time.perf_counter() - start
        atomic_write(folder / "episodes.csv", _csv(rows))
        seconds = {"demos_shared": round(demo_s, 2), "demo_features": round(encode_s[x.key], 2),
                   "train": round(train_s, 2), "eval": round(eval_s, 2)}
        _write_json(folder / "result.json", _result(x, spec, rows, training, seconds, cfg))
    unseen = not {e.scene for e in train_eps} & {e.scene for e in val_eps}
    table = {"task": cfg.task, "seed": cfg.seed, "episodes": {"train": len(train_eps), "val": len(val_eps)},
             "val_scenes_unseen": unseen,
             "columns": list(COLUMNS[cfg.task]), "rows": [finished(x) for x in extractors]}
    _write_json(out / "table.json", table)
    atomic_write(out / "table.md", (format_table(table) + "\n").encode())
    plot_table(table, out / "table.png")
    return table


def _cell(metric: str, stats: dict[str, float]) -> str:
    scale, digits = (100.0, 1) if metric in PERCENT else (1.0, 2)
    return (f"{stats['mean'] * scale:.{digits}f} ({stats['lo'] * scale:.{digits}f}–"
            f"{stats['hi'] * scale:.{digits}f})")


def format_table(table: dict[str, Any]) -> str:
    """The comparison as a Markdown table: mean (95 % interval) per metric, rates in percent."""
    cols = table["columns"]
    ep = table["episodes"]
    scenes = "in unseen scenes" if table["val_scenes_unseen"] else "in scenes also trained on"
    lines = [f"{table['task']}: {ep['train']} training and {ep['val']} validation episodes ({scenes}), seed "
             f"{table['seed']}; mean (95 % bootstrap interval); OSR, SR, SPL, nDTW, SDTW and collisions in %, TL "
             "and NE in m.", "",
             "| Encoder | " + " | ".join(HEADERS.get(c, c) for c in cols) + " |",
             "|---|" + "---:|" * len(cols)]
    for row in table["rows"]:
        lines.append(f"| {row['encoder']} | " + " | ".join(_cell(c, row["metrics"][c]) for c in cols) + " |")
    return "\n".join(lines)


def plot_table(table: dict[str, Any], path: Path) -> None:
    """SR and SPL per encoder as grouped bars with their 95 % intervals as error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows, metrics = table["rows"], ("SR", "SPL")
    x = np.arange(len(rows))
    width = 0.38
    fig, ax = plt.subplots(figsize=(max(4.0, 1.4 * len(rows) + 1.5), 3.4), dpi=120)
    for k, m in enumerate(metrics):
        mean = np.array([r["metrics"][m]["mean"] for r in rows]) * 100
        lo = np.array([r["metrics"][m]["lo"] for r in rows]) * 100
        hi = np.array([r["metrics"][m]["hi"] for r in rows]) * 100
        ax.bar(x + (k - 0.5) * width, mean, width, yerr=[mean - lo, hi - mean], capsize=3, label=m)
    ax.set_xticks(x, [r["encoder"] for r in rows], rotation=20 if len(rows) > 3 else 0)
    ax.set_ylabel("%")
    ax.set_ylim(0, 100)
    ax.set_title(f"{table['task']}: {table['episodes']['val']} validation episodes (95 % bootstrap intervals)")
    ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write(path, buf.getvalue())
