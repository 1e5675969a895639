"""`ego2map data generate`: scenes -> per-scene parts -> shards and a manifest, resumable and parallel.

Each scene is one task whose samples go to ``parts/<split>/<scene>.tar`` (written atomically, with a
``.json`` record beside it); a task with a record is done and is skipped on resume. Tasks are split over
worker processes on one machine and over machines by ``rank``/``world_size`` (every rank sees the same task
list and takes every world_size-th task), or handed to a Ray cluster. Whoever finds every part present
assembles the shards, in task order, so the bytes never depend on how many workers or machines made them.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from ego2map.dataset.config import DataConfig
from ego2map.dataset.scene_samples import SceneSampler, SceneSkipped, scene_rng
from ego2map.dataset.shards import index_tar, read_members, write_tar
from ego2map.errors import ConfigError, Ego2MapError
from ego2map.fileio import atomic_write
from ego2map.scenes.specs import SceneRef

SPLITS = ("train", "val")


@dataclass(frozen=True)
class Task:
    split: str
    ref: SceneRef


def _part(out: Path, task: Task) -> tuple[Path, Path]:
    base = out / "parts" / task.split / task.ref.scene_id
    return base.with_suffix(".tar"), base.with_suffix(".json")


def run_task(out: Path, task: Task, cfg: DataConfig) -> dict:
    """Generate one scene's part; returns its record (also written beside the part)."""
    tar_path, record_path = _part(out, task)
    tar_path.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    record = {"scene": task.ref.scene_id, "split": task.split}
    try:
        sampler = SceneSampler(task.ref.load(cfg.house), cfg)
        record["samples"] = write_tar(tar_path, sampler.samples())
        record["viewpoints"] = len(sampler.viewpoints)
        record["stage_seconds"] = {k: round(v, 3) for k, v in sampler.timings.items()}
    except SceneSkipped as exc:
        record["samples"], record["skipped"] = 0, str(exc)
    except Ego2MapError as exc:
        record["samples"], record["skipped"] = 0, f"scene {task.ref.scene_id}: {exc}"
    record["seconds"] = round(time.perf_counter() - start, 2)
    atomic_write(record_path, json.dumps(record).encode())
    return record


def _worker_init() -> None:
    # Each worker renders on one core; the GL context is created after the fork, so this takes effect.
    os.environ["LP_NUM_THREADS"] = "1"


def _run_star(args: tuple[Path, Task, DataConfig]) -> dict:
    return run_task(*args)


def _check_config(out: Path, cfg: DataConfig) -> None:
    """Refuse to mix two configurations in one output folder."""
    path = out / "config.json"
    mine = {"config": cfg.to_dict(), "config_hash": cfg.digest()}
    if path.is_file():
        theirs = json.loads(path.read_text())
        if theirs.get("config_hash") != mine["config_hash"]:
            raise ConfigError(f"{out} holds a dataset made with another configuration "
                              f"(hash {theirs.get('config_hash')}, now {mine['config_hash']}); use a new --out")
    else:
        atomic_write(path, json.dumps(mine, indent=1, sort_keys=True).encode())


def _records_ray(args: list[tuple[Path, Task, DataConfig]], address: str | None, workers: int) -> Iterator[dict]:
    """Run the tasks as Ray tasks (one CPU each) on the cluster at ``address`` (a local one when None).

    The output folder must be one that every Ray node can write (a shared file system), as for img2dataset.
    """
    try:
        import ray
    except ImportError:
        raise ConfigError("--distributor ray needs Ray: pip install 'ego2map[ray]'") from None
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, num_cpus=None if address else workers, include_dashboard=False,
                 log_to_driver=False, runtime_env={"env_vars": {"LP_NUM_THREADS": "1"}})
    try:
        remote = ray.remote(num_cpus=1)(run_task)
        pending = [remote.remote(*a) for a in args]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        if started:
            ray.shutdown()


