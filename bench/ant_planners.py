"""Benchmark (not CI): the paper's comparison on a trained ant, every planner setting on the same pairs.

    python bench/ant_planners.py --checkpoint outputs/ant_fr_s0/checkpoints/best.pt --json bench/results/ant_planners_s0.json
    python bench/ant_planners.py --checkpoint ... --only vanilla rrt_coarse --episodes 100 --pair-seed 777 [hydra overrides ...]

Each setting is one ``evaluate.py`` run (tracked in MLflow, experiment ``evaluate_<env>``, named
after the setting) on ``--episodes`` cross-room pairs drawn with ``--pair-seed`` (the training
runs test on pairs of their own draw, so these are pairs no checkpoint was selected on). Writes
JSON (per setting: the summary, outcomes, plan times, the overrides) and prints the comparison
table (``analysis.compare.table``). Extra arguments are Hydra overrides given to every setting.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from hydra import compose, initialize_config_dir  # noqa: E402

from analysis.compare import table  # noqa: E402
from analysis.evaluate_run import evaluate_from_config  # noqa: E402
from hac.config import register_resolvers  # noqa: E402

# The settings on planner=rrt_fine were measured as planner=rrt, before the top layer's nodes became its default
# (layer 1's nodes, what rrt_fine keeps). Settings measured before planner=rrt re-planned by default (planner.replan)
# and before the PRM sparsified by default pin execute.replan=false / planner.sparsify=null, so that each keeps the meaning its figures had.
SETTINGS = {
    "vanilla": ["planner=vanilla"],
    "vanilla_replan": ["planner=vanilla", "execute.replan=true"],
    # the seed's own settings: layer 0 walks the path, 50 actions a waypoint, no re-planning
    "rrt_paper": ["planner=rrt_paper"],
    "rrt": ["planner=rrt_fine", "execute.replan=false"],
    # layer 0 walks the tree's nodes without restarting at each one, 27 actions a waypoint
    "rrt_l0_keep": ["planner=rrt_fine", "execute.replan=false", "execute.reset_on_waypoint=false", "execute.waypoint_steps=27"],
    "rrt_paper_keep": ["planner=rrt_paper", "execute.reset_on_waypoint=false"],
    "rrt_replan": ["planner=rrt_fine", "planner.tie_tol=0.3", "execute.replan=true"],
    # ours: shortcut the tree's path with layer 1's check; layers 0-1 walk it (H^2 actions a waypoint)
    "rrt_l1": ["planner=rrt_fine", "planner.smooth=true", "planner.smooth_layer=1", "planner.tie_tol=0.3", "execute.replan=false"],
    "rrt_l1_replan": ["planner=rrt_fine", "planner.smooth=true", "planner.smooth_layer=1", "planner.tie_tol=0.3",
                      "execute.replan=true"],
    # ours: the whole hierarchy walks the tree's path, shortcut to hops the top layer deems within
    # smooth_threshold of its own actions (waypoints at the doors instead of one far goal)
    "rrt_top": ["planner=rrt_top", "execute.replan=true", "budget.max_time=0.1"],
    "rrt_top_2s": ["planner=rrt_top", "execute.replan=true"],
    # the same without the shortcut: every tree node is a waypoint (paper VII-A: uneven waypoints tilt ants)
    "rrt_top_nosmooth": ["planner=rrt_top", "planner.smooth=false", "planner.execute_layer=-1", "execute.replan=true",
                         "budget.max_time=0.1"],
    # the same, the layers below finishing their subgoals when the top layer's waypoint changes
    "rrt_top_keep": ["planner=rrt_top", "execute.replan=true", "budget.max_time=0.1", "execute.reset_on_waypoint=false"],
    "prm": ["planner=prm", "planner.sparsify=null"],
    "prm_replan": ["planner=prm", "planner.sparsify=null", "execute.replan=true"],
    "prm_l1": ["planner=prm", "planner.sparsify=null", "planner.layer=1", "planner.max_dist=3.0", "execute.replan=true"],
    # layer 1 walks the roadmap; an ant stuck with no re-plan left is handed to the whole hierarchy
    "prm_l1_fb": ["planner=prm_l1", "planner.max_dist=3.0", "execute.replan=true", "execute.fallback=true"],
    "prm_l1_fb0": ["planner=prm_l1", "planner.max_dist=3.0", "execute.replan=true", "execute.max_replans=0",
                   "execute.fallback=true"],
    "rrt_l1_fb": ["planner=rrt_fine", "planner.smooth=true", "planner.smooth_layer=1", "planner.tie_tol=0.3",
                  "execute.replan=true", "execute.fallback=true", "budget.max_time=0.1"],
    # the ant's tree (rrt_top's), its path shortcut to hops layer 1 deems within 3 of its actions and walked
    # by layers 0-1, with the same hand-over (after the re-plans, or at once: _fb0)
    "rrt_l1s_fb": ["planner=rrt_top", "planner.smooth_layer=1", "planner.smooth_threshold=3.0", "execute.replan=true",
                   "execute.fallback=true", "budget.max_time=0.1"],
    "rrt_l1s_fb0": ["planner=rrt_top", "planner.smooth_layer=1", "planner.smooth_threshold=3.0", "execute.replan=true",
                    "execute.max_replans=0", "execute.fallback=true", "budget.max_time=0.1"],
    # the same tree, every node a waypoint for layers 0-1 (1 m apart), handed over at the first stuck
    "rrt_l1n_fb0": ["planner=rrt_top", "planner.smooth=false", "planner.execute_layer=1", "execute.replan=true",
                    "execute.max_replans=0", "execute.fallback=true", "budget.max_time=0.1"],
    # the same two, tree nodes kept within 0.25 m of where layer 0's buffer has been (no node pressed to a wall)
    "rrt_l1n_sup_fb0": ["planner=rrt_top", "planner.smooth=false", "planner.execute_layer=1", "planner.support_radius=0.25",
                        "execute.replan=true", "execute.max_replans=0", "execute.fallback=true", "budget.max_time=0.1"],
    "rrt_l1s_sup_fb0": ["planner=rrt_l1", "planner.smooth_threshold=3.0", "execute.replan=true", "execute.max_replans=0",
                        "execute.fallback=true", "budget.max_time=0.1"],
    # the best of the seed-0 sweeps on 50 other pairs (bench/results/ant_sweep_l1_s0.json)
    # conf/planner/prm_l1.yaml and rrt_l1.yaml as they are (max_dist 2, smooth_threshold 2)
    "prm_l1_d2_fb": ["planner=prm_l1", "execute.replan=true", "execute.fallback=true"],
    "rrt_l1_t2_fb0": ["planner=rrt_l1", "execute.replan=true", "execute.max_replans=0", "execute.fallback=true",
                      "budget.max_time=0.1"],
    # the same two, a handed-over episode stuck again handed back to the planner (a fresh plan), up to 3 times
    "prm_l1_d2_hb": ["planner=prm_l1", "execute.replan=true", "execute.fallback=true", "execute.handbacks=3"],
    "rrt_l1_t2_hb": ["planner=rrt_l1", "execute.replan=true", "execute.max_replans=0", "execute.fallback=true",
                     "execute.handbacks=3", "budget.max_time=0.1"],
    "rrt_l1_s15_hb": ["planner=rrt_l1", "planner.support_radius=0.15", "execute.replan=true", "execute.max_replans=0",
                      "execute.fallback=true", "execute.handbacks=3", "budget.max_time=0.1"],
    "rrt_l1_t15_hb": ["planner=rrt_l1", "planner.smooth_threshold=1.5", "execute.replan=true", "execute.max_replans=0",
                      "execute.fallback=true", "execute.handbacks=3", "budget.max_time=0.1"],
    # the same, each waypoint but the goal moved onto the nearest buffer state (where the ant has stood)
    "rrt_l1_t15_snap_hb": ["planner=rrt_l1", "planner.smooth_threshold=1.5", "planner.snap_to_support=true",
                           "execute.replan=true", "execute.max_replans=0", "execute.fallback=true", "execute.handbacks=3",
                           "budget.max_time=0.1"],
    # an iteration budget instead of wall time (the same plans in any sitting); 150 iterations took ~0.1 s here.
    # Since planner.connect / planner.block (on in planner=rrt and what inherits it), and with both off: the search before
    "rrt_l1_t15_hb_i150": ["planner=rrt_l1", "planner.smooth_threshold=1.5", "execute.replan=true", "execute.max_replans=0",
                           "execute.fallback=true", "execute.handbacks=3", "budget.max_time=null", "budget.max_iterations=150"],
    "rrt_l1_t2_hb_i150": ["planner=rrt_l1", "execute.replan=true", "execute.max_replans=0", "execute.fallback=true",
                          "execute.handbacks=3", "budget.max_time=null", "budget.max_iterations=150"],
    "rrt_l1_t15_hb_i150_noblock": ["planner=rrt_l1", "planner.smooth_threshold=1.5", "planner.connect=false", "planner.block=false",
                                   "execute.replan=true", "execute.max_replans=0", "execute.fallback=true", "execute.handbacks=3",
                                   "budget.max_time=null", "budget.max_iterations=150"],
    "prm_top": ["planner=prm_top", "execute.replan=true"],
    # the configs as a user gets them, under the names they were measured with (ant_planners_coarse_s*.json):
    # "rrt_as_is" was planner=rrt when it had layer 1's nodes (today's rrt_fine), "rrt_coarse" the top layer's
    # nodes (today's planner=rrt)
    "rrt_as_is": ["planner=rrt_fine"],
    "rrt_coarse": ["planner=rrt"],
    # planner=rrt's path shortcut to the hops layer 1 (the layer that walks it) deems reachable, at its own threshold
    "rrt_smooth_l1": ["planner=rrt", "planner.smooth=true", "planner.smooth_layer=1"],
    "prm_top_keep": ["planner=prm_top", "execute.replan=true", "execute.reset_on_waypoint=false"],
}


def main() -> None:
    register_resolvers()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True, help="a trained checkpoint (file or MLflow run id)")
    ap.add_argument("--only", nargs="+", default=None, choices=sorted(SETTINGS), help="settings to run (default: all)")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--pair-seed", type=int, default=777)
    ap.add_argument("--pairs", default="cross_room", choices=["cross_room", "uniform"], help="uniform for the open arena (ant_reacher)")
    ap.add_argument("--json", default=None, help="JSON path (default bench/results/ant_planners.json); merged with what is there")
    ap.add_argument("--out-dir", default="outputs/ant_planners", help="each setting's evaluate run dir goes under here")
    ap.add_argument("overrides", nargs="*", help="Hydra overrides for every setting, e.g. budget.max_time=1.0")
    args = ap.parse_args()
    path = Path(args.json or ROOT / "bench" / "results" / "ant_planners.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    result = json.loads(path.read_text()) if path.exists() else {"settings": {}}
    result.update({"checkpoint": args.checkpoint, "episodes": args.episodes, "pair_seed": args.pair_seed, "pairs": args.pairs,
                   "machine": {"python": platform.python_version(), "cpus": __import__("os").cpu_count()}})
    reports = []
    for name in args.only or list(SETTINGS):
        over = [f"checkpoint={args.checkpoint}", f"episodes={args.episodes}", f"pair_seed={args.pair_seed}", f"pairs={args.pairs}",
                f"label={name}", "progress=false", *SETTINGS[name], *args.overrides]
        with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
            cfg = compose("evaluate", overrides=over)
        t0 = time.perf_counter()
        rep = evaluate_from_config(cfg, Path(args.out_dir) / name)
        wall = time.perf_counter() - t0
        s = rep["summary"]
        result["settings"][name] = {"overrides": over, "wall_time_s": round(wall, 1), "summary": s,
                                    "env_steps": int(sum(rep["episodes"]["steps"]))}
        reports.append(rep)
        print(f"{name}: success {s['success_rate']:.2f} [{s['success_ci95_low']:.2f}, {s['success_ci95_high']:.2f}] "
              f"outcomes {s['outcomes']} solve median {s['solve_time_median_s'] * 1e3:.1f} ms ({wall:.0f} s)", flush=True)
        path.write_text(json.dumps(result, indent=1))
    print(table(reports))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
