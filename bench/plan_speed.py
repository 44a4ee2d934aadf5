"""Benchmark: solve time per planner on the exact oracle (several mazes) and a trained agent, with OMPL's
RRT-Connect on the true map as the classical reference, in one run.

    python bench/plan_speed.py [--checkpoint outputs/.../checkpoints/best.pt] [--pairs 30] [--out bench/results/plan_speed.json]
    pip install -e ".[bench]"   # OMPL (pip install ompl), for the reference column (skipped, and said so, when it is missing)

Per planner (``conf/planner/<name>.yaml`` as shipped) and maze: median / p90 solve time, exact /
approximate / failed counts, Q and pi evaluations, critic passes, rounds (HAC-RRT: the times a solve waited on the
networks, each round a pass per layer it asks) and iterations per solve, and the share of the
solve spent inside the agent's ``pi`` / ``Q`` (for the oracle: its geodesic computations). Mazes:
the held-out test mazes (``tests/mazes.py``, uniform pairs) and FourRooms at resize 1 and 5
(cross-room pairs). The PRM's roadmap is built once per maze (``prepare``), timed apart. OMPL's
RRT-Connect solves the same queries in the same (continuous) space with the wall grid as its
validity check. The nearest-node part times Algorithm 3 over 100 / 1k / 10k nodes: one batched pass
against one call per node, as the paper's loop does. Single thread (``torch.set_num_threads(1)``).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # tests.mazes: the held-out mazes

import torch  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402

from analysis.evaluate_run import make_planner  # noqa: E402
from envs.point_maze import PointMazeEnv  # noqa: E402
from hac.checkpoint import load_checkpoint  # noqa: E402
from hac.config import register_resolvers  # noqa: E402
from hac.factory import agent_from_checkpoint, make_agent  # noqa: E402
from hac.oracle import OracleAgent  # noqa: E402
from planners.base import Budget, PlanningContext  # noqa: E402
from planners.comparison import cross_room_pairs  # noqa: E402
from planners.distance import LearnedDistance  # noqa: E402
from tests.mazes import HELD_OUT  # noqa: E402

PLANNERS = ("rrt", "rrt_fine", "rrt_connect", "rrt_paper", "prm", "vanilla")


def planner_cfg(name: str, overrides=()):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        return compose("evaluate", overrides=[f"planner={name}", *overrides]).planner


def planner_cfg_with(name: str, overrides=()):
    """``planner_cfg`` with those of ``overrides`` (``--set``, meant for every planner) whose ``planner.<key>`` this
    planner's config has: ``planner.ask_ahead=false`` leaves ``prm`` and ``vanilla`` as they are."""
    base = planner_cfg(name) if overrides else {}
    keep = [o for o in overrides if not o.startswith("planner.") or o.split("=", 1)[0].split(".")[1] in base]
    return planner_cfg(name, keep)


class AgentTimer:
    """Wraps an agent's ``pi``, ``Q`` and ``pi_and_Q`` (instance attributes shadow the methods) to add up the time
    spent in them (a call inside another, ``pi_and_Q``'s own ``pi``, counted once)."""

    def __init__(self, agent):
        self.agent, self.seconds, self._depth = agent, 0.0, 0
        for name in ("pi", "Q", "pi_and_Q"):
            setattr(agent, name, self._timed(getattr(agent, name)))

    def _timed(self, f):
        def wrapped(*a, **kw):
            t0 = time.perf_counter()
            self._depth += 1
            try:
                return f(*a, **kw)
            finally:
                self._depth -= 1
                if not self._depth:
                    self.seconds += time.perf_counter() - t0
        return wrapped


def pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q * (len(xs) - 1))))]


