"""Settings of the downstream-navigation benchmark: episodes, policy, behaviour cloning, DAgger, evaluation.

One `NavConfig`, read from YAML (``configs/nav-cpu.yaml``) with ``key=value`` overrides by `load_nav_config`.
The simulator's own settings (step size, turn angle, step limit, image size) are the environment's
`NavTaskConfig`, nested as ``env``; its turn may be given in degrees as ``env.turn_angle_deg``, converted here.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any

from ego2map.config import load_config
from ego2map.errors import ConfigError
from ego2map.nav.env import NavTaskConfig

TASKS = ("objectnav", "r2r")
TEXT_ENCODERS = ("gru", "mean")


def _positive(where: str, **values: float) -> None:
    for name, value in values.items():
        if not value > 0:
            raise ConfigError(f"{where}.{name} must be positive, got {value!r}")


@dataclass(frozen=True)
class PolicyConfig:
    """The recurrent agent of the paper's ObjectNav baseline (DD-PPO's): GRU over [visual; goal; previous action].

    ``visual_dim`` is the trainable projection of the frozen feature (for the two-stream Baseline it is the
    fusion layer of RGB and depth); ``text_encoder`` is ``gru`` (last state of a GRU over word embeddings) or
    ``mean`` (mean of the word embeddings) for R2R instructions, truncated to ``max_tokens`` words.
    """

    hidden: int = 256
    visual_dim: int = 256
    goal_dim: int = 64
    action_dim: int = 32
    text_encoder: str = "gru"
    word_dim: int = 64
    max_tokens: int = 80
    dropout: float = 0.1

    def __post_init__(self) -> None:
        if self.text_encoder not in TEXT_ENCODERS:
            raise ConfigError(f"policy.text_encoder must be one of {', '.join(TEXT_ENCODERS)}, "
                              f"got {self.text_encoder!r}")
        _positive("policy", hidden=self.hidden, visual_dim=self.visual_dim, goal_dim=self.goal_dim,
                  action_dim=self.action_dim, word_dim=self.word_dim, max_tokens=self.max_tokens)
        if not 0 <= self.dropout < 1:
            raise ConfigError(f"policy.dropout must lie in [0, 1), got {self.dropout}")


@dataclass(frozen=True)
class BCConfig:
    """Behaviour cloning on the shortest-path follower's actions, then ``dagger_rounds`` rounds of DAgger.

    ``inflection``: weight the loss at steps where the oracle's action changes (VLN-CE's inflection
    weighting, coefficient from the training set). DAgger round ``i`` (1-based) executes the oracle's action
    with probability ``dagger_beta ** i`` and the policy's otherwise, labels every step with the oracle's
    action, adds ``dagger_episodes`` such episodes (0: as many as the demonstrations) to the data and trains
    ``dagger_epochs`` more epochs on the aggregate.
    """

    epochs: int = 30
    batch_size: int = 16
    lr: float = 1e-3
    weight_decay: float = 1e-4
    clip_grad: float = 1.0
    inflection: bool = True
    dagger_rounds: int = 0
    dagger_beta: float = 0.75
    dagger_episodes: int = 0
    dagger_epochs: int = 10

    def __post_init__(self) -> None:
        _positive("bc", epochs=self.epochs, batch_size=self.batch_size, lr=self.lr, dagger_epochs=self.dagger_epochs)
        if self.dagger_rounds < 0 or self.dagger_episodes < 0 or self.weight_decay < 0 or self.clip_grad < 0:
            raise ConfigError("bc.dagger_rounds, bc.dagger_episodes, bc.weight_decay and bc.clip_grad must be ≥ 0")
        if not 0 <= self.dagger_beta <= 1:
            raise ConfigError(f"bc.dagger_beta must lie in [0, 1], got {self.dagger_beta}")


@dataclass(frozen=True)
class NavConfig:
    """One benchmark: the task, its episodes, and how each encoder's agent is trained and evaluated.

    Episodes come from ``train_episodes``/``val_episodes`` (JSONL files of `ego2map nav episodes`) when set,
    otherwise they are generated from ``train_scenes``/``val_scenes`` (scene specs), ``*_per_scene`` each.
    ``num_envs`` environments step in lockstep (one batched encoder and policy forward per step);
    ``encoder_batch`` frames go through the encoder at once; ``n_boot`` bootstrap resamples give the 95 %
    intervals; ``cache`` is the feature-cache folder (default: ``OUT/cache``); ``device`` is where the frozen
    encoder runs (the small policy stays on the CPU). ``threads`` sets torch's
    intra-op threads (0 leaves torch's default): the per-step batches are small, and on a busy 2-core machine
    two threads ran a small ViT 50–150× slower than one (thread hand-offs wait for cores other processes
    hold), while the renderer keeps its own threads.
    """

    task: str = "objectnav"
    train_scenes: tuple[str, ...] = ("procedural:1000-1029",)
    val_scenes: tuple[str, ...] = ("procedural:2000-2019",)
    train_per_scene: int = 15
    val_per_scene: int = 10
    train_episodes: str | None = None
    val_episodes: str | None = None
    seed: int = 0
    env: NavTaskConfig = field(default_factory=NavTaskConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    bc: BCConfig = field(default_factory=BCConfig)
    num_envs: int = 8
    encoder_batch: int = 64
    chunk_episodes: int = 32
    n_boot: int = 1000
    cache: str | None = None
    device: str = "cpu"
    threads: int = 1

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ConfigError(f"task must be one of {', '.join(TASKS)}, got {self.task!r}")
        _positive("nav", train_per_scene=self.train_per_scene, val_per_scene=self.val_per_scene,
                  num_envs=self.num_envs, encoder_batch=self.encoder_batch, chunk_episodes=self.chunk_episodes,
                  n_boot=self.n_boot)
        if self.threads < 0:
            raise ConfigError(f"threads must be ≥ 0 (0: torch's default), got {self.threads}")
        for name in ("train_scenes", "val_scenes"):
            value = getattr(self, name)
            object.__setattr__(self, name, (value,) if isinstance(value, str) else tuple(value))


def _degrees(data: dict[str, Any]) -> dict[str, Any]:
    """``env.turn_angle_deg`` as ``env.turn_angle`` in radians, the unit the environment keeps."""
    env = data.get("env")
    if not (isinstance(env, dict) and "turn_angle_deg" in env):
        return data
    if "turn_angle" in env:
        raise ConfigError("env gives both turn_angle and turn_angle_deg; keep one")
    env = dict(env)
    env["turn_angle"] = math.radians(float(env.pop("turn_angle_deg")))
    return {**data, "env": env}


def load_nav_config(path: str | os.PathLike | None = None, overrides: list[str] = ()) -> NavConfig:
    """`NavConfig` from a YAML file (defaults when None) and ``key=value`` overrides; unknown keys are errors."""
    return load_config(NavConfig, path, overrides, prepare=_degrees)
