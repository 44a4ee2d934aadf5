"""Benchmark: planning time per planner, and batched nearest-node search against a per-node loop.

    python bench/plan_speed.py [--checkpoint outputs/.../checkpoints/best.pt] [--pairs 20] [--out bench/results/plan_speed.json]

Planners run on the oracle agent (FourRooms resize 1, 3 layers, H=5) and, with --checkpoint, on that
trained agent, over the same seeded cross-room pairs. The nearest-node part times Algorithm 3 over
100, 1k and 10k tree nodes with the trained agent's top layer (or an untrained one of the same
shape): one batched forward pass against one call per node, as the paper's loop does.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

import torch  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402

from envs.point_maze import PointMazeEnv  # noqa: E402
from hac.checkpoint import load_checkpoint  # noqa: E402
from hac.config import register_resolvers  # noqa: E402
from hac.factory import agent_from_checkpoint, make_agent  # noqa: E402
from hac.oracle import OracleAgent  # noqa: E402
from planners import PLANNERS  # noqa: E402
from planners.base import Budget, PlanningContext  # noqa: E402
from planners.comparison import cross_room_pairs  # noqa: E402
from planners.distance import LearnedDistance  # noqa: E402

DEFAULTS = {"vanilla": {}, "rrt": {}, "rrt_smooth": {"smooth": True}, "rrt_tie0.3": {"tie_tol": 0.3}, "prm": {}}


def time_planners(agent, env, starts, goals, budget, prm_nodes):
    out = {}
    ctx = PlanningContext(agent, goal_valid=env.is_free)
    for label, kw in DEFAULTS.items():
        name = label.split("_")[0]
        if name == "prm":
            kw = {"n_nodes": prm_nodes}
        planner = PLANNERS[name](**kw).setup(ctx)
        build = planner.prepare(torch.Generator())  # the roadmap, built once, timed apart from the queries
        times, q, exact = [], [], 0
        for s, g in zip(starts, goals):
            r = planner.solve(s, g, budget=budget, rng=torch.Generator().manual_seed(0))
            times.append(r.stats.wall_time)
            q.append(r.stats.q_evals)
            exact += r.solved
        out[label] = {"median_ms": 1e3 * statistics.median(times), "p90_ms": 1e3 * sorted(times)[int(0.9 * (len(times) - 1))],
                      "q_evals_mean": statistics.mean(q), "exact": exact / len(times)}
        if name == "prm":
            out[label]["roadmap_build_s"] = build
        print(label, json.dumps(out[label]), flush=True)
    return out


def time_nearest(agent, env, sizes=(100, 1000, 10_000), loop_cap=1000):
    dist = LearnedDistance(agent)
    i = agent.k - 1
    goal = torch.tensor([9.5, 9.5])
    res = {}
    for n in sizes:
        states = env.sample_free(n, torch.Generator().manual_seed(n))
        reps = 20
        t0 = time.perf_counter()
        for _ in range(reps):
            dist.nearest(i, states, goal, tie_tol=None)
        batched = (time.perf_counter() - t0) / reps
        m = min(n, loop_cap)  # the loop is timed on up to loop_cap nodes and scaled
        t0 = time.perf_counter()
        with torch.no_grad():
            for j in range(m):
                s = states[j : j + 1]
                agent.Q(i, s, goal[None], agent.pi(i, s, goal[None]))
        loop = (time.perf_counter() - t0) / m * n
        res[str(n)] = {"batched_ms": batched * 1e3, "loop_ms": loop * 1e3, "speedup": loop / batched}
        print("nearest", n, json.dumps(res[str(n)]), flush=True)
    return res


def main() -> None:
    register_resolvers()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--pairs", type=int, default=20)
    ap.add_argument("--max-time", type=float, default=2.0)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "plan_speed.json"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    env = PointMazeEnv(num_envs=1, seed=0)
    starts, goals = cross_room_pairs(env.sample_start, env.sample_free, env.room_of, args.pairs, 2024)
    budget = Budget(max_time=args.max_time)
    oracle = time_planners(OracleAgent(env, 3, 5), env, starts, goals, budget, 300)
    report = {"pairs": args.pairs, "budget_s": args.max_time, "oracle": oracle}
    if args.checkpoint:
        agent, spec = agent_from_checkpoint(load_checkpoint(args.checkpoint), "cpu")
        tenv = spec.build(1, 0)
        report["trained"] = time_planners(agent, tenv, starts, goals, budget, 1000)
    else:
        with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):  # the default agent, untrained
            agent = make_agent(compose("train", overrides=["layers=3"]), env.spaces, 0)
    report["nearest"] = time_nearest(agent, env)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
