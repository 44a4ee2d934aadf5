"""Benchmark (not CI): the PRM's roadmap sparsified plainly, keeping every edge (``sparsify_edges``), and
not at all (``sparsify: null``), on the oracle's 55x55 FourRooms and optionally a trained agent.

    python bench/prm_sparsify.py [--checkpoint <FourRooms best.pt, saved with its buffers>] [--json bench/results/prm_sparsify.json]

Per setting: the roadmap's nodes, its strongly connected pieces (and the largest), the build time (best
of 2), and on 30 (oracle) / 50 (trained) seeded cross-room pairs the exact plans and the solve median.
One thread.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from scipy.sparse.csgraph import connected_components

from analysis.evaluate_run import make_planner
from envs.point_maze import PointMazeEnv
from hac.checkpoint import load_checkpoint
from hac.config import register_resolvers
from hac.factory import agent_from_checkpoint
from hac.oracle import OracleAgent
from planners.base import Budget, PlanningContext
from planners.comparison import cross_room_pairs

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = {"plain": [], "sparsify_edges": ["planner.sparsify_edges=true"], "dense": ["planner.sparsify=null"]}


def measure(agent, env, n_pairs: int) -> dict:
    starts, goals = cross_room_pairs(env.sample_start, env.sample_free, env.room_of, n_pairs, 2024)
    if starts.shape[-1] != agent.spaces.state.dim:
        starts = agent.spaces.f_goal_to_state(starts)
    out = {}
    for name, overrides in SETTINGS.items():
        with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
            cfg = compose("evaluate", overrides=["planner=prm", *overrides]).planner
        prm = make_planner(cfg).setup(PlanningContext(agent, goal_valid=env.is_free))
        builds = []
        for _ in range(2):
            prm.clear()
            builds.append(prm.prepare(torch.Generator().manual_seed(0)))
        rm = prm._roadmap
        pieces, label = connected_components(rm["graph"], directed=True, connection="strong")
        plans = [prm.solve(s, g, budget=Budget(max_time=2.0), rng=torch.Generator().manual_seed(0)) for s, g in zip(starts, goals)]
        out[name] = {"nodes": int(rm["nodes"].shape[0]), "pieces": int(pieces), "largest_piece": int(np.bincount(label).max()),
                     "build_s": round(min(builds), 3), "exact": sum(p.status.value == "exact" for p in plans), "pairs": n_pairs,
                     "solve_median_ms": round(1e3 * statistics.median(p.stats.wall_time for p in plans), 2)}
        print(name, json.dumps(out[name]), flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--json", default=str(ROOT / "bench" / "results" / "prm_sparsify.json"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    register_resolvers()
    env = PointMazeEnv(resize_factor=5, num_envs=1, seed=0)
    report = {"oracle_four_rooms_x5": measure(OracleAgent(env, 3, 7, buffer_states=2000, seed=1), env, 30)}
    if args.checkpoint:
        agent, spec = agent_from_checkpoint(load_checkpoint(args.checkpoint), "cpu")
        report["trained"] = measure(agent, spec.build(1, 0), 50)
        report["checkpoint"] = args.checkpoint
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(report, indent=1))
    print(f"wrote {args.json}", file=sys.stderr)


if __name__ == "__main__":
    main()
