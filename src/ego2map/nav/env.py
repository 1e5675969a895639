"""The navigation environment of the downstream tasks: R2R-CE's action space on one scene, many episodes.

Actions (policy indices 0..3, `ACTIONS`): stop, forward 0.25 m, turn left 15°, turn right 15°, with sliding
along walls; an episode ends at stop or after ``max_steps`` actions (stop counts as one).

Distance to the goal. R2R: the geodesic distance to the goal point. ObjectNav: the distance to the nearest
instance of the goal category. Instances are obstacles, so the agent cannot stand on one; the distance is
measured to the instance's footprint (the x-z boxes of its parts that stand in the agent's height band) as

    d(p) = min over view points v of  geodesic(p, v) + |v − footprint|,

where the view points of an instance are the navigable cells of the largest island within ``VIEW_RADIUS`` of
its footprint and inside its room (so that no view point sees it through a wall). It is the length of the
shortest walk to within ``VIEW_RADIUS`` of the object plus the straight reach from there, and equals the
Euclidean distance to the footprint near the object. It is computed as one fast-marching field per category,
started on the ``VIEW_RADIUS`` contour, as `PathFinder` starts a point goal's field on a small circle.
`Episode.goals` lists up to ``VIEW_POINTS`` of each instance's view points, spread out, for display; the field
uses all of them.

The oracle (`NavEnv.oracle_action`) is `ShortestPathFollower` descending that distance with the task's step
and turn; it stops within ``forward_step`` of an R2R goal and within ``success_distance − forward_step`` of
an object, one step inside the success radius.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import skfmm
from scipy import ndimage

from ego2map.errors import ConfigError, SceneError
from ego2map.nav.metrics import episode_metrics
from ego2map.scenes.scene import Scene
from ego2map.sim.agent import FORWARD, STOP, Agent
from ego2map.sim.camera import CameraSpec
from ego2map.sim.follower import ShortestPathFollower
from ego2map.sim.pathfinder import PathFinder

if TYPE_CHECKING:
    from ego2map.nav.episodes import Episode
    from ego2map.sim.renderer import Renderer

# Policy action indices 0..3; the names are `ego2map.sim.agent`'s, which the follower answers with.
ACTIONS = ("stop", "move_forward", "turn_left", "turn_right")
TASKS = ("objectnav", "r2r")
VIEW_RADIUS = 0.5  # m: how close to an object's footprint its view points lie
VIEW_POINTS = 8  # view points per instance listed in an episode


@dataclass
class NavTaskConfig:
    """R2R-CE's agent and episode settings; angles in radians (`from_dict` takes degrees)."""

    forward_step: float = 0.25
    turn_angle: float = math.radians(15)
    max_steps: int = 500
    allow_sliding: bool = True
    image_size: int = 64  # square camera, HFOV 90°, depth range [0.5, 5] m
    success_distance_objectnav: float = 1.0
    success_distance_r2r: float = 3.0

    def __post_init__(self) -> None:
        if not (self.forward_step > 0 and 0 < self.turn_angle <= math.pi and self.max_steps >= 1
                and self.image_size >= 1):
            raise ConfigError(f"invalid navigation task settings: {self}")
        if not (self.success_distance_objectnav > self.forward_step and self.success_distance_r2r > 0):
            raise ConfigError("success distances must be positive, and the ObjectNav one longer than a step")

    def success_distance(self, task: str) -> float:
        """The success distance of ``task`` (``objectnav`` or ``r2r``)."""
        if task not in TASKS:
            raise ConfigError(f"unknown navigation task {task!r}; known: {', '.join(TASKS)}")
        return self.success_distance_objectnav if task == "objectnav" else self.success_distance_r2r


@dataclass
class Observation:
    """What the agent sees: RGB uint8 (H, W, 3) and z-depth float32 (H, W) in metres; None without rendering."""

    rgb: np.ndarray | None
    depth: np.ndarray | None


# -- scene geometry shared with episode and instruction generation ---------------------------------------------


