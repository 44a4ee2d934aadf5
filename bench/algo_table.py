"""Benchmark table (not CI): the layers' learning algorithms side by side, from ``train_four_rooms.py`` JSONs
(one per variant, its seeds inside) or ``train_ant.py`` JSONs (one per seed, grouped as ``name=a.json,b.json``).

    python bench/train_four_rooms.py --seeds 0 1 2 3 4 --out runs/ddpg.json <overrides>   # one file per variant
    python bench/algo_table.py runs/ddpg.json runs/sac.json ... --out bench/results/algo_table.json
    python bench/algo_table.py sac=runs/sac_s0.json,runs/sac_s1.json ddpg=runs/ddpg_s0.json,...   # train_ant.py runs

Per variant (one JSON each, named after the file): seeds that reached 50 / 80 / 90% test success,
the median and worst env steps and wall time to each level over the seeds (a seed that never got
there counts as worse than any that did), env steps/s, and the mean Q-map rank correlation per
layer. Prints a markdown table and writes the rows as JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from hac.evaluator import first_reach  # noqa: E402

LEVELS = ("50%", "80%", "90%")


def run_first_reach(run: dict) -> dict:
    """The run's env steps / wall time first at each level, from its curve where it has one (read with
    ``hac.evaluator.reached``: the files written before it missed a float32-rounded 0.9)."""
    if not run.get("curve"):
        return run["first_reach"]
    return first_reach([(p["env_steps"], p["wall_time"], p["success"]) for p in run["curve"]], [int(lv[:-1]) / 100 for lv in LEVELS])


def row(name: str, report: dict) -> dict:
    runs = [{**r, "first_reach": run_first_reach(r)} for r in report["runs"]]
    out = {"variant": name, "overrides": report["overrides"], "seeds": [r["seed"] for r in runs],
           "env_steps_per_s": round(statistics.median(r["env_steps_per_s"] for r in runs), 1)}
    for lv in LEVELS:
        hits = [r["first_reach"][lv] for r in runs]
        got = [h for h in hits if h is not None]
        out[lv] = {
            "reached": len(got),
            "env_steps_median": statistics.median(h["env_steps"] for h in got) if len(got) * 2 > len(runs) else None,
            "env_steps_worst": max(h["env_steps"] for h in got) if len(got) == len(runs) else None,
            "wall_time_median": statistics.median(h["wall_time"] for h in got) if len(got) * 2 > len(runs) else None,
            "wall_time_worst": max(h["wall_time"] for h in got) if len(got) == len(runs) else None,
        }
    corr = [r.get("qmap_rank_corr") for r in runs if r.get("qmap_rank_corr")]
    out["qmap_rank_corr_mean"] = [round(statistics.mean(c[i] for c in corr), 3) for i in range(len(corr[0]))] if corr else None
    out["best_success_median"] = round(statistics.median(r["best_success"] for r in runs), 3)
    out["per_seed"] = [{"seed": r["seed"], "first_reach": r["first_reach"], "best_success": round(r["best_success"], 3),
                        "env_steps_per_s": r["env_steps_per_s"], "qmap_rank_corr": r.get("qmap_rank_corr")} for r in runs]
    return out


def load_variant(arg: str) -> tuple[str, dict]:
    """``path``: a ``train_four_rooms.py`` JSON, named after its file; ``name=path,path,...``: one
    ``train_ant.py`` JSON per seed, made into the same form."""
    if "=" not in arg:
        return Path(arg).stem.removeprefix("table_"), json.loads(Path(arg).read_text())
    name, paths = arg.split("=", 1)
    reps = [json.loads(Path(p).read_text()) for p in paths.split(",") if p]
    if not reps:
        raise SystemExit(f"variant {name!r} names no JSON file: give {name}=a.json,b.json")
    runs = [{**r, "seed": r.get("seed", r["config"]["seed"])} for r in reps]
    return name, {"overrides": reps[0]["overrides"], "runs": runs}


def _cell(x: dict) -> str:
    if x["env_steps_median"] is None:
        return f"{x['reached']} seeds"
    worst = "-" if x["env_steps_worst"] is None else f"{x['env_steps_worst'] / 1e3:.0f}k / {x['wall_time_worst']:.0f} s"
    return f"{x['reached']}: {x['env_steps_median'] / 1e3:.0f}k / {x['wall_time_median']:.0f} s (worst {worst})"


def markdown(rows: list[dict]) -> str:
    head = ["variant", *[f"to {lv}: seeds, median env steps / wall time" for lv in LEVELS], "env steps/s",
            "best (median)", "Q-map rank corr per layer"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join([r["variant"], *[_cell(r[lv]) for lv in LEVELS], f"{r['env_steps_per_s']:.0f}",
                                        f"{r['best_success_median']:.2f}", str(r["qmap_rank_corr_mean"])]) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("reports", nargs="+", help="train_four_rooms.py JSON files, one per variant, or name=a.json,b.json (train_ant.py runs)")
    ap.add_argument("--out", default=None, help="write the rows (and the markdown) as JSON here")
    args = ap.parse_args()
    rows = [row(*load_variant(p)) for p in args.reports]
    text = markdown(rows)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({"rows": rows, "markdown": text}, indent=1))
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
