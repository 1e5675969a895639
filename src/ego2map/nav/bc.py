"""Behaviour cloning of the shortest-path follower: lockstep rollouts, the feature cache, training, DAgger.

Rollouts step ``num_envs`` environments together, so that the encoder (and the policy) runs once per step on
a batch of frames rather than once per frame. Demonstrations are the follower's episodes
(`NavEnv.oracle_action`); as the frozen encoder's features of a demonstration never change, they are computed
once, for every encoder that lacks them in a single pass through the simulator, and cached on disk in chunks
of episodes (keyed by the encoder's key, the chunk's episodes, the task settings and the image size; written
atomically, so an interrupted run resumes from the last whole chunk). Training then never renders.

The loss is VLN-CE's inflection-weighted cross-entropy: steps where the oracle's action differs from its
previous one (and the first step) weigh ``coefficient`` = total steps / inflection steps of the training set,
the others 1, and each episode's loss is its weighted mean.
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import safetensors.torch
import torch
import torch.nn.functional as F
from tqdm import tqdm

from ego2map.fileio import atomic_write
from ego2map.nav.config import BCConfig
from ego2map.nav.encoders import FeatureExtractor
from ego2map.nav.env import NavEnv, NavTaskConfig, Observation
from ego2map.nav.policy import START, NavPolicy
from ego2map.scenes.specs import parse_scenes
from ego2map.sim.pathfinder import PathFinder

if TYPE_CHECKING:
    from ego2map.nav.episodes import Episode

CACHE_VERSION = 1


# -- inflection weighting -------------------------------------------------------------------------------------


def inflections(actions: Sequence[int]) -> np.ndarray:
    """1 where the action differs from the previous one, and at the first step; 0 elsewhere."""
    a = np.asarray(actions)
    return np.concatenate([[1], (a[1:] != a[:-1]).astype(np.int64)]) if len(a) else np.zeros(0, np.int64)


def inflection_coefficient(action_sequences: Sequence[Sequence[int]]) -> float:
    """1 / (fraction of inflection steps) over all ``action_sequences``, the training set's demonstrations."""
    total = sum(len(a) for a in action_sequences)
    marked = sum(int(inflections(a).sum()) for a in action_sequences)
    return total / marked if marked else 1.0


def inflection_weights(actions: Sequence[int], coefficient: float) -> np.ndarray:
    """Per-step loss weights: ``coefficient`` at inflections, 1 elsewhere."""
    return np.where(inflections(actions) == 1, coefficient, 1.0)


# -- scenes and environments ----------------------------------------------------------------------------------


class ScenePool:
    """Loaded scenes (with their pathfinders) and idle environments per scene, so rollouts build each once."""

    def __init__(self, config: NavTaskConfig) -> None:
        self.config = config
        self.scenes: dict[str, tuple] = {}
        self.idle: dict[str, list[NavEnv]] = {}

    def env(self, spec: str) -> NavEnv:
        """An environment in scene ``spec`` (an idle one when there is one)."""
        if self.idle.get(spec):
            return self.idle[spec].pop()
        if spec not in self.scenes:
            scene = parse_scenes(spec)[0].load()
            self.scenes[spec] = (scene, PathFinder.from_scene(scene))
        scene, pathfinder = self.scenes[spec]
        return NavEnv(scene, self.config, render=True, pathfinder=pathfinder)

    def release(self, spec: str, env: NavEnv) -> None:
        self.idle.setdefault(spec, []).append(env)

    def drop(self, spec: str) -> None:
        """Forget scene ``spec`` (no episode needs it any more)."""
        self.scenes.pop(spec, None)
        for env in self.idle.pop(spec, []):
            env.close()

    def close(self) -> None:
        for spec in sorted(set(self.scenes) | set(self.idle)):
            self.drop(spec)


# -- rollouts -------------------------------------------------------------------------------------------------


class _Queue:
    """Pending episode indices by scene. An environment slot keeps to its scene while that has episodes left,
    then opens a scene no slot has started, and only then joins the scene with the most left: each scene gets
    about one environment (its goal fields are computed once) while all slots stay busy."""

    def __init__(self, episodes: Sequence[Episode]) -> None:
        self.by_scene: dict[str, deque[int]] = {}
        for i in sorted(range(len(episodes)), key=lambda i: (episodes[i].scene, i)):
            self.by_scene.setdefault(episodes[i].scene, deque()).append(i)
        self.started: set[str] = set()

    def __bool__(self) -> bool:
        return any(self.by_scene.values())

    def take(self, scene: str | None) -> int:
        if scene is None or not self.by_scene.get(scene):
            left = [k for k, q in self.by_scene.items() if q]
            scene = next((k for k in left if k not in self.started), None) or max(
                left, key=lambda k: len(self.by_scene[k]))
        self.started.add(scene)
        return self.by_scene[scene].popleft()


