"""HAC's transitions, cut out of collected frames by pure tensor functions.

Frames are ``(B, T)`` TensorDicts from a collector that resets at each batch (every row starts
an episode at t = 0), holding the env keys and the policy's per-layer keys (``keys.layer_key``).
For layer i, an *action* starts at a step where ``new_i`` is set and ends the step before the
next start (or at an episode end); an action of a layer above 0 still running at the batch end
is dropped.

From the completed actions of layer i come (Levy et al. 2019):
- hindsight action transitions: for i > 0 the action is replaced by the subgoal actually reached
  ``f_{S->V}(s')`` unless layer i-1 reached the proposed one; reward 0 (terminal) if layer i's
  goal is reached at ``s'``, else -1;
- hindsight goal transitions: each hindsight action transition of a window (the <= H actions a
  layer took toward one goal) relabelled with goals achieved later in that window;
- subgoal-testing transitions: a tested subgoal that layer i-1 missed after all H attempts gives
  ``(s, subgoal, -H, terminal)``.

Our addition: an action that ends where the env flags ``failed`` (an ant that flipped over: no
goal can be reached from there) gives ``-H, terminal`` in its hindsight action and goal
transitions, at every layer. Without it such an episode end is a plain truncation, which
bootstraps and so costs nothing.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from tensordict import TensorDict

from envs import keys
from envs.spaces import reached


class HindsightGoals(NamedTuple):
    """Replay-goal choice. ``strategy``: ``"future"`` (goals achieved at or after the transition
    within its window), ``"final"`` (the window's last achieved goal), ``"final_future"`` (the
    final one plus ``n_goals - 1`` future ones, as the original code does)."""

    strategy: str = "final_future"
    n_goals: int = 3




class LayerActions(NamedTuple):
    """Completed actions of one layer, flattened to ``(N, ...)``."""

    state: torch.Tensor  # s at the start
    action: torch.Tensor  # the proposed action / subgoal
    goal: torch.Tensor  # the layer's goal
    next_state: torch.Tensor  # s' when the action completed
    test: torch.Tensor  # bool: the subgoal was tested
    attempt: torch.Tensor  # index of the action within its window
    window: torch.Tensor  # window id, 0..W-1
    lower_attempt_end: torch.Tensor  # layer i-1's attempt index at the end (-1 for layer 0)
    failed: torch.Tensor  # bool: the action ended in the env's ``failed`` flag (all False where there is none)


def next_start(new: torch.Tensor) -> torch.Tensor:
    """``(B, T)`` bool -> ``(B, T)`` long: index of the next start strictly after t (T if none)."""
    B, T = new.shape
    idx = torch.where(new, torch.arange(T, device=new.device).expand(B, T), T)
    shifted = torch.cat([idx[:, 1:], torch.full((B, 1), T, device=new.device, dtype=idx.dtype)], 1)
    return shifted.flip(1).cummin(1).values.flip(1)


def layer_actions(frames: TensorDict, i: int) -> LayerActions:
    """Completed actions of layer ``i`` in ``frames (B, T)``."""
    new = frames.get(keys.layer_key("new", i))
    B, T = new.shape
    done = frames.get((keys.NEXT, keys.DONE)).reshape(B, T)
    nxt = next_start(new)
    # a layer-0 action lasts one step; above, the end is known once the next start or the episode end is seen
    complete = new if i == 0 else new & ((nxt < T) | done[:, -1:])
    t1 = (nxt - 1).clamp(max=T - 1)
    b_idx, t0 = torch.nonzero(complete, as_tuple=True)
    t_end = t1[b_idx, t0]
    attempt = frames.get(keys.layer_key("attempt", i))
    window_start = new & (attempt == 0)
    window_local = window_start.long().cumsum(1) - 1  # (B, T), valid where an action runs
    wid = b_idx * T + window_local[b_idx, t0]
    _, window = torch.unique(wid, return_inverse=True)
    obs, next_obs = frames.get(keys.OBS), frames.get((keys.NEXT, keys.OBS))
    if i > 0:
        lower = frames.get(keys.layer_key("attempt", i - 1))[b_idx, t_end]
    else:
        lower = torch.full_like(t0, -1)
    failed = frames.get((keys.NEXT, keys.FAILED), None)
    failed = torch.zeros_like(t0, dtype=torch.bool) if failed is None else failed.reshape(B, T)[b_idx, t_end]
    return LayerActions(
        state=obs[b_idx, t0],
        action=frames.get(keys.layer_key("act", i))[b_idx, t0],
        goal=frames.get(keys.layer_key("goal", i))[b_idx, t0],
        next_state=next_obs[b_idx, t_end],
        test=frames.get(keys.layer_key("test", i))[b_idx, t0],
        attempt=attempt[b_idx, t0],
        window=window,
        lower_attempt_end=lower,
        failed=failed,
    )


def _pack(state, goal, action, reward, next_state, done) -> TensorDict:
    return TensorDict(
        {keys.T_STATE: state, keys.T_GOAL: goal, keys.T_ACTION: action, keys.T_REWARD: reward,
         keys.T_NEXT_STATE: next_state, keys.T_DONE: done},
        batch_size=[state.shape[0]],
    )


def _reward_done(ok: torch.Tensor, failed: torch.Tensor, H: int) -> tuple[torch.Tensor, torch.Tensor]:
    """HAC's reward (0 on reaching, else -1) and terminal flag, with a failure -H and terminal."""
    reward = torch.where(failed, torch.full_like(ok, -float(H), dtype=torch.float32), ok.float() - 1.0)
    return reward, ok | failed