def time_planner(planner, agent, timer, starts, goals, budget):
    build = planner.prepare(torch.Generator().manual_seed(0))  # a roadmap: built once, timed apart from the queries
    times, inside, q, p, n, rounds, it = [], [], [], [], [], [], []
    status = {"exact": 0, "approximate": 0, "failed": 0}
    for k, (s, g) in enumerate(zip(starts, goals)):
        s_in = agent.spaces.f_goal_to_state(s) if s.shape[-1] != agent.spaces.state.dim else s
        timer.seconds = 0.0
        # each query its own seed (one seed for all gave every query the same sequence of draws: the same random goals)
        r = planner.solve(s_in, g, budget=budget, rng=torch.Generator().manual_seed(k))
        times.append(r.stats.wall_time)
        inside.append(timer.seconds)
        q.append(r.stats.q_evals)
        p.append(r.stats.pi_evals)
        n.append(r.stats.passes)
        rounds.append(r.stats.rounds)
        it.append(r.stats.iterations)
        status[r.status.value] += 1
    out = {"median_ms": 1e3 * statistics.median(times), "p90_ms": 1e3 * pct(times, 0.9), "max_ms": 1e3 * max(times),
           "status": status, "exact_rate": status["exact"] / len(times),
           "q_evals_mean": statistics.mean(q), "pi_evals_mean": statistics.mean(p), "passes_mean": statistics.mean(n),
           "rounds_mean": statistics.mean(rounds),
           "iterations_median": statistics.median(it),
           "agent_time_share": sum(inside) / max(sum(times), 1e-12)}
    if build:
        out["roadmap_build_s"] = build
    return out


def ompl_rrt_connect(walls: torch.Tensor, starts, goals, goal_threshold: float, max_time: float):
    """OMPL's RRT-Connect in the maze's continuous space, the wall grid as the validity check
    (segments checked at 1% of a cell). None if OMPL is not installed."""
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError:
        return None
    ou.setLogLevel(ou.LogLevel.LOG_WARN)
    w = walls.cpu().numpy()
    rows, cols = w.shape
    space = ob.RealVectorStateSpace(2)
    bounds = ob.RealVectorBounds(2)
    for d, hi in enumerate((rows, cols)):
        bounds.setLow(d, 0.0)
        bounds.setHigh(d, float(hi))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)

    def valid(state) -> bool:
        r, c = int(state[0]), int(state[1])
        return 0 <= r < rows and 0 <= c < cols and not w[r, c]

    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(0.01 / space.getMaximumExtent())
    ss.setPlanner(og.RRTConnect(si))
    times, exact, lengths = [], 0, []
    for s, g in zip(starts, goals):
        a, z = space.allocState(), space.allocState()
        a[0], a[1], z[0], z[1] = float(s[0]), float(s[1]), float(g[0]), float(g[1])
        ss.clear()
        ss.setStartAndGoalStates(a, z, goal_threshold)
        t0 = time.perf_counter()
        ss.solve(max_time)
        times.append(time.perf_counter() - t0)
        if ss.haveExactSolutionPath():
            exact += 1
            lengths.append(ss.getSolutionPath().length())
    return {"median_ms": 1e3 * statistics.median(times), "p90_ms": 1e3 * pct(times, 0.9), "exact_rate": exact / len(times),
            "path_length_median": statistics.median(lengths) if lengths else None}


def mazes(n_pairs: int):
    """(name, env, H, starts, goals): the held-out mazes (uniform pairs) and FourRooms x1 / x5 (cross-room)."""
    for name, rows in HELD_OUT.items():
        env = PointMazeEnv(maze=rows, num_envs=1, seed=0)
        pts = env.sample_free(2 * n_pairs, torch.Generator().manual_seed(2024)).reshape(2, n_pairs, 2)
        yield name, env, 5, pts[0], pts[1]
    for rf, H in ((1, 5), (5, 7)):
        env = PointMazeEnv(resize_factor=rf, num_envs=1, seed=0)
        yield f"four_rooms_x{rf}", env, H, *cross_room_pairs(env.sample_start, env.sample_free, env.room_of, n_pairs, 2024)


def oracle_section(n_pairs: int, budget: Budget, planners, overrides=()):
    out = {}
    for name, env, H, starts, goals in mazes(n_pairs):
        agent = OracleAgent(env, 3, H, buffer_states=2000, seed=1)
        timer = AgentTimer(agent)
        ctx = PlanningContext(agent, goal_valid=env.is_free)
        res = {}
        for p in planners:
            res[p] = time_planner(make_planner(planner_cfg_with(p, overrides)).setup(ctx), agent, timer, starts, goals, budget)
            print(name, p, json.dumps({k: res[p][k] for k in ("median_ms", "p90_ms", "status", "iterations_median")}), flush=True)
        ref = ompl_rrt_connect(env.walls, starts, goals, float(env.spaces.goal_threshold[0]), budget.max_time or 1.0)
        if ref is not None:
            res["ompl_rrt_connect"] = ref
            print(name, "ompl_rrt_connect", json.dumps(ref), flush=True)
        out[name] = res
    return out