@dataclass
class Trajectory:
    """One episode as run: per-step features (per extractor key), oracle labels and executed actions."""

    episode: Episode
    features: dict[str, list[torch.Tensor]] = field(default_factory=dict)
    oracle: list[int] = field(default_factory=list)
    actions: list[int] = field(default_factory=list)
    metrics: dict[str, float] = field(default_factory=dict)


@dataclass
class _Slot:
    """An environment slot of a lockstep rollout, running episode ``index``."""

    index: int
    env: NavEnv
    obs: Observation
    traj: Trajectory
    rng: np.random.Generator


def rollout(episodes: Sequence[Episode], config: NavTaskConfig, extractors: Sequence[FeatureExtractor], *,
            policy: NavPolicy | None = None, beta: float = 0.0, seed: int = 0, num_envs: int = 8,
            record: bool = False, progress: str | None = None) -> list[Trajectory]:
    """Run ``episodes`` in ``num_envs`` lockstep environments; trajectories in the order of ``episodes``.

    Without ``policy`` the follower acts (demonstrations). With one, each step executes the follower's action
    with probability ``beta`` (drawn from a generator seeded by ``seed`` and the episode's index, so the draw
    does not depend on batching) and the policy's most likely action otherwise; the policy sees the first
    extractor's features. ``record`` keeps features and oracle labels (and asks the follower at every step);
    otherwise only each episode's metrics are kept.
    """
    if policy is not None:
        policy.eval()
    ask_oracle = policy is None or record or beta > 0
    remaining = Counter(e.scene for e in episodes)
    pending = _Queue(episodes)
    last_scene: list[str | None] = [None] * num_envs
    pool = ScenePool(config)
    results: list[Trajectory | None] = [None] * len(episodes)
    slots: list[_Slot | None] = [None] * num_envs
    if policy is not None:
        state = policy.initial_state(num_envs)
        goals = torch.zeros(num_envs, policy.cfg.goal_dim)
        prev = torch.full((num_envs,), START, dtype=torch.long)
    bar = tqdm(total=len(episodes), desc=progress, disable=progress is None, leave=False)
    try:
        with torch.no_grad():
            while pending or any(slots):
                for s in range(num_envs):
                    if slots[s] is None and pending:
                        i = pending.take(last_scene[s])
                        ep = episodes[i]
                        last_scene[s] = ep.scene
                        env = pool.env(ep.scene)
                        slots[s] = _Slot(i, env, env.reset(ep), Trajectory(ep), np.random.default_rng([seed, i]))
                        if policy is not None:
                            state[:, s], prev[s] = 0, START
                            goals[s] = policy.goal(policy.goal.goal_ids([ep]))[0]
                active = [s for s in range(num_envs) if slots[s] is not None]
                rgb = np.stack([slots[s].obs.rgb for s in active])
                depth = np.stack([slots[s].obs.depth for s in active])
                feats = {x.key: x(rgb, depth) for x in extractors}
                if policy is not None:
                    idx = torch.tensor(active)
                    # Rounded as the cached demonstrations are, so that the policy acts on what it was trained on.
                    seen = feats[extractors[0].key].half().float()
                    logits, state[:, idx] = policy.step(seen, prev[idx], goals[idx], state[:, idx])
                    chosen = logits.argmax(-1).tolist()
                for j, s in enumerate(active):
                    slot = slots[s]
                    oracle = slot.env.oracle_action() if ask_oracle else -1
                    use_policy = policy is not None and not (beta > 0 and slot.rng.random() < beta)
                    action = chosen[j] if use_policy else oracle
                    if record:
                        for key, f in feats.items():
                            slot.traj.features.setdefault(key, []).append(f[j].half())
                        slot.traj.oracle.append(oracle)
                    slot.traj.actions.append(action)
                    if policy is not None:
                        prev[s] = action
                    slot.obs = slot.env.step(action)
                    if slot.env.done:
                        scene = slot.traj.episode.scene
                        slot.traj.metrics = slot.env.metrics()
                        results[slot.index] = slot.traj
                        pool.release(scene, slot.env)
                        remaining[scene] -= 1
                        if remaining[scene] == 0:
                            pool.drop(scene)
                        slots[s] = None
                        bar.update()
    finally:
        bar.close()
        for slot in slots:  # environments still running when an error cut the rollout short
            if slot is not None:
                pool.release(slot.traj.episode.scene, slot.env)
        pool.close()
    return results  # type: ignore[return-value]


