"""The navigable grid of a scene, computed from its mesh alone (procedural houses and scans alike).

The mesh is sampled densely (points every ``cell / 2`` on every triangle). Walkable points (faces within
``max_slope`` of horizontal) give each cell its floor height; points between ``max_climb`` and the agent's
height above that floor are obstacles. A cell whose first surface above the climbable band faces up lies
inside a closed solid (a wall, a wardrobe) and is blocked too; so is a cell at the top of a drop higher than
``max_climb``. The clearance of a cell centre is its distance to the nearest obstacle point (or blocked cell),
so the eroded boundary is placed to about a centimetre, not to a cell; a point is navigable where the
bilinearly interpolated clearance is at least the agent radius.

Scans (``Scene.closed_solids`` false) are open surfaces of uncertain winding: their faces count as walkable
whichever way they face, and the inside-a-solid test is skipped (the climbable-band obstacles bound them).

Multi-floor meshes: one floor level is supported per grid, chosen by ``floor_height`` (default: the level
with the most walkable area); surfaces from 0.5 m below it to ``max_climb`` above it count as its floor.
Stairs between levels are not followed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from ego2map.errors import SceneError
from ego2map.scenes.scene import Scene

LEVEL_BELOW = 0.5  # how far below the chosen level a floor may lie and still belong to it
CLEARANCE_CAP = 0.5  # clearance beyond radius + this is stored as the cap


@dataclass(frozen=True)
class NavGridConfig:
    """Agent and grid settings (R2R-CE agent defaults; Habitat's 45° walkable slope)."""

    radius: float = 0.10
    height: float = 1.50
    max_climb: float = 0.20
    max_slope_deg: float = 45.0
    cell: float = 0.05
    floor_height: float | None = None
    solid_fill: bool = True

    def __post_init__(self) -> None:
        if not (0 < self.cell <= 0.5 and self.radius >= 0 and self.height > self.max_climb >= 0):
            raise SceneError(f"invalid navigation grid settings: {self}")


@dataclass
class NavGrid:
    """Cells of ``cell`` metres from ``origin`` (x, z of the corner of cell [0, 0]); rows run along z.

    ``floor`` is each cell's floor height (NaN where there is none), ``clearance`` the distance (m) from a
    cell centre to the nearest obstacle (0 where blocked), ``navigable`` the cells whose centre has clearance
    of at least the radius, ``islands`` their 8-connected components (1.., 0 elsewhere).
    """

    config: NavGridConfig
    origin: np.ndarray
    floor: np.ndarray
    clearance: np.ndarray
    navigable: np.ndarray
    islands: np.ndarray
    level: float

    @property
    def cell(self) -> float:
        return self.config.cell

    @property
    def shape(self) -> tuple[int, int]:
        return self.navigable.shape

    def to_cell(self, xz: np.ndarray) -> np.ndarray:
        """(…, 2) world x, z -> (…, 2) integer (row, col) of the containing cell (may be outside the grid)."""
        xz = np.asarray(xz, np.float64)
        rc = np.floor((xz[..., ::-1] - self.origin[::-1]) / self.cell)
        return rc.astype(np.int64)

    def cell_centre(self, rc: np.ndarray) -> np.ndarray:
        """(…, 2) (row, col) -> (…, 2) world x, z of the cell centres."""
        rc = np.asarray(rc, np.float64)
        return (rc[..., ::-1] + 0.5) * self.cell + self.origin

    def inside(self, rc: np.ndarray) -> np.ndarray:
        rc = np.asarray(rc)
        return (rc[..., 0] >= 0) & (rc[..., 1] >= 0) & (rc[..., 0] < self.shape[0]) & (rc[..., 1] < self.shape[1])

    def clearance_at(self, xz: np.ndarray) -> np.ndarray:
        """Bilinear interpolation of the clearance field at world points (…, 2); 0 off the grid."""
        return self.interpolate(self._padded_clearance, xz)

    @cached_property
    def _padded_clearance(self) -> np.ndarray:
        return np.pad(self.clearance, 1)

    def interpolate(self, padded: np.ndarray, xz: np.ndarray) -> np.ndarray:
        """Bilinear interpolation at world points (…, 2) of a per-cell field padded by one cell of zeros."""
        f = (np.asarray(xz, np.float64)[..., ::-1] - self.origin[::-1]) / self.cell + 0.5  # +1 pad −0.5 centre
        i = np.floor(f)
        t = f - i
        i = i.astype(np.int64)
        h, w = padded.shape
        outside = (i[..., 0] < 0) | (i[..., 1] < 0) | (i[..., 0] >= h - 1) | (i[..., 1] >= w - 1)
        r = np.where(outside, 0, i[..., 0])
        c = np.where(outside, 0, i[..., 1])
        tr, tc = t[..., 0], t[..., 1]
        top = padded[r, c] * (1 - tc) + padded[r, c + 1] * tc
        bottom = padded[r + 1, c] * (1 - tc) + padded[r + 1, c + 1] * tc
        return np.where(outside, 0.0, top * (1 - tr) + bottom * tr)


def _surface_points(vertices: np.ndarray, faces: np.ndarray, spacing: float, chunk: int = 2_000_000):
    """Yield (points (N, 3), normal_y (N,), area per point (N,)) covering every face at ``spacing``.

    Each triangle gets a sheared lattice: rows parallel to its longest edge, ``spacing`` apart, with points
    ``spacing`` apart along each row, so a sliver gets as few points as its area needs.
    """
    tri = vertices[faces].astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    keep = norm > 1e-12
    tri, ny, area = tri[keep], n[keep, 1] / norm[keep], norm[keep] / 2
    if len(tri) == 0:
        return
    # Rotate each triangle's corners so that edge a->b is its longest.
    lengths = np.linalg.norm(tri - np.roll(tri, -1, axis=1), axis=2)  # edges 0->1, 1->2, 2->0
    first = np.argmax(lengths, axis=1)
    tri = tri[np.arange(len(tri))[:, None], (first[:, None] + np.arange(3)) % 3]
    base = lengths[np.arange(len(tri)), first]
    n_along = np.maximum(1, np.ceil(base / spacing)).astype(np.int64)
    n_across = np.maximum(1, np.ceil(2 * area / base / spacing)).astype(np.int64)
    key = n_along * (n_across.max() + 1) + n_across
    for k in np.unique(key):
        idx = np.flatnonzero(key == k)
        na, nc = int(n_along[idx[0]]), int(n_across[idx[0]])
        u, v = np.meshgrid(np.arange(na + 1) / na, np.arange(nc + 1) / nc, indexing="ij")
        inside = u + v <= 1 + 1e-9
        u, v = u[inside], v[inside]
        weights = np.stack([1 - u - v, u, v], axis=1)  # (L, 3): corners a, b, c
        per = max(1, chunk // len(weights))
        for s in range(0, len(idx), per):
            sel = idx[s : s + per]
            pts = np.einsum("lk,tkd->tld", weights, tri[sel]).reshape(-1, 3)
            yield pts, np.repeat(ny[sel], len(weights)), np.repeat(area[sel] / len(weights), len(weights))


def _level(points_y: np.ndarray, area: np.ndarray) -> float:
    """The lowest walkable height (10 cm bins) with at least half the area of the largest one.

    "Lowest" keeps roofs and the tops of ceiling slabs, which are as large as the floor, from winning.
    """
    bins = np.round(points_y / 0.1).astype(np.int64)
    values, inverse = np.unique(bins, return_inverse=True)
    areas = np.bincount(inverse, weights=area)
    best = values[np.flatnonzero(areas >= 0.5 * areas.max())[0]]
    return float(np.median(points_y[bins == best]))


def build_navgrid(scene: Scene, config: NavGridConfig | None = None) -> NavGrid:
    """Compute the navigable grid of ``scene`` for the agent of ``config``."""
    cfg = config or NavGridConfig()
    if len(scene.faces) == 0:
        raise SceneError("cannot build a navigation grid: the scene has no faces")
    cell, spacing = cfg.cell, cfg.cell / 2
    lo, hi = scene.bounds()
    origin = np.array([lo[0], lo[2]], np.float64) - cell
    shape = (math.ceil((hi[2] - lo[2]) / cell) + 3, math.ceil((hi[0] - lo[0]) / cell) + 3)
    flat = lambda xz: (np.floor((xz[:, 1] - origin[1]) / cell).astype(np.int64) * shape[1]  # noqa: E731
                       + np.floor((xz[:, 0] - origin[0]) / cell).astype(np.int64))
    walk_ny = math.cos(math.radians(cfg.max_slope_deg))
    normal_y = scene.face_normals()[:, 1]
    walk_faces = scene.faces[(normal_y if scene.closed_solids else np.abs(normal_y)) >= walk_ny]
    if cfg.floor_height is None:
        samples = list(_surface_points(scene.vertices, walk_faces, spacing * 4))
        if not samples:
            raise SceneError("cannot build a navigation grid: the scene has no walkable (horizontal) surface")
        level = _level(np.concatenate([p[:, 1] for p, _, _ in samples]), np.concatenate([a for _, _, a in samples]))
    else:
        level = float(cfg.floor_height)

    floor = np.full(shape[0] * shape[1], -np.inf)
    for pts, _, _ in _surface_points(scene.vertices, walk_faces, spacing):
        ok = (pts[:, 1] >= level - LEVEL_BELOW) & (pts[:, 1] <= level + cfg.max_climb)
        np.maximum.at(floor, flat(pts[ok][:, [0, 2]]), pts[ok, 1])
    has_floor = np.isfinite(floor)

    first_y = np.full(floor.shape, np.inf)
    first_up = np.zeros(floor.shape, bool)
    obstacle_xz = []
    for pts, ny, _ in _surface_points(scene.vertices, scene.faces, spacing):
        idx = flat(pts[:, [0, 2]])
        # Heights count from the cell's floor; in a cell without one (a wall standing where the floor stops),
        # from the level, so that the wall's face still bounds the floor next to it.
        base = np.where(has_floor[idx], floor[idx], level)
        rel = pts[:, 1] - base
        above = rel > cfg.max_climb
        band = above & (rel <= cfg.height)
        if band.any():
            obstacle_xz.append(np.unique(np.round(pts[band][:, [0, 2]] / 0.005).astype(np.int64), axis=0))
        if cfg.solid_fill and scene.closed_solids and above.any():
            ai, ay, aup = idx[above], pts[above, 1], ny[above] > 0
            order = np.lexsort((ay, ai))
            ai, ay, aup = ai[order], ay[order], aup[order]
            first = np.r_[True, ai[1:] != ai[:-1]]
            ai, ay, aup = ai[first], ay[first], aup[first]
            better = ay < first_y[ai]
            first_y[ai[better]] = ay[better]
            first_up[ai[better]] = aup[better]

    floor = floor.reshape(shape)
    has_floor = has_floor.reshape(shape)
    blocked = ~has_floor | first_up.reshape(shape)
    # A cell at the top of a drop deeper than the climb to a lower floor is a ledge. A cell without floor is no
    # drop: it is blocked itself, and its centre bounds the agent (scans' floors stop at the wall face, where
    # the wall's own points bound it to the centimetre; at a hole the edge is half a cell generous).
    padded = np.pad(np.where(has_floor, floor, np.inf), 1, constant_values=np.inf)
    for dr, dc in ((0, 1), (2, 1), (1, 0), (1, 2)):
        neighbour = padded[dr : dr + shape[0], dc : dc + shape[1]]
        blocked |= has_floor & (floor - neighbour > cfg.max_climb)
    edge = blocked & ndimage.binary_dilation(~blocked, structure=np.ones((3, 3), bool))
    points = [np.concatenate(obstacle_xz) * 0.005] if obstacle_xz else []
    rows, cols = np.nonzero(edge)
    points.append(np.stack([cols + 0.5, rows + 0.5], axis=1) * cell + origin)
    tree = cKDTree(np.unique(np.concatenate(points), axis=0))
    clearance = np.zeros(shape)
    free = ~blocked
    rows, cols = np.nonzero(free)
    centres = np.stack([cols + 0.5, rows + 0.5], axis=1) * cell + origin
    # Clearance is exact up to a cap: far enough for the follower's "close to an obstacle" test.
    cap = cfg.radius + CLEARANCE_CAP
    dist, _ = tree.query(centres, distance_upper_bound=cap)
    clearance[rows, cols] = np.minimum(dist, cap)
    navigable = free & (clearance >= cfg.radius)
    islands, _ = ndimage.label(navigable, structure=np.ones((3, 3), bool))
    return NavGrid(cfg, origin, np.where(has_floor, floor, np.nan), clearance, navigable, islands, level)
