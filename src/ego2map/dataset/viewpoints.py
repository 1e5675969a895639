"""Viewpoint sampling (paper Appendix A.1): open space on the largest island, spread out geodesically."""

from __future__ import annotations

import numpy as np

from ego2map.dataset.config import ViewpointConfig
from ego2map.sim.pathfinder import PathFinder


def viewpoint_cap(pathfinder: PathFinder, cfg: ViewpointConfig) -> int:
    """How many viewpoints a scene gets at most: min(per_m2 × navigable area, max_points)."""
    return int(min(cfg.per_m2 * pathfinder.navigable_area(), cfg.max_points))


def sample_viewpoints(pathfinder: PathFinder, rng: np.random.Generator, cfg: ViewpointConfig) -> np.ndarray:
    """(N, 3) viewpoints: on the largest island, whose island radius is ≥ ``min_island_radius``, each at
    least ``min_spacing`` (geodesic) from every other; empty when the island is too small."""
    if pathfinder.num_islands == 0:
        return np.zeros((0, 3))
    island = pathfinder.largest_island()
    cap = viewpoint_cap(pathfinder, cfg)
    kept: list[np.ndarray] = []
    for _ in range(cap * cfg.tries_per_point):
        if len(kept) >= cap:
            break
        p = pathfinder.sample_navigable_point(rng, island=island)
        if pathfinder.island_radius(p) < cfg.min_island_radius:
            # Every point of the island has the same radius: this island (so the scene) has none to give.
            return np.zeros((0, 3))
        if kept and not _far_enough(pathfinder, p, np.array(kept), cfg.min_spacing):
            continue
        kept.append(p)
    return np.array(kept).reshape(-1, 3)


def _far_enough(pathfinder: PathFinder, p: np.ndarray, kept: np.ndarray, spacing: float) -> bool:
    # The geodesic is never shorter than the straight line, so only points within ``spacing`` in a straight
    # line can be too close; among those, one in plain sight is too close (its geodesic is the straight line).
    near = kept[np.linalg.norm(kept[:, [0, 2]] - p[[0, 2]], axis=1) < spacing]
    for q in near:
        if pathfinder.segment_clear(p[[0, 2]], q[[0, 2]]) or pathfinder.geodesic_distance(p, q) < spacing:
            return False
    return True