# -- demonstrations and their feature cache -------------------------------------------------------------------


@dataclass
class Demo:
    """A training sequence: features (T, D) float16, oracle labels (T,), executed previous actions (T,)."""

    episode: Episode
    features: torch.Tensor
    labels: torch.Tensor
    prev: torch.Tensor
    success: bool = True


def episodes_hash(episodes: Sequence[Episode], config: NavTaskConfig) -> str:
    """SHA-256 of the episodes and the task settings (image size included): what fixes a demonstration."""
    blob = json.dumps({"version": CACHE_VERSION, "task": asdict(config), "image_size": config.image_size,
                       "episodes": [asdict(e) for e in episodes]}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def _prev_of(actions: Sequence[int]) -> torch.Tensor:
    return torch.tensor([START, *actions[:-1]], dtype=torch.long)


def _save_chunk(path: Path, trajs: Sequence[Trajectory], key: str) -> None:
    lengths = [len(t.oracle) for t in trajs]
    tensors = {"features": torch.stack([f for t in trajs for f in t.features[key]]).contiguous(),
               "labels": torch.tensor([a for t in trajs for a in t.oracle], dtype=torch.long),
               "lengths": torch.tensor(lengths, dtype=torch.long)}
    meta = {"episode_ids": json.dumps([t.episode.episode_id for t in trajs]),
            "success": json.dumps([bool(t.metrics.get("SR", 0) >= 1) for t in trajs])}
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, safetensors.torch.save(tensors, meta))


def _load_chunk(path: Path, episodes: Sequence[Episode]) -> list[Demo] | None:
    """The demonstrations cached at ``path``, or None when it is unreadable or for other episodes."""
    try:
        with safetensors.safe_open(str(path), framework="pt") as fh:
            meta = fh.metadata()
            tensors = {k: fh.get_tensor(k) for k in fh.keys()}  # noqa: SIM118 - safe_open is no dict
        ids, success = json.loads(meta["episode_ids"]), json.loads(meta["success"])
    except (OSError, ValueError, KeyError, safetensors.SafetensorError):
        return None
    if ids != [e.episode_id for e in episodes]:
        return None
    feats = tensors["features"].split(tensors["lengths"].tolist())
    labels = tensors["labels"].split(tensors["lengths"].tolist())
    return [Demo(e, f, lab, _prev_of(lab.tolist()), ok) for e, f, lab, ok in zip(episodes, feats, labels, success)]


def collect_demos(episodes: Sequence[Episode], config: NavTaskConfig, extractors: Sequence[FeatureExtractor],
                  cache: str | Path, *, chunk: int = 32, num_envs: int = 8, progress: bool = True
                  ) -> dict[str, list[Demo]]:
    """The follower's demonstrations of ``episodes`` with each extractor's features, by extractor key.

    Chunks of ``chunk`` episodes already cached for an extractor are read, not rendered; a chunk missing for
    several extractors is rendered once and encoded by all of them.
    """
    cache = Path(cache)
    out: dict[str, list[Demo]] = {x.key: [] for x in extractors}
    chunks = [episodes[i:i + chunk] for i in range(0, len(episodes), chunk)]
    bar = tqdm(chunks, desc="demonstrations", disable=not progress)
    for part in bar:
        digest = episodes_hash(part, config)
        paths = {x.key: cache / x.key[:24] / f"{digest[:24]}.safetensors" for x in extractors}
        loaded = {k: _load_chunk(p, part) if p.is_file() else None for k, p in paths.items()}
        missing = [x for x in extractors if loaded[x.key] is None]
        if missing:
            trajs = rollout(part, config, missing, num_envs=num_envs, record=True)
            for x in missing:
                _save_chunk(paths[x.key], trajs, x.key)
                loaded[x.key] = _load_chunk(paths[x.key], part)
        for key, demos in loaded.items():
            out[key].extend(demos)
    return out


def trajectories_to_demos(trajs: Sequence[Trajectory], key: str) -> list[Demo]:
    """DAgger data: the features the policy saw, the oracle's labels, the actions actually executed."""
    return [Demo(t.episode, torch.stack(t.features[key]), torch.tensor(t.oracle, dtype=torch.long),
                 _prev_of(t.actions)) for t in trajs]


