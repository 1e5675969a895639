"""Agent motion on a `PathFinder`'s navigable space, with Habitat's collision rule and optional wall sliding.

A forward step moves along the heading as far as navigable space allows: the segment is sampled every
``SAMPLE`` metres, and the first blocked stretch again every ``TOLERANCE``, so the agent stops at the boundary
(its radius from the obstacle, to the grid's accuracy) and never ends outside navigable space. With sliding,
the part of the step left at a wall continues along the wall: it loses its component along the wall normal
(the gradient of the clearance field) and is walked along the boundary (`_slide`). A step *collides* when
the agent moved less than commanded (habitat-sim's test, with its 1e-5 tolerance), so a slide collides too.
"""

from __future__ import annotations

import math

import numpy as np

from ego2map.errors import SceneError
from ego2map.sim.camera import Pose
from ego2map.sim.pathfinder import PathFinder

FORWARD, LEFT, RIGHT, STOP = "move_forward", "turn_left", "turn_right", "stop"
ACTIONS = (FORWARD, LEFT, RIGHT, STOP)
COLLISION_EPS = 1e-5  # habitat-sim's slack when comparing distance moved with distance commanded
# Obstacles in the grid are inflated by the agent's radius, so every blocked band is at least two radii
# (20 cm) wide: samples 5 mm apart cannot step over one, and can miss a rounded corner by under 0.1 mm.
SAMPLE = 0.005
TOLERANCE = 1e-4  # how finely the boundary is placed along a motion (m)
SLIDE_STEP = 0.02  # sub-step of a slide: short enough that cutting round a rounded corner stays sub-millimetre
NORMAL_H = 1e-3  # finite-difference half-width for the wall normal (m)


def wrap_angle(angle: float) -> float:
    """Wrap an angle (radians) into [−π, π)."""
    wrapped = (angle + math.pi) % (2 * math.pi) - math.pi
    # (x % 2π) rounds up to 2π for tiny negative x, which would give +π.
    return wrapped - 2 * math.pi if wrapped >= math.pi else wrapped


def turned(heading: float, angle: float) -> float:
    """The heading after turning left by ``angle`` (right when negative): the one rule agent and planner share."""
    return wrap_angle(heading + angle)


