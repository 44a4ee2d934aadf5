"""HAC's transitions on a hand-built two-layer trajectory (H = 2), values worked out by hand.

Positions (row, col): s0=(0.5,0.5) s1=(0.5,1.0) s2=(0.5,1.9) s3=(0.5,2.9) s4=(0.5,3.8).
Layer 1 (top, goal g=(10.5,10.5)) proposes v0=(0.5,2.0) at t=0 (reached at s2) and v1=(5,5) at
t=2 (tested; missed after layer 0's 2 attempts). Layer 0 acts every step; thresholds 0.5.
"""

import pytest
import torch
from tensordict import TensorDict

from envs import keys
from hac.transitions import (
    HindsightGoals,
    hindsight_action_transitions,
    hindsight_goal_transitions,
    layer_actions,
    layer_transitions,
    next_start,
    subgoal_test_transitions,
)
from tests.helpers import make_agent

S = torch.tensor([[0.5, 0.5], [0.5, 1.0], [0.5, 1.9], [0.5, 2.9], [0.5, 3.8]])
V0, V1, G = torch.tensor([0.5, 2.0]), torch.tensor([5.0, 5.0]), torch.tensor([10.5, 10.5])
A0 = torch.tensor([[0.0, 0.5], [0.0, 0.9], [0.0, 1.0], [0.0, 0.9]])


def frames(episode_ends: bool = True) -> TensorDict:
    T = 4
    f = lambda x: x.unsqueeze(0)  # noqa: E731 - batch of one env
    td = TensorDict({
        keys.OBS: f(S[:4]),
        keys.layer_key("new", 1): f(torch.tensor([True, False, True, False])),
        keys.layer_key("attempt", 1): f(torch.tensor([0, 0, 1, 1])),
        keys.layer_key("act", 1): f(torch.stack([V0, V0, V1, V1])),
        keys.layer_key("goal", 1): f(G.expand(T, 2)),
        keys.layer_key("test", 1): f(torch.tensor([False, False, True, True])),
        keys.layer_key("new", 0): f(torch.ones(T, dtype=torch.bool)),
        keys.layer_key("attempt", 0): f(torch.tensor([0, 1, 0, 1])),
        keys.layer_key("act", 0): f(A0),
        keys.layer_key("goal", 0): f(torch.stack([V0, V0, V1, V1])),
        keys.layer_key("test", 0): f(torch.zeros(T, dtype=torch.bool)),
        (keys.NEXT, keys.OBS): f(S[1:]),
        (keys.NEXT, keys.DONE): f(torch.tensor([False, False, False, episode_ends]).unsqueeze(-1)),
    }, batch_size=[1, T])
    return td


@pytest.fixture
def agent():
    return make_agent(k=2, H=2)


def test_next_start():
    new = torch.tensor([[True, False, True, False], [True, True, True, True]])
    assert next_start(new).tolist() == [[2, 2, 4, 4], [1, 2, 3, 4]]


def test_layer_actions(agent):
    a1 = layer_actions(frames(), 1)
    assert torch.equal(a1.state, S[[0, 2]]) and torch.equal(a1.next_state, S[[2, 4]])
    assert torch.equal(a1.action, torch.stack([V0, V1])) and a1.attempt.tolist() == [0, 1]
    assert a1.window.tolist() == [0, 0] and a1.lower_attempt_end.tolist() == [1, 1]
    a0 = layer_actions(frames(), 0)
    assert torch.equal(a0.next_state, S[1:]) and a0.window.tolist() == [0, 0, 1, 1]


def test_action_running_at_batch_end_is_dropped(agent):
    assert layer_actions(frames(episode_ends=False), 1).state.shape[0] == 1  # v1 not finished yet
    assert layer_actions(frames(episode_ends=False), 0).state.shape[0] == 4  # a primitive action always is


def test_hindsight_action_transitions(agent):
    tr = hindsight_action_transitions(layer_actions(frames(), 1), 1, agent)
    # v0 was reached: kept; v1 was missed: replaced by the subgoal reached, s4
    assert torch.equal(tr[keys.T_ACTION], torch.stack([V0, S[4]]))
    assert tr[keys.T_REWARD].tolist() == [-1.0, -1.0] and tr[keys.T_DONE].tolist() == [False, False]
    tr0 = hindsight_action_transitions(layer_actions(frames(), 0), 0, agent)
    assert torch.equal(tr0[keys.T_ACTION], A0)  # primitive actions are never relabelled
    assert tr0[keys.T_REWARD].tolist() == [-1.0, 0.0, -1.0, -1.0]  # only s2 is within 0.5 of its goal v0
    assert tr0[keys.T_DONE].tolist() == [False, True, False, False]


def test_subgoal_test_transitions(agent):
    tr = subgoal_test_transitions(layer_actions(frames(), 1), 1, agent)
    assert tr.shape == (1,)
    assert torch.equal(tr[keys.T_STATE][0], S[2]) and torch.equal(tr[keys.T_ACTION][0], V1)
    assert tr[keys.T_REWARD].tolist() == [-2.0] and tr[keys.T_DONE].tolist() == [True]
    assert torch.equal(tr[keys.T_GOAL][0], G)
    assert subgoal_test_transitions(layer_actions(frames(), 0), 0, agent).shape == (0,)


