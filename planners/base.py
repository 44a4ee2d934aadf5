"""The planner contract every planner implements (in the spirit of OMPL's ``Planner``).

``setup(context)`` once on an agent and its space mappings; ``prepare(rng)`` optionally, for the
query-independent work (a roadmap); ``solve(start, goal, budget=, rng=)`` per query, returning a
``PlanResult``: every planner stops at its budget (``Budget``: iterations and / or wall time) and
draws every random number from ``rng`` (the same generator state gives the same plan);
``clear_query()`` forgets the query (a roadmap planner keeps
its roadmap, a tree planner drops its tree); ``clear()`` forgets everything; ``planner_data()``
exposes the graph or tree as tensors for visualisation. Planners never draw or print.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import torch


class Status(enum.Enum):
    EXACT = "exact"  # the plan ends at the goal
    APPROXIMATE = "approximate"  # the plan gets as close as the planner could, then heads for the goal
    FAILED = "failed"  # no plan: the executor heads straight for the goal


@dataclass(frozen=True)
class Budget:
    """When ``solve`` must stop: wall time in seconds and / or planner iterations (None: no limit)."""

    max_time: float | None = 1.0
    max_iterations: int | None = None

    def __post_init__(self):
        if self.max_time is None and self.max_iterations is None:
            raise ValueError("a planning budget needs max_time or max_iterations (or both); got neither")
        if self.max_time is not None and self.max_time <= 0:
            raise ValueError(f"budget max_time must be > 0 seconds, got {self.max_time}")
        if self.max_iterations is not None and self.max_iterations < 1:
            raise ValueError(f"budget max_iterations must be >= 1, got {self.max_iterations}")


class BudgetClock:
    """Counts iterations against a ``Budget`` from the moment it is made."""

    def __init__(self, budget: Budget):
        self.budget, self.t0, self.iterations = budget, time.perf_counter(), 0

    def tick(self) -> None:
        self.iterations += 1

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def exhausted(self) -> bool:
        b = self.budget
        return ((b.max_iterations is not None and self.iterations >= b.max_iterations)
                or (b.max_time is not None and self.elapsed >= b.max_time))


class SharedClock(BudgetClock):
    """A query's clock among B solves run in lockstep (``solve_many``): its wall time is the time its
    own search runs (between ``start`` and ``stop``, live while it runs) plus its share of the batched
    passes (``spend``), so a batched query gets about the compute a solve of its own would."""

    def __init__(self, budget: Budget):
        super().__init__(budget)
        self.spent, self._since = 0.0, None

    def start(self) -> None:
        self._since = time.perf_counter()

    def stop(self) -> None:
        self.spent += time.perf_counter() - self._since
        self._since = None

    def spend(self, seconds: float) -> None:
        self.spent += seconds

    @property
    def elapsed(self) -> float:
        return self.spent + (time.perf_counter() - self._since if self._since is not None else 0.0)


@dataclass
class PlanStats:
    wall_time: float = 0.0
    q_evals: int = 0  # (state, goal) pairs the critics scored
    pi_evals: int = 0  # (state, goal) pairs the policies were asked
    passes: int = 0  # critic calls (batched passes) those pairs took; a pass answering several queries at once counts for each
    rounds: int = 0  # HAC-RRT: times the search waited on the networks (one round may ask several layers, each a pass)
    nodes: int = 0  # tree / roadmap size at the end
    iterations: int = 0


@dataclass
class PlanResult:
    """``waypoints (W, dim G)``: the goals to reach in turn, the query goal last. ``layer``: which
    layer of the hierarchy should reach each waypoint (the executor runs layers 0..layer).
    ``cost``: the plan's length in the planner's own measure (learned steps; inf when failed).
    ``query``: what a closed-loop planner needs to re-choose waypoints during execution."""

    status: Status
    waypoints: torch.Tensor
    layer: int
    cost: float
    stats: PlanStats
    query: dict = field(default_factory=dict)

    @property
    def solved(self) -> bool:
        return self.status is Status.EXACT


@dataclass(frozen=True)
class PlannerData:
    """The planner's graph: ``nodes (M, dim G)`` (a tree's in insertion order), ``edges (E, 2)``
    long (from, to), and ``rejected (R, dim G)``: samples the reachability check turned down."""

    nodes: torch.Tensor
    edges: torch.Tensor
    rejected: torch.Tensor | None = None


@dataclass
class PlanningContext:
    """What a planner is set up on: the agent (``pi``, ``Q``, layers, buffers), its space mappings,
    and optional validity tests for queries (``goal_valid``: ``(N, dim G) -> (N,)`` bool, e.g.
    the env's free-space test; planners use it only to reject bad queries, never to plan)."""

    agent: object
    goal_valid: Callable[[torch.Tensor], torch.Tensor] | None = None

    @property
    def spaces(self):
        return self.agent.spaces

    @property
    def device(self) -> torch.device:
        return self.agent.spaces.goal.low.device


class Planner:
    """Base class: the contract above plus shared query checks."""

    name = "planner"
    closed_loop = False  # True: the executor asks ``select_waypoint`` whenever it needs the next target
    waypoint_steps: int | None = None  # primitive steps a waypoint gets when the executor is not told (None: H^(layer+1))

    def __init__(self):
        self.context: PlanningContext | None = None

    def setup(self, context: PlanningContext) -> Planner:
        self.context = context
        self.clear()
        return self

    def prepare(self, rng: torch.Generator) -> float:
        """Do the query-independent work now, outside any query's budget (a roadmap planner's
        learning phase); returns its wall time in seconds. Without it ``solve`` does that work too,
        under its budget."""
        return 0.0

    def solve(self, start: torch.Tensor, goal: torch.Tensor, *, budget: Budget, rng: torch.Generator) -> PlanResult:
        raise NotImplementedError

    def solve_many(self, starts: torch.Tensor, goals: torch.Tensor, *, budget: Budget, rng: torch.Generator,
                   each: Callable[[int, PlanResult], None] | None = None) -> list[PlanResult]:
        """``solve`` for B queries ``(B, dim S), (B, dim G)``, each under ``budget``; ``each(b, plan)``
        is called after query b's plan while the planner still holds what it built for it (its tree).
        This default solves one at a time; a planner may batch them (the PRM: one roadmap, one pass)."""
        plans = []
        for b in range(starts.shape[0]):
            plans.append(self.solve(starts[b], goals[b], budget=budget, rng=rng))
            if each is not None:
                each(b, plans[-1])
        return plans

    def clear_query(self) -> None:
        """Forget the last query."""

    def clear(self) -> None:
        """Forget everything built so far."""
        self.clear_query()

    def planner_data(self) -> PlannerData:
        d = self.context.spaces.goal.dim if self.context else 0
        return PlannerData(torch.zeros(0, d), torch.zeros(0, 2, dtype=torch.long))

    def select_waypoint(self, state: torch.Tensor, plan: PlanResult) -> torch.Tensor:
        """Closed-loop planners: the next waypoint ``(dim G,)`` from ``state (dim S,)``."""
        raise NotImplementedError(f"{self.name} is not a closed-loop planner")

    def select_waypoints(self, states: torch.Tensor, plans: list[PlanResult]) -> torch.Tensor:
        """``select_waypoint`` for many episodes at once: ``(B, dim S)``, B plans -> ``(B, dim G)``
        (a planner may answer them in one batched pass; this default asks one at a time)."""
        return torch.stack([self.select_waypoint(s, p) for s, p in zip(states, plans)])

    # shared checks --------------------------------------------------------------------------
    def _check_query(self, start: torch.Tensor, goal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.context is None:
            raise RuntimeError(f"call {type(self).__name__}.setup(context) before solve()")
        sp, dev = self.context.spaces, self.context.device
        start = torch.as_tensor(start, dtype=torch.float32, device=dev).reshape(-1)
        goal = torch.as_tensor(goal, dtype=torch.float32, device=dev).reshape(-1)
        if start.shape[0] != sp.state.dim:
            raise ValueError(f"start must be a state of {sp.state.dim} values, got {start.shape[0]}")
        if goal.shape[0] != sp.goal.dim:
            raise ValueError(f"goal must be a point of G with {sp.goal.dim} values, got {goal.shape[0]}")
        box = sp.goal
        if bool(((goal < box.low) | (goal > box.high)).any()):
            raise ValueError(f"goal {goal.tolist()} is outside the goal space bounds "
                             f"{box.low.tolist()} .. {box.high.tolist()}: give a goal inside the maze")
        for name, g in (("goal", goal), ("start", sp.f_state_to_goal(start))):
            if self.context.goal_valid is not None and not bool(self.context.goal_valid(g.unsqueeze(0)).all()):
                raise ValueError(f"{name} {g.tolist()} is not in free space (inside a wall?): give a reachable {name}")
        return start, goal