def hindsight_actions(acts: LayerActions, i: int, agent) -> torch.Tensor:
    """The action to store: for ``i > 0`` the subgoal reached, unless layer i-1 hit the proposed one."""
    if i == 0:
        return acts.action
    sp = agent.spaces
    achieved = sp.f_state_to_subgoal(acts.next_state)
    hit = reached(achieved, acts.action, sp.subgoal_threshold)
    return torch.where(hit.unsqueeze(-1), acts.action, achieved)


def hindsight_action_transitions(acts: LayerActions, i: int, agent) -> TensorDict:
    ok = reached(agent.achieved(i, acts.next_state), acts.goal, agent.goal_threshold(i))
    reward, done = _reward_done(ok, acts.failed, agent.H)
    return _pack(acts.state, acts.goal, hindsight_actions(acts, i, agent), reward, acts.next_state, done)


def hindsight_goal_transitions(acts: LayerActions, i: int, agent, her: HindsightGoals,
                               generator: torch.Generator | None = None) -> TensorDict:
    """Every hindsight action transition relabelled with ``her.n_goals`` goals achieved later in its window."""
    n = acts.state.shape[0]
    if n == 0 or her.n_goals == 0:
        return _pack(acts.state[:0], acts.goal[:0], acts.action[:0], acts.state.new_zeros(0),
                     acts.next_state[:0], torch.zeros(0, dtype=torch.bool, device=acts.state.device))
    achieved = agent.achieved(i, acts.next_state)  # (N, dg)
    W = int(acts.window.max()) + 1
    length = torch.bincount(acts.window, minlength=W)  # actions per window
    H = int(acts.attempt.max()) + 1
    padded = achieved.new_zeros(W, H, achieved.shape[-1])
    padded[acts.window, acts.attempt] = achieved
    last = length[acts.window] - 1  # (N,)
    action = hindsight_actions(acts, i, agent)
    goals = []
    for j in range(her.n_goals):
        if her.strategy == "final" or (her.strategy == "final_future" and j == 0):
            m = last
        else:
            u = torch.rand(n, generator=generator, device=acts.state.device)
            m = acts.attempt + (u * (last - acts.attempt + 1)).long().clamp(max=H)
            m = torch.minimum(m, last)
        goals.append(padded[acts.window, m])
    goal = torch.cat(goals)
    rep = lambda x: x.repeat(her.n_goals, *[1] * (x.dim() - 1))  # noqa: E731
    ok = reached(rep(achieved), goal, agent.goal_threshold(i))
    reward, done = _reward_done(ok, rep(acts.failed), agent.H)
    return _pack(rep(acts.state), goal, rep(action), reward, rep(acts.next_state), done)


def subgoal_test_transitions(acts: LayerActions, i: int, agent) -> TensorDict:
    """``(s, subgoal, -H, terminal)`` for tested subgoals that layer i-1 missed with all H attempts."""
    if i == 0:
        keep = torch.zeros_like(acts.test)
    else:
        hit = reached(agent.spaces.f_state_to_subgoal(acts.next_state), acts.action, agent.spaces.subgoal_threshold)
        keep = acts.test & ~hit & (acts.lower_attempt_end == agent.H - 1)
    m = int(keep.sum())
    return _pack(acts.state[keep], acts.goal[keep], acts.action[keep],
                 torch.full((m,), -float(agent.H), device=acts.state.device), acts.next_state[keep],
                 torch.ones(m, dtype=torch.bool, device=acts.state.device))


def layer_transitions(frames: TensorDict, i: int, agent, her: HindsightGoals,
                      generator: torch.Generator | None = None) -> TensorDict:
    """All of layer i's transitions from a batch of frames, ready for its replay buffer."""
    acts = layer_actions(frames, i)
    return torch.cat([
        hindsight_action_transitions(acts, i, agent),
        hindsight_goal_transitions(acts, i, agent, her, generator),
        subgoal_test_transitions(acts, i, agent),
    ])
