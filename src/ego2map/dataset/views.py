"""Views at a viewpoint (paper Appendix A.2): headings, angular offsets and explorable distances."""

from __future__ import annotations

import numpy as np

from ego2map.sim.agent import Agent, wrap_angle
from ego2map.sim.pathfinder import PathFinder


def angular_offset(theta0: float, theta1: float) -> float:
    """``wrap(θ1 − θ0)`` into [−π, π): positive when view 1 is reached from view 0 by turning left."""
    return wrap_angle(theta1 - theta0)


def explorable_distance(pathfinder: PathFinder, position: np.ndarray, heading: float, step: float = 0.10,
                        max_distance: float = 5.0, min_distance: float = 0.5) -> float:
    """How far the agent walks straight ahead in steps of ``step`` before one collides (up to
    ``max_distance``), clamped to [``min_distance``, ``max_distance``]."""
    agent = Agent(pathfinder, position, heading)
    commanded = 0.0
    while commanded < max_distance - 1e-9:
        agent.move_forward(min(step, max_distance - commanded))
        commanded += step
        if agent.previous_step_collided:
            walked = float(np.linalg.norm(agent.position[[0, 2]] - np.asarray(position, np.float64)[[0, 2]]))
            return float(np.clip(walked, min_distance, max_distance))
    return max_distance
