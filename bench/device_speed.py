"""Benchmark (not CI): the planners' batched passes on each device: the CPU, and CUDA where present.

    python bench/device_speed.py --checkpoint <FourRooms best.pt (train.save_buffers=true)> [--json ...]

Per device (``cpu``, then ``cuda`` if ``torch.cuda.is_available()``): the nearest-node pass (paper
Algorithm 3, one batched pass over 1k / 10k / 100k tree nodes), the full pairwise pass of a
1000-node roadmap (1M (state, node) pairs, layer 0), and ``planner=prm`` (as shipped, and with
``sparsify: null``) built from the buffer with ``prepare``. Each timing is the median of
``--repeats`` after one warm-up; CUDA timings synchronise first. One CPU thread (the training
default), or ``--threads``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

from analysis.evaluate_run import make_planner
from hac.checkpoint import load_checkpoint
from hac.factory import agent_from_checkpoint
from planners.base import PlanningContext
from planners.distance import LearnedDistance

ROOT = Path(__file__).resolve().parents[1]


def timed(f, device: str, repeats: int) -> float:
    def once():
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        f()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        return time.perf_counter() - t0

    once()  # warm-up (kernels, allocator)
    return statistics.median(once() for _ in range(repeats))


def on_device(checkpoint: str, device: str, repeats: int) -> dict:
    agent, spec = agent_from_checkpoint(load_checkpoint(checkpoint), device)
    env = spec.build(1, 0)
    dist, top = LearnedDistance(agent), agent.k - 1
    out = {"device": device, "name": torch.cuda.get_device_name(0) if device.startswith("cuda") else platform.processor()}
    goal = env.spaces.goal.high.to(device) - 1.5
    for n in (1_000, 10_000, 100_000):
        states = agent.spaces.f_goal_to_state(env.sample_free(n, torch.Generator().manual_seed(n)).to(device))
        out[f"nearest_{n}_ms"] = round(1e3 * timed(lambda s=states: dist.nearest(top, s, goal, tie_tol=None), device, repeats), 3)
    pts = env.sample_free(1000, torch.Generator().manual_seed(0)).to(device)
    states, goals = agent.spaces.f_goal_to_state(pts), agent.to_layer_goal(0, pts)
    out["pairwise_1000x1000_s"] = round(timed(lambda: dist.pairwise(0, states, goals), device, max(1, repeats // 2)), 3)
    for sparsify in (1.1, None):
        p = OmegaConf.load(ROOT / "conf/planner/prm.yaml")
        p.sparsify = sparsify
        prm = make_planner(p).setup(PlanningContext(agent, goal_valid=env.is_free))
        build = []
        for _ in range(max(1, repeats // 2)):
            prm.clear()
            build.append(prm.prepare(torch.Generator().manual_seed(0)))
        out[f"prm_build_sparsify_{sparsify}_s"] = round(statistics.median(build), 3)
        out[f"prm_nodes_sparsify_{sparsify}"] = int(prm._roadmap["nodes"].shape[0])
    print(json.dumps(out), flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", default=str(ROOT / "bench/results/device_speed.json"))
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    rows = [on_device(args.checkpoint, d, args.repeats) for d in devices]
    res = {"checkpoint": args.checkpoint, "threads": args.threads, "rows": rows,
           "cuda": torch.cuda.is_available()}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(res, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
