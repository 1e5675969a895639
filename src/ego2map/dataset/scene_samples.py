"""All the samples of one scene (paper Appendix A): viewpoints, views, paths and maps, encoded for a shard.

Everything is drawn from one generator seeded by (dataset seed, scene id), so a scene's samples do not depend
on which worker, machine or order produced them.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from ego2map.dataset import GENERATOR_VERSION
from ego2map.dataset.config import DataConfig
from ego2map.dataset.semantic_map import MapBuilder
from ego2map.dataset.shards import encode_depth, encode_labels, encode_rgb
from ego2map.dataset.viewpoints import sample_viewpoints
from ego2map.dataset.views import angular_offset, explorable_distance
from ego2map.scenes.scene import Scene
from ego2map.sim.camera import Pose
from ego2map.sim.follower import ShortestPathFollower
from ego2map.sim.pathfinder import PathFinder
from ego2map.sim.renderer import Renderer

STAGES = ("viewpoints", "paths", "views", "map", "encode")


class SceneSkipped(Exception):
    """A scene that cannot give samples (too small, no navigable space); the reason is the message."""


@dataclass
class Triplet:
    source: tuple[int, int]  # (viewpoint, view)
    target: tuple[int, int]
    poses: list[Pose]
    actions: int
    geodesic: float
    path_length: float


def scene_rng(seed: int, scene_id: str) -> np.random.Generator:
    """The generator of one scene's samples."""
    digest = hashlib.sha256(f"{seed}/{scene_id}".encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))


