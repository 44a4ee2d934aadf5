"""Benchmark (not CI): the env steps/s of short real training runs, one per setting, one after another.

    python bench/train_speed.py [--steps 39200] [--settings "train.update_threads=1" "train.update_threads=2" ...]
        [--json bench/results/train_speed.json] [overrides ...]

Each setting (extra overrides) trains a fresh run of ``--steps`` env steps (``env=ant layers=3`` unless
overridden; ``conf/tuning`` as ``train.py`` applies it) with the run's own collector and updates, one test
episode at the start and none after, no checkpoints but the last, logger off. Reports the median and
mean env steps/s of the batches that had updates (the first batches before ``train.learning_starts``
only collect), and the run's wall time. Run it with nothing else on the machine.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path

from hydra import compose, initialize_config_dir

from analysis.train_run import build_trainer
from hac.config import register_resolvers
from hac.training import Trainer

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SETTINGS = ("train.update_threads=1", "train.update_threads=2", "train.update_threads=3")


def timed_run(cfg, out_dir: str) -> dict:
    """Train ``cfg``; the env steps/s of each batch that had updates (from ``Trainer._between_batches``)."""
    rates, between = [], Trainer._between_batches

    def record(self, new_steps, t_collect, metrics, bar):
        if any(k.endswith("/critic_loss") for k in metrics):
            rates.append(new_steps / max(time.perf_counter() - self._t_last, 1e-9))
        return between(self, new_steps, t_collect, metrics, bar)

    Trainer._between_batches = record
    try:
        t = time.perf_counter()
        res = build_trainer(cfg, out_dir).run()
        wall = time.perf_counter() - t
    finally:
        Trainer._between_batches = between
    if not rates:
        raise SystemExit(f"no batch had updates in {res.env_steps} env steps: give --steps above train.learning_starts")
    return {"env_steps": res.env_steps, "batches_with_updates": len(rates),
            "median_env_steps_per_s": round(statistics.median(rates), 1), "mean_env_steps_per_s": round(statistics.mean(rates), 1),
            "wall_s": round(wall, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=39_200, help="env steps of each run")
    ap.add_argument("--settings", nargs="+", default=list(DEFAULT_SETTINGS), help="each a space-separated list of overrides")
    ap.add_argument("--json", default="bench/results/train_speed.json")
    ap.add_argument("overrides", nargs="*", help="hydra overrides for every setting (default: env=ant layers=3)")
    args = ap.parse_args()
    if args.steps < 1:
        ap.error(f"--steps must be >= 1, got {args.steps}")
    register_resolvers()
    common = args.overrides or ["env=ant", "layers=3"]
    fixed = [f"train.total_steps={args.steps}", "train.eval_every=1000000000", "train.eval_episodes=1",
             "train.checkpoint_every=1000000000", "train.progress=false", "logger=none", "viz=none"]
    rows = []
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"), tempfile.TemporaryDirectory() as tmp:
        for k, setting in enumerate(args.settings):
            cfg = compose("train", overrides=[*common, *setting.split(), *fixed])
            row = {"setting": setting, **timed_run(cfg, f"{tmp}/{k}")}
            rows.append(row)
            print(json.dumps(row), flush=True)
    out = {"overrides": common, "steps": args.steps, "rows": rows,
           "machine": {"python": platform.python_version(), "cpus": __import__("os").cpu_count()}}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
