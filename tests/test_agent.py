"""Agent motion: the heading convention, exact turns, stopping at the radius from obstacles, Habitat's collision
flag, sliding along straight and round obstacles, and never ending outside navigable space."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ego2map.errors import SceneError
from ego2map.scenes.mesh_builder import MeshBuilder
from ego2map.sim.agent import ACTIONS, Agent, forward_motion, wrap_angle
from ego2map.sim.pathfinder import PathFinder
from rooms import room

R = 0.10
STEP = 0.25
BOX_LO, BOX_HI = (3.0, 0.0, 3.0), (5.0, 1.0, 4.0)


def floor_with(boxes=(), pillars=()) -> PathFinder:
    """An 8 m × 8 m floor (top at y = 0, over [0, 8]²) carrying boxes (lo, hi) and pillars (x, z, radius)."""
    b = MeshBuilder()
    m = b.material("grey", (0.8, 0.8, 0.8))
    b.box((0, -0.05, 0), (8, 0, 8), b.instance("floor", 2), m)
    for lo, hi in boxes:
        b.box(lo, hi, b.instance("box", 7), m)
    for x, z, radius in pillars:
        b.cylinder((x, z), 0.0, 2.0, radius, b.instance("pillar", 24), m, segments=48)
    return PathFinder.from_scene(b.build([]))


@pytest.fixture(scope="module")
def box_floor() -> PathFinder:
    return floor_with(boxes=[(BOX_LO, BOX_HI)])


def heading_towards(direction_xz) -> float:
    """The heading whose forward vector (−sin h, −cos h) points along ``direction_xz``."""
    dx, dz = direction_xz
    return math.atan2(-dx, -dz)


def test_wrap_angle_is_half_open():
    assert wrap_angle(math.pi) == -math.pi and wrap_angle(-math.pi) == -math.pi
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert -math.pi <= wrap_angle(-1e-17) < math.pi
    for a in np.linspace(-20, 20, 101):
        w = wrap_angle(float(a))
        assert -math.pi <= w < math.pi and math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
        assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


def test_heading_convention_and_exact_turns(box_floor):
    agent = Agent(box_floor, (1.5, 0.0, 1.5), 0.0)
    agent.move_forward(STEP)  # heading 0 looks along −z
    assert np.allclose(agent.position, (1.5, 0.0, 1.5 - STEP), atol=1e-12)
    agent.turn_left(math.pi / 2)  # counter-clockwise seen from above: now looking along −x
    assert agent.heading == pytest.approx(math.pi / 2) and not agent.previous_step_collided
    agent.move_forward(STEP)
    assert np.allclose(agent.position, (1.5 - STEP, 0.0, 1.5 - STEP), atol=1e-12)
    start = agent.position.copy()
    for _ in range(24):
        agent.turn_right(math.radians(15))
    assert agent.heading == pytest.approx(math.pi / 2, abs=1e-12)
    assert np.array_equal(agent.position, start)
    assert agent.pose.position == tuple(start) and agent.pose.heading == agent.heading


@pytest.mark.parametrize(("start", "direction", "face"), [
    ((4.0, 0.0, 1.77), (0.0, 1.0), ("z", BOX_LO[2] - R)),  # towards the box's −z face
    ((4.3, 0.0, 5.03), (0.0, -1.0), ("z", BOX_HI[2] + R)),
    ((1.61, 0.0, 3.5), (1.0, 0.0), ("x", BOX_LO[0] - R)),
    ((6.2, 0.0, 3.3), (-1.0, 0.0), ("x", BOX_HI[0] + R)),
])
def test_walking_into_an_obstacle_stops_at_the_radius_and_collides(box_floor, start, direction, face):
    agent = Agent(box_floor, start, heading_towards(direction))
    axis, stop_at = face
    k = 0 if axis == "x" else 2
    flags = []
    for _ in range(12):
        before = agent.position.copy()
        flags.append(agent.move_forward(STEP))
        moved = np.linalg.norm(agent.position - before)
        # Habitat's rule: the flag is exactly "moved less than commanded".
        assert flags[-1] == (moved + 1e-5 < STEP)
        assert box_floor.is_navigable(agent.position) and agent.position[1] == 0.0
    assert agent.position[k] == pytest.approx(stop_at, abs=0.01)
    full_steps = int(abs(stop_at - start[k]) // STEP)
    assert flags == [False] * full_steps + [True] * (12 - full_steps)
    assert agent.previous_step_collided
    agent.turn_left(0.3)
    assert not agent.previous_step_collided  # turns never collide
    agent.move_forward(STEP)
    agent.stop()
    assert not agent.previous_step_collided


@pytest.mark.parametrize("start, direction, axis, stop_at", [
    ((3.0, 0.0, 1.93), (0.0, -1.0), 2, R), ((3.0, 0.0, 2.07), (0.0, 1.0), 2, 4.0 - R),
    ((2.93, 0.0, 2.0), (-1.0, 0.0), 0, R), ((3.07, 0.0, 2.0), (1.0, 0.0), 0, 6.0 - R),
])
def test_walking_into_a_room_wall_stops_at_the_radius(start, direction, axis, stop_at):
    # The room's floor ends at the walls' inner faces, as the floors of scans do.
    pf = PathFinder.from_scene(room(6.0, 4.0))
    agent = Agent(pf, start, heading_towards(direction))
    collided = [agent.move_forward(STEP) for _ in range(12)]
    assert agent.position[axis] == pytest.approx(stop_at, abs=0.01)
    assert collided[-1] and not collided[0] and agent.previous_step_collided


def test_a_thin_panel_is_not_stepped_through():
    pf = floor_with(boxes=[((1.0, 0.0, 4.0), (7.0, 2.0, 4.01))])  # 1 cm thick: its blocked band is 21 cm wide
    # Starting 2 cm short of the band, a 25 cm step would end beyond it, on navigable floor.
    agent = Agent(pf, (4.0, 0.0, 4.0 - R - 0.02), math.pi)
    assert pf.is_navigable(agent.position + np.array([0.0, 0.0, STEP]))
    assert agent.move_forward(STEP)
    assert agent.position[2] == pytest.approx(4.0 - R, abs=0.01)


def test_open_space_never_collides(box_floor):
    rng = np.random.default_rng(0)
    agent = Agent(box_floor, (1.5, 0.0, 6.5), 0.0)
    for _ in range(300):
        # A random walk kept in an open square (1 m from the floor's edges, clear of the box).
        agent.turn_left(float(rng.uniform(-math.pi, math.pi)))
        ahead = agent.position[[0, 2]] + STEP * np.array([-math.sin(agent.heading), -math.cos(agent.heading)])
        if not (0.5 < ahead[0] < 2.5 and 5.5 < ahead[1] < 7.5):
            continue
        before = agent.position.copy()
        assert not agent.move_forward(STEP)
        assert np.linalg.norm(agent.position - before) == pytest.approx(STEP, abs=1e-12)


@pytest.mark.parametrize("action", ["turn_left", "turn_right", "stop"])
def test_turns_and_stop_clear_the_flag(box_floor, action):
    agent = Agent(box_floor, (4.0, 0.0, 2.8), math.pi)  # 10 cm short of the box's −z face, facing it
    assert agent.act("move_forward", STEP)
    position = agent.position.copy()
    assert not agent.act(action, 0.2)
    assert not agent.previous_step_collided and np.array_equal(agent.position, position)


def test_sliding_at_45_degrees_follows_the_face():
    pf = floor_with(boxes=[((0.5, 0.0, 4.0), (7.5, 1.0, 5.0))])
    heading = heading_towards((1.0, 1.0))  # 45° onto the box face z = 4
    ends = {}
    for sliding in (False, True):
        agent = Agent(pf, (1.5, 0.0, 3.0), heading, allow_sliding=sliding)
        flags = [agent.move_forward(STEP) for _ in range(12)]
        ends[sliding] = agent.position
        assert pf.is_navigable(agent.position)
        # 0.9 m to the stop line at 45°: five free steps, then every step collides (sliding or not).
        assert flags == [False] * 5 + [True] * 7
    assert ends[False] == pytest.approx((1.5 + 0.9, 0.0, 4.0 - R), abs=0.01)
    # Sliding keeps the along-wall component of every step: 12 · 0.25 · cos 45° along x, at the stop line.
    assert ends[True] == pytest.approx((1.5 + 12 * STEP * math.sqrt(0.5), 0.0, 4.0 - R), abs=0.01)


def test_sliding_into_a_corner_comes_to_rest():
    pf = floor_with(boxes=[((0.5, 0.0, 4.0), (7.5, 1.0, 5.0)), ((5.0, 0.0, 1.0), (6.0, 1.0, 4.0))])
    agent = Agent(pf, (3.0, 0.0, 2.5), heading_towards((1.0, 1.0)), allow_sliding=True)
    for _ in range(20):
        agent.move_forward(STEP)
        assert pf.is_navigable(agent.position)
    rest = agent.position.copy()
    assert agent.move_forward(STEP)
    assert np.linalg.norm(agent.position - rest) < 1e-3
    # Bilinear interpolation of the clearance rounds the corner of the navigable space off by about 2 cm.
    assert rest == pytest.approx((5.0 - R, 0.0, 4.0 - R), abs=0.03)


def test_sliding_round_a_pillar():
    pf = floor_with(pillars=[(4.0, 4.0, 0.3)])
    for sliding in (False, True):
        agent = Agent(pf, (4.1, 0.0, 6.0), 0.0, allow_sliding=sliding)  # 10 cm off the pillar's centre line
        for _ in range(16):
            agent.move_forward(STEP)
            assert pf.is_navigable(agent.position)
        if sliding:  # round the pillar and on along −z
            assert agent.position[2] < 4.0 - 0.5 and agent.position[0] > 4.0 + 0.3
        else:  # stopped on the pillar's inflated rim
            assert math.hypot(agent.position[0] - 4.0, agent.position[2] - 4.0) == pytest.approx(0.4, abs=0.015)


def test_forward_motion_batch_matches_single_steps(box_floor):
    rng = np.random.default_rng(1)
    for sliding in (False, True):
        for _ in range(10):
            p = box_floor.sample_navigable_point(rng)
            headings = rng.uniform(-math.pi, math.pi, 8)
            ends, collided = forward_motion(box_floor, p, headings, STEP, sliding)
            assert box_floor.are_navigable(ends).all()
            for h, end, flag in zip(headings, ends, collided):
                agent = Agent(box_floor, p, h, allow_sliding=sliding)
                assert agent.move_forward(STEP) == flag
                assert np.allclose(agent.position, end, atol=1e-9)


def test_bad_start_and_unknown_action(box_floor):
    with pytest.raises(SceneError, match="not navigable"):
        Agent(box_floor, (4.0, 0.0, 3.5), 0.0)  # inside the box
    agent = Agent(box_floor, (1.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="unknown action"):
        agent.act("jump", 1.0)
    assert set(ACTIONS) == {"move_forward", "turn_left", "turn_right", "stop"}
