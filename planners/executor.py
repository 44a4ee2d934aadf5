"""Run plans in the env: the hierarchy's lower layers reach each waypoint in turn.

All episodes of a batch run at once in one batched env. Each episode is planned first (one
``solve`` per start / goal pair); then layers 0..``plan.layer`` of the hierarchy, without noise,
are given the plan's waypoints as goals one after the other. A waypoint is passed when reached
(the executing layer's goal test) or when its step budget is spent; a missed waypoint can trigger
a re-plan from the current state. Closed-loop planners (``planner.closed_loop``) choose every next
waypoint from the current state instead. Success = the env's goal reached within its step limit,
whatever waypoint was being pursued. An env failure (``keys.FAILED``: an ant that flipped) ends the
episode as a failure. An episode that stays within ``stuck_radius`` of one point for
``stuck_window`` actions is stuck: with ``replan`` it is re-planned from where it stands; with
``fallback``, once no re-plan is left, the whole hierarchy takes it over toward its goal (vanilla
HAC for the rest of the episode) and, with ``handbacks``, handed back to the planner (a fresh plan
from where it stands) when it is stuck there too. Every episode ends ``reached``, ``flipped``, ``stuck`` or
``timed_out`` (``planners.outcomes``).
Nothing here depends on the env beyond the space mappings and ``queue_reset``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torchrl.envs.utils import step_mdp
from tqdm.auto import tqdm

from envs import keys
from envs.spaces import reached
from hac.policy import HierarchicalPolicy
from planners.base import Budget, Planner, PlanResult
from planners.outcomes import StillClock, classify


@dataclass
class Execution:
    """Per episode ``(N,)``: outcome, executed steps and path length (in G), planning cost summed
    over every plan made (first plan and re-plans), and the first plan's shape; ``outcome`` per
    episode is one of ``planners.outcomes.OUTCOMES``."""

    success: torch.Tensor
    steps: torch.Tensor
    path_length: torch.Tensor
    plan_time: torch.Tensor
    q_evals: torch.Tensor
    pi_evals: torch.Tensor
    nodes: torch.Tensor
    n_waypoints: torch.Tensor
    plan_length: torch.Tensor
    replans: torch.Tensor
    handed_over: torch.Tensor | None = None  # (N,) bool: stuck with no re-plan left, the whole hierarchy took over
    handbacks: torch.Tensor | None = None  # (N,) times a handed-over episode, stuck again, was re-planned
    failed: torch.Tensor | None = None  # (N,) bool: the env flagged a failure (a flip)
    ended: torch.Tensor | None = None  # (N,) actions run until the episode ended (reached, failed or out of time)
    trajectory: torch.Tensor | None = None  # (T + 1, N, dim G): where each episode was, step by step
    states: torch.Tensor | None = None  # (T + 1, N, dim S): the full states, step by step (e.g. the ant's torso in 3D)
    solve_time: torch.Tensor | None = None  # (P,) wall time of every solve, first plans and re-plans
    outcome: list[str] = field(default_factory=list)
    status: list[str] = field(default_factory=list)
    plans: list[PlanResult] = field(default_factory=list)


_FIRST_PLANS = 32  # queries per solve_many call for the first plans: batched, with a progress bar still moving


def plan_length(start_goal: torch.Tensor, waypoints: torch.Tensor) -> float:
    """Length in G of the polyline ``start, waypoints...``."""
    pts = torch.cat([start_goal.reshape(1, -1), waypoints])
    return float((pts[1:] - pts[:-1]).norm(dim=-1).sum())


def stuck_settings(agent, stuck_window: int | None = None, stuck_radius: float | None = None) -> tuple[int, float]:
    """``execute``'s stuck test: ``(window, radius)``, the given values or the defaults, H^2 actions and twice
    the goal threshold (G's units, its largest dimension)."""
    window = int(stuck_window) if stuck_window is not None else agent.H ** 2
    radius = float(stuck_radius) if stuck_radius is not None else 2 * float(agent.spaces.goal_threshold.max())
    if window < 1:
        raise ValueError(f"stuck_window must be >= 1 action, got {window}")
    if radius <= 0:
        raise ValueError(f"stuck_radius must be > 0 (in G's units), got {radius}")
    return window, radius


@torch.no_grad()
def execute(planner: Planner, agent, env, starts: torch.Tensor, goals: torch.Tensor, *, budget: Budget,
            rng: torch.Generator, max_steps: int, waypoint_steps: int | None = None, replan: bool = False,
            max_replans: int = 3, stuck_window: int | None = None, stuck_radius: float | None = None,
            reset_on_waypoint: bool = True, fallback: bool = False, handbacks: int = 0,
            progress: bool = False, on_plan: Callable[[int, PlanResult, Planner], None] | None = None) -> Execution:
    """Plan and run one episode per (start, goal) pair, ``starts``, ``goals (N, dim G)``: the env is
    reset there first and each plan starts from the state the reset gave.

    ``env``: a transformed env with the policy's state (``hac.specs.with_policy_state``) whose
    batch size is ``len(starts)`` and whose base env has ``queue_reset``. ``waypoint_steps``:
    primitive steps allowed per waypoint (default: the planner's ``waypoint_steps``, else H^(layer+1),
    a full window of the executing layer).
    ``stuck_window`` / ``stuck_radius``: an episode that stays within ``stuck_radius`` (G's units;
    default twice the goal threshold) of one point for ``stuck_window`` actions (default H^2) is
    stuck; with ``replan`` it is then re-planned (at most ``max_replans`` re-plans in all).
    ``reset_on_waypoint``: each new waypoint restarts the executing layers (their subgoals dropped);
    False: only the executing layer's goal changes and the layers below finish the subgoals they
    pursue (an ant mid-stride is not handed a new subgoal at once). A re-plan always restarts them.
    ``fallback``: an episode stuck with no re-plan left (``max_replans`` spent, or ``replan`` off) is
    handed to the whole hierarchy, restarted with the episode's goal, for the rest of the episode
    (plans executed by lower layers only; with the top layer executing there is nothing to hand to).
    ``handbacks``: a handed-over episode stuck again is handed back to the planner, re-planned from
    where it stands (up to this many times; at its next stuck it is handed over again): the two
    take turns, each getting the ant out of where the other is stuck.
    ``progress``: a progress bar over the plans (planning is the slow part). ``on_plan(episode,
    plan, planner)`` is called after every solve (first plans and re-plans), while the planner still
    holds that query's tree or roadmap (for visualisation).
    """
    n, sp = starts.shape[0], agent.spaces
    dev = env.device
    starts, goals = starts.to(dev), goals.to(dev)
    solve_times: list[float] = []

    def solved(b: int, plan: PlanResult) -> None:
        solve_times.append(plan.stats.wall_time)
        if on_plan is not None:
            on_plan(b, plan, planner)

    def solve(b: int, start: torch.Tensor) -> PlanResult:
        plan = planner.solve(start, goals[b], budget=budget, rng=rng)
        solved(b, plan)
        return plan

    env.base_env.queue_reset(starts, goals)  # every episode starts where its pair says (the ant: standing at rest)
    td = env.reset()
    s0 = td.get(keys.OBS)  # the states the plans start from
    plans: list[PlanResult] = []  # the first plans, _FIRST_PLANS a call (a planner may batch them)
    with tqdm(total=n, desc=f"planning ({planner.name})", unit="plan", disable=not progress, dynamic_ncols=True) as bar:
        for b0 in range(0, n, _FIRST_PLANS):
            b1 = min(n, b0 + _FIRST_PLANS)
            plans += planner.solve_many(s0[b0:b1], goals[b0:b1], budget=budget, rng=rng,
                                        each=lambda j, plan, b0=b0: solved(b0 + j, plan))
            bar.update(b1 - b0)
    m = plans[0].layer
    if any(p.layer != m for p in plans):
        raise ValueError("all plans of one batch must be executed by the same layer")
    sub = agent.sub(m)
    policy = HierarchicalPolicy(sub, explore=False)
    whole = HierarchicalPolicy(agent, explore=False) if fallback and m < agent.k - 1 else None
    per_wp = next((x for x in (waypoint_steps, planner.waypoint_steps) if x is not None), agent.H ** (m + 1))
    if per_wp < 1:
        raise ValueError(f"waypoint_steps must be >= 1, got {per_wp}")
    window, radius = stuck_settings(agent, stuck_window, stuck_radius)
    if int(handbacks) < 0:
        raise ValueError(f"handbacks must be >= 0, got {handbacks}")

    out = Execution(
        success=torch.zeros(n, dtype=torch.bool), steps=torch.full((n,), max_steps), path_length=torch.zeros(n),
        plan_time=torch.tensor([p.stats.wall_time for p in plans]), q_evals=torch.tensor([p.stats.q_evals for p in plans]),
        pi_evals=torch.tensor([p.stats.pi_evals for p in plans]), nodes=torch.tensor([p.stats.nodes for p in plans]),
        n_waypoints=torch.tensor([len(p.waypoints) for p in plans]),
        plan_length=torch.tensor([plan_length(sp.f_state_to_goal(s0[b]), plans[b].waypoints) for b in range(n)]),
        replans=torch.zeros(n, dtype=torch.long), handbacks=torch.zeros(n, dtype=torch.long),
        status=[p.status.value for p in plans], plans=list(plans),
    )
    states = [s0.cpu()]
    clock = StillClock(sp.f_state_to_goal(s0), radius)
    failed = torch.zeros(n, dtype=torch.bool)
    ended = torch.full((n,), max_steps)
    idx = [0] * n
    spent = torch.zeros(n, dtype=torch.long, device=dev)
    target = torch.zeros(n, sub.layers[m].goal_box.dim, device=dev)
    need = torch.ones(n, dtype=torch.bool, device=dev)
    fresh = torch.ones(n, dtype=torch.bool, device=dev)  # the hierarchy starts afresh (new episode, re-plan)
    done = torch.zeros(n, dtype=torch.bool, device=dev)
    handed = torch.zeros(n, dtype=torch.bool, device=dev)  # taken over by the whole hierarchy
    hand_now = torch.zeros(n, dtype=torch.bool, device=dev)
    ever = torch.zeros(n, dtype=torch.bool, device=dev)  # handed over at least once

    def replan_from(b: int, state: torch.Tensor) -> None:
        """Episode b's new plan from ``state``, its cost added to the episode's."""
        plans[b] = solve(b, state)
        if plans[b].layer != m:
            raise ValueError("a re-plan must be executed by the same layer as the first plan")
        idx[b] = 0
        st = plans[b].stats
        out.plan_time[b] += st.wall_time
        out.q_evals[b] += st.q_evals
        out.pi_evals[b] += st.pi_evals

    for t in range(max_steps):
        s = td.get(keys.OBS)
        bs = torch.nonzero(need & ~done & ~handed).reshape(-1).tolist()
        if bs:  # the next waypoints of the episodes that need one (a closed-loop planner: one batched call)
            if planner.closed_loop:
                ws = planner.select_waypoints(s[bs], [plans[b] for b in bs])
            else:
                ws = torch.stack([plans[b].waypoints[min(idx[b], len(plans[b].waypoints) - 1)] for b in bs])
            target[bs] = sub.to_layer_goal(m, ws).to(target.dtype)
        restart = need & (fresh | reset_on_waypoint)
        init = td.get(keys.IS_INIT)
        if whole is not None and bool(handed.any()):
            td_whole = td.clone()
            td_whole.set(keys.IS_INIT, init | hand_now.reshape(init.shape))
            td_whole.set(keys.DESIRED_GOAL, goals.clone())
            td.set(keys.IS_INIT, init | restart.reshape(init.shape))
            td.set(keys.DESIRED_GOAL, target.clone())
            td = _merge(policy(td), whole(td_whole), whole.out_keys, handed)
        else:
            td.set(keys.IS_INIT, init | restart.reshape(init.shape))
            td.set(keys.DESIRED_GOAL, target.clone())
            td = policy(td)
        td = env.step(td)
        s2 = td.get((keys.NEXT, keys.OBS))
        live = ~done
        states.append(torch.where(live.unsqueeze(-1), s2, states[-1].to(dev)).cpu())
        out.path_length += torch.where(live, (sp.f_state_to_goal(s2) - sp.f_state_to_goal(s)).norm(dim=-1), 0.0).cpu()
        term = td.get((keys.NEXT, keys.TERMINATED)).reshape(n) & live
        out.success |= term.cpu()
        out.steps = torch.where(term.cpu(), t + 1, out.steps)
        fail = td.get((keys.NEXT, keys.FAILED), None)
        if fail is not None:
            failed |= (fail.reshape(n) & live).cpu()
        newly = td.get((keys.NEXT, keys.DONE)).reshape(n) & live
        ended = torch.where(newly.cpu(), t + 1, ended)
        done |= newly
        if bool(done.all()):
            break
        spent += 1
        still = clock.update(sp.f_state_to_goal(s2))
        stuck = (still >= window) & ~done
        hit = reached(sub.achieved(m, s2), target, sub.goal_threshold(m)) & ~handed
        missed = ~hit & (spent >= per_wp) & ~handed
        left = out.replans.to(dev) < max_replans if replan else torch.zeros_like(stuck)
        if replan:
            missed |= stuck & left & ~handed
            clock.restart(stuck, sp.f_state_to_goal(s2))
        back = stuck & handed & (out.handbacks.to(dev) < int(handbacks))  # stuck under the whole hierarchy too
        hand_now = stuck & ~left & ~handed if whole is not None else torch.zeros_like(stuck)
        if bool(hand_now.any() | back.any()):
            handed = (handed | hand_now) & ~back
            ever |= hand_now
            clock.restart(hand_now | back, sp.f_state_to_goal(s2))
        advance = (hit | missed) & ~done
        fresh = torch.zeros(n, dtype=torch.bool, device=dev)
        for b in torch.nonzero(advance).reshape(-1).tolist():
            if bool(missed[b]) and replan and int(out.replans[b]) < max_replans:
                replan_from(b, s2[b])
                fresh[b] = True
                out.replans[b] += 1
            else:
                idx[b] += 1
        for b in torch.nonzero(back & ~done).reshape(-1).tolist():
            replan_from(b, s2[b])
            fresh[b] = True
            out.handbacks[b] += 1
        advance = advance | (back & ~done)
        spent = torch.where(advance, 0, spent)
        need = advance
        td = step_mdp(td)
    out.states = torch.stack(states)
    out.trajectory = sp.f_state_to_goal(out.states)
    out.failed, out.ended, out.solve_time = failed, ended, torch.tensor(solve_times)
    out.handed_over = ever.cpu()
    out.outcome = classify(out.success, failed, out.trajectory, ended, window, radius)
    return out


def _merge(mine, theirs, out_keys, take_theirs: torch.Tensor):
    """``mine`` with each of ``out_keys`` taken from ``theirs`` for the episodes of ``take_theirs``
    (the batch's first dimension); keys only ``theirs`` wrote come from it."""
    for key in out_keys:
        b = theirs.get(key)
        a = mine.get(key, None)
        mask = take_theirs.reshape(-1, *[1] * (b.dim() - 1))
        if a is not None and a.shape != b.shape:
            raise ValueError(f"the two hierarchies write {key} in different shapes: {tuple(a.shape)} and {tuple(b.shape)}")
        mine.set(key, b if a is None else torch.where(mask, b, a))
    return mine
