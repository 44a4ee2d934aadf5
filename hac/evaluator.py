"""Test episodes: the hierarchy without noise or subgoal testing, on fixed (start, goal) pairs."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torchrl.envs.utils import step_mdp

from envs import keys
from hac.policy import HierarchicalPolicy


class EvalResult(NamedTuple):
    success_rate: float
    success: torch.Tensor  # (N,) bool, goal reached within the episode's limit
    steps: torch.Tensor  # (N,) steps taken (the limit where the goal was missed)
    trajectory: torch.Tensor | None = None  # (T + 1, record, dim S) states of the first ``record`` episodes
    failed: torch.Tensor | None = None  # (N,) bool, the episode ended in the env's failure (an ant that flipped);
                                        # None: the env has no failures


def success_rate(success: torch.Tensor) -> float:
    """The share of ``success`` (bools) that is true, exactly: 45 of 50 is 0.9 (a float32 mean gives
    0.89999998, which a ``>= 0.9`` reads as not there)."""
    return int(success.sum()) / max(success.numel(), 1)


def reached(rate: float, level: float) -> bool:
    """``rate >= level``, for a test success that may be float32-rounded (curves saved before
    ``success_rate``: 45 of 50 stored as 0.89999998)."""
    return rate >= level - 1e-6


def first_reach(curve, levels=(0.5, 0.8, 0.9)) -> dict[str, dict | None]:
    """Per level (keyed ``"90%"``), the env steps and wall time of the first point of ``curve`` whose
    test success ``reached`` it, or None: ``curve`` holds ``(env_steps, wall_time, success)`` triples
    (``hac.training.CurvePoint``s)."""
    out = {}
    for lv in levels:
        hit = next((p for p in curve if reached(p[2], lv)), None)
        out[f"{round(lv * 100)}%"] = None if hit is None else {"wall_time": round(hit[1], 2), "env_steps": hit[0]}
    return out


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
        failed = None
        states = [td.get(keys.OBS)[:record].cpu()] if record else []
        for t in range(max_steps):
            td = env.step(policy(td))
            if record:
                nxt = td.get((keys.NEXT, keys.OBS))[:record].cpu()
                states.append(torch.where(done[:record, None].cpu(), states[-1], nxt))
            term = td.get((keys.NEXT, keys.TERMINATED)).reshape(n) & ~done
            success |= term
            steps = torch.where(term, t + 1, steps)
            fail = td.get((keys.NEXT, keys.FAILED), None)
            if fail is not None:
                failed = (torch.zeros_like(done) if failed is None else failed) | (fail.reshape(n) & ~done)
            done |= td.get((keys.NEXT, keys.DONE)).reshape(n)
            if bool(done.all()):
                break
            td = step_mdp(td)
        return EvalResult(success_rate(success), success.cpu(), steps.cpu(),
                          torch.stack(states) if record else None, None if failed is None else failed.cpu())
    finally:
        policy.explore = was_exploring


class AsyncEvaluator:
    """Test episodes in a worker process, so the trainer keeps updating while they run.

    ``build()`` (picklable; run in the worker) returns ``(policy, env)`` as ``run_test_episodes``
    takes them. ``submit(tag, agent_state)`` queues a test run of those weights (an
    ``agent.state_dict()``; sent as bytes, so later updates cannot touch it); ``results()`` returns
    the ``(tag, EvalResult)`` pairs finished so far, in submission order, waiting for the oldest one
    while more than ``max_pending`` are queued (or for all of them with ``wait=True``).
    """

    def __init__(self, build, starts: torch.Tensor, goals: torch.Tensor, max_steps: int, record: int = 0,
                 max_pending: int = 2, num_threads: int = 1):
        import multiprocessing as mp
        import os

        self.build = build
        ctx = mp.get_context("spawn")  # never fork a process that holds torch threads
        self._requests, self._replies = ctx.Queue(), ctx.Queue()
        self._proc = ctx.Process(target=_serve, daemon=True, name="hac-evaluator",
                                 args=(build, starts, goals, max_steps, record, num_threads, self._requests, self._replies,
                                       os.getpid()))
        self._proc.start()
        self.max_pending, self.pending = max_pending, 0

    def submit(self, tag, agent_state: dict) -> None:
        import io

        buf = io.BytesIO()
        torch.save(agent_state, buf)
        self._requests.put((tag, buf.getvalue()))
        self.pending += 1

    def _get(self, block: bool):
        import queue

        while True:
            try:
                reply = self._replies.get(timeout=1.0) if block else self._replies.get_nowait()
            except queue.Empty:
                if not block:
                    return None
                if not self._proc.is_alive():
                    raise RuntimeError(f"the evaluator process died (exit code {self._proc.exitcode})") from None
                continue
            if isinstance(reply, BaseException):
                raise RuntimeError("the evaluator process failed") from reply
            self.pending -= 1
            return reply

    def results(self, wait: bool = False) -> list[tuple[object, EvalResult]]:
        out = []
        while self.pending:
            reply = self._get(block=wait or self.pending > self.max_pending)
            if reply is None:
                break
            out.append(reply)
        return out

    def close(self) -> None:
        if self._proc.is_alive():
            self._requests.put(None)
            self._proc.join(timeout=10)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join()


def _serve(build, starts, goals, max_steps, record, num_threads, requests, replies, parent_pid: int) -> None:
    """The evaluator process: load each submitted state, run the test episodes, send the result;
    it ends by itself if the trainer dies without closing it."""
    import io

    from hac.lifeline import exit_with_parent

    exit_with_parent(parent_pid)
    torch.set_num_threads(num_threads)
    try:
        policy, env = build()
        while (request := requests.get()) is not None:
            tag, blob = request
            policy.agent.load_state_dict(torch.load(io.BytesIO(blob), map_location=policy.agent.device, weights_only=True))
            replies.put((tag, run_test_episodes(policy, env, starts, goals, max_steps, record)))
    except Exception:  # reported to the trainer, which raises it
        import traceback

        replies.put(RuntimeError(traceback.format_exc()))
