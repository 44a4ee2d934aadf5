"""The oracle agent: its policies follow the shortest path and its Q counts the layer's actions."""

import pytest
import torch

from envs.geodesic import GeodesicDistance
from envs.grid_maze import is_free, move
from envs.point_maze import PointMazeEnv
from hac.oracle import OracleAgent


def _oracle(k=3, H=5, rf=1):
    env = PointMazeEnv(resize_factor=rf, num_envs=1, seed=0)
    return env, OracleAgent(env, k, H, buffer_states=100)


def test_corner_margin_moves_corners_into_free_space():
    env, _ = _oracle()
    exact, inflated = GeodesicDistance(env.walls), GeodesicDistance(env.walls, corner_margin=0.15)
    assert not bool(is_free(env.walls, exact.corners).all())  # exact corners touch a wall cell
    assert bool(is_free(env.walls, inflated.corners).all())
    p, q = torch.tensor([[1.5, 1.5]]), torch.tensor([[9.5, 9.5]])
    assert exact(p, q) <= inflated(p, q) <= exact(p, q) + 4 * 0.15 * 2**0.5


def test_layer0_policy_walks_the_geodesic_to_the_goal():
    env, agent = _oracle()
    s, g = torch.tensor([[1.5, 1.5], [9.5, 1.5]]), torch.tensor([[9.5, 9.5], [1.5, 9.5]])
    d0 = env.geodesic(s, g)
    for _ in range(40):
        s = move(env.walls, s, agent.pi(0, s, agent.spaces.f_goal_to_subgoal(g)), 10)
    assert bool(((s - g).abs() < 0.5).all()), s
    assert bool((d0 > 12).all())  # really around walls: straight-line distance is 11.3


def test_layer0_takes_a_full_step_around_a_corner():
    """Wherever the path bends, one layer-0 action still covers most of a step (stopping at the
    bend wasted up to 0.8 of it, and layer 1's subgoals then read as beyond layer 0's threshold)."""
    env, agent = _oracle(H=5)
    s = env.sample_free(3000, torch.Generator().manual_seed(0))
    g = torch.tensor([[9.5, 9.5]]).expand(len(s), 2)
    d = agent.paths(s, g)
    far = d > 1.5
    bends = (agent.paths.next_waypoint(s, g) - s).norm(dim=-1) < 0.6  # a corner less than a step ahead
    assert int((far & bends).sum()) > 20
    progress = d - agent.paths(move(env.walls, s, agent.pi(0, s, g), 10), g)
    assert float(progress[far].min()) > 0.65
    v = agent.pi(1, s[far & bends], g[: int((far & bends).sum())])
    sb = s[far & bends]
    assert bool((-agent.Q(0, sb, v, agent.pi(0, sb, v)) < agent.H - 0.5).all())


def test_subgoal_lies_one_window_along_the_path_and_is_reachable():
    env, agent = _oracle(H=5)
    s, g = torch.tensor([[1.5, 1.5]]), torch.tensor([[9.5, 9.5]])
    v = agent.pi(1, s, g)
    assert bool(is_free(env.walls, v).all())
    assert abs(float(agent.paths(s, v)) - 0.8 * 5) < 1e-3
    # the remaining path through v is the whole path: v is on the shortest path
    assert abs(float(agent.paths(s, v) + agent.paths(v, g) - agent.paths(s, g))) < 1e-3


def test_q_counts_layer_actions_capped_at_H():
    env, agent = _oracle(H=5)
    s = torch.tensor([[1.5, 1.5]])
    near = torch.tensor([[1.5, 2.3]])
    assert float(agent.Q(0, s, near, agent.pi(0, s, near))) == 0.0  # one step reaches it
    far = torch.tensor([[9.5, 9.5]])
    assert float(agent.Q(0, s, far, agent.pi(0, s, far))) == -5.0  # capped at -H
    # layer 1: a subgoal behind the wall, straight-line close, is beyond one window -> -H
    behind = torch.tensor([[1.5, 6.5]])  # other side of the wall at column 5, door at row 2
    assert float(agent.Q(1, s, behind, behind)) == -5.0
    q = float(agent.Q(1, s, behind, agent.pi(1, s, behind)))
    d = float(agent.paths(agent.pi(1, s, behind), behind))
    assert abs(q + (1 + d / 5)) < 1e-4
    # a wall point as goal is unreachable
    assert float(agent.Q(1, s, torch.tensor([[0.5, 5.5]]), torch.tensor([[1.5, 3.0]]))) == -5.0


def test_buffers_hold_free_states():
    env, agent = _oracle()
    st = agent.layers[0].buffer.storage[torch.arange(100)]["state"]
    assert bool(is_free(env.walls, st).all())


