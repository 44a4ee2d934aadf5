"""A sweep's summary from MLflow: one markdown table and one figure, logged to the parent run.

    python -m analysis.sweep <sweep dir | parent run id> [--tracking-uri sqlite:///...]

Evaluation sweeps: success rate with its 95% interval, planning time and path-length ratio per
setting; a heatmap of success over two swept axes (a line plot for one). Training sweeps (e.g.
seeds x layers): final and best test success per job, and learning curves averaged over seeds
with a min-max band. Failed jobs are listed with status FAILED.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

PARENT_FILE = "mlflow_parent_run.txt"  # in a tracked sweep's folder: the parent run's id

EVAL_COLUMNS = (("success_rate", "success"), ("success_ci95_low", "ci low"), ("success_ci95_high", "ci high"),
                ("plan_time_median_s", "plan time median (s)"), ("plan_time_p90_s", "plan time p90 (s)"),
                ("path_length_ratio_median", "path / geodesic"), ("flip_rate", "flipped"), ("stuck_rate", "stuck"),
                ("timed_out_rate", "timed out"))


def _num(v: str):
    try:
        return float(v)
    except ValueError:
        return v


def _ordered(values) -> list:
    return sorted(values, key=lambda v: (isinstance(v, str), v if not isinstance(v, str) else 0.0, str(v)))


def child_runs(client, parent_run_id: str) -> list:
    parent = client.get_run(parent_run_id)
    runs = client.search_runs([parent.info.experiment_id], filter_string=f"tags.mlflow.parentRunId = '{parent_run_id}'",
                              max_results=5000)
    return sorted(runs, key=lambda r: r.info.run_name or "")


def _swept(run) -> dict:
    return {k[len("sweep."):]: v for k, v in run.data.tags.items() if k.startswith("sweep.")}


def _fmt(x) -> str:
    return "-" if x is None or x != x else (f"{x:.3g}" if isinstance(x, float) else str(x))


def table(rows: list[dict], keys: list[str], columns) -> str:
    head = "| " + " | ".join([*keys, "status", *(c for _, c in columns)]) + " |"
    out = [head, "|---" * (len(keys) + 1 + len(columns)) + "|"]
    for r in rows:
        cells = [r["swept"].get(k, "") for k in keys] + [r["status"]] + [_fmt(r["metrics"].get(m)) for m, _ in columns]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def _plot_eval(rows, keys, path: Path) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    varying = [k for k in keys if len({r["swept"].get(k) for r in rows}) > 1]
    ok = [r for r in rows if "success_rate" in r["metrics"]]
    if not varying or not ok:
        return None
    fig, ax = plt.subplots(figsize=(6, 4.5))
    if len(varying) == 1:
        k = varying[0]
        pts = sorted((_num(r["swept"][k]), r["metrics"]["success_rate"]) for r in ok)
        ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o")
        ax.set_xlabel(k)
        ax.set_ylabel("success rate")
        ax.set_ylim(-0.05, 1.05)
    else:
        kx, ky = varying[:2]
        xs = _ordered({_num(r["swept"][kx]) for r in rows})
        ys = _ordered({_num(r["swept"][ky]) for r in rows})
        cells = defaultdict(list)
        for r in ok:
            cells[(_num(r["swept"][kx]), _num(r["swept"][ky]))].append(r["metrics"]["success_rate"])
        import numpy as np

        grid = np.full((len(ys), len(xs)), np.nan)
        for (x, y), v in cells.items():
            grid[ys.index(y), xs.index(x)] = sum(v) / len(v)
        im = ax.imshow(grid, vmin=0, vmax=1, cmap="viridis", origin="lower", aspect="auto")
        for i in range(len(ys)):
            for j in range(len(xs)):
                if grid[i, j] == grid[i, j]:
                    ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", color="w" if grid[i, j] < 0.6 else "k", fontsize=9)
        ax.set_xticks(range(len(xs)), [str(x) for x in xs])
        ax.set_yticks(range(len(ys)), [str(y) for y in ys])
        ax.set_xlabel(kx)
        ax.set_ylabel(ky)
        fig.colorbar(im, ax=ax, label="success rate" + (" (mean over other axes)" if len(varying) > 2 else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _plot_curves(client, runs, keys, path: Path) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    groups = defaultdict(list)
    for run in runs:
        hist = client.get_metric_history(run.info.run_id, "test/success")
        if hist:
            label = ", ".join(f"{k}={v}" for k, v in sorted(_swept(run).items()) if k != "seed") or "all"
            groups[label].append(sorted((m.step, m.value) for m in hist))
    if not groups:
        return None
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, curves in sorted(groups.items()):
        steps = sorted({s for c in curves for s, _ in c})
        vals = np.array([np.interp(steps, [s for s, _ in c], [v for _, v in c]) for c in curves])
        line = ax.plot(steps, vals.mean(0), label=f"{label} ({len(curves)} seeds)")[0]
        ax.fill_between(steps, vals.min(0), vals.max(0), color=line.get_color(), alpha=0.2)
    ax.set_xlabel("env steps")
    ax.set_ylabel("test success")
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def summarize_sweep(parent_run_id: str, out_dir: str | Path, tracking_uri: str | None = None, parent=None) -> dict:
    """Write ``sweep_table.md`` and a figure into ``out_dir`` and log both to the parent run."""
    from mlflow.tracking import MlflowClient

    from analysis.tracking import default_tracking_uri

    client = MlflowClient(tracking_uri or default_tracking_uri())
    runs = child_runs(client, parent_run_id)
    rows = [{"swept": _swept(r), "status": r.info.status, "metrics": dict(r.data.metrics), "run": r} for r in runs]
    all_keys = sorted({k for r in rows for k in r["swept"]})
    keys = [k for k in all_keys if len({r["swept"].get(k) for r in rows}) > 1] or all_keys  # the swept axes
    fixed = {k: rows[0]["swept"].get(k) for k in all_keys if k not in keys}
    evaluation = any("success_rate" in r["metrics"] for r in rows)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if evaluation:
        md = table(rows, keys, EVAL_COLUMNS)
        fig = _plot_eval(rows, keys, out / "sweep_heatmap.png")
    else:
        for r in rows:
            hist = client.get_metric_history(r["run"].info.run_id, "test/success")
            r["metrics"] = {"final": hist[-1].value if hist else None, "best": max((m.value for m in hist), default=None),
                            "steps": float(max((m.step for m in hist), default=0))}
        md = table(rows, keys, (("final", "final test success"), ("best", "best test success"), ("steps", "env steps")))
        fig = _plot_curves(client, runs, keys, out / "sweep_curves.png")
    if fixed:
        md = "Same in every job: " + ", ".join(f"`{k}={v}`" for k, v in fixed.items()) + "\n\n" + md
    (out / "sweep_table.md").write_text(md)
    for f in (out / "sweep_table.md", fig):
        if f is not None:
            if parent is not None:
                parent.log_artifact(f)
            else:
                client.log_artifact(parent_run_id, str(f))
    return {"table": md, "figure": fig, "jobs": len(rows), "failed": sum(r["status"] == "FAILED" for r in rows)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sweep", help="a sweep dir (holding mlflow_parent_run.txt) or the parent run id")
    ap.add_argument("--tracking-uri", default=None)
    ap.add_argument("--out", default=None, help="where to write the table and figure (default: the sweep dir, or .)")
    args = ap.parse_args()
    p = Path(args.sweep)
    if p.is_dir():
        if not (p / PARENT_FILE).exists():
            raise SystemExit(f"{p} has no {PARENT_FILE}: was the sweep run with logger=mlflow?")
        parent, out = (p / PARENT_FILE).read_text().strip(), args.out or p
    else:
        parent, out = args.sweep, args.out or "."
    s = summarize_sweep(parent, out, args.tracking_uri)
    print(s["table"])
    print(f"{s['jobs']} jobs, {s['failed']} failed; wrote {Path(out) / 'sweep_table.md'} and {s['figure']}")


if __name__ == "__main__":
    main()
