"""Navigation speed on procedural houses: grid building, fast-marching fields, geodesic queries, agent steps and
the greedy follower. Prints one JSON object.

Per house (``--seeds``): the navigable-grid build time; the time of one distance field (FMM) for a goal not
yet cached; geodesic point-to-goal queries per second through ``PathFinder.geodesic_distance`` with the
goal's field cached, the same read out in batches by ``geodesic_distances``, and queries whose goal changes every
time (each one a new field); ``Agent.move_forward`` calls per second; and, per follower setting, the actions
per second of `ShortestPathFollower.find_path` over ``--episodes`` random pairs (fields for the goals are
computed before timing, so this is the follower's own cost).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time

import numpy as np

from ego2map.scenes.procedural import generate_house
from ego2map.sim.agent import Agent
from ego2map.sim.follower import ShortestPathFollower
from ego2map.sim.navgrid import build_navgrid
from ego2map.sim.pathfinder import FIELD_CACHE, PathFinder

FOLLOWERS = {"r2r_ce_15deg_0.25m": (0.25, 15.0, False), "r2r_ce_sliding": (0.25, 15.0, True),
             "paper_5deg_0.10m": (0.10, 5.0, False)}


def timed(fn, *args):
    start = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - start


def house_numbers(seed: int, episodes: int, queries: int) -> dict:
    scene = generate_house(seed)
    grid, build_s = timed(build_navgrid, scene)
    pf = PathFinder(grid)
    rng = np.random.default_rng(seed)
    island = pf.largest_island()
    points = np.array([pf.sample_navigable_point(rng, island) for _ in range(queries)])

    # Fresh goals (never queried before) for the uncached numbers, so that every one is marched anew.
    fresh = min(queries, FIELD_CACHE)
    goals = np.array([pf.sample_navigable_point(rng, island) for _ in range(2 * fresh)])
    _, fields_s = timed(lambda: [pf.distance_field(g) for g in goals[:fresh]])
    _, uncached_s = timed(lambda: [pf.geodesic_distance(p, g) for p, g in zip(points, goals[fresh:])])

    goal = goals[0]
    pf.distance_field(goal)
    _, cached_s = timed(lambda: [pf.geodesic_distance(p, goal) for p in points])
    _, batch_s = timed(pf.geodesic_distances, points, goal)

    headings = rng.uniform(-math.pi, math.pi, queries)
    agents = [Agent(pf, p, h) for p, h in zip(points, headings)]
    _, steps_s = timed(lambda: [a.move_forward(0.25) for a in agents])

    episodes_at = [(points[k], float(headings[k]), goals[k % fresh]) for k in range(episodes)]
    followers = {}
    for name, (step, turn_deg, sliding) in FOLLOWERS.items():
        follower = ShortestPathFollower(pf, step=step, turn_angle=math.radians(turn_deg), allow_sliding=sliding)
        for _, _, g in episodes_at:
            pf.distance_field(g)
        results, seconds = timed(lambda f=follower: [f.find_path((s, h), g) for s, h, g in episodes_at])
        actions = sum(len(r.actions) for r in results)
        followers[name] = {
            "episodes": len(results), "actions": actions, "actions_per_s": round(actions / seconds, 1),
            "episodes_per_s": round(len(results) / seconds, 2),
            "success_rate": round(sum(r.success for r in results) / len(results), 4),
            "median_length_over_geodesic": round(float(np.median(
                [r.path_length / r.geodesic_start for r in results if r.geodesic_start > 1.0])), 4),
        }
    return {
        "seed": seed, "grid_shape": list(grid.shape), "navigable_m2": round(pf.navigable_area(), 2),
        "grid_build_s": round(build_s, 3),
        "fmm_field_ms": round(1000 * fields_s / fresh, 2),
        "geodesic_cached_per_s": round(len(points) / cached_s, 1),
        "geodesic_cached_batched_per_s": round(len(points) / batch_s, 1),
        "geodesic_uncached_per_s": round(fresh / uncached_s, 1),
        "move_forward_per_s": round(len(agents) / steps_s, 1),
        "follower": followers,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=30, help="follower episodes per house and setting")
    parser.add_argument("--queries", type=int, default=2000, help="geodesic queries and agent steps per house")
    args = parser.parse_args()
    houses = [house_numbers(seed, args.episodes, args.queries) for seed in args.seeds]
    summary = {key: round(float(np.mean([h[key] for h in houses])), 3) for key in (
        "grid_build_s", "fmm_field_ms", "geodesic_cached_per_s", "geodesic_cached_batched_per_s",
        "geodesic_uncached_per_s", "move_forward_per_s")}
    summary["follower_actions_per_s"] = {
        name: round(sum(h["follower"][name]["actions"] for h in houses)
                    / sum(h["follower"][name]["actions"] / h["follower"][name]["actions_per_s"] for h in houses), 1)
        for name in FOLLOWERS}
    machine = {"cpu": platform.processor() or platform.machine(), "python": platform.python_version()}
    print(json.dumps({"machine": machine, "mean": summary, "houses": houses}, indent=2))


if __name__ == "__main__":
    main()