class SceneSampler:
    """Draws the viewpoints, views and paths of one scene and turns them into samples."""

    def __init__(self, scene: Scene, cfg: DataConfig) -> None:
        self.scene, self.cfg = scene, cfg
        self.timings: dict[str, float] = dict.fromkeys(STAGES, 0.0)
        self.rng = scene_rng(cfg.seed, scene.scene_id)
        with self._timed("viewpoints"):
            self.pathfinder = PathFinder.from_scene(scene, cfg.nav)
            self.viewpoints = sample_viewpoints(self.pathfinder, self.rng, cfg.viewpoints)
        if len(self.viewpoints) < 2:
            raise SceneSkipped(f"scene {scene.scene_id}: fewer than 2 viewpoints (navigable area "
                               f"{self.pathfinder.navigable_area():.1f} m²)")
        n = cfg.views_per_viewpoint
        self.headings = self.rng.uniform(-math.pi, math.pi, (len(self.viewpoints), n))
        self._explorable: dict[tuple[int, int], float] = {}
        p = cfg.paths
        self.follower = ShortestPathFollower(self.pathfinder, goal_radius=p.goal_radius, step=p.step,
                                             turn_angle=p.turn)

    @contextmanager
    def _timed(self, stage: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.timings[stage] += time.perf_counter() - start

    def pose(self, view: tuple[int, int]) -> Pose:
        v, k = view
        return Pose(tuple(float(c) for c in self.viewpoints[v]), float(self.headings[v, k]))

    def explorable(self, view: tuple[int, int]) -> float:
        if view not in self._explorable:
            pose = self.pose(view)
            self._explorable[view] = explorable_distance(
                self.pathfinder, np.array(pose.position), pose.heading, self.cfg.explore_step,
                self.cfg.max_depth, self.cfg.min_depth)
        return self._explorable[view]

    def triplets(self) -> list[Triplet]:
        """Source/target pairs joined by a successful follower path; every view is used at most once."""
        cfg, rng = self.cfg.paths, self.rng
        n_views = self.cfg.views_per_viewpoint
        unused = [list(rng.permutation(n_views)) for _ in self.viewpoints]
        out = []
        for src in rng.permutation(len(self.viewpoints)):
            if not unused[src]:
                continue
            geo = self._geodesics_from(src)
            candidates = np.flatnonzero((geo >= cfg.min_geodesic) & (geo <= cfg.max_geodesic))
            candidates = [int(c) for c in rng.permutation(candidates) if unused[c] and c != src]
            for tgt in candidates[: cfg.target_tries]:
                if not unused[src] or not unused[tgt]:
                    break
                src_view = (int(src), int(unused[src][0]))
                result = self.follower.find_path(self.pose(src_view), self.viewpoints[tgt],
                                                 max_actions=cfg.max_actions - 1)
                final = np.array(result.poses[-1].position)
                reached = self.pathfinder.geodesic_distance(final, self.viewpoints[tgt])
                if not (result.success and reached <= cfg.success_distance and len(result.actions) < cfg.max_actions):
                    continue
                tgt_view = (tgt, int(unused[tgt][0]))
                unused[src].pop(0)
                unused[tgt].pop(0)
                out.append(Triplet(src_view, tgt_view, result.poses, len(result.actions), float(geo[tgt]),
                                   float(result.path_length)))
                break
        return out

    def _geodesics_from(self, src: int) -> np.ndarray:
        # Measured towards the source, so that one cached distance field (the source's) serves them all.
        geo = self.pathfinder.geodesic_distances(self.viewpoints, self.viewpoints[src])
        geo[src] = 0.0
        return geo

    def samples(self) -> Iterator[tuple[str, dict[str, bytes]]]:
        """(key, {field: bytes}) of every sample of the scene, in a fixed order."""
        cfg = self.cfg
        with self._timed("paths"):
            triplets = self.triplets()
        pairs = [(v, k) for v in range(len(self.viewpoints)) for k in range(0, cfg.views_per_viewpoint, 2)]
        pairs = [pairs[i] for i in self.rng.permutation(len(pairs))]
        if not triplets:
            raise SceneSkipped(f"scene {self.scene.scene_id}: no path succeeded between its viewpoints")
        view_cam, map_cam = cfg.view_camera(), cfg.map_camera()
        turns = round(360.0 / cfg.map_turn_deg)
        with Renderer(self.scene, view_cam) as views, Renderer(self.scene, map_cam) as maps:
            for index, (trip, (pv, pk)) in enumerate(zip(triplets, pairs)):
                roles = {"src": trip.source, "tgt": trip.target, "ang0": (pv, pk), "ang1": (pv, pk + 1)}
                with self._timed("views"):
                    frames = views.render_batch([self.pose(v) for v in roles.values()], outputs=("rgb", "depth"))
                    for v in roles.values():
                        self.explorable(v)
                with self._timed("map"):
                    end = trip.poses[-1]
                    look_around = [Pose(end.position, end.heading + 2 * math.pi * t / turns) for t in range(1, turns)]
                    map_poses = trip.poses + look_around
                    seen = maps.render_batch(map_poses, outputs=("depth", "semantic"))
                    builder = MapBuilder(trip.poses[0], cfg.map)
                    for i, pose in enumerate(map_poses):
                        builder.add_view(pose, seen.depth[i], seen.category[i], map_cam)
                    positions = np.array([p.position for p in trip.poses])
                    builder.add_walked(positions)
                    labels = builder.labels()
                with self._timed("encode"):
                    members = {}
                    for i, role in enumerate(roles):
                        members[f"{role}.rgb.jpg"] = encode_rgb(frames.rgb[i], cfg.jpeg_quality)
                        members[f"{role}.depth.png"] = encode_depth(frames.depth[i])
                    members["map.labels.png"] = encode_labels(labels)
                    path_rc = builder.frame.to_grid(positions[:, [0, 2]])
                    members["meta.json"] = self._meta(roles, trip, path_rc).encode()
                yield f"{self.scene.scene_id}_{index:05d}", members

    def _meta(self, roles: dict, trip: Triplet, path_rc: np.ndarray) -> str:
        poses = {role: self.pose(view) for role, view in roles.items()}
        return json.dumps({
            "scene": self.scene.scene_id,
            "positions": {r: [round(c, 4) for c in p.position] for r, p in poses.items()},
            "headings": {r: round(p.heading, 6) for r, p in poses.items()},
            "angular_offset": round(angular_offset(poses["ang0"].heading, poses["ang1"].heading), 6),
            "explorable": {r: round(self.explorable(v), 4) for r, v in roles.items()},
            "path": [[round(float(r), 3), round(float(c), 3)] for r, c in path_rc],
            "path_end": [round(c, 4) for c in trip.poses[-1].position],
            "path_length": round(trip.path_length, 4),
            "geodesic": round(trip.geodesic, 4),
            "actions": trip.actions,
            "map_cell": self.cfg.map.cell,
            "generator_version": GENERATOR_VERSION,
            "config_hash": self.cfg.digest(),
        }, sort_keys=True)
