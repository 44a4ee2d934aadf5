"""Vanilla HAC: no plan; the whole hierarchy runs reactively from the top layer toward the goal."""

from __future__ import annotations

import time

import torch

from planners.base import Budget, Planner, PlanResult, PlanStats, Status


class VanillaHAC(Planner):
    """The baseline: one waypoint, the goal itself, reached by the top layer (layers 0..k-1)."""

    name = "vanilla"

    def solve(self, start, goal, *, budget: Budget, rng: torch.Generator) -> PlanResult:
        t0 = time.perf_counter()
        start, goal = self._check_query(start, goal)
        k = self.context.agent.k
        # no search: one iteration (handing the goal to the top layer) fits any budget, and no draw from rng
        return PlanResult(Status.EXACT, goal.unsqueeze(0), k - 1, 0.0, PlanStats(wall_time=time.perf_counter() - t0, iterations=1))
