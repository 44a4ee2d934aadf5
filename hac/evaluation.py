"""Test episodes: the hierarchy without noise or subgoal testing, on fixed (start, goal) pairs."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torchrl.envs.utils import step_mdp

from hac import keys
from hac.policy import HierarchicalPolicy


class EvalResult(NamedTuple):
    success_rate: float
    success: torch.Tensor  # (N,) bool, goal reached within the episode's limit
    steps: torch.Tensor  # (N,) steps taken (the limit where the goal was missed)
    trajectory: torch.Tensor | None = None  # (T + 1, record, dim S) states of the first ``record`` episodes


def make_test_pairs(sample_pairs, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` seeded (start, goal) pairs in G, ``(n, dim G), (n, dim G)``, drawn by the env's
    ``sample_pairs(n, generator)`` (the point maze: both uniform over free space)."""
    return sample_pairs(n, torch.Generator().manual_seed(seed))


@torch.no_grad()
def run_test_episodes(policy: HierarchicalPolicy, env, starts: torch.Tensor, goals: torch.Tensor,
                      max_steps: int, record: int = 0) -> EvalResult:
    """Run one episode per pair in ``env`` (a transformed env whose batch size is ``len(starts)``
    and whose base env has ``queue_reset``). ``record``: keep the states of that many first
    episodes (an episode's last state repeats after it ended)."""
    was_exploring = policy.explore
    policy.explore = False
    try:
        n = starts.shape[0]
        env.base_env.queue_reset(starts, goals)
        td = env.reset()
        success = torch.zeros(n, dtype=torch.bool, device=env.device)
        done = torch.zeros(n, dtype=torch.bool, device=env.device)
        steps = torch.full((n,), max_steps, dtype=torch.long, device=env.device)
        states = [td.get(keys.OBS)[:record].cpu()] if record else []
        for t in range(max_steps):
            td = env.step(policy(td))
            if record:
                nxt = td.get((keys.NEXT, keys.OBS))[:record].cpu()
                states.append(torch.where(done[:record, None].cpu(), states[-1], nxt))
            term = td.get((keys.NEXT, keys.TERMINATED)).reshape(n) & ~done
            success |= term
            steps = torch.where(term, t + 1, steps)
            done |= td.get((keys.NEXT, keys.DONE)).reshape(n)
            if bool(done.all()):
                break
            td = step_mdp(td)
        return EvalResult(float(success.float().mean()), success.cpu(), steps.cpu(),
                          torch.stack(states) if record else None)
    finally:
        policy.explore = was_exploring
