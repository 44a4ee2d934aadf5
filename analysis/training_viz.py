"""What a training run streams to its Rerun recording (``viz=rerun``): Q-maps at every test run,
their rank correlation with the geodesic distance (also an MLflow metric), the paths of the first
test episodes (and, for the ant, its torso's path in 3D), and the curves."""

from __future__ import annotations

from pathlib import Path

import torch
from omegaconf import DictConfig

from analysis.qmap_probe import QMapProbe, default_qmap_goal, qmap_figure
from analysis.rerun_viz import RerunRecorder


class TrainingViz:
    """Hooks the trainer calls: ``on_eval`` after each test run, ``on_metrics`` after each batch,
    ``close`` before the MLflow run ends (the ``.rrd`` and a Q-map PNG become artifacts)."""

    def __init__(self, recorder: RerunRecorder, probe: QMapProbe, H: int, out_dir: str | Path, every: int = 1,
                 test_episodes: int = 0):
        self.recorder, self.probe, self.H, self.out_dir, self.every = recorder, probe, H, Path(out_dir), every
        self.test_episodes = test_episodes  # the trainer records this many test episodes' states
        self._evals, self._last = 0, None
        recorder.log_geodesic(probe.geodesic)

    def on_eval(self, env_steps: int, agent, tracker, success: float, result=None, goals=None) -> None:
        self.recorder.log_scalars(env_steps, {"test/success": success})
        if result is not None and result.trajectory is not None:
            for e in range(result.trajectory.shape[1]):
                states = result.trajectory[: int(result.steps[e]) + 1, e]
                self.recorder.log_test_episode(env_steps, e, agent.spaces.f_state_to_goal(states), states,
                                               bool(result.success[e]), goals[e])
        if self._evals % self.every == 0:
            q, corr = self.probe(agent)
            self.recorder.log_qmaps(env_steps, q, self.probe.goal, corr)
            tracker.log_metrics({f"qmap/rank_corr_layer_{i}": c for i, c in enumerate(corr) if c == c}, env_steps)
            self._last = (q, corr)
        self._evals += 1

    def on_metrics(self, env_steps: int, metrics: dict[str, float]) -> None:
        self.recorder.log_scalars(env_steps, {k: v for k, v in metrics.items() if "loss" in k or k.endswith("q_mean")})

    def close(self, tracker) -> None:
        path = self.recorder.close()
        tracker.log_artifact(path)
        if self._last is not None:
            q, corr = self._last
            png = qmap_figure(q, self.probe.geodesic, self.probe.goal_cells, self.H, self.probe.per_cell, self.out_dir / "qmaps.png", corr)
            tracker.log_artifact(png)


def make_training_viz(cfg: DictConfig, env, out_dir, run_id: str | None):
    """``viz=rerun``: the training run's recording (``<out_dir>/recording.rrd``); ``viz=none``: None."""
    v = cfg.viz
    if v.backend == "none":
        return None
    if v.backend != "rerun":
        raise ValueError(f"viz.backend must be 'rerun' or 'none', got {v.backend!r}")
    goal = torch.tensor(list(v.goal), dtype=torch.float32) if v.goal is not None else default_qmap_goal(env)
    probe = QMapProbe(env.walls, goal, env.geodesic, v.per_cell, env.to_cells, env.from_cells)
    rec = RerunRecorder(f"{out_dir}/recording.rrd", env.walls, int(cfg.layers), int(cfg.agent.H), v.per_cell, recording_id=run_id,
                        to_cells=env.to_cells, walls_3d=env.wall_boxes() if hasattr(env, "wall_boxes") else None)
    return TrainingViz(rec, probe, int(cfg.agent.H), out_dir, v.every, int(v.get("test_episodes", 0)))
