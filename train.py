"""Train a k-layer HAC: ``python train.py [env=four_rooms] [layers=3] [seed=0] ...``"""

import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from hac.config import register_resolvers

register_resolvers()  # before Hydra composes the config here (and again in main: a joblib job process runs main alone)


@hydra.main(config_path="conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> float:
    register_resolvers()
    from analysis.sweep_tracking import run_job
    from hac.config import validate

    def train(cfg, out_dir):
        from analysis.train_run import train_from_config  # the heavy imports, once the config checks out

        return train_from_config(cfg, out_dir)

    result = run_job(train, cfg, HydraConfig.get().runtime.output_dir, check=validate)
    if result is None:  # a failed job of a multirun (its run is marked FAILED; the sweep goes on)
        return float("nan")
    print(f"env steps {result.env_steps}  wall {result.wall_time:.1f}s  best test success {result.best_success:.2f}"
          f"  checkpoint {result.last_checkpoint}")
    return result.best_success


if __name__ == "__main__":
    main()
    from analysis import sweep_tracking

    sys.exit(1 if sweep_tracking.FAILED_JOBS else 0)
