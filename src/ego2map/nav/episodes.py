"""Navigation episodes (ObjectNav and R2R-style instruction following): generation, JSONL files.

Generation is deterministic under ``seed``: every scene draws from its own generator, seeded by the seed, the
task and the scene spec, so a scene's episodes do not depend on which other scenes are listed. Every episode
starts on the scene's largest island, is at least ``MIN_BEYOND_SUCCESS`` beyond its success distance, and
was solved by the environment's oracle (the shortest-path follower) within the step limit; its walk is the
reference path.

ObjectNav: goal categories are the `OBJECTNAV_TARGETS` with a reachable instance in the scene, drawn uniformly
per episode; distances to an object are `ego2map.nav.env`'s (to the instance's footprint, via view points).
R2R: start and goal at geodesic distance up to ``R2R_MAX_DISTANCE``, the walk passing through at least two
rooms where the scene has two; the instruction is `ego2map.nav.instructions.describe_path` of the walk.
"""

from __future__ import annotations

import json
import math
import os
import zlib
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from ego2map.errors import Ego2MapError, SceneError
from ego2map.fileio import atomic_write
from ego2map.nav.env import TASKS, NavEnv, NavTaskConfig, region_at
from ego2map.nav.instructions import describe_path
from ego2map.nav.metrics import dedupe
from ego2map.scenes.categories import MPCAT40, mpcat40_id
from ego2map.scenes.specs import SceneRef, parse_scenes

OBJECTNAV_TARGETS = tuple(mpcat40_id(n) for n in (
    "chair", "bed", "plant", "toilet", "tv_monitor", "sofa",  # Habitat ObjectNav's six
    "table", "sink", "cabinet", "counter", "chest_of_drawers", "fireplace", "shelving", "bathtub",
))
MIN_BEYOND_SUCCESS = 1.0  # m: d0 at least this much beyond the success distance
R2R_MAX_DISTANCE = 15.0  # m
TRIES_PER_EPISODE = 100  # draws before a scene is declared unable to give the episodes asked for
DECIMALS = 4  # of the stored reference paths (0.1 mm)

Point = tuple[float, float, float]


@dataclass
class Episode:
    """One navigation episode; positions in metres (x, floor y, z), the heading in radians.

    ``goals``: R2R one goal point; ObjectNav view points of every reachable instance of the category.
    ``geodesic_distance`` is d0, the start's distance to the goal (ObjectNav: to the nearest instance).
    ``reference_path``: the positions of the shortest-path follower's walk, start to end, repeats dropped.
    """

    episode_id: str
    task: str
    scene: str
    start_position: Point
    start_heading: float
    goals: list[Point]
    success_distance: float
    geodesic_distance: float
    reference_path: list[Point]
    object_category: int | None = None
    object_name: str | None = None
    instruction: str | None = None

    def to_dict(self) -> dict:
        """Plain JSON-able fields."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Episode:
        """Inverse of `to_dict`; ``ValueError`` (naming the field) on missing, unknown or ill-typed fields."""
        if not isinstance(d, dict):
            raise ValueError("an episode is a JSON object")
        names = [f.name for f in fields(cls)]
        unknown = sorted(set(d) - set(names))
        if unknown:
            raise ValueError(f"unknown fields {unknown}")
        required = names[:9]
        missing = [n for n in required if n not in d]
        if missing:
            raise ValueError(f"missing fields {missing}")
        try:
            ep = cls(
                episode_id=_str(d["episode_id"]), task=_str(d["task"]), scene=_str(d["scene"]),
                start_position=_point(d["start_position"]), start_heading=_num(d["start_heading"]),
                goals=[_point(p) for p in _list(d["goals"])], success_distance=_num(d["success_distance"]),
                geodesic_distance=_num(d["geodesic_distance"]),
                reference_path=[_point(p) for p in _list(d["reference_path"])],
                object_category=None if d.get("object_category") is None else _int(d["object_category"]),
                object_name=None if d.get("object_name") is None else _str(d["object_name"]),
                instruction=None if d.get("instruction") is None else _str(d["instruction"]),
            )
        except (TypeError, ValueError) as exc:
            raise ValueError(f"bad value: {exc}") from None
        if ep.task not in TASKS:
            raise ValueError(f"unknown task {ep.task!r}; known: {', '.join(TASKS)}")
        if not ep.goals:
            raise ValueError("no goals")
        if ep.task == "objectnav" and ep.object_category is None:
            raise ValueError("an objectnav episode needs object_category")
        return ep


def _str(v) -> str:
    if not isinstance(v, str):
        raise TypeError(f"expected a string, got {v!r}")
    return v


def _num(v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TypeError(f"expected a number, got {v!r}")
    return float(v)


def _int(v) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise TypeError(f"expected an integer, got {v!r}")
    return v


def _list(v) -> list:
    if not isinstance(v, list):
        raise TypeError(f"expected a list, got {v!r}")
    return v


def _point(v) -> Point:
    v = _list(v)
    if len(v) != 3:
        raise ValueError(f"expected an (x, y, z) point, got {v!r}")
    return (_num(v[0]), _num(v[1]), _num(v[2]))


# -- files -----------------------------------------------------------------------------------------------------


def save_episodes(path: str | os.PathLike, episodes: list[Episode]) -> None:
    """Write ``episodes`` as JSON lines, atomically."""
    lines = [json.dumps(ep.to_dict(), separators=(",", ":")) for ep in episodes]
    atomic_write(path, ("".join(line + "\n" for line in lines)).encode())


def load_episodes(path: str | os.PathLike) -> list[Episode]:
    """Read a JSONL file written by `save_episodes`; `Ego2MapError` names the file and the bad line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise Ego2MapError(f"cannot read episodes file {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise Ego2MapError(f"{path} is not a JSONL episodes file (not UTF-8 text); write one with "
                           "`ego2map nav episodes`") from None
    out = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            out.append(Episode.from_dict(json.loads(line)))
        except ValueError as exc:  # json.JSONDecodeError is a ValueError
            raise Ego2MapError(f"malformed episodes file {path}, line {lineno}: {exc}; regenerate it with "
                               "`ego2map nav episodes`") from None
    return out


