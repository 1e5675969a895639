"""Navigation episodes and environment: the shortest-path follower solves generated ObjectNav and R2R episodes
through the env (its oracle, and habitat's follower driven from outside), ObjectNav distances are distances to
the object, instructions name only what the reference path passes, generation is deterministic, JSONL round
trips, and the env's episode contract (step limit, stepping after the end, the oracle's idempotence)."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from ego2map.errors import Ego2MapError
from ego2map.nav import NavEnv, NavTaskConfig, generate_episodes, load_episodes, save_episodes, summarize
from ego2map.nav.env import ACTIONS, VIEW_RADIUS, footprint_distance, region_at
from ego2map.nav.episodes import MIN_BEYOND_SUCCESS, R2R_MAX_DISTANCE
from ego2map.nav.instructions import LANDMARK_DISTANCE, LANDMARK_NAMES, describe_path, room_name
from ego2map.scenes.categories import MPCAT40
from ego2map.scenes.specs import parse_scenes
from ego2map.sim.follower import ShortestPathFollower

SCENES = "procedural:1000-1002"
PER_SCENE = 10


@pytest.fixture(scope="module")
def envs() -> dict[str, NavEnv]:
    config = NavTaskConfig()
    return {f"procedural:{ref.arg}": NavEnv(ref.load(), config, render=False) for ref in parse_scenes(SCENES)}


@pytest.fixture(scope="module")
def episodes(tmp_path_factory) -> dict[str, list]:
    """Both tasks' episodes, through a JSONL file, as a benchmark would read them."""
    out = {}
    for task in ("objectnav", "r2r"):
        path = tmp_path_factory.mktemp("episodes") / f"{task}.jsonl"
        save_episodes(path, generate_episodes(SCENES, task, PER_SCENE, seed=7))
        out[task] = load_episodes(path)
    return out


def oracle_rollout(env: NavEnv, episode) -> dict[str, float]:
    env.reset(episode)
    while not env.done:
        env.step(env.oracle_action())
    return env.metrics()


@pytest.mark.parametrize("task", ["objectnav", "r2r"])
def test_follower_as_agent_solves_generated_episodes(envs, episodes, task):
    eps = episodes[task]
    assert len(eps) == 3 * PER_SCENE
    rows = [oracle_rollout(envs[ep.scene], ep) for ep in eps]
    s = summarize(rows)
    assert s["SR"]["mean"] >= 0.99 and s["SPL"]["mean"] >= 0.9
    assert s["nDTW"]["mean"] >= 0.99  # the reference is the follower's own walk
    assert s["OSR"]["mean"] >= s["SR"]["mean"] and s["steps"]["hi"] < 500
    for ep, row in zip(eps, rows):
        assert row["NE"] < ep.success_distance <= ep.geodesic_distance - MIN_BEYOND_SUCCESS


@pytest.mark.parametrize("task", ["objectnav", "r2r"])
def test_habitat_follower_driven_from_outside_succeeds(envs, episodes, task):
    """Not the env's oracle: habitat's follower walks to the episode's nearest goal point, the env only scores."""
    rows = []
    for ep in episodes[task]:
        env = envs[ep.scene]
        env.reset(ep)
        pf = env.pathfinder
        goal = min(ep.goals, key=lambda g: pf.geodesic_distance(ep.start_position, g))
        follower = ShortestPathFollower(pf, allow_sliding=True)
        while not env.done:
            env.step(ACTIONS.index(follower.next_action(env.agent, goal)))
        rows.append(env.metrics())
    s = summarize(rows)
    assert s["SR"]["mean"] >= 0.99
    # ObjectNav: the nearest view point by geodesic is up to VIEW_RADIUS off the best way to the object.
    assert s["SPL"]["mean"] >= (0.8 if task == "objectnav" else 0.9)


