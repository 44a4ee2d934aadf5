"""Benchmark (not CI): HAC-RRT's first plans solved one at a time against ``solve_many`` (B queries in lockstep).

    python bench/rrt_batch.py [--checkpoint <FourRooms best.pt>] [--queries 64] [--json bench/results/rrt_batch.json]

``planner=rrt`` / ``rrt_fine`` / ``rrt_connect`` as shipped, on the exact oracle (FourRooms at resize
1 and 5, cross-room pairs) and, with ``--checkpoint``, on a trained agent; the same queries both ways
under the evaluation's budget (2 s a solve), ``--per-call`` queries a call (the executor's 32).
Reports the wall time for all queries, the exact plans, and the network passes (calls of the agent's
``pi``) both ways. Single thread.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from analysis.evaluate_run import make_planner  # noqa: E402
from envs.point_maze import PointMazeEnv  # noqa: E402
from hac.checkpoint import load_checkpoint  # noqa: E402
from hac.config import register_resolvers  # noqa: E402
from hac.factory import agent_from_checkpoint  # noqa: E402
from hac.oracle import OracleAgent  # noqa: E402
from planners.base import Budget, PlanningContext  # noqa: E402
from planners.comparison import cross_room_pairs  # noqa: E402

sys.path.insert(0, str(ROOT / "bench"))
from plan_speed import planner_cfg  # noqa: E402  (conf/planner/<name>.yaml as evaluate.py composes it)

PLANNERS = ("rrt", "rrt_fine", "rrt_connect")


def compare(agent, env, starts, goals, per_call: int, budget: Budget, label: str) -> list[dict]:
    calls = [0]
    pi = agent.pi

    def counted(*a, **k):
        calls[0] += 1
        return pi(*a, **k)

    agent.pi = counted
    rows = []
    for name in PLANNERS:
        planner = make_planner(planner_cfg(name)).setup(PlanningContext(agent, goal_valid=env.is_free))
        calls[0] = 0
        t0 = time.perf_counter()
        one = [planner.solve(s, g, budget=budget, rng=torch.Generator().manual_seed(0)) for s, g in zip(starts, goals)]
        t1, one_calls = time.perf_counter(), calls[0]
        calls[0] = 0
        many = []
        for i in range(0, len(starts), per_call):
            many += planner.solve_many(starts[i : i + per_call], goals[i : i + per_call], budget=budget,
                                       rng=torch.Generator().manual_seed(i))
        t2 = time.perf_counter()
        row = {"agent": label, "planner": name, "queries": len(starts), "per_call": per_call,
               "one_at_a_time_ms": round(1e3 * (t1 - t0), 1), "batched_ms": round(1e3 * (t2 - t1), 1),
               "speedup": round((t1 - t0) / max(t2 - t1, 1e-9), 2),
               "exact_one_at_a_time": sum(p.solved for p in one), "exact_batched": sum(p.solved for p in many),
               "passes_one_at_a_time": one_calls, "passes_batched": calls[0]}
        print(json.dumps(row), flush=True)
        rows.append(row)
    agent.pi = pi
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--queries", type=int, default=64)
    ap.add_argument("--per-call", type=int, default=32, help="queries per solve_many call (the executor's)")
    ap.add_argument("--max-time", type=float, default=2.0)
    ap.add_argument("--json", default=str(ROOT / "bench/results/rrt_batch.json"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    register_resolvers()
    budget, rows = Budget(max_time=args.max_time), []
    for rf, H in ((1, 5), (5, 7)):
        env = PointMazeEnv(resize_factor=rf, num_envs=1, seed=0)
        starts, goals = cross_room_pairs(env.sample_start, env.sample_free, env.room_of, args.queries, 2024)
        rows += compare(OracleAgent(env, 3, H, buffer_states=0), env, starts, goals, args.per_call, budget, f"oracle_x{rf}")
    if args.checkpoint:
        agent, spec = agent_from_checkpoint(load_checkpoint(args.checkpoint), "cpu")
        env = spec.build(1, 0)
        starts, goals = cross_room_pairs(env.sample_start, env.sample_free, env.room_of, args.queries, 2024)
        rows += compare(agent, env, starts, goals, args.per_call, budget, "trained")
    out = {"checkpoint": args.checkpoint, "budget_s": args.max_time, "rows": rows}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