# -- generation ------------------------------------------------------------------------------------------------


def _spec(ref: SceneRef) -> str:
    """The spec that names just ``ref`` (what `Episode.scene` holds)."""
    return ref.arg if ref.kind == "folder" else f"{ref.kind}:{ref.arg}"


def _walk(env: NavEnv, episode: Episode) -> list[Point] | None:
    """The oracle's walk of ``episode`` (repeats dropped, rounded), or None when it did not succeed."""
    env.reset(episode)
    while not env.done:
        env.step(env.oracle_action())
    if env.metrics()["SR"] != 1.0:
        return None
    return [tuple(round(float(v), DECIMALS) for v in p) for p in dedupe(env.positions)]


def _objectnav(env: NavEnv, spec: str, scene_id: str, count: int, rng: np.random.Generator) -> list[Episode]:
    pf, cfg = env.pathfinder, env.config
    targets = [c for c in OBJECTNAV_TARGETS if env.object_goal(c) is not None]
    if not targets:
        raise SceneError(f"scene {spec} has no reachable instance of any ObjectNav target category")
    island = pf.largest_island()
    success = cfg.success_distance("objectnav")
    out: list[Episode] = []
    for _ in range(TRIES_PER_EPISODE * count):
        if len(out) == count:
            break
        goal = env.object_goal(targets[int(rng.integers(len(targets)))])
        start = pf.sample_navigable_point(rng, island)
        heading = float(rng.uniform(-math.pi, math.pi))
        d0 = float(goal.distance(start[None])[0])
        if d0 < success + MIN_BEYOND_SUCCESS:
            continue
        ep = Episode(f"objectnav-{scene_id}-{len(out):04d}", "objectnav", spec, tuple(float(v) for v in start),
                     heading, [p for points in goal.view_points for p in points], success, d0, [],
                     object_category=goal.category, object_name=MPCAT40[goal.category])
        walk = _walk(env, ep)
        if walk is not None:
            ep.reference_path = walk
            out.append(ep)
    return out


def _r2r(env: NavEnv, spec: str, scene_id: str, count: int, rng: np.random.Generator) -> list[Episode]:
    pf, cfg = env.pathfinder, env.config
    island = pf.largest_island()
    success = cfg.success_distance("r2r")
    min_rooms = min(2, len(env.scene.regions))
    out: list[Episode] = []
    for _ in range(TRIES_PER_EPISODE * count):
        if len(out) == count:
            break
        start, goal = pf.sample_navigable_point(rng, island), pf.sample_navigable_point(rng, island)
        heading = float(rng.uniform(-math.pi, math.pi))
        d0 = pf.geodesic_distance(start, goal)
        if not success + MIN_BEYOND_SUCCESS <= d0 <= R2R_MAX_DISTANCE:
            continue
        ep = Episode(f"r2r-{scene_id}-{len(out):04d}", "r2r", spec, tuple(float(v) for v in start), heading,
                     [tuple(float(v) for v in goal)], success, d0, [])
        walk = _walk(env, ep)
        if walk is None:
            continue
        rooms = region_at(env.scene, np.asarray(walk)[:, [0, 2]])
        if len(set(rooms[rooms >= 0].tolist())) < min_rooms:
            continue
        ep.reference_path = walk
        ep.instruction = describe_path(env.scene, walk, heading, rng, env.footprints).text
        out.append(ep)
    return out


def generate_episodes(scenes: str | list[str], task: str, per_scene: int, seed: int,
                      config: NavTaskConfig | None = None) -> list[Episode]:
    """``per_scene`` episodes of ``task`` (``objectnav`` or ``r2r``) in each scene of the specs ``scenes``."""
    config = config or NavTaskConfig()
    config.success_distance(task)  # validates the task name
    if per_scene < 1:
        raise Ego2MapError(f"per_scene must be at least 1, got {per_scene}")
    make = _objectnav if task == "objectnav" else _r2r
    out: list[Episode] = []
    for ref in parse_scenes(scenes):
        spec = _spec(ref)
        rng = np.random.default_rng([seed, zlib.crc32(task.encode()), zlib.crc32(spec.encode())])
        env = NavEnv(ref.load(), config, render=False)
        episodes = make(env, spec, ref.scene_id, per_scene, rng)
        if len(episodes) < per_scene:
            raise SceneError(f"scene {spec} gave only {len(episodes)} of {per_scene} {task} episodes in "
                             f"{TRIES_PER_EPISODE * per_scene} draws; ask for fewer or use larger scenes")
        out.extend(episodes)
    return out