def test_no_penalty_when_the_lower_layer_did_not_use_all_attempts(agent):
    f = frames()
    f[keys.layer_key("attempt", 0)][0, 3] = 0  # as if layer 0's window had ended early (episode limit)
    assert subgoal_test_transitions(layer_actions(f, 1), 1, agent).shape == (0,)


def test_hindsight_goal_final(agent):
    her = HindsightGoals("final", 1)
    tr = hindsight_goal_transitions(layer_actions(frames(), 1), 1, agent, her)
    assert torch.equal(tr[keys.T_GOAL], torch.stack([S[4], S[4]]))  # the window's last achieved state
    assert torch.equal(tr[keys.T_ACTION], torch.stack([V0, S[4]]))  # hindsight actions
    assert tr[keys.T_REWARD].tolist() == [-1.0, 0.0] and tr[keys.T_DONE].tolist() == [False, True]
    tr0 = hindsight_goal_transitions(layer_actions(frames(), 0), 0, agent, her)
    assert torch.equal(tr0[keys.T_GOAL], torch.stack([S[2], S[2], S[4], S[4]]))  # per window
    assert tr0[keys.T_REWARD].tolist() == [-1.0, 0.0, -1.0, 0.0]


def test_windows_stay_apart_across_envs_when_there_are_more_envs_than_steps(agent):
    """Five envs of the same 4-step trajectory (more envs than steps a batch): each env's layer-0 windows are its
    own, so every env gets the hand-worked final goals, none taken from another env's window."""
    many = torch.cat([frames()] * 5, 0)
    acts = layer_actions(many, 0)
    assert int(acts.window.unique().numel()) == 10  # 2 windows an env
    tr = hindsight_goal_transitions(acts, 0, agent, HindsightGoals("final", 1))
    assert torch.equal(tr[keys.T_GOAL], torch.stack([S[2], S[2], S[4], S[4]] * 5))


def test_no_hindsight_goals_asked_gives_none(agent):
    acts = layer_actions(frames(), 1)
    tr = hindsight_goal_transitions(acts, 1, agent, HindsightGoals("final", 0))
    assert tr.shape == (0,) and tr[keys.T_GOAL].shape == (0, 2)


def test_hindsight_goal_future_draws_only_later_goals(agent):
    her = HindsightGoals("future", 200)
    acts = layer_actions(frames(), 1)
    tr = hindsight_goal_transitions(acts, 1, agent, her, torch.Generator().manual_seed(0))
    goals = tr[keys.T_GOAL].reshape(200, 2, 2)  # (goal draw, transition, dim)
    assert torch.equal(goals[:, 1], S[4].expand(200, 2))  # the last transition has only itself ahead
    first = goals[:, 0]
    is_s2, is_s4 = (first == S[2]).all(-1), (first == S[4]).all(-1)
    assert bool((is_s2 | is_s4).all()) and 50 < int(is_s2.sum()) < 150
    # reward re-checked: 0 exactly where the drawn goal is the transition's own achieved state
    assert torch.equal(tr[keys.T_REWARD].reshape(200, 2)[:, 0] == 0, is_s2)


def test_final_future_starts_with_the_final_goal(agent):
    tr = hindsight_goal_transitions(layer_actions(frames(), 1), 1, agent, HindsightGoals("final_future", 3))
    assert tr.shape == (6,) and torch.equal(tr[keys.T_GOAL][:2], torch.stack([S[4], S[4]]))


def test_layer_transitions_counts(agent):
    her = HindsightGoals("final_future", 3)
    assert layer_transitions(frames(), 1, agent, her).shape == (2 + 6 + 1,)
    assert layer_transitions(frames(), 0, agent, her).shape == (4 + 12,)


def test_a_failure_is_terminal_with_penalty_minus_H_at_every_layer(agent):
    f = frames()
    f[(keys.NEXT, keys.FAILED)] = torch.tensor([[False, False, False, True]]).unsqueeze(-1)  # flipped at the last step
    assert layer_actions(f, 1).failed.tolist() == [False, True]
    tr1 = hindsight_action_transitions(layer_actions(f, 1), 1, agent)
    assert tr1[keys.T_REWARD].tolist() == [-1.0, -2.0] and tr1[keys.T_DONE].tolist() == [False, True]
    tr0 = hindsight_action_transitions(layer_actions(f, 0), 0, agent)
    assert tr0[keys.T_REWARD].tolist() == [-1.0, 0.0, -1.0, -2.0]
    assert tr0[keys.T_DONE].tolist() == [False, True, False, True]
    # hindsight goals too: even the goal achieved at the failed state (reward 0 without it) gets -H
    her = hindsight_goal_transitions(layer_actions(f, 1), 1, agent, HindsightGoals("final", 1))
    assert her[keys.T_REWARD].tolist() == [-1.0, -2.0] and her[keys.T_DONE].tolist() == [False, True]
    # without the key nothing changes
    assert layer_actions(frames(), 1).failed.tolist() == [False, False]


def test_a_tested_subgoal_that_was_reached_is_not_penalised(agent):
    """v0 is reached at s2 with layer 0's last attempt: tested, all H attempts used, but hit."""
    f = frames()
    f[keys.layer_key("test", 1)][0] = torch.tensor([True, True, True, True])  # both subgoals tested
    tr = subgoal_test_transitions(layer_actions(f, 1), 1, agent)
    assert tr.shape == (1,) and torch.equal(tr[keys.T_ACTION][0], V1)  # only the missed v1, never v0
    assert torch.equal(tr[keys.T_STATE][0], S[2])
