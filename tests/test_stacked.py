"""The stacked all-layer update is the per-layer update, computed at once."""

import copy

import pytest
import torch
from tensordict import TensorDict

from envs import keys
from envs.point_maze import PointMazeEnv
from hac.agent import HACAgent
from hac.layer import HACLayer
from hac.loss import LossConfig, noise_shapes
from hac.stacked import StackedUpdate, can_stack


def _agent(objective="logit", n_critics=1, tau=0.005, relative=True, algo="ddpg", critic="sigmoid", policy_delay=1, closs="mse"):
    sp = PointMazeEnv(num_envs=1, seed=0).spaces
    k, H = 3, 5
    cfg = LossConfig(actor_reg=0.05, actor_objective=objective, algo=algo, critic=critic, critic_loss=closs)
    torch.manual_seed(0)
    layers = [HACLayer(i, sp.state, sp.goal if i == k - 1 else sp.subgoal, sp.action if i == 0 else sp.subgoal, H, cfg,
                       n_critics=n_critics, target_tau=tau, batch_size=32, buffer_size=1000, policy_delay=policy_delay,
                       reach=sp.subgoal_reach(H**i) if i and relative else None, f_state_to_action=sp.f_state_to_subgoal)
              for i in range(k)]
    return HACAgent(layers, sp, H)


def _batches(k, n=32, seed=1):
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(k):
        s = torch.rand(n, 2, generator=g) * 11
        out.append(TensorDict({keys.T_STATE: s, keys.T_GOAL: torch.rand(n, 2, generator=g) * 11,
                               keys.T_ACTION: torch.rand(n, 2, generator=g) * 2 - 1 + s,
                               keys.T_REWARD: -(torch.rand(n, generator=g) < 0.7).float(),
                               keys.T_NEXT_STATE: s + torch.rand(n, 2, generator=g),
                               keys.T_DONE: torch.rand(n, generator=g) < 0.3}, batch_size=[n]))
    return out


@pytest.mark.parametrize("objective, n_critics, tau, relative, algo, critic", [
    ("logit", 1, 0.005, True, "ddpg", "sigmoid"), ("q", 2, None, True, "ddpg", "sigmoid"),
    ("logit", 2, 0.005, False, "ddpg", "sigmoid"), ("logit", 2, 0.005, True, "td3", "sigmoid"),
    ("q", 2, 0.005, True, "sac", "sigmoid"), ("q", 1, 0.005, False, "sac", "sigmoid"),
    ("q", 2, 0.005, True, "td3", "distributional"), ("q", 1, None, True, "ddpg", "distributional"),
    ("q", 2, 0.005, True, "sac", "distributional"), ("logit", 2, 0.005, True, "ddpg", "bce")])
def test_stacked_update_equals_per_layer_updates(objective, n_critics, tau, relative, algo, critic):
    closs = "bce" if critic == "bce" else "mse"  # (a sigmoid critic with the cross-entropy loss)
    critic = "sigmoid" if critic == "bce" else critic
    a = _agent(objective, n_critics, tau, relative, algo, critic, closs=closs)
    b = copy.deepcopy(a)
    assert can_stack(list(b.layers))
    stacked = StackedUpdate(list(b.layers))
    draws = {}  # the same noise draws for both (the stacked pass draws all layers' from layer 0's stream)
    for i, la in enumerate(a.layers):
        la.draw_noise = lambda batch, i=i: draws[i]
    b.layers[0].draw_noise = lambda batch: {n: torch.stack([draws[i][n] for i in range(3)]) for n in draws[0]}
    g = torch.Generator().manual_seed(5)
    for _ in range(3):
        batches = _batches(3)
        for i in range(3):
            draws[i] = {n: torch.randn(shape, generator=g) for n, shape in noise_shapes(batches[i], 2, algo).items()}
        ref = [la.update(bt) for la, bt in zip(a.layers, batches)]
        got = stacked.step(batches)
        assert set(got) == set(ref[0])
        for i, r in enumerate(ref):
            for name in r:
                assert torch.allclose(r[name], got[name][i], atol=1e-5), name
    for (name, p), q in zip(a.named_parameters(), b.parameters()):
        assert torch.allclose(p, q, atol=1e-5), name
    for la in b.layers:  # Polyak averaging left the targets plain constants (no autograd history)
        for t in (p for _, target in la.target_pairs() for p in target.parameters()):
            assert not t.requires_grad and t.grad_fn is None


