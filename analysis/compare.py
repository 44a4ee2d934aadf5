"""Planner comparison from evaluation reports: one markdown table and a success-by-distance plot.

    python -m analysis.compare outputs/evaluate_multirun/<stamp> [more dirs or evaluation.json ...] [--out DIR] [--mlflow]

``evaluate.py -m planner=vanilla,rrt,prm ...`` runs this at the end of the multirun by itself
(``CompareCallback``) and writes ``comparison.md`` and ``success_by_distance.png`` in the sweep dir.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from hydra.experimental.callback import Callback

from analysis.sweep_tracking import PARENT_ENV


def load_reports(paths: list[str | Path]) -> list[dict]:
    files = []
    for p in map(Path, paths):
        files += sorted(p.rglob("evaluation.json")) if p.is_dir() else [p]
    if not files:
        raise FileNotFoundError(f"no evaluation.json under {[str(p) for p in paths]}: run evaluate.py first")
    return [json.loads(f.read_text()) for f in files]


def _f(x, scale=1.0, digits=2) -> str:
    return "-" if x is None or x != x else f"{x * scale:.{digits}f}"


def table(reports: list[dict]) -> str:
    head = ("| planner | agent | episodes | success [95% CI] | plan time per episode median / p90 (ms) | per solve (ms) "
            "| replans | Q evals / plan "
            "| waypoints | plan / geodesic | path / geodesic | steps | flipped | stuck | timed out |")
    rows = [head, "|---" * (head.count("|") - 1) + "|"]
    for r in reports:
        s = r["summary"]
        rows.append(
            f"| {r.get('label', r['planner'])} | {r['agent']} | {s['episodes']} | {s['success_rate']:.2f} "
            f"[{s['success_ci95_low']:.2f}, {s['success_ci95_high']:.2f}] "
            f"| {_f(s['plan_time_median_s'], 1e3, 1)} / {_f(s['plan_time_p90_s'], 1e3, 1)} "
            f"| {_f(s.get('solve_time_median_s'), 1e3, 1)} / {_f(s.get('solve_time_p90_s'), 1e3, 1)} | {_f(s.get('replans_mean'))} "
            f"| {s['q_evals_per_plan']:.0f} "
            f"| {s['waypoints_mean']:.1f} | {_f(s['plan_length_ratio_median'])} | {_f(s['path_length_ratio_median'])} "
            f"| {s['steps_mean']:.0f} | {_f(s.get('flip_rate'))} | {_f(s.get('stuck_rate'))} | {_f(s.get('timed_out_rate'))} |")
    return "\n".join(rows) + "\n"


def plot_success_by_distance(reports: list[dict], path: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for r in reports:
        pts = [((b["from"] + b["to"]) / 2, b["success_rate"]) for b in r["summary"]["success_by_distance"] if b["success_rate"] is not None]
        if pts:
            ax.plot(*zip(*pts), marker="o", label=f"{r.get('label', r['planner'])} ({r['summary']['success_rate']:.2f})")
    ax.set_xlabel("geodesic start-goal distance (bucket centre)")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def compare(paths: list[str | Path], out_dir: str | Path, tracking_uri: str | None = None, log_mlflow: bool = False,
            experiment: str | None = None) -> tuple[Path, Path]:
    reports = load_reports(paths)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md = out / "comparison.md"
    md.write_text(table(reports))
    png = plot_success_by_distance(reports, out / "success_by_distance.png")
    parent = os.environ.get(PARENT_ENV)
    if log_mlflow and parent:  # inside a tracked multirun: the sweep's parent run gets them
        from mlflow.tracking import MlflowClient

        from analysis.tracking import default_tracking_uri

        client = MlflowClient(tracking_uri or default_tracking_uri())
        client.log_artifact(parent, str(md))
        client.log_artifact(parent, str(png))
    elif log_mlflow:
        from analysis.tracking import MlflowTracker

        tracker = MlflowTracker(experiment or f"evaluate_{reports[0]['env']}", params={"planners": [r["planner"] for r in reports]},
                                tracking_uri=tracking_uri, run_name="comparison", tags={"kind": "comparison"})
        tracker.log_artifact(md)
        tracker.log_artifact(png)
        tracker.close()
    return md, png


class CompareCallback(Callback):
    """Hydra callback: after a multirun of evaluate.py, compare its jobs in the sweep dir."""

    def on_multirun_end(self, config, **kwargs) -> None:
        sweep = Path(config.hydra.sweep.dir)
        if not any(sweep.rglob("evaluation.json")):
            return
        mlflow = config.logger.backend == "mlflow"
        md, _ = compare([sweep], sweep, config.logger.get("tracking_uri"), mlflow, config.logger.get("experiment"))
        print(md.read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("paths", nargs="+", help="sweep dirs or evaluation.json files")
    ap.add_argument("--out", default=None, help="where to write comparison.md and the PNG (default: the first path)")
    ap.add_argument("--mlflow", action="store_true", help="also log both as artifacts of a 'comparison' MLflow run")
    ap.add_argument("--tracking-uri", default=None)
    args = ap.parse_args()
    missing = [p for p in args.paths if not Path(p).exists()]
    if missing:
        ap.error(f"no such file or folder: {', '.join(missing)} (give sweep dirs or evaluation.json files)")
    first = Path(args.paths[0])
    try:
        md, png = compare(args.paths, args.out or (first if first.is_dir() else first.parent), args.tracking_uri, args.mlflow)
    except (FileNotFoundError, json.JSONDecodeError, KeyError) as e:
        ap.error(f"cannot compare {', '.join(args.paths)}: {type(e).__name__}: {e} (give evaluate.py's evaluation.json files "
                 "or the folders that hold them)")
    print(md.read_text())
    print(f"wrote {md} and {png}")


if __name__ == "__main__":
    main()