def test_objectnav_distance_is_the_distance_to_the_object(envs, episodes):
    rng = np.random.default_rng(0)
    for ep in episodes["objectnav"][::3]:
        env = envs[ep.scene]
        goal = env.object_goal(ep.object_category)
        assert ep.object_name == MPCAT40[ep.object_category]
        assert all(env.scene.instances[i].category == ep.object_category for i in goal.instances)
        assert ep.geodesic_distance == pytest.approx(float(goal.distance(np.array([ep.start_position]))[0]))
        assert ep.geodesic_distance >= ep.success_distance + MIN_BEYOND_SUCCESS
        views = np.array(ep.goals)
        assert env.pathfinder.are_navigable(views).all()
        rects = [env.footprints[i] for i in goal.instances]
        offset = np.min([footprint_distance(views[:, [0, 2]], r) for r in rects], axis=0)
        assert (offset <= VIEW_RADIUS + 1e-9).all()
        assert np.allclose(goal.distance(views), offset, atol=1e-6)  # within reach: the straight distance
        pf = env.pathfinder
        for _ in range(5):
            p = pf.sample_navigable_point(rng, pf.largest_island())
            d = float(goal.distance(p[None])[0])
            straight = min(float(footprint_distance(p[None, [0, 2]], r)[0]) for r in rects)
            via_listed = min(pf.geodesic_distance(p, v) + o for v, o in zip(views, offset))
            assert straight - 0.05 <= d <= via_listed + 0.1


def path_rooms_and_objects(env: NavEnv, path) -> tuple[set[int], set[int]]:
    xz = np.asarray(path)[:, [0, 2]]
    rooms = set(region_at(env.scene, xz).tolist()) - {-1}
    objects = {i for i, inst in env.scene.instances.items()
               if inst.category in LANDMARK_NAMES and i in env.footprints
               and footprint_distance(xz, env.footprints[i]).min() <= LANDMARK_DISTANCE}
    return rooms, objects


def words_in(text: str, phrases) -> set[str]:
    return {p for p in phrases if re.search(rf"\b{re.escape(p)}\b", text.lower())}


def test_instructions_name_only_rooms_and_objects_on_the_path(envs, episodes):
    room_words = {"living room", "kitchen", "dining room", "bathroom", "bedroom", "office", "corridor"}
    object_words = set(LANDMARK_NAMES.values())
    rng = np.random.default_rng(0)
    named_objects = named_rooms = 0
    for ep in episodes["r2r"]:
        env = envs[ep.scene]
        rooms, objects = path_rooms_and_objects(env, ep.reference_path)
        room_words_here = room_words | {room_name(r.kind) for r in env.scene.regions}
        assert ep.instruction and ep.instruction.endswith(".")
        # The stored text: every room and object word it holds is one the path passes.
        assert words_in(ep.instruction, room_words_here) <= {room_name(env.scene.regions[r].kind) for r in rooms}
        assert words_in(ep.instruction, object_words) <= {LANDMARK_NAMES[env.scene.instances[i].category]
                                                          for i in objects}
        # What describe_path says it mentioned is on the path and is in the text.
        said = describe_path(env.scene, ep.reference_path, ep.start_heading, rng, env.footprints)
        assert set(said.rooms) <= rooms and set(said.instances) <= objects
        for r in said.rooms:
            assert room_name(env.scene.regions[r].kind) in said.text.lower()
        for i in said.instances:
            assert LANDMARK_NAMES[env.scene.instances[i].category] in said.text.lower()
        assert re.search(r"\b(stop|wait)\b", said.text.lower())
        named_objects += len(said.instances)
        named_rooms += len(said.rooms)
    assert named_objects >= len(episodes["r2r"]) and named_rooms >= len(episodes["r2r"])  # not vacuous


def test_r2r_episodes_span_rooms(envs, episodes):
    for ep in episodes["r2r"]:
        assert ep.success_distance + MIN_BEYOND_SUCCESS <= ep.geodesic_distance <= R2R_MAX_DISTANCE
        rooms, _ = path_rooms_and_objects(envs[ep.scene], ep.reference_path)
        assert len(rooms) >= 2
        assert len(ep.goals) == 1
        assert np.linalg.norm(np.subtract(ep.reference_path[-1], ep.goals[0])) <= 0.25 + 1e-3


