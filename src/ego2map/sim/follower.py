"""Habitat's greedy geodesic follower: the oracle that walks an agent to a goal with discrete actions.

Semantics of habitat-sim's ``GreedyGeodesicFollower``: at each decision the follower stops when the
geodesic distance to the goal is below ``goal_radius``; otherwise it scores every motion primitive
``[LEFT]*n + [FORWARD]`` and ``[RIGHT]*n + [FORWARD]`` with total turn ``n·turn_angle`` in [0, π) by

    (geodesic before − geodesic after) / step − 0.0125·n − 0.25·[forward collided] − 0.05·[obstacle < 0.2 m]

scanning n = 0, 1, … (left before right, first best kept) and stopping the scan once the best exceeds 0.99.
A primitive must beat −0.25 (colliding without progress); when none does the follower is stuck. `find_path`
executes whole primitives (habitat-sim's ``find_path``); `next_action` returns one action at a time and,
when the last ``thrashing_threshold`` actions alternate left/right, commits to the rest of the best primitive
(habitat-sim's ``next_action_along``).

All geodesics of an episode are read from the pathfinder's one cached distance field for the goal, and the
forward steps of all primitives are simulated together (`forward_motion`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ego2map.errors import Ego2MapError, SceneError
from ego2map.sim.agent import FORWARD, LEFT, RIGHT, STOP, Agent, forward_motion, turned
from ego2map.sim.camera import Pose
from ego2map.sim.pathfinder import PathFinder

COLLISION_COST = 0.25
PRIMITIVE_COST = 0.0125  # per turn in the primitive: prefer the shortest
CLOSE_TO_OBSTACLE = 0.2  # m
CLOSE_COST = 0.05
GOOD_ENOUGH = 0.99  # of the best possible reward, 1
MAX_ACTIONS = 5000  # habitat-sim's limit for find_path


class FollowerError(Ego2MapError):
    """The follower is stuck: no motion primitive does better than colliding without progress."""


@dataclass
class FollowerResult:
    """One episode of the follower.

    ``poses[0]`` is the start and ``poses[i + 1]`` the pose after ``actions[i]``, so ``len(poses) ==
    len(actions) + 1``. ``success``: the episode ended with stop within the goal radius (geodesic).
    ``path_length`` is the distance walked, ``collisions`` the number of forward steps that collided.
    """

    actions: list[str]
    poses: list[Pose]
    success: bool
    geodesic_start: float
    geodesic_end: float
    path_length: float
    collisions: int


def is_thrashing(actions: Sequence[str], threshold: int) -> bool:
    """Whether the last ``threshold`` actions are all turns, alternating left and right."""
    recent = list(actions[-threshold:]) if threshold > 0 else []
    return (len(recent) == threshold > 0 and all(a in (LEFT, RIGHT) for a in recent)
            and all(a != b for a, b in itertools.pairwise(recent)))


class ShortestPathFollower:
    """Greedy geodesic follower (habitat-sim's semantics) for an agent that steps ``step`` m, turns ``turn_angle``.

    ``goal_radius`` defaults to habitat-sim's 0.75·step. ``stop_on_error`` (habitat-lab's default) makes a
    stuck follower answer stop instead of raising `FollowerError`. An unreachable goal always raises
    `SceneError`.
    """

    def __init__(self, pathfinder: PathFinder, goal_radius: float | None = None, step: float = 0.25,
                 turn_angle: float = math.radians(15), fix_thrashing: bool = True, thrashing_threshold: int = 16,
                 allow_sliding: bool = False, stop_on_error: bool = True) -> None:
        if not (step > 0 and 0 < turn_angle <= math.pi and thrashing_threshold >= 1):
            raise ValueError(f"the follower needs step > 0, turn angle in (0, π] and a thrashing threshold ≥ 1, "
                             f"got {step}, {turn_angle}, {thrashing_threshold}")
        self.pathfinder = pathfinder
        self.step = step
        self.turn_angle = turn_angle
        self.goal_radius = 0.75 * step if goal_radius is None else goal_radius
        self.fix_thrashing = fix_thrashing
        self.thrashing_threshold = thrashing_threshold
        self.allow_sliding = allow_sliding
        self.stop_on_error = stop_on_error
        # Turn totals k·turn_angle for k = 0 … n−1 below π (a small slack keeps π itself out).
        self.n_turns = math.ceil(math.pi / turn_angle - 1e-9)
        self.history: list[str] = []  # next_action's actions since the last reset, for thrashing
        self._queued: list[str] = []
        self._goal: np.ndarray | None = None

    # -- planning ---------------------------------------------------------------------------------------------

    def _set_goal(self, goal) -> None:
        """Aim at ``goal``; a new goal resets the history."""
        goal = np.asarray(goal, np.float64)
        if self._goal is None or goal.shape != self._goal.shape or not np.array_equal(goal, self._goal):
            self.reset()
            self._goal = goal

    def _to_goal(self, points: np.ndarray) -> np.ndarray:
        """Geodesic distances (K,) from (K, 3) points to the goal, from its cached field."""
        return self.pathfinder.geodesic_distances(points, self._goal)

    def _rewards(self, position: np.ndarray, headings: list[float], turns: np.ndarray, before: float) -> np.ndarray:
        ends, collided = forward_motion(self.pathfinder, position, np.array(headings), self.step, self.allow_sliding)
        after = self._to_goal(ends)
        obstacle = self.pathfinder.grid.clearance_at(ends[:, [0, 2]]) - self.pathfinder.grid.config.radius
        # Habitat caps distance_to_closest_obstacle at 1.1× the threshold, which leaves "< threshold" unchanged.
        return ((before - after) / self.step - PRIMITIVE_COST * turns - COLLISION_COST * collided
                - CLOSE_COST * (obstacle < CLOSE_TO_OBSTACLE))

    def _plan(self, position: np.ndarray, heading: float) -> list[str]:
        """The best primitive from this pose toward the current goal, [STOP] at the goal (or when stuck)."""
        before = float(self._to_goal(position[None])[0])
        if not np.isfinite(before):
            raise SceneError(f"the goal {self._goal.tolist()} is unreachable from {position.tolist()}: "
                             "they lie on different islands of the navigable space")
        if before < self.goal_radius:
            return [STOP]
        # Straight ahead first: it is usually good enough, and the scan would stop there.
        if self._rewards(position, [heading], np.zeros(1), before)[0] > GOOD_ENOUGH:
            return [FORWARD]
        left, right = [heading], [heading]
        for _ in range(self.n_turns - 1):
            left.append(turned(left[-1], self.turn_angle))
            right.append(turned(right[-1], -self.turn_angle))
        k = np.arange(self.n_turns)
        rewards = self._rewards(position, left + right, np.concatenate([k, k]), before)
        best, choice = -COLLISION_COST, None
        for n in range(self.n_turns):
            for turn, reward in ((LEFT, rewards[n]), (RIGHT, rewards[self.n_turns + n])):
                if reward > best:
                    best, choice = reward, [turn] * n + [FORWARD]
            if best > GOOD_ENOUGH:
                break
        if choice is None:
            if self.stop_on_error:
                return [STOP]
            raise FollowerError(f"the follower is stuck at {position.tolist()} (heading {heading:.4f}) on its way "
                                f"to {self._goal.tolist()}: every primitive collides without progress")
        return choice

    # -- episodes ---------------------------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the action history and any committed actions (a new episode)."""
        self.history.clear()
        self._queued.clear()

    def next_action(self, agent: Agent, goal) -> str:
        """The next action for ``agent`` toward ``goal`` (habitat-lab's ``get_next_action``); the caller runs it.

        The history (for thrashing) is kept across calls with the same goal; a new goal starts afresh.
        """
        if agent.pathfinder is not self.pathfinder or agent.allow_sliding != self.allow_sliding:
            raise ValueError("the agent must move on the follower's pathfinder with the follower's sliding setting")
        self._set_goal(goal)
        if self._queued:
            action = self._queued.pop(0)
        else:
            plan = self._plan(agent.position, agent.heading)
            if self.fix_thrashing and is_thrashing(self.history, self.thrashing_threshold):
                self._queued = plan[1:]
            action = plan[0]
        self.history.append(action)
        return action

    def _amount(self, action: str) -> float:
        return self.step if action == FORWARD else self.turn_angle

    def find_path(self, start: Pose | tuple, goal, max_actions: int = MAX_ACTIONS) -> FollowerResult:
        """Walk from ``start`` (a `Pose` or (position, heading)) to ``goal``, executing whole primitives.

        Stops after ``max_actions`` actions at most (then ``success`` is False and the last action is not stop).
        Resets `next_action`'s history.
        """
        position, heading = (start.position, start.heading) if isinstance(start, Pose) else start
        agent = Agent(self.pathfinder, position, heading, self.allow_sliding)
        self._set_goal(goal)
        self.reset()
        geodesic_start = float(self._to_goal(agent.position[None])[0])
        actions, poses = [], [agent.pose]
        collisions = 0
        walked = 0.0
        while len(actions) < max_actions and (not actions or actions[-1] != STOP):
            for action in self._plan(agent.position, agent.heading)[: max_actions - len(actions)]:
                before = agent.position
                collisions += agent.act(action, self._amount(action))
                walked += float(np.linalg.norm(agent.position - before))
                actions.append(action)
                poses.append(agent.pose)
        geodesic_end = float(self._to_goal(agent.position[None])[0])
        success = bool(actions and actions[-1] == STOP and geodesic_end < self.goal_radius)
        return FollowerResult(actions, poses, success, geodesic_start, geodesic_end, walked, collisions)