# -- training -------------------------------------------------------------------------------------------------


def bc_loss(logits: torch.Tensor, labels: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Mean over episodes of each episode's weighted mean cross-entropy; padded steps have weight 0."""
    ce = F.cross_entropy(logits.flatten(0, 1), labels.flatten(), reduction="none").view_as(weights)
    return ((ce * weights).sum(1) / weights.sum(1).clamp(min=1e-8)).mean()


def _batch(demos: Sequence[Demo], policy: NavPolicy, coefficient: float
           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    t = max(len(d.labels) for d in demos)
    feats = torch.zeros(len(demos), t, policy.feature_dim)
    labels = torch.zeros(len(demos), t, dtype=torch.long)
    prev = torch.full((len(demos), t), START, dtype=torch.long)
    weights = torch.zeros(len(demos), t)
    for i, d in enumerate(demos):
        n = len(d.labels)
        feats[i, :n], labels[i, :n], prev[i, :n] = d.features.float(), d.labels, d.prev
        weights[i, :n] = torch.from_numpy(inflection_weights(d.labels.numpy(), coefficient))
    return feats, labels, prev, weights, policy.goal.goal_ids([d.episode for d in demos])


def train_bc(policy: NavPolicy, demos: Sequence[Demo], cfg: BCConfig, *, epochs: int, coefficient: float,
             seed: int, progress: str | None = None, log: Callable[[dict], None] | None = None) -> float:
    """Train ``policy`` on ``demos`` for ``epochs`` epochs of shuffled episode batches; the last epoch's loss.

    ``coefficient`` is the inflection weight (1 turns weighting off). Shuffling draws from ``seed`` alone.
    """
    optimizer = torch.optim.AdamW(policy.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    generator = torch.Generator().manual_seed(seed)
    policy.train()
    loss_value = float("nan")
    bar = tqdm(range(epochs), desc=progress, disable=progress is None, leave=False)
    for epoch in bar:
        total, count = 0.0, 0
        for idx in torch.randperm(len(demos), generator=generator).split(cfg.batch_size):
            feats, labels, prev, weights, goal_ids = _batch([demos[i] for i in idx.tolist()], policy, coefficient)
            logits, _ = policy(feats, prev, policy.goal(goal_ids))
            loss = bc_loss(logits, labels, weights)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.clip_grad > 0:
                torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.clip_grad)
            optimizer.step()
            total, count = total + float(loss.detach()) * len(idx), count + len(idx)
        loss_value = total / max(1, count)
        bar.set_postfix(loss=f"{loss_value:.3f}")
        if log is not None:
            log({"epoch": epoch, "loss": loss_value})
    policy.eval()
    return loss_value


def dagger(policy: NavPolicy, demos: list[Demo], episodes: Sequence[Episode], config: NavTaskConfig,
           extractor: FeatureExtractor, cfg: BCConfig, *, coefficient: float, seed: int, num_envs: int = 8,
           progress: bool = True, log: Callable[[dict], None] | None = None) -> list[Demo]:
    """``cfg.dagger_rounds`` rounds of DAgger from the BC-trained ``policy``; returns the aggregated data.

    Round ``r`` rolls out the policy mixed with the oracle (β = ``cfg.dagger_beta ** r``) on a seeded sample
    of ``cfg.dagger_episodes`` training episodes, labels every visited step with the oracle's action, adds
    those steps to the data and trains on the aggregate.
    """
    data = list(demos)
    rng = np.random.default_rng([seed, 7])
    for r in range(1, cfg.dagger_rounds + 1):
        beta = cfg.dagger_beta ** r
        n = cfg.dagger_episodes or len(episodes)
        picked = [episodes[i] for i in sorted(rng.permutation(len(episodes))[:n].tolist())]
        label = f"DAgger {r}/{cfg.dagger_rounds} (β={beta:.2f})" if progress else None
        trajs = rollout(picked, config, [extractor], policy=policy, beta=beta, seed=seed + r, num_envs=num_envs,
                        record=True, progress=label)
        data.extend(trajectories_to_demos(trajs, extractor.key))
        loss = train_bc(policy, data, cfg, epochs=cfg.dagger_epochs, coefficient=coefficient, seed=seed + r,
                        progress=f"train round {r}" if progress else None)
        if log is not None:
            log({"round": r, "beta": beta, "steps": sum(len(d.labels) for d in data), "loss": loss})
    return data
