"""The PRM's edge costs and plan cost against values worked out by hand on a five-node roadmap.

The scripted layer 0 (``tests.helpers.plane_agent``) steps at most 1 per coordinate and has
``d(s, g) = -Q = |g - s|`` for a goal 1.5 or more away along an axis (0 when one action reaches
it). A hop costs ``d + 1`` actions (the reaching one included). Nodes sit 2 apart on row 2.5:
adjacent nodes cost 3 (< max_dist 4, an edge), nodes 4 apart cost 5 (no edge).
"""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from envs import keys
from envs.point_maze import PointMazeEnv
from planners.base import Budget, BudgetClock, PlanningContext, Status
from planners.prm import BufferPRM
from tests.helpers import plane_agent

NODES = torch.tensor([[2.5, 0.5], [2.5, 2.5], [2.5, 4.5], [2.5, 6.5], [2.5, 8.5]])


@pytest.fixture
def prm():
    env = PointMazeEnv(num_envs=1, seed=0)
    agent = plane_agent(1, 10, env)
    buf = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    buf.extend(TensorDict({keys.T_STATE: NODES}, batch_size=[len(NODES)]))
    agent.layers[0].buffer = buf
    return BufferPRM(n_nodes=len(NODES), max_dist=4.0, layer=0).setup(PlanningContext(agent))


def _order(prm) -> list[int]:
    """Roadmap index -> NODES index (the roadmap draws its nodes in a random order)."""
    nodes = prm._roadmap["nodes"]
    return [int(torch.nonzero((NODES == n).all(-1))[0]) for n in nodes]


def test_edges_join_exactly_the_adjacent_nodes_and_shortest_paths_count_actions(prm):
    assert prm._build(BudgetClock(Budget(max_time=None, max_iterations=10)), torch.Generator())
    order = _order(prm)
    edges = {(order[u], order[w]) for u, w in prm.planner_data().edges.tolist()}
    assert edges == {(a, b) for a in range(5) for b in range(5) if abs(a - b) == 1}
    sp = prm._roadmap["sp"]
    for u in range(5):
        for w in range(5):
            assert float(sp[u, w]) == pytest.approx(3.0 * abs(order[u] - order[w]))  # 3 actions a hop


def test_plan_and_cost_match_the_hand_computed_shortest_route(prm):
    start, goal = torch.tensor([2.5, 0.5]), torch.tensor([2.5, 8.5])
    plan = prm.solve(start, goal, budget=Budget(max_time=None, max_iterations=10), rng=torch.Generator())
    # start -> node 1 (d 2: 3 actions), node 1 -> 2 -> 3 (6), node 3 -> goal (3) = 12; through node 0
    # (1 + 9 + 3 = 13) or to node 4 (3 + 9 + 1 = 13) costs more; the goal directly (9) is out of reach
    assert plan.status == Status.EXACT
    assert plan.cost == pytest.approx(12.0)
    assert plan.waypoints.tolist() == [NODES[1].tolist(), NODES[2].tolist(), NODES[3].tolist(), goal.tolist()]


def test_a_goal_within_reach_is_planned_directly(prm):
    plan = prm.solve(torch.tensor([2.5, 0.5]), torch.tensor([2.5, 3.0]),
                     budget=Budget(max_time=None, max_iterations=10), rng=torch.Generator())
    assert plan.waypoints.tolist() == [[2.5, 3.0]] and plan.cost == pytest.approx(3.5)  # d 2.5 + 1


def test_the_roadmap_is_built_under_the_budget_and_finished_by_later_solves(prm):
    prm.pairs_per_iteration = 5  # one distance row per iteration: 5 iterations build the roadmap
    start, goal = torch.tensor([2.5, 0.5]), torch.tensor([2.5, 8.5])
    plan = prm.solve(start, goal, budget=Budget(max_time=None, max_iterations=3), rng=torch.Generator())
    assert plan.status == Status.FAILED and plan.stats.iterations == 3 and prm._roadmap["rows"] == 3
    plan = prm.solve(start, goal, budget=Budget(max_time=None, max_iterations=3), rng=torch.Generator())
    assert plan.status == Status.EXACT and plan.stats.iterations == 3  # 2 rows left, then the query
    assert plan.cost == pytest.approx(12.0)
