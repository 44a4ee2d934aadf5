"""Benchmark: what viz=rerun costs a training run, against viz=none (same seed, same steps).

    python bench/viz_overhead.py [--steps 100000] [--repeats 2] [--out bench/results/viz_overhead.json]

Runs are interleaved (none, rerun, none, rerun, ...) so that machine load hits both alike.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from hydra import compose, initialize_config_dir  # noqa: E402

from analysis.train_run import train_from_config  # noqa: E402
from hac.config import register_resolvers  # noqa: E402


def main() -> None:
    register_resolvers()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "viz_overhead.json"))
    args = ap.parse_args()
    runs = {"none": [], "rerun": []}
    for _ in range(args.repeats):
        for viz in ("none", "rerun"):
            with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
                cfg = compose("train", overrides=["logger=none", "train.progress=false", f"viz={viz}",
                                                  f"train.total_steps={args.steps}"])
            with tempfile.TemporaryDirectory() as out:
                res = train_from_config(cfg, out)
                size = (Path(out) / "recording.rrd").stat().st_size if viz == "rerun" else 0
            runs[viz].append({"wall_time": res.wall_time, "env_steps": res.env_steps, "evals": len(res.curve), "rrd_bytes": size})
            print(viz, json.dumps(runs[viz][-1]), flush=True)
    mean = {v: sum(r["wall_time"] for r in rs) / len(rs) for v, rs in runs.items()}
    report = {"steps": args.steps, "runs": runs, "mean_wall_time": mean, "overhead": mean["rerun"] / mean["none"] - 1}
    print(json.dumps({"mean_wall_time": mean, "overhead": report["overhead"]}))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
