"""Navigation metrics on hand-made trajectories: a perfect walk, stopping short, d0 = 0, running out of steps,
exact DTW against the textbook recursion, nDTW's VLN-CE normalisation, and seeded bootstrap summaries."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ego2map.nav.metrics import dedupe, dtw, episode_metrics, summarize

# An L-shaped reference: 2 m along -z, then 1 m along +x, in 0.25 m steps.
REFERENCE = [(0.0, 0.0, -0.25 * k) for k in range(9)] + [(0.25 * k, 0.0, -2.0) for k in range(1, 5)]
GOAL = np.array(REFERENCE[-1])
D0 = 3.0


def straight_distances(positions) -> list[float]:
    """Distance to the goal along the L (what a geodesic would give in an open room with a corner)."""
    out = []
    for x, _, z in positions:
        out.append(abs(x - GOAL[0]) + abs(z - GOAL[2]))
    return out


def run(positions, stopped=True, collided=0, forward=None, success=3.0, d0=D0, reference=REFERENCE):
    forward = len(dedupe(positions)) - 1 if forward is None else forward
    return episode_metrics(positions, stopped, reference, straight_distances(positions), d0, success, collided,
                           forward)


def naive_dtw(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = np.full((len(a) + 1, len(b) + 1), np.inf)
    d[0, 0] = 0.0
    for i in range(1, len(a) + 1):
        for j in range(1, len(b) + 1):
            d[i, j] = np.linalg.norm(a[i - 1] - b[j - 1]) + min(d[i - 1, j - 1], d[i - 1, j], d[i, j - 1])
    return float(d[-1, -1])


def test_perfect_path_scores_one():
    # Turns on the spot repeat positions: they neither lengthen the walk nor weigh on DTW.
    walk = REFERENCE[:9] + [REFERENCE[8]] * 6 + REFERENCE[9:] + [REFERENCE[-1]]
    m = run(walk, success=1.0)
    assert m["SR"] == 1.0 and m["OSR"] == 1.0
    assert m["SPL"] == pytest.approx(1.0)
    assert m["nDTW"] == pytest.approx(1.0) and m["SDTW"] == pytest.approx(1.0)
    assert m["TL"] == pytest.approx(3.0) and m["NE"] == 0.0
    assert m["collisions"] == 0.0 and m["steps"] == len(walk) - 1


def test_stopping_short_fails_and_is_measured():
    walk = REFERENCE[:5]  # 1 m of the 3 m
    m = run(walk, success=1.0)
    assert m["NE"] == pytest.approx(2.0)
    assert m["SR"] == 0.0 and m["OSR"] == 0.0 and m["SPL"] == 0.0 and m["SDTW"] == 0.0
    assert m["TL"] == pytest.approx(1.0)
    assert 0.0 < m["nDTW"] < 1.0
    # Within R2R's 3 m the same stop succeeds, with SPL = d0 / max(d0, TL) = 1 (the walk was shorter than d0).
    r2r = run(walk, success=3.0)
    assert r2r["SR"] == 1.0 and r2r["SPL"] == 1.0 and r2r["SDTW"] == pytest.approx(r2r["nDTW"])


def test_detour_lowers_spl():
    detour = [(-0.25 * k, 0.0, 0.0) for k in range(5)] + [(-0.25 * k, 0.0, 0.0) for k in range(4, -1, -1)]
    walk = detour + REFERENCE[1:]
    m = run(walk, success=1.0)
    assert m["SR"] == 1.0
    assert m["TL"] == pytest.approx(5.0)
    assert m["SPL"] == pytest.approx(3.0 / 5.0)


def test_d0_zero():
    start = [REFERENCE[-1]]
    stayed = episode_metrics(start * 2, True, start, [0.0, 0.0], 0.0, 1.0, 0, 0)
    assert stayed["SR"] == 1.0 and stayed["SPL"] == 1.0 and stayed["nDTW"] == 1.0 and stayed["TL"] == 0.0
    assert stayed["collisions"] == 0.0  # no forward steps: rate 0, not NaN
    wandered = episode_metrics([(0, 0, 0), (0, 0, -0.25), (0, 0, 0)], True, [(0, 0, 0)], [0.0, 0.25, 0.0], 0.0,
                               1.0, 0, 2)
    assert wandered["SR"] == 1.0 and wandered["SPL"] == 0.0  # d0 / max(d0, TL) = 0 / 0.5
    assert all(math.isfinite(v) for v in wandered.values())


def test_never_stopping_is_no_success_even_at_the_goal():
    walk = REFERENCE + [REFERENCE[-1]] * 10  # reached the goal, then turned until the step limit
    m = run(walk, stopped=False, success=1.0)
    assert m["NE"] == 0.0 and m["OSR"] == 1.0
    assert m["SR"] == 0.0 and m["SPL"] == 0.0 and m["SDTW"] == 0.0
    assert m["nDTW"] == pytest.approx(1.0)


def test_collision_rate_counts_forward_steps():
    m = run(REFERENCE, collided=3, forward=12)
    assert m["collisions"] == pytest.approx(0.25)


def test_dtw_is_exact():
    rng = np.random.default_rng(0)
    for n, k in ((1, 1), (1, 5), (7, 3), (20, 31)):
        a, b = rng.normal(size=(n, 3)), rng.normal(size=(k, 3))
        assert dtw(a, b) == pytest.approx(naive_dtw(a, b), rel=1e-12)
    assert dtw(REFERENCE, REFERENCE) == 0.0


def test_ndtw_uses_vln_ce_normalisation():
    reference = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)]
    shifted = [(0.0, 0.0, 0.3), (1.0, 0.0, 0.3)]
    m = episode_metrics(shifted, True, reference, [1.0, 0.0], 1.0, 3.0, 0, 1)
    assert m["nDTW"] == pytest.approx(math.exp(-0.6 / (2 * 3.0)))


def test_summarize_means_and_seeded_intervals():
    rng = np.random.default_rng(1)
    rows = [{"SR": float(rng.random() < 0.6), "SPL": float(rng.random()), "NE": float(rng.random() * 5)}
            for _ in range(200)]
    s = summarize(rows, n_boot=500, seed=3)
    assert set(s) == {"SR", "SPL", "NE"}
    for key, v in s.items():
        assert v["mean"] == pytest.approx(np.mean([r[key] for r in rows]))
        assert v["lo"] < v["mean"] < v["hi"]
    assert s == summarize(rows, n_boot=500, seed=3)
    assert s != summarize(rows, n_boot=500, seed=4)
    # A 95 % interval of a mean of 200 Bernoulli(0.6) draws is about ±0.07 wide.
    assert 0.08 < s["SR"]["hi"] - s["SR"]["lo"] < 0.2
    constant = summarize([{"SR": 1.0}] * 5)
    assert constant["SR"] == {"mean": 1.0, "lo": 1.0, "hi": 1.0}
    with pytest.raises(ValueError, match="zero episodes"):
        summarize([])
