"""Greedy geodesic follower: habitat-sim's primitive choice, reaching goals across procedural houses with short
paths that never leave navigable space, the unreachable and already-there cases, thrashing, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ego2map.errors import SceneError
from ego2map.scenes.procedural import generate_house
from ego2map.sim.agent import Agent
from ego2map.sim.follower import ShortestPathFollower, is_thrashing
from ego2map.sim.pathfinder import PathFinder
from rooms import room

SEEDS = (0, 1, 2, 3)
MIN_GEODESIC = 1.0  # shorter pairs make the length ratio meaningless; the start-at-goal case is tested apart


@pytest.fixture(scope="module")
def houses() -> dict[int, PathFinder]:
    return {seed: PathFinder.from_scene(generate_house(seed)) for seed in SEEDS}


@pytest.fixture(scope="module")
def empty_room() -> PathFinder:
    return PathFinder.from_scene(room(6.0, 4.0))


def sample_pairs(pf: PathFinder, rng: np.random.Generator, count: int):
    """``count`` (start, heading, goal) on the largest island, at least MIN_GEODESIC apart."""
    island = pf.largest_island()
    pairs = []
    while len(pairs) < count:
        a, b = pf.sample_navigable_point(rng, island), pf.sample_navigable_point(rng, island)
        if pf.geodesic_distance(a, b) >= MIN_GEODESIC:
            pairs.append((a, float(rng.uniform(-math.pi, math.pi)), b))
    return pairs


@pytest.mark.parametrize(("step", "turn_deg", "sliding", "per_house"), [
    (0.25, 15.0, False, 50),  # R2R-CE: 200 episodes
    (0.10, 5.0, False, 10),  # the paper's data generation
    (0.25, 15.0, True, 10),  # R2R-CE with sliding
])
def test_follower_reaches_goals_on_short_paths(houses, step, turn_deg, sliding, per_house):
    turn = math.radians(turn_deg)
    reached, ratios = 0, []
    for seed, pf in houses.items():
        follower = ShortestPathFollower(pf, step=step, turn_angle=turn, allow_sliding=sliding)
        for start, heading, goal in sample_pairs(pf, np.random.default_rng(seed), per_house):
            result = follower.find_path((start, heading), goal)
            positions = np.array([p.position for p in result.poses])
            assert len(result.poses) == len(result.actions) + 1
            assert pf.are_navigable(positions).all()
            headings = np.array([p.heading for p in result.poses])
            for k, action in enumerate(result.actions):  # every action did what it says, and no more
                moved = np.linalg.norm(positions[k + 1] - positions[k])
                turned = math.remainder(headings[k + 1] - headings[k], 2 * math.pi)
                expected = {"turn_left": turn, "turn_right": -turn}.get(action, 0.0)
                assert turned == pytest.approx(expected, abs=1e-9)
                assert moved <= step + 1e-9 and (action == "move_forward" or moved == 0.0)
            assert result.geodesic_start == pytest.approx(pf.geodesic_distance(start, goal))
            assert result.geodesic_end == pytest.approx(pf.geodesic_distance(positions[-1], goal))
            reached += result.success and result.actions[-1] == "stop" and result.geodesic_end < 0.5
            ratios.append(result.path_length / result.geodesic_start)
    episodes = len(houses) * per_house
    assert reached >= 0.99 * episodes
    assert np.median(ratios) <= 1.15


def test_first_primitive_turns_toward_the_goal(empty_room):
    """Goal 90° to one side: six 15° turns that way, then forward (Habitat's reward: 1 − 0.0125·6 is the best)."""
    follower = ShortestPathFollower(empty_room, step=0.25, turn_angle=math.radians(15))
    start, goal = (1.5, 0.0, 2.0), (4.5, 0.0, 2.0)  # goal along +x
    right = follower.find_path((start, 0.0), goal)  # looking along −z: +x is on the right
    assert right.actions[:7] == ["turn_right"] * 6 + ["move_forward"]
    left = follower.find_path((start, math.pi), goal)  # looking along +z: +x is on the left
    assert left.actions[:7] == ["turn_left"] * 6 + ["move_forward"]
    ahead = follower.find_path((start, -math.pi / 2), goal)
    assert set(ahead.actions[:-1]) == {"move_forward"} and ahead.actions[-1] == "stop" and ahead.success
    # 3 m straight: forward until within the goal radius (0.75 · step by default), then stop.
    assert len(ahead.actions) - 1 == math.ceil((3.0 - 0.75 * 0.25) / 0.25)
    assert ahead.path_length == pytest.approx(0.25 * (len(ahead.actions) - 1))


def test_batched_geodesics_match_single_queries(houses):
    pf = houses[0]
    rng = np.random.default_rng(5)
    goal = pf.sample_navigable_point(rng, pf.largest_island())
    points = np.array([*(pf.sample_navigable_point(rng) for _ in range(300)), goal])
    expected = np.array([pf.geodesic_distance(p, goal) for p in points])
    # The same numbers, inf on other islands included.
    assert np.array_equal(pf.geodesic_distances(points, goal), expected)
    assert np.isinf(expected).any() and (expected == 0).any()


def test_unreachable_goal_raises_a_clear_error():
    pf = PathFinder.from_scene(room(6.0, 4.0, door=(1.0, 2.0), closed=True))
    follower = ShortestPathFollower(pf)
    with pytest.raises(SceneError, match=r"unreachable from \[1\.0, 0\.0, 3\.0\]"):
        follower.find_path(((1.0, 0.0, 3.0), 0.0), (5.0, 0.0, 3.0))
    with pytest.raises(SceneError, match=r"goal .* is unreachable"):
        follower.next_action(Agent(pf, (1.0, 0.0, 3.0)), (5.0, 0.0, 3.0))


def test_start_within_the_goal_radius_just_stops(empty_room):
    follower = ShortestPathFollower(empty_room, goal_radius=0.5)
    result = follower.find_path(((3.0, 0.0, 2.0), 1.0), (3.3, 0.0, 2.2))
    assert result.actions == ["stop"] and result.success
    assert result.poses[0] == result.poses[1] and result.path_length == 0.0


def test_max_actions_cuts_the_episode(empty_room):
    result = ShortestPathFollower(empty_room).find_path(((1.0, 0.0, 1.0), 0.0), (5.0, 0.0, 3.0), max_actions=3)
    assert len(result.actions) == 3 and "stop" not in result.actions and not result.success


def test_next_action_walks_to_the_goal(houses):
    pf = houses[1]
    follower = ShortestPathFollower(pf, step=0.25, turn_angle=math.radians(15))
    amounts = {"move_forward": follower.step, "turn_left": follower.turn_angle, "turn_right": follower.turn_angle}
    for start, heading, goal in sample_pairs(pf, np.random.default_rng(11), 10):
        agent = Agent(pf, start, heading)
        for _ in range(500):
            action = follower.next_action(agent, goal)
            if action == "stop":
                break
            agent.act(action, amounts[action])
        assert action == "stop" and pf.geodesic_distance(agent.position, goal) < follower.goal_radius


def test_is_thrashing():
    lr = ["turn_left", "turn_right"] * 8
    assert is_thrashing(lr, 16) and is_thrashing(["move_forward", *lr], 16)
    assert not is_thrashing(lr[:-1], 16)  # too short
    assert not is_thrashing([*lr[:-1], "move_forward"], 16)
    assert not is_thrashing(["turn_left", "turn_left", *lr[2:]], 16)


@pytest.mark.parametrize("fix", [True, False])
def test_thrashing_commits_to_the_whole_primitive(empty_room, fix):
    follower = ShortestPathFollower(empty_room, fix_thrashing=fix)
    agent = Agent(empty_room, (1.5, 0.0, 2.0), math.pi)
    goal = (4.5, 0.0, 2.0)
    assert follower.next_action(agent, goal) == "turn_left"
    follower.history[:] = ["turn_left", "turn_right"] * 8  # as if it had been dithering
    # The agent does not move: only a committed primitive makes the answers change.
    answers = [follower.next_action(agent, goal) for _ in range(7)]
    if fix:
        assert answers == ["turn_left"] * 6 + ["move_forward"]
    else:
        assert answers == ["turn_left"] * 7


def test_same_inputs_same_actions():
    runs = []
    for _ in range(2):
        pf = PathFinder.from_scene(generate_house(2))
        follower = ShortestPathFollower(pf, step=0.10, turn_angle=math.radians(5), allow_sliding=True)
        runs.append([follower.find_path((s, h), g) for s, h, g in sample_pairs(pf, np.random.default_rng(3), 5)])
    for a, b in zip(*runs):
        assert a.actions == b.actions and a.poses == b.poses and a.path_length == b.path_length
