import gymnasium as gym
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from torchrl.envs.utils import check_env_specs

from envs import keys
from envs.grid_maze import is_free
from envs.point_maze import PointMazeEnv


@pytest.mark.parametrize("resize", [1, 5])
def test_specs(resize):
    check_env_specs(PointMazeEnv(num_envs=3, resize_factor=resize, seed=0))


def test_seeded_resets_are_reproducible():
    a = PointMazeEnv(num_envs=5, seed=7).reset()
    b = PointMazeEnv(num_envs=5, seed=7).reset()
    c = PointMazeEnv(num_envs=5, seed=8).reset()
    assert torch.equal(a[keys.OBS], b[keys.OBS]) and torch.equal(a[keys.DESIRED_GOAL], b[keys.DESIRED_GOAL])
    assert not torch.equal(a[keys.OBS], c[keys.OBS])


def test_starts_and_goals_in_free_space():
    env = PointMazeEnv(num_envs=500, resize_factor=5, seed=0)
    td = env.reset()
    assert bool(is_free(env.walls, td[keys.OBS]).all()) and bool(is_free(env.walls, td[keys.DESIRED_GOAL]).all())


def test_partial_reset_touches_only_masked_envs():
    env = PointMazeEnv(num_envs=4, seed=0)
    td = env.reset()
    td = env.step(td.set(keys.ACTION, torch.full((4, 2), 0.5)))["next"]
    mask = torch.tensor([True, False, True, False]).unsqueeze(-1)
    out = env.reset(td.clone().set("_reset", mask))
    for i in (1, 3):
        assert torch.equal(out[keys.OBS][i], td[keys.OBS][i])
        assert torch.equal(out[keys.DESIRED_GOAL][i], td[keys.DESIRED_GOAL][i])
    assert env._steps.tolist() == [0, 1, 0, 1]
    for i in (0, 2):
        assert not torch.equal(out[keys.OBS][i], td[keys.OBS][i])


def test_reward_termination_and_truncation():
    env = PointMazeEnv(num_envs=2, max_steps=3, goal_threshold=0.5, seed=0)
    start = torch.tensor([[0.5, 0.5], [0.5, 0.5]])
    goal = torch.tensor([[0.5, 1.2], [8.5, 8.5]])
    env.queue_reset(start, goal)
    td = env.reset()
    assert torch.equal(td[keys.OBS], start)
    td.set(keys.ACTION, torch.tensor([[0.0, 0.5], [0.0, 0.5]]))
    nxt = env.step(td)["next"]
    assert nxt[keys.REWARD].squeeze(-1).tolist() == [0.0, -1.0]
    assert nxt[keys.TERMINATED].squeeze(-1).tolist() == [True, False]
    for _ in range(2):
        nxt = env.step(nxt.set(keys.ACTION, torch.zeros(2, 2)))["next"]
    assert nxt[keys.TRUNCATED].squeeze(-1).tolist()[1] is True
    assert nxt[keys.DONE].squeeze(-1).tolist()[1] is True


def test_reset_rejects_a_goal_inside_a_wall():
    env = PointMazeEnv(num_envs=1, seed=0)
    with pytest.raises(ValueError, match="inside a wall"):
        env.queue_reset(goal=torch.tensor([[0.5, 5.5]]))
    with pytest.raises(ValueError, match="shape"):
        env.queue_reset(goal=torch.tensor([0.5, 0.5]))


def test_queued_reset_goes_through_transforms():
    from torchrl.envs import InitTracker, TransformedEnv

    env = TransformedEnv(PointMazeEnv(num_envs=2, seed=0), InitTracker())
    start, goal = torch.tensor([[0.5, 0.5], [9.5, 9.5]]), torch.tensor([[0.5, 2.5], [1.5, 1.5]])
    env.base_env.queue_reset(start, goal)
    td = env.reset()
    assert torch.equal(td[keys.OBS], start) and torch.equal(td[keys.DESIRED_GOAL], goal)
    assert not torch.equal(env.reset()[keys.OBS], start)  # used once


@pytest.mark.parametrize("kwargs, msg", [({"maze": "nope"}, "unknown maze"), ({"num_envs": 0}, "num_envs"),
                                         ({"goal_threshold": 0.0}, "goal_threshold"), ({"max_steps": 0}, "max_steps")])
def test_bad_arguments(kwargs, msg):
    with pytest.raises(ValueError, match=msg):
        PointMazeEnv(**kwargs)


def test_action_noise_changes_motion_but_stays_seeded():
    a, b = PointMazeEnv(num_envs=8, action_noise=0.3, seed=1), PointMazeEnv(num_envs=8, action_noise=0.3, seed=1)
    ta, tb = a.reset(), b.reset()
    act = torch.zeros(8, 2)
    na = a.step(ta.set(keys.ACTION, act))["next"][keys.OBS]
    nb = b.step(tb.set(keys.ACTION, act))["next"][keys.OBS]
    assert torch.equal(na, nb) and not torch.equal(na, ta[keys.OBS])


def test_gymnasium_env():
    env = gym.make("hac_rrt/FourRooms-v0")
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert set(obs) == {keys.OBS, keys.ACHIEVED_GOAL, keys.DESIRED_GOAL}
    obs2, r, term, trunc, info = env.step(env.action_space.sample())
    assert r in (-1.0, 0.0) and env.observation_space.contains(obs2)


@pytest.mark.parametrize("start, action, end", [
    ((0.5, 4.5), (0.0, 20.0), (0.5, 5.0)),    # clamped to (0, 1): stops at wall column 5, does not jump it
    ((0.5, 6.5), (0.0, -20.0), (0.5, 6.0)),   # the same from the other side
    ((2.5, 0.5), (20.0, 20.0), (3.5, 1.5)),   # clamped to one cell along each axis
    ((2.5, 2.5), (-0.4, 0.7), (2.1, 3.2)),    # inside the bounds: moves as given
])
def test_actions_are_clamped_to_the_action_box_before_moving(start, action, end):
    env = PointMazeEnv(num_envs=1, seed=0)
    env.queue_reset(torch.tensor([start]), torch.tensor([[9.5, 9.5]]))
    td = env.reset().set(keys.ACTION, torch.tensor([action]))
    new = env.step(td)["next"][keys.OBS]
    assert new[0].tolist() == pytest.approx(end, abs=1e-4) and bool(is_free(env.walls, new).all())
