"""Top-down semantic maps built from what the agent saw, and the map images drawn from them.

A map is a label grid (default 240×240 cells of 0.05 m, 12 m × 12 m) centred on the source position and, by
default, rotated so that the source heading points up (row 0 is ahead, column 0 to the left). Codes: 0
unexplored, 1 free floor seen, 2 obstacle seen (walls and every other object), 3..14 the 12 Semantic-MapNet
classes. Only observed surfaces are marked: every depth pixel (within the camera range) is lifted to the
world and dropped into its cell; the cells the agent stood on are free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ego2map.scenes.categories import MPCAT40_TO_SMNET, SMNET_PALETTE, mpcat40_id
from ego2map.sim.camera import CameraSpec, Pose, camera_position

UNEXPLORED, FREE, OBSTACLE = 0, 1, 2
FIRST_CLASS = 3
N_CODES = FIRST_CLASS + len(SMNET_PALETTE)
_FLOOR = mpcat40_id("floor")
_IGNORED_MASK = np.zeros(len(MPCAT40_TO_SMNET), bool)
_IGNORED_MASK[[mpcat40_id("ceiling"), mpcat40_id("void"), mpcat40_id("unlabeled")]] = True


@dataclass(frozen=True)
class MapSpec:
    """Size and placement of the map grid, and which heights count as floor and obstacle."""

    size: int = 240
    cell: float = 0.05
    rotate: bool = True  # source heading points up; False keeps the world axes (−z up, +x right)
    floor_band: float = 0.10  # points this close to the feet's height are floor
    agent_height: float = 1.50  # points above this (ceilings, lamps) are ignored


def _code_lut() -> np.ndarray:
    """mpcat40 id -> map code for points above the floor: a class code, or obstacle."""
    lut = np.full(len(MPCAT40_TO_SMNET), OBSTACLE, np.int64)
    smnet = MPCAT40_TO_SMNET.astype(np.int64)
    lut[smnet > 0] = smnet[smnet > 0] + FIRST_CLASS - 1
    return lut


_CODE_OF_CATEGORY = _code_lut()


class MapFrame:
    """The world -> map-cell transform of one source pose."""

    def __init__(self, source: Pose, spec: MapSpec) -> None:
        self.spec = spec
        self.origin = np.asarray(source.position, np.float64)
        h = source.heading if spec.rotate else 0.0
        self.forward = np.array([-math.sin(h), -math.cos(h)])  # in (x, z)
        self.right = np.array([math.cos(h), -math.sin(h)])

    def to_grid(self, xz: np.ndarray) -> np.ndarray:
        """(…, 2) world x, z -> (…, 2) continuous (row, col); the source is the centre of cell (size/2, size/2)."""
        rel = np.asarray(xz, np.float64) - self.origin[[0, 2]]
        ahead, aside = rel @ self.forward, rel @ self.right
        half = self.spec.size / 2
        return np.stack([half + 0.5 - ahead / self.spec.cell, half + 0.5 + aside / self.spec.cell], axis=-1)


def lift_depth(depth: np.ndarray, pose: Pose, camera: CameraSpec) -> tuple[np.ndarray, np.ndarray]:
    """World points (N, 3) of the pixels of a z-depth image that hit a surface within range, and their mask."""
    h, w = depth.shape
    f = camera.focal_px
    valid = depth < camera.max_depth - 1e-3
    rows, cols = np.nonzero(valid)
    d = depth[valid]
    # Camera frame: x right, y up, looking along −z; then rotate by the heading about +y.
    xc = (cols + (0.5 - w / 2)) * (d / f)
    yc = (rows + (0.5 - h / 2)) * (-d / f)
    c, s = math.cos(pose.heading), math.sin(pose.heading)
    eye = camera_position(pose, camera)
    world = np.empty((len(d), 3))
    world[:, 0] = c * xc - s * d + eye[0]
    world[:, 1] = yc + eye[1]
    world[:, 2] = -s * xc - c * d + eye[2]
    return world, valid


class MapBuilder:
    """Accumulates observations into one map; `labels` gives the finished grid."""

    def __init__(self, source: Pose, spec: MapSpec | None = None) -> None:
        self.spec = spec or MapSpec()
        self.frame = MapFrame(source, self.spec)
        self.floor_y = float(source.position[1])
        self._votes: list[np.ndarray] = []  # per frame: cell index × N_CODES + code of every kept pixel
        self._walked: list[np.ndarray] = []

    def add_view(self, pose: Pose, depth: np.ndarray, category: np.ndarray, camera: CameraSpec) -> None:
        """Project one depth + category frame."""
        world, valid = lift_depth(depth, pose, camera)
        cats = category[valid]
        rel_y = world[:, 1] - self.floor_y
        keep = (rel_y <= self.spec.agent_height) & ~_IGNORED_MASK[np.clip(cats, 0, len(_IGNORED_MASK) - 1)]
        world, cats, rel_y = world[keep], cats[keep], rel_y[keep]
        is_floor = (rel_y < self.spec.floor_band) | (cats == _FLOOR)
        codes = np.where(is_floor, FREE, _CODE_OF_CATEGORY[np.clip(cats, 0, len(_CODE_OF_CATEGORY) - 1)])
        rc = np.floor(self.frame.to_grid(world[:, [0, 2]])).astype(np.int64)
        n = self.spec.size
        inside = ((rc >= 0) & (rc < n)).all(axis=1)
        self._votes.append((rc[inside, 0] * n + rc[inside, 1]) * N_CODES + codes[inside])

    def add_walked(self, positions: np.ndarray) -> None:
        """Mark the cells the agent stood on (its feet positions, (N, 3)) as free floor."""
        self._walked.append(np.asarray(positions, np.float64)[:, [0, 2]])

    def labels(self) -> np.ndarray:
        """The (size, size) uint8 label grid: the most-seen class where any class was seen, else obstacle,
        else free floor, else unexplored."""
        n = self.spec.size
        flat = np.concatenate(self._votes) if self._votes else np.zeros(0, np.int64)
        votes = np.bincount(flat, minlength=n * n * N_CODES).reshape(n * n, N_CODES)
        classes = votes[:, FIRST_CLASS:]
        out = np.where(classes.max(axis=1) > 0, classes.argmax(axis=1) + FIRST_CLASS,
                       np.where(votes[:, OBSTACLE] > 0, OBSTACLE, np.where(votes[:, FREE] > 0, FREE, UNEXPLORED)))
        out = out.reshape(n, n).astype(np.uint8)
        if self._walked:
            rc = np.floor(self.frame.to_grid(np.concatenate(self._walked))).astype(np.int64)
            ok = (rc[:, 0] >= 0) & (rc[:, 1] >= 0) & (rc[:, 0] < n) & (rc[:, 1] < n)
            out[rc[ok, 0], rc[ok, 1]] = FREE
        return out


# -- drawing --------------------------------------------------------------------------------------------------

# Unexplored space is black, not white: most of a map is unexplored, and against white the light palette colours
# and the floor barely register, so a small map encoder trained from scratch gives every map the same feature.
MAP_COLORS = np.zeros((N_CODES, 3), np.uint8)
MAP_COLORS[UNEXPLORED] = (0, 0, 0)
MAP_COLORS[FREE] = (230, 230, 230)
MAP_COLORS[OBSTACLE] = (128, 128, 128)
MAP_COLORS[FIRST_CLASS:] = SMNET_PALETTE


def draw_map(labels: np.ndarray, path_rc: np.ndarray | None = None, semantics: bool = True, space: bool = True,
             path_width: int = 3) -> np.ndarray:
    """The (H, W, 3) uint8 image the map encoder sees: palette colours plus the path as a line whose colour
    runs from blue at the source to red at the target.

    The paper's ablations are switches: ``semantics=False`` draws object classes as plain obstacles;
    ``space=False`` leaves out free floor and obstacles (only objects and the path remain); ``path_rc=None``
    leaves out the path (and with it the target).
    """
    codes = labels.astype(np.int64)
    if not semantics:
        codes = np.where(codes >= FIRST_CLASS, OBSTACLE, codes)
    if not space:
        codes = np.where(codes < FIRST_CLASS, UNEXPLORED, codes)
    image = MAP_COLORS[codes]
    if path_rc is not None and len(path_rc) > 0:
        _draw_path(image, np.asarray(path_rc, np.float64), path_width)
    return image


def _draw_path(image: np.ndarray, path_rc: np.ndarray, width: int) -> None:
    # Densify the polyline to sub-cell steps so the line has no gaps, colouring by arc length.
    seg = np.diff(path_rc, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    total = max(lengths.sum(), 1e-9)
    pts, ts = [path_rc[:1]], [np.zeros(1)]
    run = 0.0
    for p, s, length in zip(path_rc[:-1], seg, lengths):
        k = max(1, int(np.ceil(length * 2)))
        t = np.arange(1, k + 1) / k
        pts.append(p + s * t[:, None])
        ts.append((run + length * t) / total)
        run += length
    pts, ts = np.concatenate(pts), np.concatenate(ts)
    color = (np.array([30, 60, 255]) * (1 - ts[:, None]) + np.array([255, 30, 30]) * ts[:, None]).astype(np.uint8)
    r = width // 2
    h, w = image.shape[:2]
    for dr in range(-r, r + 1):
        for dc in range(-r, r + 1):
            rr = np.floor(pts[:, 0]).astype(np.int64) + dr
            cc = np.floor(pts[:, 1]).astype(np.int64) + dc
            ok = (rr >= 0) & (cc >= 0) & (rr < h) & (cc < w)
            image[rr[ok], cc[ok]] = color[ok]
