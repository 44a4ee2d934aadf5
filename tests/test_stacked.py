"""The stacked all-layer update is the per-layer update, computed at once."""

import copy

import pytest
import torch
from tensordict import TensorDict

from envs.four_rooms import PointMazeEnv
from hac import keys
from hac.agent import HACAgent
from hac.layer import HACLayer
from hac.loss import LossConfig
from hac.stacked import can_stack, stacked_update


def _agent(objective="logit", n_critics=1, tau=0.005):
    sp = PointMazeEnv(num_envs=1, seed=0).spaces
    k, H = 3, 5
    cfg = LossConfig(actor_reg=0.05, actor_objective=objective)
    torch.manual_seed(0)
    layers = [HACLayer(i, sp.state, sp.goal if i == k - 1 else sp.subgoal, sp.action if i == 0 else sp.subgoal, H, cfg,
                       n_critics=n_critics, target_tau=tau, batch_size=32, buffer_size=1000,
                       reach=sp.subgoal_reach(H**i) if i else None, f_state_to_action=sp.f_state_to_subgoal)
              for i in range(k)]
    return HACAgent(layers, sp, H)


def _batches(k, n=32):
    g = torch.Generator().manual_seed(1)
    out = []
    for _ in range(k):
        s = torch.rand(n, 2, generator=g) * 11
        out.append(TensorDict({keys.T_STATE: s, keys.T_GOAL: torch.rand(n, 2, generator=g) * 11,
                               keys.T_ACTION: torch.rand(n, 2, generator=g) * 2 - 1 + s,
                               keys.T_REWARD: -(torch.rand(n, generator=g) < 0.7).float(),
                               keys.T_NEXT_STATE: s + torch.rand(n, 2, generator=g),
                               keys.T_DONE: torch.rand(n, generator=g) < 0.3}, batch_size=[n]))
    return out


@pytest.mark.parametrize("objective, n_critics, tau", [("logit", 1, 0.005), ("q", 2, None)])
def test_stacked_update_equals_per_layer_updates(objective, n_critics, tau):
    a = _agent(objective, n_critics, tau)
    b = copy.deepcopy(a)
    assert can_stack(list(b.layers))
    for _ in range(3):
        batches = _batches(3)
        ref = [la.update(bt) for la, bt in zip(a.layers, batches)]
        got = stacked_update(list(b.layers), batches)
        for r, s in zip(ref, got):
            for name in r:
                assert torch.allclose(r[name], s[name], atol=1e-5), name
    for (name, p), q in zip(a.named_parameters(), b.parameters()):
        assert torch.allclose(p, q, atol=1e-5), name


def test_layers_of_different_shapes_do_not_stack():
    a = _agent()
    sp = a.spaces
    odd = HACLayer(0, sp.state, sp.goal, sp.action, 5, LossConfig(), hidden=32)
    assert not can_stack([odd, a.layers[1]])
    assert not can_stack([a.layers[0]])