def test_q_of_its_own_action_reuses_the_walk_and_equals_q_computed_afresh(monkeypatch):
    """``Q(s, g, pi(s, g))``, the planners' distance, reuses what ``pi``'s walk computed (``_Memo``): no
    fresh geodesic query. It must equal Q computed afresh for the same action (a copy, which the memo
    does not know) bit for bit, on every layer: the spiral, FourRooms, a maze without corners and the
    ant's four rooms (3 m cells, so G's units are not the geodesic's; layer 0 without a gait), with
    starts and goals in walls (no path: a subgoal there is infeasible) and one goal for every start
    (broadcast) among them. An action changed in place after ``pi`` returned it is scored afresh."""
    from envs.ant_maze import AntMazeEnv
    from hac.oracle import _GeoInG
    from tests.mazes import HELD_OUT

    queries = [0]
    fresh_query = _GeoInG.__call__
    monkeypatch.setattr(_GeoInG, "__call__", lambda self, p, q: (queries.__setitem__(0, queries[0] + 1), fresh_query(self, p, q))[1])
    worlds = [PointMazeEnv(maze=HELD_OUT["spiral"], num_envs=1, seed=0), PointMazeEnv(resize_factor=1, num_envs=1, seed=0),
              PointMazeEnv(maze=["0000", "0000", "0000"], num_envs=1, seed=0), AntMazeEnv(num_envs=1, cell=3.0, seed=0)]
    for env in worlds:
        agent = OracleAgent(env, 3, 5, buffer_states=0)
        gen = torch.Generator().manual_seed(1)
        lo, hi = env.from_cells(torch.zeros(2)), env.from_cells(torch.tensor(env.walls.shape, dtype=torch.float32))
        anywhere = torch.minimum(lo, hi) + torch.rand(300, 2, generator=gen) * (hi - lo).abs()  # some inside walls
        s = torch.cat([env.sample_free(300, gen), anywhere])
        g = torch.cat([anywhere, env.sample_free(300, gen)])
        S = agent.spaces.f_goal_to_state(s)
        walled = ~(env.is_free(s) & env.is_free(g))
        assert int(walled.sum()) > 30 or not bool(env.walls.any())
        for i in range(3):
            for gi in (g, g[:1]):  # one goal per start, one goal for all
                gi = gi if i == 2 else agent.spaces.f_goal_to_subgoal(gi)
                fresh = agent.Q(i, S, gi, agent.pi(i, S, gi).clone())
                a = agent.pi(i, S, gi)
                queries[0] = 0
                assert torch.equal(agent.Q(i, S, gi, a), fresh), (env, i)
                assert queries[0] == 0  # the walk's goals were reused
                if i > 0 and gi.shape == g.shape:  # (layer 0's motion can leave a wall cell)
                    assert bool((fresh[walled] == -agent.H).all())
                a.add_(0.7)  # changed in place: Q must score the new action
                assert torch.equal(agent.Q(i, S, gi, a), agent.Q(i, S, gi, a.clone()))


def test_several_layers_answered_in_one_walk_give_each_layers_own_values():
    """``OracleAgent.pi_and_Q`` answers a planner's round of asks of several layers with one walk (each row
    as far as its layer walks) and one visibility test of the landings: every part's Q and action must be
    those of ``pi`` then ``Q`` on that layer alone, bit for bit, on the spiral, FourRooms and the ant's four
    rooms (layer 0 without a gait), with starts and goals in walls, parts of unequal sizes, a layer asked
    twice and one asked with one goal for every start (broadcast)."""
    from envs.ant_maze import AntMazeEnv
    from tests.mazes import HELD_OUT

    worlds = [PointMazeEnv(maze=HELD_OUT["spiral"], num_envs=1, seed=0), PointMazeEnv(resize_factor=1, num_envs=1, seed=0),
              AntMazeEnv(num_envs=1, cell=3.0, seed=0)]
    for env in worlds:
        agent = OracleAgent(env, 3, 5, buffer_states=0)
        gen = torch.Generator().manual_seed(2)
        lo, hi = env.from_cells(torch.zeros(2)), env.from_cells(torch.tensor(env.walls.shape, dtype=torch.float32))
        anywhere = torch.minimum(lo, hi) + torch.rand(60, 2, generator=gen) * (hi - lo).abs()
        s = agent.spaces.f_goal_to_state(torch.cat([env.sample_free(60, gen), anywhere]))
        g = torch.cat([anywhere, env.sample_free(60, gen)])
        v = agent.spaces.f_goal_to_subgoal(g)
        parts = [(0, s[:7], v[:7]), (1, s[7:50], v[7:50]), (2, s[50:], g[50:]), (0, s[:40], v[40:80]),
                 (1, s[3:9], v[:1].expand(6, -1))]
        for reduce in ("mean", None):
            together = agent.pi_and_Q(parts, reduce)
            for (i, si, gi), (q, a) in zip(parts, together):
                a_alone = agent.pi(i, si, gi)
                assert torch.equal(a, a_alone), (env, i)
                assert torch.equal(q, agent.Q(i, si, gi, a_alone, reduce)), (env, i)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_several_layers_answered_in_one_walk_on_cuda_give_each_layers_own_values():
    """``pi_and_Q`` with the planners' rows on the GPU: each part scored on its device as ``Q`` scores it (CUDA
    divides by a Python number as a multiply by its reciprocal, so a CPU score would differ in the last bit)."""
    env = PointMazeEnv(resize_factor=1, num_envs=1, seed=0)
    agent = OracleAgent(env, 3, 5, buffer_states=0)
    gen = torch.Generator().manual_seed(3)
    s = agent.spaces.f_goal_to_state(env.sample_free(40, gen)).cuda()
    g = env.sample_free(40, gen).cuda()
    parts = [(0, s[:5], g[:5]), (1, s[5:20], g[5:20]), (2, s[20:], g[20:])]
    for (i, si, gi), (q, a) in zip(parts, agent.pi_and_Q(parts)):
        a_alone = agent.pi(i, si, gi)
        assert q.device.type == "cuda" and torch.equal(a, a_alone) and torch.equal(q, agent.Q(i, si, gi, a_alone))