def trained_section(checkpoint: str, n_pairs: int, budget: Budget, planners, overrides=()):
    agent, spec = agent_from_checkpoint(load_checkpoint(checkpoint), "cpu")
    env = spec.build(1, 0)
    starts, goals = cross_room_pairs(env.sample_start, env.sample_free, env.room_of, n_pairs, 2024)
    timer = AgentTimer(agent)
    ctx = PlanningContext(agent, goal_valid=env.is_free)
    res = {}
    for p in planners:
        res[p] = time_planner(make_planner(planner_cfg_with(p, overrides)).setup(ctx), agent, timer, starts, goals, budget)
        print("trained", p, json.dumps({k: res[p][k] for k in ("median_ms", "p90_ms", "status", "iterations_median")}), flush=True)
    if hasattr(env, "walls"):
        ref = ompl_rrt_connect(env.walls, starts, goals, float(env.spaces.goal_threshold[0]), budget.max_time or 1.0)
        if ref is not None:
            res["ompl_rrt_connect"] = ref
            print("trained", "ompl_rrt_connect", json.dumps(ref), flush=True)
    return res, agent, env


def time_nearest(agent, env, sizes=(100, 1000, 10_000), loop_cap=1000):
    dist = LearnedDistance(agent)
    i = agent.k - 1
    goal = env.spaces.goal.high - 1.5
    res = {}
    for n in sizes:
        states = agent.spaces.f_goal_to_state(env.sample_free(n, torch.Generator().manual_seed(n)))
        reps = 20
        t0 = time.perf_counter()
        for _ in range(reps):
            dist.nearest(i, states, goal, tie_tol=None)
        batched = (time.perf_counter() - t0) / reps
        m = min(n, loop_cap)  # the loop is timed on up to loop_cap nodes and scaled
        t0 = time.perf_counter()
        with torch.no_grad():
            for j in range(m):
                s = states[j : j + 1]
                agent.Q(i, s, goal[None], agent.pi(i, s, goal[None]))
        loop = (time.perf_counter() - t0) / m * n
        res[str(n)] = {"batched_ms": batched * 1e3, "loop_ms": loop * 1e3, "speedup": loop / batched}
        print("nearest", n, json.dumps(res[str(n)]), flush=True)
    return res


def main() -> None:
    register_resolvers()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=None, help="a trained point-maze checkpoint (with train.save_buffers=true for the PRM)")
    ap.add_argument("--pairs", type=int, default=30)
    ap.add_argument("--trained-pairs", type=int, default=50)
    ap.add_argument("--max-time", type=float, default=2.0, help="the wall-time budget of a solve, seconds")
    ap.add_argument("--planners", nargs="+", default=list(PLANNERS), help="conf/planner names")
    ap.add_argument("--skip-oracle", action="store_true")
    ap.add_argument("--set", nargs="*", default=[], help="overrides for every planner that has the key, e.g. planner.ask_ahead=false")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "plan_speed.json"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    budget = Budget(max_time=args.max_time)
    report = {"pairs": args.pairs, "budget_s": args.max_time, "planners": args.planners, "overrides": args.set,
              "machine": {"cpu": platform.processor() or platform.machine(), "threads": 1}}
    if not args.skip_oracle:
        report["oracle"] = oracle_section(args.pairs, budget, args.planners, args.set)
    if args.checkpoint:
        report["trained"], agent, env = trained_section(args.checkpoint, args.trained_pairs, budget, args.planners, args.set)
        report["trained_checkpoint"] = args.checkpoint
    else:
        env = PointMazeEnv(num_envs=1, seed=0)
        with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):  # the default agent, untrained
            agent = make_agent(compose("train", overrides=["layers=3"]), env.spaces, 0)
    report["nearest"] = time_nearest(agent, env)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