def instance_footprints(scene: Scene, level: float, height: float, min_height: float = 0.0
                        ) -> dict[int, np.ndarray]:
    """Per instance, the x-z boxes (K, 4) ``xmin, zmin, xmax, zmax`` of its mesh parts in a height band.

    A part counts when it reaches above ``level + min_height`` and starts below ``level + height``: with the
    navigation grid's climb and agent height this is what blocks the agent (floors and ceilings drop out).
    """
    lo, hi, inst = scene.part_bounds()
    keep = (hi[:, 1] > level + min_height) & (lo[:, 1] < level + height)
    rects = np.stack([lo[:, 0], lo[:, 2], hi[:, 0], hi[:, 2]], axis=1)[keep].astype(np.float64)
    inst = inst[keep]
    order = np.argsort(inst, kind="stable")
    ids, starts = np.unique(inst[order], return_index=True)
    groups = np.split(rects[order], starts[1:])
    return {int(i): np.unique(g, axis=0) for i, g in zip(ids, groups)}


def footprint_distance(xz: np.ndarray, rects: np.ndarray) -> np.ndarray:
    """Euclidean distance from (N, 2) points to the union of (K, 4) boxes (0 inside one)."""
    xz = np.asarray(xz, np.float64).reshape(-1, 2)
    dx = np.maximum(np.maximum(rects[None, :, 0] - xz[:, None, 0], xz[:, None, 0] - rects[None, :, 2]), 0.0)
    dz = np.maximum(np.maximum(rects[None, :, 1] - xz[:, None, 1], xz[:, None, 1] - rects[None, :, 3]), 0.0)
    return np.hypot(dx, dz).min(axis=1)


def region_at(scene: Scene, xz: np.ndarray) -> np.ndarray:
    """Index into ``scene.regions`` of the first region whose bounds hold each (N, 2) point; −1 for none."""
    xz = np.asarray(xz, np.float64).reshape(-1, 2)
    out = np.full(len(xz), -1, np.int64)
    for k in range(len(scene.regions) - 1, -1, -1):  # backwards, so that the first match wins
        x0, z0, x1, z1 = scene.regions[k].bounds
        out[(xz[:, 0] >= x0) & (xz[:, 0] <= x1) & (xz[:, 1] >= z0) & (xz[:, 1] <= z1)] = k
    return out


