"""Benchmark: train the default config on FourRooms and report how fast test success rises.

    python bench/train_four_rooms.py --seeds 0 1 2 3 4 [--out bench/results/x.json] [hydra overrides ...]

Writes JSON: per seed the env steps/s (with updates), wall time, env steps, the test-success curve,
the wall time and env steps at which test success first reaches 50%, 80% and 90%, and each layer's
Q-map rank correlation with the geodesic distance (``best.pt``, the Q-map probe's fixed goal: the
planners need the critics to be good distances, not only the policies to succeed). Test
protocol: the trainer's 50 fixed, seeded (start, goal) pairs drawn uniformly over free space, no
noise, no subgoal testing, success = goal reached within the episode limit.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from hydra import compose, initialize_config_dir  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from analysis.qmap_probe import checkpoint_rank_correlations  # noqa: E402
from analysis.train_run import train_from_config  # noqa: E402
from hac.config import register_resolvers  # noqa: E402
from hac.evaluator import first_reach  # noqa: E402

LEVELS = (0.5, 0.8, 0.9)


def main() -> None:
    register_resolvers()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "train_four_rooms.json"))
    ap.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. layers=2 env.resize_factor=5")
    args = ap.parse_args()
    runs = []
    for seed in args.seeds:
        with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
            cfg = compose("train", overrides=["logger=none", "train.progress=false", f"seed={seed}", *args.overrides])
        with tempfile.TemporaryDirectory() as out:
            res = train_from_config(cfg, out)
            best = res.last_checkpoint.parent / "best.pt"
            corr = checkpoint_rank_correlations(best if best.exists() else res.last_checkpoint)
        run = {
            "seed": seed,
            "env_steps": res.env_steps,
            "wall_time": round(res.wall_time, 2),
            "env_steps_per_s": round(res.env_steps / max(res.wall_time, 1e-9), 1),
            "best_success": res.best_success,
            "first_reach": first_reach(res.curve, LEVELS),
            "qmap_rank_corr": corr,
            "curve": [{"env_steps": p.env_steps, "wall_time": round(p.wall_time, 2), "success": p.success}
                      for p in res.curve],
        }
        runs.append(run)
        print(json.dumps({k: v for k, v in run.items() if k != "curve"}), flush=True)
    report = {
        "overrides": args.overrides,
        "config": OmegaConf.to_container(cfg, resolve=True),
        "machine": {"python": platform.python_version(), "processor": platform.processor(), "cpus": __import__("os").cpu_count()},
        "runs": runs,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