@pytest.mark.parametrize("stacked", [False, True])
def test_a_delayed_actor_and_its_targets_move_only_every_policy_delay_critic_steps(stacked):
    """``agent.policy_delay=2`` (TD3's delayed actor): the first update trains the critics alone (the actor and the
    target networks bit for bit as they were, no actor loss); the second trains the actor and Polyak-averages the
    targets too. Per layer and stacked alike."""
    agent = _agent(n_critics=2, algo="td3", policy_delay=2)
    up = StackedUpdate(list(agent.layers)) if stacked else None

    def snap(la):
        return {name: [p.detach().clone() for p in getattr(la, name).parameters()]
                for name in ("actor", "critic", "target_actor", "target_critic")}

    def moved(before, la, name):
        return any(not torch.equal(p, q) for p, q in zip(before[name], getattr(la, name).parameters()))

    for step, actor_step in ((1, False), (2, True)):
        before = [snap(la) for la in agent.layers]
        batches = _batches(3, seed=step)
        stats = up.step(batches) if stacked else [la.update(b) for la, b in zip(agent.layers, batches)]
        names = set(stats) if stacked else set(stats[0])
        assert ("actor_loss" in names) == actor_step
        for la, b in zip(agent.layers, before):
            assert moved(b, la, "critic")
            assert moved(b, la, "actor") == actor_step
            assert moved(b, la, "target_actor") == actor_step and moved(b, la, "target_critic") == actor_step


def test_layers_of_different_shapes_do_not_stack():
    a = _agent()
    sp = a.spaces
    odd = HACLayer(0, sp.state, sp.goal, sp.action, 5, LossConfig(), hidden=32)
    assert not can_stack([odd, a.layers[1]])
    assert not can_stack([a.layers[0]])


def test_stacked_updates_keep_each_layers_optimizer_state_and_resume_from_it():
    a = _agent()
    b = copy.deepcopy(a)
    batches = [_batches(3, seed=j) for j in range(4)]
    up_b = StackedUpdate(list(b.layers))
    for bt in batches[:2]:
        for la, x in zip(a.layers, bt):
            la.update(x)
        up_b.step(bt)
    for la, lb in zip(a.layers, b.layers):  # the per-layer optimisers hold the stacked steps' Adam state
        sa, sb = la.optimizer.state_dict()["state"], lb.optimizer.state_dict()["state"]
        assert sa.keys() == sb.keys()
        for i in sa:
            assert torch.allclose(sa[i]["exp_avg_sq"], sb[i]["exp_avg_sq"], atol=1e-6) and sa[i]["step"] == sb[i]["step"]
    c = _agent()  # a resumed run: load weights and optimiser states, then keep on stacking
    c.load_state_dict(copy.deepcopy(b.state_dict()))
    for lc, lb in zip(c.layers, b.layers):
        lc.optimizer.load_state_dict(copy.deepcopy(lb.optimizer.state_dict()))  # as torch.load gives it
    d = copy.deepcopy(b)
    up_d, up_c = StackedUpdate(list(d.layers)), StackedUpdate(list(c.layers))
    up_d.step(batches[0])  # d has stacked (its joint optimiser exists) ...
    up_c.step(batches[2])  # c's optimisers were never stepped before the load
    up_b.step(batches[2])
    d.load_state_dict(copy.deepcopy(b.state_dict()))  # ... and now loads another state: it must be relinked
    for ld, lb in zip(d.layers, b.layers):
        ld.optimizer.load_state_dict(copy.deepcopy(lb.optimizer.state_dict()))
    for up in (up_b, up_c, up_d):
        up.step(batches[3])
    for p, q, r in zip(b.parameters(), c.parameters(), d.parameters()):
        assert torch.allclose(p, q, atol=1e-6) and torch.allclose(p, r, atol=1e-6)


