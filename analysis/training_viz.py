"""What a training run streams to its Rerun recording (``viz=rerun``): Q-maps at every test run,
their rank correlation with the geodesic distance (also an MLflow metric), and the curves."""

from __future__ import annotations

from pathlib import Path

from analysis.qmap import QMapProbe, qmap_figure
from analysis.rerun_viz import RerunRecorder


class TrainingViz:
    """Hooks the trainer calls: ``on_eval`` after each test run, ``on_metrics`` after each batch,
    ``close`` before the MLflow run ends (the ``.rrd`` and a Q-map PNG become artifacts)."""

    def __init__(self, recorder: RerunRecorder, probe: QMapProbe, H: int, out_dir: str | Path, every: int = 1):
        self.recorder, self.probe, self.H, self.out_dir, self.every = recorder, probe, H, Path(out_dir), every
        self._evals, self._last = 0, None
        recorder.log_geodesic(probe.geodesic)

    def on_eval(self, env_steps: int, agent, tracker, success: float) -> None:
        self.recorder.log_scalars(env_steps, {"test/success": success})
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