@dataclass
class ObjectGoal:
    """The reachable instances of one category, their view points and the distance field to them."""

    category: int
    instances: list[int]
    view_points: list[list[tuple[float, float, float]]]  # per instance, up to VIEW_POINTS
    field: np.ndarray  # per cell, padded by one cell; finite everywhere (see `object_goal`)
    pathfinder: PathFinder

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance (module docstring) from (N, 3) points on the largest island to the nearest instance."""
        xz = np.asarray(points, np.float64).reshape(-1, 3)[:, [0, 2]]
        return self.pathfinder.grid.interpolate(self.field, xz)


def _spread(points: np.ndarray, first: int, count: int) -> np.ndarray:
    """Indices of up to ``count`` of (N, 2) ``points`` by farthest-point sampling from ``first``."""
    chosen = [first]
    gap = np.linalg.norm(points - points[first], axis=1)
    while len(chosen) < min(count, len(points)):
        k = int(np.argmax(gap))
        chosen.append(k)
        gap = np.minimum(gap, np.linalg.norm(points - points[k], axis=1))
    return np.array(chosen)


def object_goal(scene: Scene, pathfinder: PathFinder, category: int,
                footprints: dict[int, np.ndarray] | None = None) -> ObjectGoal | None:
    """The goal of finding ``category`` in ``scene`` (None when no instance of it is reachable).

    The field is built on the largest island. Cells off it (and off the navigable space) are filled with the
    value of the nearest reachable cell plus the distance to it, so that bilinear interpolation at navigable
    points next to the boundary needs no special case; the agent never stands on such cells.
    """
    grid = pathfinder.grid
    if footprints is None:
        footprints = instance_footprints(scene, grid.level, grid.config.height, grid.config.max_climb)
    island = grid.islands == pathfinder.largest_island()
    rows, cols = np.nonzero(island)
    centres = grid.cell_centre(np.stack([rows, cols], axis=1))
    rooms = region_at(scene, centres)
    near = np.full(len(rows), np.inf)  # distance to the nearest footprint among the cells that see one
    around = np.full(len(rows), np.inf)  # the same without the room test
    instances, view_points = [], []
    for inst in sorted(scene.instances.values(), key=lambda i: i.id):
        if inst.category != category or inst.id not in footprints:
            continue
        d = footprint_distance(centres, footprints[inst.id])
        sees = d <= VIEW_RADIUS
        if 0 <= inst.region < len(scene.regions):
            sees &= rooms == inst.region
        if not sees.any():
            continue
        instances.append(inst.id)
        idx = np.flatnonzero(sees)
        pick = idx[_spread(centres[idx], int(np.argmin(d[idx])), VIEW_POINTS)]
        view_points.append([(round(float(centres[k, 0]), 4), round(float(grid.floor[rows[k], cols[k]]), 4),
                             round(float(centres[k, 1]), 4)) for k in pick])
        near[sees] = np.minimum(near[sees], d[sees])
        around = np.minimum(around, d)
    if not instances:
        return None
    seed = np.isfinite(near)
    # Cells near an instance but outside its room stay outside the start contour.
    phi_cells = np.where(seed, near - VIEW_RADIUS, np.maximum(around - VIEW_RADIUS, 0.5 * grid.cell))
    phi = np.ma.MaskedArray(np.ones(grid.shape), mask=~island)
    phi[rows, cols] = phi_cells
    try:
        dist = skfmm.distance(phi, dx=grid.cell, order=2)
        outside = np.ma.filled(dist, np.inf)[rows, cols] + VIEW_RADIUS
    except ValueError:  # no contour: every cell of the island sees an instance
        outside = np.full(len(rows), np.inf)
    field = np.full(grid.shape, np.inf)
    field[rows, cols] = np.where(seed, near, outside)
    finite = np.isfinite(field)
    gap, (nr, nc) = ndimage.distance_transform_edt(~finite, sampling=grid.cell, return_indices=True)
    filled = field[nr, nc] + gap
    return ObjectGoal(category, instances, view_points, np.pad(filled, 1, mode="edge"), pathfinder)


# -- the environment -------------------------------------------------------------------------------------------


class _GoalFollower(ShortestPathFollower):
    """`ShortestPathFollower` descending the episode's distance-to-goal instead of one goal point's field."""

    distance: Callable[[np.ndarray], np.ndarray]

    def _to_goal(self, points: np.ndarray) -> np.ndarray:
        return self.distance(points)


class NavEnv:
    """One scene; many episodes. Owns an Agent, a PathFinder (built once per scene), a Renderer (lazy; none
    when ``render=False``).

    Per episode it keeps the positions after every action and their distances to the goal, from which
    `metrics` scores the finished episode. Goal fields are cached: ObjectNav per category here, R2R per goal
    point in the pathfinder.
    """

    def __init__(self, scene: Scene, config: NavTaskConfig | None = None, render: bool = True,
                 pathfinder: PathFinder | None = None) -> None:
        self.scene = scene
        self.config = config or NavTaskConfig()
        self.render = render
        self.pathfinder = pathfinder or PathFinder.from_scene(scene)
        self.camera = CameraSpec(width=self.config.image_size, height=self.config.image_size)
        grid = self.pathfinder.grid
        self.footprints = instance_footprints(scene, grid.level, grid.config.height, grid.config.max_climb)
        self._object_goals: dict[int, ObjectGoal | None] = {}
        self._renderer: Renderer | None = None
        c = self.config
        self._follower = _GoalFollower(self.pathfinder, step=c.forward_step, turn_angle=c.turn_angle,
                                       allow_sliding=c.allow_sliding)
        self.episode: Episode | None = None
        self.agent: Agent | None = None
        self._done = True

    # -- goals ----------------------------------------------------------------------------------------------

    def object_goal(self, category: int) -> ObjectGoal | None:
        """The (cached) `ObjectGoal` of ``category`` in this scene; None when no instance is reachable."""
        if category not in self._object_goals:
            self._object_goals[category] = object_goal(self.scene, self.pathfinder, category, self.footprints)
        return self._object_goals[category]

    def _goal_distance(self, episode: Episode) -> tuple[Callable[[np.ndarray], np.ndarray], np.ndarray]:
        """The episode's distance-to-goal function and the goal key the follower is told."""
        if episode.task == "objectnav":
            goal = None if episode.object_category is None else self.object_goal(episode.object_category)
            if goal is None:
                raise SceneError(f"episode {episode.episode_id}: no reachable instance of category "
                                 f"{episode.object_category} in scene {self.scene.scene_id}")
            return goal.distance, np.asarray(episode.goals, np.float64)
        if episode.task == "r2r":
            if len(episode.goals) != 1:
                raise SceneError(f"episode {episode.episode_id}: an R2R episode has one goal, got {len(episode.goals)}")
            point = np.asarray(episode.goals[0], np.float64)
            return (lambda p: self.pathfinder.geodesic_distances(p, point)), point
        raise SceneError(f"episode {episode.episode_id}: unknown task {episode.task!r}; known: {', '.join(TASKS)}")

    # -- episodes -------------------------------------------------------------------------------------------

    def reset(self, episode: Episode) -> Observation:
        """Start ``episode`` (of this env's scene) at its start pose."""
        distance, key = self._goal_distance(episode)
        c = self.config
        self.episode = episode
        self.agent = Agent(self.pathfinder, episode.start_position, episode.start_heading, c.allow_sliding)
        self._distance = distance
        self._goal_key = key
        self._success_distance = c.success_distance(episode.task)
        self._follower.distance = distance
        self._follower.goal_radius = (c.forward_step if episode.task == "r2r"
                                      else self._success_distance - c.forward_step)
        self._follower.reset()
        self._positions = [self.agent.position.copy()]
        self._distances = [float(distance(self.agent.position[None])[0])]
        self._steps = self._forward = self._collisions = 0
        self._stopped = False
        self._done = False
        self._suggested: tuple[int, int] | None = None  # (step, action) of the oracle's last answer
        self._observation = self._observe()
        return self._observation

    def _observe(self) -> Observation:
        if not self.render:
            return Observation(None, None)
        if self._renderer is None:
            from ego2map.sim.renderer import Renderer

            self._renderer = Renderer(self.scene, self.camera)
        frame = self._renderer.render(self.agent.pose, ("rgb", "depth"))
        return Observation(frame.rgb, frame.depth)

    @property
    def done(self) -> bool:
        """Whether the episode is over (stop was called or the step limit reached); True before any reset."""
        return self._done

    @property
    def steps(self) -> int:
        """Actions taken in this episode."""
        return self._steps

    def step(self, action: int) -> Observation:
        """Run policy action ``action`` (an index into `ACTIONS`); raises once the episode is over."""
        if self._done:
            raise RuntimeError("the episode is over (stop was called or the step limit reached); call reset")
        if isinstance(action, bool) or not isinstance(action, (int, np.integer)) or not 0 <= action < len(ACTIONS):
            raise ValueError(f"action must be an index 0..{len(ACTIONS) - 1} into {ACTIONS}, got {action!r}")
        action = int(action)
        if self._suggested is not None and self._suggested != (self._steps, action):
            # The follower's thrashing memory describes a walk the agent is no longer on.
            self._follower.reset()
        c = self.config
        name = ACTIONS[action]
        if name == STOP:
            self._stopped = True
        elif name == FORWARD:
            self._forward += 1
            self._collisions += self.agent.move_forward(c.forward_step)
        else:
            self.agent.act(name, c.turn_angle)
        self._steps += 1
        self._positions.append(self.agent.position.copy())
        self._distances.append(self._distances[-1] if name != FORWARD
                               else float(self._distance(self.agent.position[None])[0]))
        self._done = self._stopped or self._steps >= c.max_steps
        if name != STOP:  # stop leaves the pose, and so the view, as it was
            self._observation = self._observe()
        return self._observation

    def oracle_action(self) -> int:
        """The shortest-path follower's next action from the current state; 0 (stop) once within reach."""
        if self._done:
            raise RuntimeError("the episode is over; call reset")
        if self._suggested is None or self._suggested[0] != self._steps:
            name = self._follower.next_action(self.agent, self._goal_key)
            self._suggested = (self._steps, ACTIONS.index(name))
        return self._suggested[1]

    def distance_to_goal(self) -> float:
        """The current distance to the goal (geodesic for R2R, to the nearest instance for ObjectNav)."""
        return self._distances[-1]

    @property
    def positions(self) -> np.ndarray:
        """(T+1, 3) the start and the position after each action so far."""
        return np.array(self._positions)

    def metrics(self) -> dict[str, float]:
        """The finished episode's TL, NE, OSR, SR, SPL, nDTW, SDTW, collisions (rate) and steps."""
        if not self._done or self.episode is None:
            raise RuntimeError("metrics are defined once the episode is over")
        ep = self.episode
        return episode_metrics(self._positions, self._stopped, ep.reference_path, self._distances,
                               ep.geodesic_distance, self._success_distance, self._collisions, self._forward)

    def close(self) -> None:
        """Release the renderer's GL objects."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> NavEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
