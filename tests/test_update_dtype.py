"""``agent.update_dtype=bfloat16``: an update's matmuls in bfloat16 under autocast, everything else float32."""

import pytest
import torch
from tensordict import TensorDict

from envs import keys
from envs.point_maze import PointMazeEnv
from hac.layer import HACLayer
from hac.loss import LossConfig
from hac.stacked import StackedUpdate, can_stack


def _layers(dtype, n_critics=2, algo="ddpg", critic="sigmoid", objective="logit"):
    sp = PointMazeEnv(num_envs=1, seed=0).spaces
    k, H = 3, 5
    cfg = LossConfig(actor_reg=0.05, actor_objective=objective, algo=algo, critic=critic)
    torch.manual_seed(0)
    return [HACLayer(i, sp.state, sp.goal if i == k - 1 else sp.subgoal, sp.action if i == 0 else sp.subgoal, H, cfg,
                     n_critics=n_critics, target_tau=0.005, batch_size=256, buffer_size=1000, update_dtype=dtype,
                     reach=sp.subgoal_reach(H**i) if i else None, f_state_to_action=sp.f_state_to_subgoal)
            for i in range(k)]


def _batch(n=256, seed=1):
    g = torch.Generator().manual_seed(seed)
    s = torch.rand(n, 2, generator=g) * 11
    return TensorDict({keys.T_STATE: s, keys.T_GOAL: torch.rand(n, 2, generator=g) * 11,
                       keys.T_ACTION: torch.rand(n, 2, generator=g) * 2 - 1 + s,
                       keys.T_REWARD: -(torch.rand(n, generator=g) < 0.7).float(),
                       keys.T_NEXT_STATE: s + torch.rand(n, 2, generator=g),
                       keys.T_DONE: torch.rand(n, generator=g) < 0.3}, batch_size=[n])


def _grads(layer, batch):
    """The losses and each network's gradient of their sum, as ``HACLayer.update`` computes them (no step)."""
    with layer.autocast():
        out = layer(batch, layer.draw_noise(batch), True)
    layer.optimizer.zero_grad(set_to_none=True)
    (out["critic_loss"] + out["actor_loss"]).backward()
    return out, {net: torch.cat([p.grad.reshape(-1) for p in getattr(layer, net).parameters() if p.grad is not None])
                 for net in ("actor", "critic")}


def _autocast_seen(layers) -> list[bool]:
    """Whether autocast was on at each call of the layers' networks from now on (forward hooks); each
    call must hand float32 on, autocast or not."""
    seen = []

    def hook(m, i, o):
        assert o.dtype == torch.float32, o.dtype
        seen.append(torch.is_autocast_enabled("cpu"))

    for la in layers:
        for net in (la.actor.net, la.critic.net):
            net.register_forward_hook(hook)
    return seen


@pytest.mark.parametrize("algo, critic, objective", [("ddpg", "sigmoid", "logit"), ("td3", "distributional", "q"),
                                                     ("sac", "sigmoid", "q")])
def test_a_bfloat16_update_is_the_float32_one_to_bfloat16_s_precision_and_not_bit_for_bit(algo, critic, objective):
    f32, b16 = (_layers(d, algo=algo, critic=critic, objective=objective)[1] for d in ("float32", "bfloat16"))
    b16.load_state_dict(f32.state_dict())
    for la in (f32, b16):
        la.noise_generator = torch.Generator().manual_seed(3)
    batch = _batch()
    (o32, g32), (o16, g16) = _grads(f32, batch), _grads(b16, batch)
    # measured here (float32 targets): losses within 1.4e-4 relative, each network's gradient at 1 - cos <= 3e-5
    for name in ("critic_loss", "actor_loss"):
        assert o16[name].dtype == torch.float32
        assert torch.isclose(o16[name], o32[name], rtol=2e-3), (name, o16[name], o32[name])
    assert o16["q"].dtype == torch.float32
    assert torch.equal(o16["y"], o32["y"])  # the Bellman target, target networks and all, is float32's bit for bit
    for net in ("actor", "critic"):
        assert not torch.equal(g16[net], g32[net]), net  # the matmuls really ran in bfloat16
        cos = torch.nn.functional.cosine_similarity(g16[net], g32[net], dim=0)
        assert cos > 0.999, (net, cos)
    # HACLayer.update itself runs the forward pass under autocast (and only with bfloat16), the backward outside
    seen16, seen32 = _autocast_seen([b16]), _autocast_seen([f32])
    s16, s32 = b16.update(batch), f32.update(batch)
    assert any(seen16) and seen32 and not any(seen32)  # (a target computation leaves autocast: SAC's online actor)
    assert not torch.equal(s16["critic_loss"], s32["critic_loss"])
    # the weights, the optimiser and acting stay float32: the same weights act bit for bit alike
    assert all(p.dtype == torch.float32 for p in b16.parameters())
    assert all(v.dtype == torch.float32 for st in b16.optimizer.state.values() for v in st.values() if v.is_floating_point())
    f32.load_state_dict(b16.state_dict())
    s, g = batch[keys.T_STATE], batch[keys.T_GOAL]
    assert b16.pi(s, g).dtype == torch.float32 and torch.equal(b16.pi(s, g), f32.pi(s, g))
    assert torch.equal(b16.Q(s, g, b16.pi(s, g)), f32.Q(s, g, f32.pi(s, g)))


def test_the_stacked_update_runs_under_autocast_with_bfloat16_and_matches_the_per_layer_one():
    ref, stk, f32 = _layers("bfloat16"), _layers("bfloat16"), _layers("float32")
    assert can_stack(stk) and not can_stack([f32[0], stk[1], stk[2]])  # one dtype for all stacked layers
    stacked, stacked32 = StackedUpdate(stk), StackedUpdate(f32)
    seen16, seen32 = _autocast_seen([stacked.template]), _autocast_seen([stacked32.template])
    batches = [_batch(seed=i) for i in range(3)]
    got, got32 = stacked.step(batches), stacked32.step(batches)
    assert any(seen16) and seen32 and not any(seen32)  # (a target computation leaves autocast: SAC's online actor)
    want = [la.update(b) for la, b in zip(ref, batches)]
    for i, w in enumerate(want):
        for name in ("critic_loss", "actor_loss"):
            assert torch.isclose(got[name][i], w[name], rtol=2e-3), name
            assert torch.isclose(got[name][i], got32[name][i], rtol=2e-3), name


def test_a_bad_update_dtype_is_refused():
    sp = PointMazeEnv(num_envs=1, seed=0).spaces
    with pytest.raises(ValueError, match="agent.update_dtype must be one of float32, bfloat16, got 'float16'"):
        HACLayer(0, sp.state, sp.goal, sp.action, 5, LossConfig(), update_dtype="float16")

