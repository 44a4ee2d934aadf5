"""Benchmark (not CI): train HAC on the MuJoCo ant and report its test-success curve.

    python bench/train_ant.py [--out-dir outputs/ant_four_rooms] [--json bench/results/train_ant.json] [hydra overrides ...]
    python bench/train_ant.py --report-only [--out-dir ...]     # JSON from the run's last checkpoint
    python bench/train_ant.py --report-only --fresh-pairs 100   # + best.pt on 100 pairs it never saw

Defaults to ``env=ant layers=3`` (give ``env=ant_reacher`` etc. as overrides). The run lives in
``--out-dir`` and is tracked in MLflow like any ``train.py`` run; if the folder already holds
``checkpoints/last.pt`` the run resumes from it (replay buffers included), so a run cut short is
continued by running the same command again. Writes JSON: env steps, wall time, env steps/s (with updates), the
test-success curve, the wall time / env steps at which test success first reached 50%, 80%
and 90%, and each layer's Q-map rank correlation with the geodesic distance (``best.pt``). The
JSON is also written from the checkpoint with ``--report-only`` (e.g. while the run is still
going, from its last checkpoint). ``--fresh-pairs N`` also tests ``best.pt`` on N new
pairs drawn like the test pairs (another seed): the best of many test runs on the same 50 pairs
overstates what the agent does, and this figure does not.
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from hydra import compose, initialize_config_dir  # noqa: E402

from analysis.qmap_probe import checkpoint_rank_correlations  # noqa: E402
from analysis.train_run import train_from_config  # noqa: E402
from hac.checkpoint import load_checkpoint  # noqa: E402
from hac.config import register_resolvers  # noqa: E402
from hac.evaluator import first_reach, make_test_pairs, run_test_episodes  # noqa: E402

LEVELS = (0.5, 0.8, 0.9)


def report(state: dict, overrides: list[str]) -> dict:
    curve = [{"env_steps": s, "wall_time": round(w, 1), "success": x} for s, w, x in state["curve"]]
    c = state["counters"]
    first = first_reach([(p["env_steps"], p["wall_time"], p["success"]) for p in curve], LEVELS)
    cfg = state["config"]
    return {
        "overrides": overrides, "seed": cfg["seed"],
        "env": cfg["env"]["name"], "layers": cfg["layers"], "H": cfg["agent"]["H"],
        "env_steps": c["env_steps"], "wall_time": round(c["wall_time"], 1),
        "env_steps_per_s": round(c["env_steps"] / max(c["wall_time"], 1e-9), 1),
        "best_success": c["best_success"], "first_reach": first, "curve": curve,
        "run_id": state.get("run_id"), "config": cfg,
        "machine": {"python": platform.python_version(), "processor": platform.processor(), "cpus": __import__("os").cpu_count()},
    }


def fresh_test(path: Path, n: int, seed: int) -> dict:
    """Test success of the checkpoint at ``path`` on ``n`` pairs drawn with ``seed`` by the run's test env
    (built as the run's own test process builds it)."""
    from omegaconf import OmegaConf

    from hac.factory import acting_spec, evaluator_setup

    state = load_checkpoint(path)
    spec = acting_spec(OmegaConf.create(state["config"]))
    policy, env = evaluator_setup(spec, n, int(state["config"]["seed"]) + 7)
    policy.agent.load_state_dict(state["agent"])
    starts, goals = make_test_pairs(env.base_env.sample_pairs, n, seed)
    res = run_test_episodes(policy, env, starts, goals, spec.env.max_steps)
    return {"checkpoint": str(path), "env_steps": state["counters"]["env_steps"], "pairs": n, "pair_seed": seed,
            "success": res.success_rate, "steps_mean": float(res.steps.float().mean()),
            "failed": None if res.failed is None else float(res.failed.float().mean())}


def main() -> None:
    register_resolvers()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out-dir", default=str(ROOT / "outputs" / "ant_four_rooms"))
    ap.add_argument("--json", default=str(ROOT / "bench" / "results" / "train_ant.json"))
    ap.add_argument("--report-only", action="store_true", help="write the JSON from the run's last checkpoint")
    ap.add_argument("--fresh-pairs", type=int, default=0, help="also test best.pt on this many new pairs")
    ap.add_argument("--pair-seed", type=int, default=777, help="seed of the --fresh-pairs draw (the runs' own: 12345)")
    ap.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. env=ant_reacher train.total_steps=1000000")
    args = ap.parse_args()
    out = Path(args.out_dir)
    last = out / "checkpoints" / "last.pt"
    # replay buffers go into the checkpoints (~0.3 GB), so a resumed run keeps its data
    overrides = ["env=ant", "layers=3", "train.save_buffers=true", *args.overrides]
    if not args.report_only:
        extra = [f"train.resume={last}"] if last.exists() else []
        run_name = f"logger.run_name={out.name}" if not any(o.startswith("logger.run_name") for o in overrides) else None
        with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
            cfg = compose("train", overrides=[*overrides, *([run_name] if run_name else []), *extra])
        res = train_from_config(cfg, out)
        last = res.last_checkpoint
    if not last.exists():
        raise SystemExit(f"no checkpoint at {last}: train first (run without --report-only)")
    prev = Path(args.json)
    if args.report_only and not args.overrides and prev.exists():  # the run's own overrides, not this command's
        overrides = json.loads(prev.read_text()).get("overrides", overrides)
    rep = report(load_checkpoint(last), overrides)
    best = last.parent / "best.pt"
    best = best if best.exists() else last
    rep["qmap_rank_corr"] = checkpoint_rank_correlations(best)  # as bench/train_four_rooms.py: best.pt's layers
    if args.fresh_pairs > 0:
        rep["fresh_test"] = fresh_test(best, args.fresh_pairs, args.pair_seed)
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(args.json).with_suffix(".tmp")
    tmp.write_text(json.dumps(rep, indent=1))
    tmp.replace(args.json)
    print(json.dumps({k: v for k, v in rep.items() if k not in ("curve", "config")}))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
