"""Shared query lists and the planner comparison's metrics (pure functions, no config)."""

from __future__ import annotations

import math

import torch

from planners.executor import Execution
from planners.outcomes import OUTCOMES


def cross_room_pairs(sample_start, sample_goal, room_of, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` seeded (start, goal) pairs in different rooms (neither in a door): ``(n, dim G), (n, dim G)``.

    ``sample_start`` / ``sample_goal``: ``(m, generator) -> (m, dim G)`` draws over free space (the
    env's ``sample_start`` / ``sample_free``); ``room_of``: ``(m, dim G) -> (m,)`` room index, -1 in
    doors and walls (the env's ``room_of``). Everything in G's units: cells or metres.
    """
    g = torch.Generator().manual_seed(seed)
    starts, goals = [], []
    for _ in range(1000):
        s, q = sample_start(4 * n, g).cpu(), sample_goal(4 * n, g).cpu()
        rs, rq = room_of(s), room_of(q)
        ok = (rs >= 0) & (rq >= 0) & (rs != rq)
        starts.append(s[ok])
        goals.append(q[ok])
        if sum(len(x) for x in starts) >= n:
            break
    s, q = torch.cat(starts)[:n], torch.cat(goals)[:n]
    if len(s) < n:
        raise ValueError("could not draw cross-room pairs: does the maze have more than one room?")
    return s, q


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate ``k / n``."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    den = 1 + z**2 / n
    mid = (p + z**2 / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def _q(x: torch.Tensor, q: float) -> float:
    return float(torch.quantile(x.float(), q)) if x.numel() else float("nan")


def summarize(ex: Execution, geodesic: torch.Tensor, buckets: list[float]) -> dict:
    """The comparison's figures for one planner over one list of pairs (``geodesic (N,)``: the
    exact start-goal distances)."""
    n, k = len(ex.success), int(ex.success.sum())
    lo, hi = wilson_interval(k, n)
    succ = ex.success
    geo = geodesic.clamp(min=1e-6)
    out = {
        "episodes": n,
        "success_rate": k / n,
        "success_ci95_low": lo,
        "success_ci95_high": hi,
        "plan_time_median_s": _q(ex.plan_time, 0.5),
        "plan_time_p90_s": _q(ex.plan_time, 0.9),
        "solve_time_median_s": _q(ex.solve_time, 0.5) if ex.solve_time is not None else float("nan"),  # per solve
        "solve_time_p90_s": _q(ex.solve_time, 0.9) if ex.solve_time is not None else float("nan"),
        "solves": len(ex.solve_time) if ex.solve_time is not None else n,
        "q_evals_per_plan": float(ex.q_evals.float().mean()),
        "pi_evals_per_plan": float(ex.pi_evals.float().mean()),
        "nodes_mean": float(ex.nodes.float().mean()),
        "steps_mean": float(ex.steps.float().mean()),
        "steps_success_mean": float(ex.steps[succ].float().mean()) if k else float("nan"),
        "waypoints_mean": float(ex.n_waypoints.float().mean()),
        "plan_length_ratio_median": _q(ex.plan_length / geo, 0.5),
        "path_length_ratio_median": _q((ex.path_length / geo)[succ], 0.5),
        "replans_mean": float(ex.replans.float().mean()),
        "handed_over_rate": float(ex.handed_over.float().mean()) if ex.handed_over is not None else 0.0,
        "handbacks_mean": float(ex.handbacks.float().mean()) if ex.handbacks is not None else 0.0,
        "status": {s: ex.status.count(s) for s in sorted(set(ex.status))},
        "outcomes": {o: ex.outcome.count(o) for o in OUTCOMES},
    }
    for o in OUTCOMES[1:]:  # flip_rate, stuck_rate, timed_out_rate
        out[f"{'flip' if o == 'flipped' else o}_rate"] = ex.outcome.count(o) / n
    by = []
    for a, b in zip(buckets[:-1], buckets[1:]):
        m = (geodesic >= a) & (geodesic < b)
        by.append({"from": a, "to": b, "episodes": int(m.sum()),
                   "success_rate": int(succ[m].sum()) / int(m.sum()) if bool(m.any()) else None})  # exact
    out["success_by_distance"] = by
    return out
