"""Speed of the navigation benchmark's stages on one procedural house. Prints one JSON object.

    python bench/nav_speed.py                               # an untrained cpu-small encoder (64 px, 4 blocks, w192)
    python bench/nav_speed.py --encoder encoders/e2m-small  # any spec `ego2map nav compare` takes

Stages: ``features`` (frames/s of the frozen encoder on batches of ``--batch`` stored frames, no rendering);
``demos`` (follower steps/s of `collect_demos` with rendering and encoding: the cache-filling pass);
``bc`` (optimiser steps/s and demonstration frames/s of behaviour cloning, ``--bc-batch`` episodes a step);
``rollout`` (environment steps/s of lockstep evaluation in ``--envs`` environments, one batched encoder
and policy forward per step, the untrained policy acting; episodes run to ``--max-steps``). From these,
``estimate_s`` is the time of one encoder's comparison of ``--train`` demonstrations and ``--val`` validation
episodes of ``--val-steps`` mean steps (500 would be every episode failing by timeout).
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from ego2map.config import load_config
from ego2map.hub import export_encoder
from ego2map.model.ego2map import Ego2MapModel
from ego2map.nav import bc
from ego2map.nav.config import BCConfig, PolicyConfig
from ego2map.nav.encoders import load_extractor
from ego2map.nav.env import NavTaskConfig
from ego2map.nav.episodes import generate_episodes
from ego2map.nav.policy import GoalEncoder, NavPolicy
from ego2map.train.config import TrainConfig
from ego2map.train.loop import CHECKPOINT


def untrained_export(root: Path, config: str) -> Path:
    """An export folder of a randomly initialised model of ``config`` (the real export path, step 0)."""
    cfg = load_config(TrainConfig, config)
    torch.manual_seed(0)
    model = Ego2MapModel(cfg.model, load_weights=False)
    ckpt = root / "run" / "checkpoints" / CHECKPOINT
    ckpt.parent.mkdir(parents=True)
    torch.save({"model": model.state_dict(), "config": json.dumps(asdict(cfg)), "step": 0, "total_steps": 0}, ckpt)
    export_encoder(root / "run", root / "encoder")
    return root / "encoder"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--encoder", help="encoder spec (default: an untrained --config model, exported)")
    p.add_argument("--config", default="configs/cpu-small.yaml", help="model preset of the default encoder")
    p.add_argument("--scene", default="procedural:1000")
    p.add_argument("--episodes", type=int, default=16, help="episodes of the demonstration and rollout stages")
    p.add_argument("--envs", type=int, default=8)
    p.add_argument("--batch", type=int, default=64, help="encoder batch of the features stage")
    p.add_argument("--bc-batch", type=int, default=16)
    p.add_argument("--max-steps", type=int, default=100)
    p.add_argument("--threads", type=int, default=1, help="torch threads (the benchmark's default: 1)")
    p.add_argument("--train", type=int, default=450)
    p.add_argument("--val", type=int, default=200)
    p.add_argument("--val-steps", type=float, default=250.0)
    p.add_argument("--epochs", type=int, default=30)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory(prefix="nav-speed-") as tmp:
        print(json.dumps(measure(args, Path(tmp))))


def measure(args: argparse.Namespace, tmp: Path) -> dict:
    """The stages' speeds (module docstring), working in the scratch folder ``tmp``."""
    spec = args.encoder or str(untrained_export(tmp, args.config))
    env = NavTaskConfig(max_steps=args.max_steps)
    x = load_extractor(spec, image_size=env.image_size, batch=args.batch)
    episodes = generate_episodes(args.scene, "objectnav", args.episodes, 0, env)

    start = time.perf_counter()
    demos = bc.collect_demos(episodes, env, [x], tmp / "cache", num_envs=args.envs, progress=False)[x.key]
    demo_s = time.perf_counter() - start
    demo_steps = sum(len(d.labels) for d in demos)

    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (4 * args.batch, env.image_size, env.image_size, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 5.0, (4 * args.batch, env.image_size, env.image_size)).astype(np.float32)
    x(rgb[: args.batch], depth[: args.batch])  # warm-up
    start = time.perf_counter()
    x(rgb, depth)
    feature_fps = len(rgb) / (time.perf_counter() - start)

    cfg = PolicyConfig()
    policy = NavPolicy(x.dim, GoalEncoder.for_episodes("objectnav", episodes, cfg), cfg)
    bc_cfg = BCConfig(batch_size=args.bc_batch)
    data = (demos * (1 + 4 * args.bc_batch // len(demos)))[: 4 * args.bc_batch]
    start = time.perf_counter()
    bc.train_bc(policy, data, bc_cfg, epochs=1, coefficient=2.0, seed=0)
    bc_s = time.perf_counter() - start
    bc_steps = len(data) / args.bc_batch

    start = time.perf_counter()
    trajs = bc.rollout(episodes, env, [x], policy=policy, num_envs=args.envs)
    rollout_s = time.perf_counter() - start
    rollout_steps = sum(t.metrics["steps"] for t in trajs)

    demo_rate, roll_rate = demo_steps / demo_s, rollout_steps / rollout_s
    mean_demo = demo_steps / len(demos)
    bc_frames_per_s = bc_steps * args.bc_batch * mean_demo / bc_s
    estimate = (args.train * mean_demo / demo_rate + args.epochs * args.train * mean_demo / bc_frames_per_s
                + args.val * args.val_steps / roll_rate)
    return {
        "encoder": x.label, "feature_dim": x.dim, "image_size": env.image_size, "threads": args.threads,
        "envs": args.envs, "machine": platform.machine(), "torch_threads": torch.get_num_threads(),
        "features_frames_per_s": round(feature_fps, 1),
        "demos_steps_per_s": round(demo_rate, 1), "demo_mean_steps": round(mean_demo, 1),
        "bc_steps_per_s": round(bc_steps / bc_s, 2), "bc_frames_per_s": round(bc_frames_per_s, 1),
        "rollout_steps_per_s": round(roll_rate, 1),
        "estimate_s": {"per_encoder": round(estimate, 1), "train": args.train, "val": args.val,
                       "val_mean_steps": args.val_steps, "epochs": args.epochs},
    }


if __name__ == "__main__":
    main()
