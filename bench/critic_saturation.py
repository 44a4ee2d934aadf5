"""Benchmark (not CI): how far each layer's actor drives its sigmoid critic's logit.

    python bench/critic_saturation.py outputs/<run>/checkpoints/last.pt [more checkpoints ...]
        [--samples 4096] [--json bench/results/critic_saturation_<name>.json]

For each layer of a checkpoint saved with ``train.save_buffers=true``, draws ``--samples`` transitions
from its replay buffer and compares the critic's logit ``z`` (``Q = -H sigmoid(z)``) at the actor's own
action ``pi(s, g)`` with ``z`` at the buffer's action: quantiles, the share below ``-8`` (``Q`` within
``H e^-8`` of 0: "the goal in no actions") and the mean ``Q`` of each. With ``agent.critic_loss=mse`` the
critic's gradient at a logit carries ``sigmoid'(z)``, so a logit the actor pushed that far is out of
every target's reach; ``agent.critic_loss=bce`` keeps it within reach.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from envs import keys
from hac.checkpoint import load_checkpoint
from hac.factory import agent_from_checkpoint

LEVELS = (0.01, 0.1, 0.5, 0.9)
SATURATED = -8.0


def _summary(z: torch.Tensor, H: int) -> dict:
    flat = z.flatten()
    return {"quantiles": dict(zip(map(str, LEVELS), [round(v, 2) for v in flat.quantile(torch.tensor(LEVELS)).tolist()])),
            "share_below_-8": round(float((flat < SATURATED).float().mean()), 4),
            "q_mean": round(float((-H * torch.sigmoid(z)).mean()), 3)}


def saturation(path: str, samples: int, seed: int = 0) -> dict:
    state = load_checkpoint(path, required=("buffers",))
    agent, _ = agent_from_checkpoint(state, "cpu")
    torch.manual_seed(seed)
    out = {"checkpoint": path, "env_steps": int(state["counters"]["env_steps"]),
           "critic_loss": state.get("config", {}).get("agent", {}).get("critic_loss", "mse"), "layers": []}
    for la in agent.layers:
        if not hasattr(la.critic, "logits"):
            raise SystemExit(f"{path}: layer {la.index}'s critic is not a sigmoid critic (agent.critic=distributional)")
        if len(la.buffer) == 0:
            raise SystemExit(f"{path}: layer {la.index}'s replay buffer is empty: give a checkpoint saved with train.save_buffers=true")
        b = la.buffer.sample(samples)
        s, g, a = b[keys.T_STATE], b[keys.T_GOAL], b[keys.T_ACTION]
        with torch.no_grad():
            out["layers"].append({"layer": la.index, "actor": _summary(la.critic.logits(s, g, la.actor(s, g)), la.H),
                                  "buffer": _summary(la.critic.logits(s, g, a), la.H)})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--samples", type=int, default=4096)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = [saturation(p, args.samples) for p in args.checkpoints]
    for r in rows:
        print(f"{r['checkpoint']} ({r['env_steps']} env steps, critic_loss={r['critic_loss']})")
        for la in r["layers"]:
            for where in ("actor", "buffer"):
                d = la[where]
                print(f"  layer {la['layer']} z at the {where:6s} action: quantiles {list(d['quantiles'].values())}, "
                      f"{d['share_below_-8']:.0%} below -8, mean Q {d['q_mean']}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"rows": rows}, indent=1))
        print("wrote", args.json)


if __name__ == "__main__":
    main()
