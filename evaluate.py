"""Evaluate a planner on a trained (or oracle) hierarchy over a seeded, shared list of queries.

    python evaluate.py checkpoint=<path|run id> planner=rrt episodes=50
    python evaluate.py -m planner=vanilla,rrt,prm checkpoint=...
    python evaluate.py agent=oracle planner=prm
"""

import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from hac.config import register_resolvers

register_resolvers()  # before Hydra composes the config here (and again in main: a joblib job process runs main alone)


@hydra.main(config_path="conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> float:
    register_resolvers()
    from analysis.sweep_tracking import run_job
    from hac.config import validate_evaluation

    def evaluate(cfg, out_dir):
        from analysis.evaluate_run import evaluate_from_config  # the heavy imports, once the config checks out

        return evaluate_from_config(cfg, out_dir)

    report = run_job(evaluate, cfg, HydraConfig.get().runtime.output_dir, check=validate_evaluation)
    if report is None:  # a failed job of a multirun (its run is marked FAILED; the sweep goes on)
        return float("nan")
    s = report["summary"]
    print(f"{report['label']}: success {s['success_rate']:.2f} [{s['success_ci95_low']:.2f}, {s['success_ci95_high']:.2f}]"
          f"  plan time median {s['plan_time_median_s'] * 1e3:.1f} ms  path/geodesic {s['path_length_ratio_median']:.2f}")
    return s["success_rate"]


if __name__ == "__main__":
    main()
    from analysis import sweep_tracking

    sys.exit(1 if sweep_tracking.FAILED_JOBS else 0)
