"""Benchmark: the exact geodesic's cost per call (``envs/geodesic.py``), which is most of the oracle
agent's, and so most of every oracle planner solve and planner test.

    python bench/geodesic_speed.py [--baseline old_geodesic.py] [--out bench/results/geodesic_speed.json]
    git show <rev>:envs/geodesic.py > /tmp/old_geodesic.py   # a baseline to compare with, in the same sitting

Times distance queries and ``walk`` (the oracle's policies) on FourRooms x1 and x5 with 1 .. 2048 pairs
a call, the best of ``--repeats`` calls (one thread), and checks the baseline gives the same distances.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import platform
import time
from pathlib import Path

import torch

from envs import geodesic
from envs.grid_maze import FOUR_ROOMS, parse_maze, sample_free

ROOT = Path(__file__).resolve().parents[1]


def best_ms(repeats: int, f, *args) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        f(*args)
        best = min(best, time.perf_counter() - t0)
    return 1e3 * best


def load(path: str):
    spec = importlib.util.spec_from_file_location("baseline_geodesic", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--baseline", default=None, help="another envs/geodesic.py to time beside this one")
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--out", default=str(ROOT / "bench/results/geodesic_speed.json"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    impls = {"current": geodesic}
    if args.baseline:
        impls["baseline"] = load(args.baseline)
    rows = []
    for resize in (1, 5):
        walls = parse_maze(FOUR_ROOMS, resize)
        geos = {k: m.GeodesicDistance(walls, corner_margin=0.15) for k, m in impls.items()}
        for n in (1, 8, 32, 256, 2048):
            g = torch.Generator().manual_seed(n)
            p, q = sample_free(walls, n, g), sample_free(walls, n, g)
            row = {"maze": f"four_rooms_x{resize}", "pairs": n}
            for k, geo in geos.items():
                row[f"{k}_dist_ms"] = best_ms(args.repeats, geo, p, q)
                row[f"{k}_walk_ms"] = best_ms(args.repeats, geo.walk, p, q, 0.8 * 5 * resize)
            if "baseline" in geos:
                row["max_dist_diff"] = float((geos["current"](p, q) - geos["baseline"](p, q)).abs().max())
            rows.append(row)
            print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}), flush=True)
    out = {"rows": rows, "repeats": args.repeats, "baseline": args.baseline,
           "machine": {"cpu": platform.machine(), "threads": 1}}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print("wrote", args.out)


if __name__ == "__main__":
    main()
