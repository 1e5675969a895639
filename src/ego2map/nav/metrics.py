"""Navigation metrics with the Habitat / VLN-CE definitions, and bootstrap summaries over episodes.

Per episode (`episode_metrics`): TL, the length walked (sum of the Euclidean steps); NE, the final distance to
the goal; OSR, whether any visited position was within the success distance; SR, whether the agent called stop
within it; SPL = SR · d0 / max(d0, TL), taken as SR when d0 = TL = 0 (the shortest path is empty and was
walked); nDTW = exp(−DTW(P, R) / (|R| · dtw_scale)) with exact DTW over Euclidean point distances and |R| the
number of reference points, as VLN-CE (which scales by its 3.0 m success distance); SDTW = SR · nDTW; the
collision rate, the fraction of forward steps that collided. "Within" is strict (``<``), as Habitat's
``distance_to_target < success_distance``.

Trajectories and reference paths enter DTW with consecutive repeated positions dropped (VLN-CE records a
location only when it changed), so turning on the spot does not weigh on it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

DTW_SCALE = 3.0  # VLN-CE's nDTW normaliser: its success distance


def dedupe(points: Sequence) -> np.ndarray:
    """(N, 3) points with consecutive repeats removed (the first of each run kept)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    if len(p) < 2:
        return p
    keep = np.r_[True, np.any(p[1:] != p[:-1], axis=1)]
    return p[keep]


def dtw(a: Sequence, b: Sequence) -> float:
    """Exact dynamic-time-warping distance between point sequences (N, D) and (M, D), Euclidean costs.

    D[i, j] = c[i, j] + min(D[i−1, j−1], D[i−1, j], D[i, j−1]). Within a row the D[i, j−1] term is a running
    minimum of (x[k] − S[k]) plus the row's cost prefix sum S[j], which vectorises the row.
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if len(a) == 0 or len(b) == 0:
        return math.inf
    cost = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    prev = np.cumsum(cost[0])
    for i in range(1, len(a)):
        diag = np.r_[np.inf, prev[:-1]]
        x = cost[i] + np.minimum(prev, diag)
        s = np.cumsum(cost[i])
        prev = s + np.minimum.accumulate(x - s)
    return float(prev[-1])


def episode_metrics(positions: Sequence, stopped: bool, reference_path: Sequence, distances_to_goal: Sequence[float],
                    d0: float, success_distance: float, collided_forward_steps: int, forward_steps: int,
                    dtw_scale: float = DTW_SCALE) -> dict[str, float]:
    """The metrics of one finished episode.

    ``positions`` (T+1, 3): the start and the position after each action; ``distances_to_goal`` (T+1,): the
    distance to the goal at each of them (geodesic, or the task's distance to the target object); ``stopped``:
    the agent ended the episode with stop (not by running out of steps); ``d0``: the distance at the start.
    Returns TL, NE, OSR, SR, SPL, nDTW, SDTW, collisions (rate) and steps (actions taken).
    """
    pos = np.asarray(positions, np.float64).reshape(-1, 3)
    dist = np.asarray(distances_to_goal, np.float64)
    if len(pos) == 0 or len(dist) != len(pos):
        raise ValueError(f"need one distance per position, got {len(dist)} for {len(pos)} positions")
    tl = float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum())
    ne = float(dist[-1])
    sr = float(bool(stopped) and ne < success_distance)
    longest = max(d0, tl)
    spl = sr * (d0 / longest if longest > 0 else 1.0)
    ref = dedupe(reference_path)
    ndtw = math.exp(-dtw(dedupe(pos), ref) / (len(ref) * dtw_scale)) if len(ref) else 0.0
    return {
        "TL": tl,
        "NE": ne,
        "OSR": float(bool(np.any(dist < success_distance))),
        "SR": sr,
        "SPL": float(spl),
        "nDTW": ndtw,
        "SDTW": sr * ndtw,
        "collisions": collided_forward_steps / forward_steps if forward_steps else 0.0,
        "steps": float(len(pos) - 1),
    }


def summarize(rows: list[dict], n_boot: int = 1000, seed: int = 0) -> dict[str, dict[str, float]]:
    """Mean and 95 % percentile-bootstrap interval of every numeric metric over episodes ``rows``.

    All metrics are resampled with the same episode draws (seeded), so intervals are reproducible. Returns
    ``{"SR": {"mean": .., "lo": .., "hi": ..}, ...}``.
    """
    if not rows:
        raise ValueError("cannot summarise zero episodes")
    keys = [k for k, v in rows[0].items() if isinstance(v, (int, float)) and not isinstance(v, bool)]
    values = np.array([[float(r[k]) for k in keys] for r in rows])
    n = len(rows)
    draws = np.random.default_rng(seed).integers(0, n, size=(n_boot, n))
    boot = values[draws].mean(axis=1)  # (n_boot, K)
    lo, hi = np.percentile(boot, [2.5, 97.5], axis=0)
    return {k: {"mean": float(values[:, j].mean()), "lo": float(lo[j]), "hi": float(hi[j])}
            for j, k in enumerate(keys)}