@pytest.mark.parametrize("stacked", [True, False])
def test_a_point_maze_training_takes_the_stacked_path_unless_told_not_to(stacked, tmp_path, monkeypatch):
    """The README's claim: FourRooms' layers (same shapes) update in one stacked pass by default, and
    ``train.stacked_updates=false`` turns it off (each layer's own update then)."""
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    from analysis.train_run import train_from_config

    calls = {"stacked": 0, "layer": 0}
    step, update = StackedUpdate.step, HACLayer.update

    def counted_step(self, *a, **kw):
        calls["stacked"] += 1
        return step(self, *a, **kw)

    def counted_update(self, *a, **kw):
        calls["layer"] += 1
        return update(self, *a, **kw)

    monkeypatch.setattr(StackedUpdate, "step", counted_step)
    monkeypatch.setattr(HACLayer, "update", counted_update)
    with initialize_config_dir(str(Path(__file__).resolve().parents[1] / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=["debug=ci", "train.total_steps=800", "train.learning_starts=200", "train.eval_every=100000",
                                          f"train.stacked_updates={str(stacked).lower()}"])
    train_from_config(cfg, tmp_path)
    assert (calls["stacked"] > 0, calls["layer"] > 0) == (stacked, not stacked), calls


def test_sample_batches_draws_n_uniform_batches_from_the_buffer_in_one_go():
    """``HACLayer.sample_batches(n)``: ``(n, batch_size)`` stored transitions, uniform with replacement over the
    buffer's rows (every row drawn about equally often), reproducible from the layer's generator."""
    def layer(seed):
        sp = PointMazeEnv(num_envs=1, seed=0).spaces
        la = HACLayer(0, sp.state, sp.goal, sp.action, 5, LossConfig(), batch_size=8, buffer_size=100,
                      generator=torch.Generator().manual_seed(seed))
        rows = torch.arange(50, dtype=torch.float32)
        la.add(TensorDict({keys.T_STATE: torch.zeros(50, 2), keys.T_GOAL: torch.zeros(50, 2), keys.T_ACTION: torch.zeros(50, 2),
                           keys.T_REWARD: rows, keys.T_NEXT_STATE: torch.zeros(50, 2), keys.T_DONE: torch.zeros(50, dtype=torch.bool)},
                          batch_size=[50]))
        return la

    b = layer(3).sample_batches(4)
    assert b.batch_size == torch.Size([4, 8]) and set(b.keys()) >= {keys.T_STATE, keys.T_REWARD}
    assert bool(((b[keys.T_REWARD] >= 0) & (b[keys.T_REWARD] < 50) & (b[keys.T_REWARD] == b[keys.T_REWARD].round())).all())
    assert torch.equal(layer(3).sample_batches(4)[keys.T_REWARD], b[keys.T_REWARD])
    assert not torch.equal(layer(4).sample_batches(4)[keys.T_REWARD], b[keys.T_REWARD])
    counts = torch.bincount(layer(5).sample_batches(2000)[keys.T_REWARD].long().reshape(-1), minlength=50).float()
    assert bool((counts > 0.8 * counts.mean()).all() and (counts < 1.2 * counts.mean()).all())  # 320 a row on average


def test_a_learning_rate_schedule_reaches_the_stacked_update():
    """``train.lr_decay`` sets each layer's rates between batches (``scale_learning_rates``); the stacked pass
    steps its own joint Adam, which must take them up: stacked and per-layer updates agree at each new rate."""
    from hac.training import scale_learning_rates

    a = _agent()
    b = copy.deepcopy(a)
    up = StackedUpdate(list(b.layers))
    joints = []
    for j, factor in enumerate((1.0, 0.5, 0.1, 0.1)):
        scale_learning_rates(list(a.layers), factor)
        scale_learning_rates(list(b.layers), factor)
        bt = _batches(3, seed=j)
        for la, x in zip(a.layers, bt):
            la.update(x)
        up.step(bt)
        joints.append(up._joint)
        for p, q in zip(a.parameters(), b.parameters()):
            assert torch.allclose(p, q, atol=1e-6)
    assert joints[1] is not joints[0] and joints[3] is joints[2]  # rebuilt on a new rate only, not at every step
    assert [g["lr"] for la in b.layers for g in la.optimizer.param_groups] == pytest.approx([1e-4] * 6)  # 0.1 x the built 1e-3
