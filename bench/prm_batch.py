"""Benchmark (not CI): the PRM's first plans solved one at a time against ``solve_many`` (batched).

    python bench/prm_batch.py --checkpoint <FourRooms best.pt> [--queries 100] [--threads 1] [--json bench/results/prm_batch.json]

``planner=prm`` as shipped (sparsified) and with the full roadmap (``sparsify: null``), built once
with ``prepare``; the same seeded cross-room queries both ways, twice; reports the wall time for all
queries, how many plans agree (status and waypoints), and the roadmap's build time (best of 3) with
the critic pairs it scored.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

from analysis.evaluate_run import make_planner
from hac.checkpoint import load_checkpoint
from hac.factory import agent_from_checkpoint
from planners.base import Budget, PlanningContext

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--queries", type=int, default=100)
    ap.add_argument("--per-call", type=int, default=32, help="queries per solve_many call (the executor's)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (evaluate.py's num_threads); 1: the project's default")
    ap.add_argument("--json", default=str(ROOT / "bench/results/prm_batch.json"))
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    agent, spec = agent_from_checkpoint(load_checkpoint(args.checkpoint), "cpu")
    env = spec.build(1, 0)
    starts, goals = env.sample_pairs(args.queries, torch.Generator().manual_seed(3))
    budget, rows = Budget(max_time=None, max_iterations=10), []
    for sparsify in (1.1, None):
        p = OmegaConf.load(ROOT / "conf/planner/prm.yaml")
        p.sparsify = sparsify
        prm = make_planner(p).setup(PlanningContext(agent, goal_valid=env.is_free))
        builds = []
        for _ in range(3):  # the roadmap build (the best of 3) and the critic's pairs it scores
            prm.clear()
            prm.dist.reset_stats()
            builds.append(prm.prepare(torch.Generator().manual_seed(0)))
        build = {"build_s": round(min(builds), 3), "build_critic_pairs": int(prm.dist.stats.q_evals)}
        for rep in range(2):
            t0 = time.perf_counter()
            one = [prm.solve(s, g, budget=budget, rng=torch.Generator()) for s, g in zip(starts, goals)]
            t1 = time.perf_counter()
            many = []
            for i in range(0, args.queries, args.per_call):
                many += prm.solve_many(starts[i : i + args.per_call], goals[i : i + args.per_call], budget=budget, rng=torch.Generator())
            t2 = time.perf_counter()
            same = sum(a.status == b.status and a.waypoints.shape == b.waypoints.shape and bool(torch.allclose(a.waypoints, b.waypoints))
                       for a, b in zip(one, many))
            row = {"sparsify": sparsify, "nodes": int(prm._roadmap["nodes"].shape[0]), "repeat": rep,
                   "one_at_a_time_ms": round(1e3 * (t1 - t0), 1), "batched_ms": round(1e3 * (t2 - t1), 1), "same_plans": int(same), **build}
            print(json.dumps(row), flush=True)
            rows.append(row)
    out = {"checkpoint": args.checkpoint, "queries": args.queries, "per_call": args.per_call, "threads": args.threads, "rows": rows}
    Path(args.json).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
