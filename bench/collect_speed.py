"""Benchmark (not CI): env steps/s of each collector (``train.collector`` x ``collector_workers``).

    python bench/collect_speed.py [--batches 4] [--train-steps 45000] [--json bench/results/collect_speed.json] [overrides ...]

Defaults to ``env=ant layers=3`` (16 ants). Two figures per setting, run one after another in this
sitting: **collection alone** (the untrained hierarchy acting, no updates: what the collector can
deliver; the first batch, with the workers' start, is not counted) and **training** (a short
``train.py`` run with the env's own updates per batch, logger off, no test runs: what a run gets,
where the updates compete for the same cores). Settings: ``async`` with 1 worker (the default),
``ray`` with 1 and 2 local actors, plus any given with ``--settings kind:workers ...``. One local
Ray instance serves every ray setting; its start-up is reported on its own (``ray_start_s``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402

from analysis.train_run import train_from_config  # noqa: E402
from hac.config import register_resolvers  # noqa: E402
from hac.factory import episode_limit, make_agent, make_collector_factory, make_env, make_policy  # noqa: E402


def _cfg(kind: str, workers: int, extra: list[str]):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        given = {o.split("=")[0] for o in extra}
        base = [o for o in ("env=ant", "layers=3") if o.split("=")[0] not in given]
        return compose("train", overrides=[*base, f"train.collector={kind}", f"train.collector_workers={workers}",
                                           "logger=none", *extra])


def collection_alone(cfg, batches: int) -> dict:
    n = int(cfg.train.num_envs)
    env = make_env(cfg, n, 0)
    agent = make_agent(cfg, env.spaces, 0)
    steps = int(cfg.train.steps_per_batch or episode_limit(cfg))
    collection = make_collector_factory(cfg, env, make_policy(cfg, agent, 0), n * steps)(0)
    try:
        it = iter(collection.collector)
        next(it)  # the workers' start-up and first batch
        t0, frames = time.perf_counter(), 0
        for _ in range(batches):
            frames += next(it).numel()
        dt = time.perf_counter() - t0
    finally:
        collection.close()
    return {"env_steps": frames, "seconds": round(dt, 2), "env_steps_per_s": round(frames / dt, 1)}


def training(cfg_extra, kind: str, workers: int, total: int) -> dict:
    cfg = _cfg(kind, workers, [f"train.total_steps={total}", "train.learning_starts=0", f"train.eval_every={10 * total}",
                               "train.evaluator=inline", "train.progress=false", f"train.checkpoint_every={10 * total}",
                               *cfg_extra])
    with tempfile.TemporaryDirectory() as d:
        res = train_from_config(cfg, d)
    return {"env_steps": res.env_steps, "seconds": round(res.wall_time, 1), "env_steps_per_s": round(res.env_steps / res.wall_time, 1),
            "updates_per_batch": cfg.train.updates_per_batch}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, default=4, help="batches timed per setting, after the first")
    ap.add_argument("--train-steps", type=int, default=45_000, help="env steps of each short training run (0: none)")
    ap.add_argument("--settings", nargs="*", default=["async:1", "ray:1", "ray:2"])
    ap.add_argument("--json", default=str(ROOT / "bench/results/collect_speed.json"))
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()
    register_resolvers()
    torch.set_num_threads(1)
    rows, ray_start = [], None
    if any(x.startswith("ray:") for x in args.settings):  # one local instance for all (its start is not a collector's cost)
        import ray

        t0 = time.perf_counter()
        ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False)
        ray_start = round(time.perf_counter() - t0, 1)
    for setting in args.settings:
        kind, workers = setting.split(":")
        cfg = _cfg(kind, int(workers), args.overrides)
        row = {"collector": kind, "workers": int(workers), "alone": collection_alone(cfg, args.batches)}
        if args.train_steps:
            row["training"] = training(args.overrides, kind, int(workers), args.train_steps)
        print(json.dumps(row), flush=True)
        rows.append(row)
    out = {"overrides": args.overrides, "batches": args.batches, "train_steps": args.train_steps, "rows": rows, "ray_start_s": ray_start,
           "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "torch": torch.__version__}}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
