"""Benchmark (not CI): what comes before a trained ant's failures (flips, or tilts with ``env.fail_up``).

    python bench/ant_failures.py --checkpoint outputs/<run>/checkpoints/best.pt [--pairs 100] [--pair-seed 777]
        [--json bench/results/ant_failures_<run>.json]

Runs the checkpoint's test episodes on ``--pairs`` fresh pairs (drawn as ``bench/train_ant.py
--fresh-pairs`` draws them, so its success and failure shares are the same figures) and, step by step,
records the torso's height, speed and up-axis, its distance to the nearest wall, and layer 0's goal
(the subgoal it is sent: height and speed). It reports these over the last ``k`` steps before each
failure (k = 3, 10) against the steps of the episodes that did not fail, and when the failures came.
A failure near walls points at contact (the ant climbing a wall); one in the open at the gait.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from omegaconf import OmegaConf
from torchrl.envs.utils import step_mdp

from envs import keys
from envs.grid_maze import wall_rectangles
from hac.checkpoint import load_checkpoint
from hac.config import register_resolvers
from hac.evaluator import make_test_pairs, success_rate
from hac.factory import acting_spec, evaluator_setup


def wall_distance(base, xy: torch.Tensor) -> torch.Tensor:
    """``(n, 2)`` torso (x, y) -> ``(n,)`` metres to the nearest wall cell."""
    rects = wall_rectangles(base.walls).float()  # (R, 4): r0, c0, r1, c1 in cells
    c = base.xy_to_cell(xy.cpu().float())[:, None]
    gap = torch.maximum(rects[None, :, :2] - c, c - rects[None, :, 2:]).clamp(min=0)
    return gap.norm(dim=-1).min(-1).values * base.cell


def record(path: str, n: int, pair_seed: int) -> dict[str, torch.Tensor]:
    """The test episodes of ``path`` on ``n`` pairs, per step ``(T, n)``: torso z, speed, up, wall distance,
    layer 0's goal height and speed; per episode ``(n,)``: the last step, success, failure."""
    state = load_checkpoint(path)
    spec = acting_spec(OmegaConf.create(state["config"]))
    if spec.env.name not in ("ant", "ant_reacher"):
        raise ValueError(f"--checkpoint must be an ant run's (env=ant or ant_reacher), got env={spec.env.name}")
    policy, env = evaluator_setup(spec, n, int(state["config"]["seed"]) + 7)
    policy.agent.load_state_dict(state["agent"])
    policy.explore = False
    starts, goals = make_test_pairs(env.base_env.sample_pairs, n, pair_seed)
    env.base_env.queue_reset(starts, goals)
    td = env.reset()
    limit = spec.env.max_steps
    rows = {name: [] for name in ("z", "speed", "up", "wall", "goal_z", "goal_speed")}
    last = torch.full((n,), limit - 1)
    success, failed, done = (torch.zeros(n, dtype=torch.bool) for _ in range(3))
    for t in range(limit):
        td = policy(td)
        obs, g0 = td.get(keys.OBS).cpu(), td.get(keys.layer_key("goal", 0)).cpu()
        nq = env.base_env.model.nq
        qx, qy = obs[:, 4], obs[:, 5]
        for name, v in (("z", obs[:, 2]), ("speed", obs[:, nq : nq + 2].norm(dim=-1)), ("up", 1 - 2 * (qx**2 + qy**2)),
                        ("wall", wall_distance(env.base_env, obs[:, :2])), ("goal_z", g0[:, 2]),
                        ("goal_speed", g0[:, 3:5].norm(dim=-1))):
            rows[name].append(v)
        td = env.step(td)
        ended = td.get((keys.NEXT, keys.DONE)).reshape(n).cpu() & ~done
        success |= td.get((keys.NEXT, keys.TERMINATED)).reshape(n).cpu() & ended
        failed |= td.get((keys.NEXT, keys.FAILED)).reshape(n).cpu() & ended
        last = torch.where(ended, t, last)
        done |= ended
        if bool(done.all()):
            break
        td = step_mdp(td)
    return {**{k: torch.stack(v) for k, v in rows.items()}, "last": last, "success": success, "failed": failed}


def summarise(rec: dict[str, torch.Tensor]) -> dict:
    t = torch.arange(rec["z"].shape[0])[:, None]
    alive = t <= rec["last"][None]
    calm = alive & ~rec["failed"][None]  # the steps of the episodes that did not fail

    def stats(mask):
        if not bool(mask.any()):
            return None
        return {"steps": int(mask.sum()), "goal_speed_mean": round(float(rec["goal_speed"][mask].mean()), 3),
                "goal_speed_over_1": round(float((rec["goal_speed"][mask] > 1.0).float().mean()), 3),
                "goal_z_mean": round(float(rec["goal_z"][mask].mean()), 3), "z_mean": round(float(rec["z"][mask].mean()), 3),
                "speed_mean": round(float(rec["speed"][mask].mean()), 3), "wall_mean_m": round(float(rec["wall"][mask].mean()), 3),
                "wall_under_1m": round(float((rec["wall"][mask] < 1.0).float().mean()), 3)}

    before = {f"last_{k}": stats(alive & (t > rec["last"][None] - k) & rec["failed"][None]) for k in (3, 10)}
    return {"pairs": int(len(rec["last"])), "success": success_rate(rec["success"]),
            "failed": success_rate(rec["failed"]), "not_failed_steps": stats(calm),
            "before_failure": before, "failure_steps": sorted(int(x) for x in rec["last"][rec["failed"]])}


def main() -> None:
    register_resolvers()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--pairs", type=int, default=100)
    ap.add_argument("--pair-seed", type=int, default=777, help="the pairs' draw (bench/train_ant.py --fresh-pairs: 777)")
    ap.add_argument("--json", default=None, help="default: bench/results/ant_failures_<run folder>.json")
    args = ap.parse_args()
    if args.pairs < 1:
        ap.error(f"--pairs must be >= 1, got {args.pairs}")
    torch.set_num_threads(1)
    out = {"checkpoint": args.checkpoint, "pair_seed": args.pair_seed,
           **summarise(record(args.checkpoint, args.pairs, args.pair_seed))}
    print(json.dumps(out, indent=1))
    path = Path(args.json or f"bench/results/ant_failures_{Path(args.checkpoint).resolve().parents[1].name}.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