def _records_local(args: list[tuple[Path, Task, DataConfig]], workers: int) -> Iterator[dict]:
    if workers > 1 and len(args) > 1:
        with mp.get_context("fork").Pool(workers, initializer=_worker_init) as pool:
            yield from pool.imap_unordered(_run_star, args)
    else:
        yield from map(_run_star, args)


def generate(out: Path, train: list[SceneRef], val: list[SceneRef], cfg: DataConfig, workers: int = 1,
             rank: int = 0, world_size: int = 1, progress: bool = True, distributor: str = "local",
             ray_address: str | None = None) -> dict | None:
    """Generate this rank's share of the tasks; assemble and return the manifest once every task is done.

    ``distributor`` is ``local`` (``workers`` processes on this machine) or ``ray`` (the Ray cluster at
    ``ray_address``, or a local Ray instance of ``workers`` CPUs).
    """
    if distributor not in ("local", "ray"):
        raise ConfigError(f"unknown distributor {distributor!r}; use local or ray")
    if set(r.scene_id for r in train) & set(r.scene_id for r in val):
        raise ConfigError("a scene is in both the train and the val split; splits must not share scenes")
    if not 0 <= rank < world_size:
        raise ConfigError(f"rank {rank} is outside world size {world_size}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot use {out} as the output folder: {exc.strerror}; "
                          "pass --out a writable folder") from None
    _check_config(out, cfg)
    tasks = [Task("train", r) for r in train] + [Task("val", r) for r in val]
    mine = [t for t in tasks[rank::world_size] if not _part(out, t)[1].is_file()]
    bar = tqdm(total=len(mine), desc=f"scenes (rank {rank}/{world_size})", unit="scene", disable=not progress)
    start, samples = time.perf_counter(), 0
    args = [(out, t, cfg) for t in mine]
    records = _records_ray(args, ray_address, workers) if distributor == "ray" else _records_local(args, workers)
    for record in records:
        samples += record["samples"]
        bar.update()
        bar.set_postfix(samples=samples, per_s=f"{samples / (time.perf_counter() - start):.2f}")
    bar.close()
    if all(_part(out, t)[1].is_file() for t in tasks):
        return assemble(out, tasks, cfg)
    return None


def assemble(out: Path, tasks: list[Task], cfg: DataConfig) -> dict:
    """Write the shards of every split from the parts, and the manifest.

    Samples are interleaved across scenes in one permutation fixed by the seed: a shard, and so a streaming
    shuffle buffer and a batch, then holds many scenes, and the contrastive negatives come from other
    environments as well as other paths, as the paper's do.
    """
    manifest = {"config": cfg.to_dict(), "config_hash": cfg.digest(), "shard_size": cfg.shard_size,
                "splits": {}, "skipped": []}
    for split in SPLITS:
        split_tasks = [t for t in tasks if t.split == split]
        records = [json.loads(_part(out, t)[1].read_text()) for t in split_tasks]
        manifest["skipped"] += [r["skipped"] for r in records if "skipped" in r]
        index = [(_part(out, task)[0], key, members) for task, record in zip(split_tasks, records)
                 if record["samples"] for key, members in index_tar(_part(out, task)[0])]
        order = scene_rng(cfg.seed, f"shards/{split}").permutation(len(index))
        shards, counts = [], []
        for start in range(0, len(order), cfg.shard_size):
            chunk = [index[i] for i in order[start : start + cfg.shard_size]]
            name = f"{split}-{len(shards):06d}.tar"
            counts.append(write_tar(out / name, ((key, read_members(path, m)) for path, key, m in chunk)))
            shards.append(name)
        manifest["splits"][split] = {
            "scenes": [t.ref.scene_id for t in split_tasks], "shards": shards, "shard_counts": counts,
            "samples": sum(counts), "scenes_used": sum(1 for r in records if r["samples"]),
        }
    text = json.dumps(manifest, indent=1, sort_keys=True)
    atomic_write(out / "manifest.json", text.encode())
    return json.loads(text)