def test_generation_is_deterministic_and_round_trips(tmp_path, episodes):
    for task in ("objectnav", "r2r"):
        a = generate_episodes("procedural:1000", task, 3, seed=11)
        b = generate_episodes(["procedural:1000"], task, 3, seed=11)
        save_episodes(tmp_path / "a.jsonl", a)
        save_episodes(tmp_path / "b.jsonl", b)
        assert (tmp_path / "a.jsonl").read_bytes() == (tmp_path / "b.jsonl").read_bytes()
        assert load_episodes(tmp_path / "a.jsonl") == a
        other = generate_episodes("procedural:1000", task, 3, seed=12)
        assert [e.start_position for e in other] != [e.start_position for e in a]
    # A scene's episodes do not depend on the other scenes listed.
    alone = generate_episodes("procedural:1001", "objectnav", PER_SCENE, seed=7)
    assert [e for e in episodes["objectnav"] if e.scene == "procedural:1001"] == alone
    assert alone[3].episode_id == "objectnav-procedural-1001-0003"


def test_malformed_episode_files_name_the_line(tmp_path, episodes):
    good = tmp_path / "good.jsonl"
    save_episodes(good, episodes["r2r"][:2])
    lines = good.read_text().splitlines()
    record = json.loads(lines[0])
    cases = {"not json": "{nope", "not an object": "[1, 2]",
             "a field missing": json.dumps({k: v for k, v in record.items() if k != "task"}),
             "a bad value": json.dumps({**record, "start_heading": "north"}),
             "a bad point": json.dumps({**record, "goals": [[1.0, 2.0]]}),
             "an unknown field": json.dumps({**record, "colour": "red"}),
             "an unknown task": json.dumps({**record, "task": "fly"})}
    for why, bad in cases.items():
        path = tmp_path / "bad.jsonl"
        path.write_text(lines[0] + "\n\n" + bad + "\n")
        with pytest.raises(Ego2MapError, match=r"bad\.jsonl, line 3: ") as info:
            load_episodes(path)
        assert "\n" not in str(info.value), why
    with pytest.raises(Ego2MapError, match="cannot read episodes file"):
        load_episodes(tmp_path / "missing.jsonl")
    (tmp_path / "image.png").write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00")
    with pytest.raises(Ego2MapError, match="not a JSONL episodes file"):
        load_episodes(tmp_path / "image.png")


def test_env_episode_contract(envs, episodes):
    ep = episodes["r2r"][0]
    env = envs[ep.scene]
    obs = env.reset(ep)
    assert obs.rgb is None and obs.depth is None and not env.done
    assert env.distance_to_goal() == pytest.approx(ep.geodesic_distance)
    first = env.oracle_action()
    assert env.oracle_action() == first and env.steps == 0  # asking twice does not advance the follower
    with pytest.raises(ValueError, match="action must be"):
        env.step(4)
    with pytest.raises(RuntimeError, match="over"):
        env.metrics()
    env.step(0)
    assert env.done and env.metrics()["SR"] == 0.0 and env.metrics()["steps"] == 1
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step(1)
    with pytest.raises(RuntimeError, match="episode is over"):
        env.oracle_action()
    # Running out of steps ends the episode without success, however close the agent came.
    short = NavEnv(env.scene, NavTaskConfig(max_steps=5), render=False, pathfinder=env.pathfinder)
    short.reset(ep)
    for _ in range(5):
        short.step(short.oracle_action())
    m = short.metrics()
    assert short.done and m["SR"] == 0.0 and m["steps"] == 5
    assert m["TL"] <= 5 * 0.25 + 1e-9
    # Turns leave the position; a forward step moves at most 0.25 m.
    env.reset(ep)
    start = env.agent.position.copy()
    env.step(ACTIONS.index("turn_left"))
    assert np.array_equal(env.agent.position, start)
    assert env.agent.heading == pytest.approx(math.remainder(ep.start_heading + math.radians(15), 2 * math.pi))
    env.step(1)
    assert np.linalg.norm(env.agent.position - start) <= 0.25 + 1e-9


def test_env_renders_observations(envs, episodes):
    ep = episodes["objectnav"][0]
    with NavEnv(envs[ep.scene].scene, render=True, pathfinder=envs[ep.scene].pathfinder) as env:
        obs = env.reset(ep)
        assert obs.rgb.shape == (64, 64, 3) and obs.rgb.dtype == np.uint8
        assert obs.depth.shape == (64, 64) and obs.depth.dtype == np.float32
        assert obs.depth.min() >= 0.5 and obs.depth.max() <= 5.0
        after = env.step(ACTIONS.index("turn_left"))
        assert not np.array_equal(after.rgb, obs.rgb)
        assert env.step(0) is after  # stop: the view is unchanged