def _points(start: np.ndarray, move: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(K, M, 2) points ``start + t·move`` for (K, 2) starts and moves and (K, M) fractions."""
    return start[:, None, :] + t[..., None] * move[:, None, :]


def _navigable(pathfinder: PathFinder, xz: np.ndarray, y: float) -> np.ndarray:
    """`PathFinder.are_navigable` of (…, 2) points at height ``y``."""
    flat = xz.reshape(-1, 2)
    return pathfinder.are_navigable(np.stack([flat[:, 0], np.full(len(flat), y), flat[:, 1]], axis=1)).reshape(
        xz.shape[:-1])


def _first_stop(pathfinder: PathFinder, start: np.ndarray, move: np.ndarray, t: np.ndarray, y: float):
    """Per motion, the fractions (lo, hi) bracketing the first sample of ``t`` (K, M) off the navigable space.

    ``lo`` is the last sample before it (a tested navigable point; 0 if the start itself is off), ``hi`` that
    sample; motions that stay navigable get lo = hi = t[:, -1]. Also returns which motions were blocked.
    """
    ok = _navigable(pathfinder, _points(start, move, t), y)
    blocked = ~ok.all(axis=1)
    first = np.where(blocked, np.argmin(ok, axis=1), t.shape[1] - 1)
    rows = np.arange(len(t))
    lo = np.where(first > 0, t[rows, np.maximum(first - 1, 0)], 0.0)
    hi = np.where(first > 0, t[rows, first], 0.0)
    return np.where(blocked, lo, t[rows, -1]), np.where(blocked, hi, t[rows, -1]), blocked


def _farthest(pathfinder: PathFinder, start: np.ndarray, move: np.ndarray, y: float):
    """How far along each straight motion (K, 2) from (K, 2) navigable starts the agent gets.

    Samples every ``SAMPLE`` m find the first blocked stretch; samples every ``TOLERANCE`` m inside it place
    the boundary. Returns (end (K, 2), fraction of the motion done (K,), blocked (K,)); every end is a point
    that was tested navigable, computed by the same expression.
    """
    length = np.linalg.norm(move, axis=1)
    n = max(2, math.ceil(float(length.max(initial=0.0)) / SAMPLE) + 1)
    coarse = np.broadcast_to(np.linspace(0.0, 1.0, n), (len(move), n))
    done, hi, blocked = _first_stop(pathfinder, start, move, coarse, y)
    rows = np.flatnonzero(blocked)
    if rows.size:
        fine = math.ceil(SAMPLE / TOLERANCE) + 1
        t = done[rows, None] + (hi - done)[rows, None] * np.linspace(0.0, 1.0, fine)
        done[rows] = _first_stop(pathfinder, start[rows], move[rows], t, y)[0]
    end = _points(start, move, done[:, None])[:, 0]
    return end, done, blocked


def wall_normal(pathfinder: PathFinder, xz: np.ndarray) -> np.ndarray:
    """(K, 2) unit normals pointing away from the nearest obstacle at (K, 2) points (0 where the field is flat).

    Central differences of the interpolated clearance over ``NORMAL_H``: local, so that the tangent follows the
    boundary through the point rather than an average over the neighbouring cells.
    """
    offsets = np.array([[NORMAL_H, 0.0], [-NORMAL_H, 0.0], [0.0, NORMAL_H], [0.0, -NORMAL_H]])
    c = pathfinder.grid.clearance_at(xz[:, None, :] + offsets)
    grad = np.stack([c[:, 0] - c[:, 1], c[:, 2] - c[:, 3]], axis=-1)
    norm = np.linalg.norm(grad, axis=-1, keepdims=True)
    return np.divide(grad, norm, out=np.zeros_like(grad), where=norm > 1e-12)


def _slide(pathfinder: PathFinder, contact: np.ndarray, left: np.ndarray, y: float) -> np.ndarray:
    """Where blocked motions end when the rest of each, ``left`` (K, 2) from ``contact`` (K, 2), slides.

    The rest loses its component into the wall at the contact and is walked in sub-steps of up to
    ``SLIDE_STEP``; a sub-step that ends off the navigable space is pushed back out along the local normal (to
    the first navigable one of points ``TOLERANCE`` apart), and the slide goes on in the direction it actually
    moved, so it follows a bent boundary. It ends early in a corner: where a sub-step would advance less than
    half its length along the slide, or go back against the commanded motion. Every end is a tested
    navigable point.
    """
    normal = wall_normal(pathfinder, contact)
    tangent = left - np.minimum(np.sum(left * normal, axis=1), 0.0)[:, None] * normal
    length = np.linalg.norm(tangent, axis=1)
    direction = np.divide(tangent, length[:, None], out=np.zeros_like(tangent), where=length[:, None] > 0)
    along = direction.copy()
    # Sub-steps counted per motion, so that a motion ends in the same place whatever it is batched with.
    count = np.maximum(1, np.ceil(length / SLIDE_STEP)).astype(np.int64)
    sub = length / count
    push = np.linspace(0.0, SLIDE_STEP, math.ceil(SLIDE_STEP / TOLERANCE) + 1)
    pos = contact.copy()
    moving = length > TOLERANCE
    for k in range(int(count.max(initial=0))):
        moving &= k < count
        rows = np.flatnonzero(moving)
        if not rows.size:
            break
        target = pos[rows] + sub[rows, None] * direction[rows]
        out = wall_normal(pathfinder, target)
        out = np.where(np.any(out != 0, axis=1)[:, None], out, normal[rows])  # no gradient deep in a wall
        candidates = target[:, None, :] + push[None, :, None] * out[:, None, :]
        ok = _navigable(pathfinder, candidates, y)
        new = candidates[np.arange(len(rows)), np.argmax(ok, axis=1)]
        delta = new - pos[rows]
        # In a corner a push can send the agent back along the other wall, hence both tests.
        good = (ok.any(axis=1) & (np.sum(delta * along[rows], axis=1) >= 0.5 * sub[rows])
                & (np.sum(delta * left[rows], axis=1) >= 0))
        moving[rows[~good]] = False
        rows, delta = rows[good], delta[good]
        direction[rows] = delta / np.linalg.norm(delta, axis=1, keepdims=True)
        pos[rows] = new[good]  # the tested point itself, not pos + delta
    return pos


def forward_motion(pathfinder: PathFinder, position: np.ndarray, headings: np.ndarray, step: float,
                   allow_sliding: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Where forward steps of ``step`` from one navigable ``position`` end, for each of (K,) headings.

    Returns (ends (K, 3) on the floor, collided (K,)); the K motions are computed together, which is what
    lets the follower try all its primitives in a few vectorised queries.
    """
    position = np.asarray(position, np.float64)
    headings = np.asarray(headings, np.float64)
    y = float(position[1])
    start = np.broadcast_to(position[[0, 2]], (len(headings), 2))
    move = step * np.stack([-np.sin(headings), -np.cos(headings)], axis=1)
    pos, done, blocked = _farthest(pathfinder, start, move, y)
    if allow_sliding and blocked.any():
        rows = np.flatnonzero(blocked)
        pos[rows] = _slide(pathfinder, pos[rows], move[rows] * (1.0 - done[rows])[:, None], y)
    moved = np.linalg.norm(pos - start, axis=1)
    collided = moved + COLLISION_EPS < abs(step)
    grid = pathfinder.grid
    rc = grid.to_cell(pos)
    return np.stack([pos[:, 0], grid.floor[rc[:, 0], rc[:, 1]], pos[:, 1]], axis=1), collided


class Agent:
    """A point agent of the grid's radius: ``position`` (x, floor y, z), ``heading`` in [−π, π).

    Turns are exact; ``previous_step_collided`` is True after a forward step that moved less than commanded,
    False after turns and stop (as in Habitat).
    """

    def __init__(self, pathfinder: PathFinder, position, heading: float = 0.0, allow_sliding: bool = False) -> None:
        p = np.asarray(position, np.float64)
        if p.shape != (3,) or not pathfinder.is_navigable(p):
            raise SceneError(f"the agent cannot stand at {p.tolist()}: it is not navigable "
                             "(use pathfinder.snap_point to move it onto the navigable space)")
        self.pathfinder = pathfinder
        self.position = pathfinder.snap_point(p)
        self.heading = wrap_angle(float(heading))
        self.allow_sliding = allow_sliding
        self.previous_step_collided = False

    @property
    def pose(self) -> Pose:
        return Pose(tuple(float(v) for v in self.position), self.heading)

    def move_forward(self, step: float) -> bool:
        """Step ``step`` metres along the heading; returns whether it collided."""
        ends, collided = forward_motion(self.pathfinder, self.position, np.array([self.heading]), step,
                                        self.allow_sliding)
        self.position = ends[0]
        self.previous_step_collided = bool(collided[0])
        return self.previous_step_collided

    def turn_left(self, angle: float) -> bool:
        """Turn counter-clockwise (seen from above) by ``angle`` radians."""
        self.heading = turned(self.heading, angle)
        self.previous_step_collided = False
        return False

    def turn_right(self, angle: float) -> bool:
        """Turn clockwise (seen from above) by ``angle`` radians."""
        return self.turn_left(-angle)

    def stop(self) -> bool:
        """End the episode's motion: nothing moves."""
        self.previous_step_collided = False
        return False

    def act(self, action: str, amount: float = 0.0) -> bool:
        """Run ``action`` (one of `ACTIONS`) by ``amount`` (metres or radians; ignored by stop); returns collided."""
        if action == STOP:
            return self.stop()
        moves = {FORWARD: self.move_forward, LEFT: self.turn_left, RIGHT: self.turn_right}
        if action not in moves:
            raise ValueError(f"unknown action {action!r}; known: {list(ACTIONS)}")
        return moves[action](amount)
