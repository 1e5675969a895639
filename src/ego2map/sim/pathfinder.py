"""`PathFinder`: Habitat's pathfinder queries on a `NavGrid`, with geodesics by fast marching (scikit-fmm).

Names and edge cases follow ``habitat_sim.nav.PathFinder``: points are (x, y, z) world positions with y the
floor height; geodesic distance is ``inf`` between unconnected points and 0 from a point to itself; queries
about points off the navigable space snap them first, as Habitat's ``find_path`` does.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import skfmm
from scipy import ndimage

from ego2map.errors import SceneError
from ego2map.scenes.scene import Scene
from ego2map.sim.navgrid import NavGrid, NavGridConfig, build_navgrid

FIELD_CACHE = 64  # distance fields kept, one per goal cell
MAX_Y_DELTA = 0.5  # Habitat's is_navigable tolerance between a point's height and the floor's


class PathFinder:
    """Navigation queries on one scene's navigable grid (see `build_navgrid` for how it is computed)."""

    def __init__(self, grid: NavGrid) -> None:
        self.grid = grid
        self._fields: OrderedDict[tuple, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        # For snapping: the index of the nearest navigable cell of every cell.
        if grid.navigable.any():
            _, nearest = ndimage.distance_transform_edt(~grid.navigable, return_indices=True)
            self._nearest = nearest
        else:
            self._nearest = None
        labels = grid.islands
        self._island_sizes = np.bincount(labels.ravel())
        rows, cols = np.nonzero(labels)
        centres = grid.cell_centre(np.stack([rows, cols], axis=1))
        self._island_cells = {}
        self._island_radius = np.zeros(len(self._island_sizes))
        order = np.argsort(labels[rows, cols], kind="stable")
        bounds = np.searchsorted(labels[rows, cols][order], np.arange(1, len(self._island_sizes) + 1))
        for k in range(1, len(self._island_sizes)):
            sel = order[bounds[k - 1] : bounds[k]]
            self._island_cells[k] = (rows[sel], cols[sel])
            pts = centres[sel]
            self._island_radius[k] = float(np.linalg.norm(pts - pts.mean(axis=0), axis=1).max())

    @classmethod
    def from_scene(cls, scene: Scene, config: NavGridConfig | None = None) -> PathFinder:
        """Build the grid of ``scene`` and a pathfinder on it."""
        return cls(build_navgrid(scene, config))

    # -- the navigable space ----------------------------------------------------------------------------------

    @property
    def num_islands(self) -> int:
        return len(self._island_sizes) - 1

    def largest_island(self) -> int:
        """Index (1..) of the island with the largest area."""
        if self.num_islands == 0:
            raise SceneError("the scene has no navigable space")
        return int(np.argmax(self._island_sizes[1:])) + 1

    def navigable_area(self, island: int | None = None) -> float:
        """Navigable area in m², of one island or of all."""
        cells = self._island_sizes[1:].sum() if island is None else self._island_sizes[island]
        return float(cells) * self.grid.cell**2

    def _floor_at(self, rc: np.ndarray) -> np.ndarray:
        h, w = self.grid.shape
        return self.grid.floor[np.clip(rc[..., 0], 0, h - 1), np.clip(rc[..., 1], 0, w - 1)]

    def is_navigable(self, point, max_y_delta: float = MAX_Y_DELTA) -> bool:
        """Whether the agent may stand at ``point``: on this level's floor, with clearance of its radius."""
        return bool(self.are_navigable(np.asarray(point, np.float64)[None], max_y_delta)[0])

    def are_navigable(self, points: np.ndarray, max_y_delta: float = MAX_Y_DELTA) -> np.ndarray:
        """`is_navigable` for (N, 3) points at once."""
        points = np.asarray(points, np.float64)
        xz = points[:, [0, 2]]
        rc = self.grid.to_cell(xz)
        inside = self.grid.inside(rc)
        floor = self._floor_at(rc)
        with np.errstate(invalid="ignore"):
            level_ok = inside & np.isfinite(floor) & (np.abs(points[:, 1] - floor) <= max_y_delta)
        clear = self.grid.clearance_at(xz) >= self.grid.config.radius - 1e-9
        return level_ok & clear

    def island_of(self, point) -> int:
        """Island index of the cell under ``point`` (after snapping when it is off the grid); 0 if none."""
        rc = self._snap_cell(np.asarray(point, np.float64))
        return 0 if rc is None else int(self.grid.islands[rc[0], rc[1]])

    def island_radius(self, point) -> float:
        """Habitat's island radius: the largest distance from the island's centroid to its cells; 0 off-grid."""
        rc = self.grid.to_cell(np.asarray(point, np.float64)[[0, 2]])
        if not self.grid.inside(rc) or not self.grid.navigable[rc[0], rc[1]]:
            return 0.0
        return float(self._island_radius[self.grid.islands[rc[0], rc[1]]])

    def distance_to_closest_obstacle(self, point, max_search_radius: float = 2.0) -> float:
        """Distance from ``point`` to the edge of the navigable space (capped at the grid's clearance cap)."""
        clearance = float(self.grid.clearance_at(np.asarray(point, np.float64)[[0, 2]]))
        return min(max(clearance - self.grid.config.radius, 0.0), max_search_radius)

    def _snap_cell(self, point: np.ndarray) -> np.ndarray | None:
        if self._nearest is None:
            return None
        h, w = self.grid.shape
        rc = self.grid.to_cell(point[[0, 2]])
        rc = np.array([np.clip(rc[0], 0, h - 1), np.clip(rc[1], 0, w - 1)])
        return self._nearest[:, rc[0], rc[1]]

    def snap_point(self, point) -> np.ndarray:
        """The point itself (on the floor) if navigable, else the centre of the nearest navigable cell.

        Returns NaNs, as Habitat does, when the scene has no navigable space.
        """
        p = np.asarray(point, np.float64)
        if self.is_navigable(p):
            rc = self.grid.to_cell(p[[0, 2]])
            return np.array([p[0], self.grid.floor[rc[0], rc[1]], p[2]])
        rc = self._snap_cell(p)
        if rc is None:
            return np.full(3, np.nan)
        x, z = self.grid.cell_centre(rc)
        return np.array([x, self.grid.floor[rc[0], rc[1]], z])

    def sample_navigable_point(self, rng: np.random.Generator, island: int | None = None) -> np.ndarray:
        """A point uniform over the navigable area (of one island, if given), as (x, y, z)."""
        if island is None:
            rows, cols = np.nonzero(self.grid.navigable)
        else:
            if island not in self._island_cells:
                raise SceneError(f"island {island} does not exist (the scene has {self.num_islands})")
            rows, cols = self._island_cells[island]
        if len(rows) == 0:
            raise SceneError("the scene has no navigable space to sample from")
        for _ in range(100):
            k = int(rng.integers(len(rows)))
            x, z = self.grid.cell_centre(np.array([rows[k], cols[k]])) + (rng.random(2) - 0.5) * self.grid.cell
            p = np.array([x, self.grid.floor[rows[k], cols[k]], z])
            if self.is_navigable(p):
                return p
        # Every navigable cell's centre is navigable, so this ends the rare run of misses at the boundary.
        x, z = self.grid.cell_centre(np.array([rows[k], cols[k]]))
        return np.array([x, self.grid.floor[rows[k], cols[k]], z])

    # -- geodesics --------------------------------------------------------------------------------------------

    def distance_field(self, goal) -> tuple[np.ndarray, np.ndarray]:
        """Geodesic distance (m) from every cell centre to ``goal`` (inf where unreachable), and the snapped goal.

        Fields are cached per goal (the most recent ``FIELD_CACHE``).
        """
        key = tuple(np.asarray(goal, np.float64).round(6).tolist())
        hit = self._fields.get(key)
        if hit is None:
            snapped = self.snap_point(goal)
            if np.isnan(snapped[0]):
                raise SceneError("the scene has no navigable space")
            rc = self.grid.to_cell(snapped[[0, 2]])
            rc = self._snap_cell(snapped) if not self.grid.navigable[rc[0], rc[1]] else rc
            # Padded by one unreachable cell, so interpolation needs no bounds checks.
            hit = (np.pad(self._fast_march(snapped[[0, 2]], rc), 1, constant_values=np.inf), snapped)
            self._fields[key] = hit
            if len(self._fields) > FIELD_CACHE:
                self._fields.popitem(last=False)
        else:
            self._fields.move_to_end(key)
        return hit[0][1:-1, 1:-1], hit[1]

    def _fast_march(self, goal_xz: np.ndarray, goal_rc: np.ndarray) -> np.ndarray:
        g = self.grid
        rows, cols = np.indices(g.shape)
        centres = np.stack([cols + 0.5, rows + 0.5], axis=-1) * g.cell + g.origin
        euclid = np.linalg.norm(centres - goal_xz, axis=-1)
        # The front starts on a circle of two cells around the goal (a navigable goal sees all of it): small
        # enough to be straight-line inside, large enough for the grid to resolve its curvature (measured:
        # about 1 % error in open space from 0.5 m on, against 3 % with a circle under a cell).
        r0 = 2 * g.cell
        phi = np.ma.MaskedArray(euclid - r0, mask=~g.navigable)
        island = g.islands == g.islands[goal_rc[0], goal_rc[1]]
        try:
            dist = skfmm.distance(phi, dx=g.cell, order=2)
        except ValueError:  # no zero contour inside the navigable cells: only the goal cell itself
            dist = np.ma.MaskedArray(euclid - r0, mask=~g.navigable)
        field = np.where(island & ~np.ma.getmaskarray(dist), np.ma.filled(dist, np.inf) + r0, np.inf)
        # Cells within the starting circle are measured straight.
        near = island & (euclid <= r0)
        field[near] = euclid[near]
        return field

    def _field_at(self, field: np.ndarray, xz: np.ndarray) -> np.ndarray:
        """Bilinear interpolation of ``field`` at world points (N, 2) over their finite (reachable) neighbours.

        A point with no reachable cell centre around it (at the rim of the navigable space) takes the nearest
        reachable cell's value plus the straight distance to it.
        """
        g = self.grid
        xz = np.atleast_2d(np.asarray(xz, np.float64))
        f = (xz[:, ::-1] - g.origin[::-1]) / g.cell - 0.5
        i = np.floor(f).astype(np.int64)
        t = f - i
        h, w = g.shape
        total = np.zeros(len(xz))
        weight = np.zeros(len(xz))
        for dr, dc in ((0, 0), (0, 1), (1, 0), (1, 1)):
            r, c = i[:, 0] + dr, i[:, 1] + dc
            wgt = (t[:, 0] if dr else 1 - t[:, 0]) * (t[:, 1] if dc else 1 - t[:, 1])
            ok = (r >= 0) & (c >= 0) & (r < h) & (c < w)
            v = np.where(ok, field[np.clip(r, 0, h - 1), np.clip(c, 0, w - 1)], np.inf)
            finite = np.isfinite(v)
            total += np.where(finite, wgt * np.where(finite, v, 0.0), 0.0)
            weight += np.where(finite, wgt, 0.0)
        out = np.divide(total, weight, out=np.full(len(xz), np.inf), where=weight > 1e-6)
        for k in np.flatnonzero(weight <= 1e-6):
            rc = self._snap_cell(np.array([xz[k, 0], 0.0, xz[k, 1]]))
            if rc is not None and np.isfinite(field[rc[0], rc[1]]):
                out[k] = field[rc[0], rc[1]] + np.linalg.norm(g.cell_centre(rc) - xz[k])
        return out

    def geodesic_distance(self, a, b) -> float:
        """Shortest walkable distance from ``a`` to ``b`` (both snapped); ``inf`` when they are not connected."""
        a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
        if np.allclose(a, b):
            return 0.0
        field, goal = self.distance_field(b)
        start = self.snap_point(a)
        if np.isnan(start[0]):
            return float("inf")
        if np.linalg.norm(start[[0, 2]] - goal[[0, 2]]) < 1e-9:
            return 0.0
        return float(self._field_at(field, start[[0, 2]])[0])

    def geodesic_distances(self, points: np.ndarray, goal) -> np.ndarray:
        """`geodesic_distance` from each of (N, 3) navigable ``points`` to one goal, at once (no snapping)."""
        points = np.asarray(points, np.float64).reshape(-1, 3)
        field, snapped = self.distance_field(goal)
        out = self._field_at(field, points[:, [0, 2]])
        at_goal = np.minimum(np.abs(points - np.asarray(goal, np.float64)).max(axis=1),
                             np.abs(points[:, [0, 2]] - snapped[[0, 2]]).max(axis=1)) < 1e-9
        out[at_goal] = 0.0
        return out

    def find_path(self, a, b) -> tuple[list[np.ndarray], float]:
        """(points, geodesic distance) of the shortest path from ``a`` to ``b``; ([], inf) when unreachable.

        The path descends the distance field to the goal and is then pulled taut between points that see each
        other across navigable space, so it is a polyline with corners at obstacles, like Habitat's.
        """
        field, goal = self.distance_field(b)
        start = self.snap_point(a)
        dist = self.geodesic_distance(start, goal)
        if not np.isfinite(dist):
            return [], float("inf")
        g = self.grid
        trail = [start[[0, 2]]]
        p = start[[0, 2]].copy()
        step = 0.5 * g.cell
        for _ in range(int(4 * dist / step) + 100):
            if np.linalg.norm(p - goal[[0, 2]]) <= g.cell:
                break
            grad = self._gradient(field, p)
            if not np.all(np.isfinite(grad)) or np.linalg.norm(grad) < 1e-9:
                break
            p = p - step * grad / np.linalg.norm(grad)
            trail.append(p.copy())
        trail.append(goal[[0, 2]])
        taut = self._pull_taut(np.array(trail))
        y = goal[1]
        return [np.array([x, y, z]) for x, z in taut], dist

    def _gradient(self, field: np.ndarray, xz: np.ndarray) -> np.ndarray:
        h = 0.5 * self.grid.cell
        ex, ez = np.array([h, 0.0]), np.array([0.0, h])
        v = self._field_at(field, np.stack([xz + ex, xz - ex, xz + ez, xz - ez]))
        return np.array([v[0] - v[1], v[2] - v[3]]) / (2 * h)

    def segment_clear(self, a_xz: np.ndarray, b_xz: np.ndarray) -> bool:
        """Whether the straight segment between two (x, z) points stays in navigable space."""
        n = max(2, int(np.ceil(np.linalg.norm(b_xz - a_xz) / (0.25 * self.grid.cell))) + 1)
        pts = a_xz + (b_xz - a_xz) * np.linspace(0, 1, n)[:, None]
        return bool(np.all(self.grid.clearance_at(pts) >= self.grid.config.radius - 1e-6))

    def _pull_taut(self, trail: np.ndarray) -> list[np.ndarray]:
        out = [trail[0]]
        i = 0
        while i < len(trail) - 1:
            # The furthest trail point visible from the current corner (binary search is not safe: visibility
            # along a trail is not monotone), scanning back from the end in strides.
            j = len(trail) - 1
            while j > i + 1 and not self.segment_clear(trail[i], trail[j]):
                j -= max(1, (j - i) // 8)
            out.append(trail[j])
            i = j
        return out
