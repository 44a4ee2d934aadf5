"""From a composed ``conf/evaluate.yaml`` config to a planner evaluation (what ``evaluate.py`` calls)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from analysis.sweep_tracking import tracker_kwargs
from analysis.tracking import MlflowTracker, NullTracker, resolve_checkpoint
from envs.registry import EnvSpec
from hac.checkpoint import TRAINING_KEYS, load_checkpoint
from hac.config import validate_evaluation
from hac.errors import ConfigError
from hac.evaluator import make_test_pairs
from hac.factory import agent_from_checkpoint, build_checked, env_spec
from hac.oracle import OracleAgent
from hac.policy import HierarchicalPolicy
from hac.specs import with_policy_state
from planners import PLANNERS
from planners.base import Budget, Planner, PlanningContext
from planners.comparison import cross_room_pairs, summarize
from planners.executor import execute


class EvalConfigError(ConfigError):
    """A bad evaluation config value (the message says what to change)."""


def make_planner(p: DictConfig) -> Planner:
    if p.name not in PLANNERS:
        raise EvalConfigError(f"planner={p.name!r} is unknown: pick one of {sorted(PLANNERS)}")
    kwargs = {k: (OmegaConf.to_container(v) if OmegaConf.is_config(v) else v) for k, v in p.items()
              if k not in ("name", "label", "replan")}  # replan: the executor's default (``replan_setting``)
    return PLANNERS[p.name](**kwargs)


def replan_setting(cfg: DictConfig) -> bool:
    """``execute.replan``, or where it is null the planner config's own default (``planner.replan``)."""
    r = cfg.execute.replan
    return bool(cfg.planner.get("replan", False)) if r is None else bool(r)


def load_agent(cfg: DictConfig, out_dir: Path):
    """``(agent, its env's EnvSpec, source)`` by ``agent.kind``: ``oracle`` (``agent=oracle``, built from
    this config's env) or ``hac``, a trained checkpoint (whose own saved config gives env, layers and agent)."""
    return AGENT_KINDS[cfg.agent.get("kind", "hac")](cfg, out_dir)


def _oracle_agent(cfg: DictConfig, out_dir: Path):
    if cfg.checkpoint is not None:
        raise EvalConfigError("agent=oracle needs no checkpoint: drop checkpoint=... or pick a trained agent")
    spec = env_spec(cfg)  # this config's env, agent.H and layers
    env = build_checked(spec, 1, cfg.seed)
    a = cfg.agent
    agent = OracleAgent(env, int(cfg.layers), int(a.H), a.corner_margin, a.reach_fraction, a.buffer_states, cfg.seed)
    if not agent.executable:
        raise EvalConfigError(f"agent=oracle has no gait for env={cfg.env.name} (it scripts the critics, not the "
                              "joints): evaluate a trained checkpoint=<...> there, or the oracle on a point maze")
    return agent, spec, "oracle"


def _trained_agent(cfg: DictConfig, out_dir: Path):
    if cfg.checkpoint is None:
        raise EvalConfigError("give checkpoint=<file or MLflow run id> of a trained agent, or evaluate agent=oracle")
    uri = cfg.logger.get("tracking_uri") if cfg.logger.backend == "mlflow" else None
    path = resolve_checkpoint(str(cfg.checkpoint), out_dir, uri, "checkpoint", ("checkpoints/best.pt", "checkpoints/last.pt"))
    state = load_checkpoint(path, map_location=cfg.device, required=TRAINING_KEYS)
    agent, spec = agent_from_checkpoint(state, cfg.device)
    return agent, spec, str(cfg.checkpoint)


AGENT_KINDS = {"hac": _trained_agent, "oracle": _oracle_agent}  # agent.kind -> (agent, its env spec, source)


def query_pairs(cfg: DictConfig, env) -> tuple[torch.Tensor, torch.Tensor]:
    """The seeded (start, goal) list, drawn by the env in G's units: ``cross_room`` (different rooms,
    neither in a door) or ``uniform`` (both anywhere in free space)."""
    if cfg.pairs == "uniform":
        return make_test_pairs(lambda n, g: (env.sample_start(n, g), env.sample_free(n, g)), cfg.episodes, cfg.pair_seed)
    if cfg.pairs == "cross_room":
        return cross_room_pairs(env.sample_start, env.sample_free, env.room_of, cfg.episodes, cfg.pair_seed)
    raise EvalConfigError(f"pairs={cfg.pairs!r} is unknown: pick cross_room or uniform")


def evaluate_from_config(cfg: DictConfig, out_dir: str | Path) -> dict:
    """The evaluation recipe: the agent, the checked pairs, the planner, the episodes, then the
    report (``evaluation.json``), the MLflow run and the recording. Returns the report."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    validate_evaluation(cfg)
    torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)
    agent, spec, source = load_agent(cfg, out_dir)
    tracker = _tracker(cfg, source, spec.name)
    try:  # from here on a failure closes the MLflow run as FAILED
        env, starts, goals = _queries(cfg, spec)
        planner, budget = _planner(cfg, agent, env)
        rec = EvalRecording.make(cfg, env, agent, starts, goals, out_dir, tracker.run_id)
        rng = torch.Generator().manual_seed(cfg.seed)
        t0 = time.perf_counter()
        try:
            setup_time = planner.prepare(rng)  # a roadmap's learning phase, reported apart from the queries
        except ValueError as e:  # (e.g. a PRM on a checkpoint saved without its buffers)
            raise EvalConfigError(f"planner={cfg.planner.name}: {e}") from None
        x = cfg.execute
        ex = execute(planner, agent, with_policy_state(env, HierarchicalPolicy(agent)), starts, goals, budget=budget, rng=rng,
                     max_steps=env.max_steps, waypoint_steps=x.waypoint_steps, replan=replan_setting(cfg), max_replans=x.max_replans,
                     stuck_window=x.stuck_window, stuck_radius=x.stuck_radius,
                     reset_on_waypoint=x.get("reset_on_waypoint", True), fallback=x.get("fallback", False),
                     handbacks=x.get("handbacks", 0), progress=cfg.progress,
                     on_plan=rec.on_plan if rec is not None else None)
        report = _report(cfg, spec.name, agent.k, source, env, starts, goals, ex, time.perf_counter() - t0, setup_time)
        path = _write_json(report, Path(cfg.out) if cfg.out else out_dir / "evaluation.json")
        _log_summary(tracker, report["summary"], path)
        if rec is not None:
            rec.finish(tracker, env, starts, ex, out_dir, _label(cfg))
    except BaseException:
        tracker.close("FAILED")
        raise
    tracker.close()
    return report


def _queries(cfg: DictConfig, spec: EnvSpec):
    """One env per query, with the episode limit of ``execute.max_steps`` (else the run's), and the
    seeded pairs, all reachable."""
    if cfg.execute.max_steps is not None:
        spec = spec.with_max_steps(cfg.execute.max_steps)
    env = build_checked(spec, int(cfg.episodes), cfg.seed + 7)
    starts, goals = query_pairs(cfg, env)
    unreachable = int((~torch.isfinite(env.geodesic(starts.cpu(), goals.cpu()))).sum())
    if unreachable:
        raise EvalConfigError(f"{unreachable} of {len(starts)} (start, goal) pairs cannot be reached in this maze (its free "
                              "space is not connected): train on a connected map, or give pairs=uniform within one part")
    return env, starts, goals


def _planner(cfg: DictConfig, agent, env) -> tuple[Planner, Budget]:
    """The planner set up on the agent, and the per-solve budget; a bad value is the user's to change."""
    try:
        planner = make_planner(cfg.planner)
        budget = Budget(cfg.budget.max_time, cfg.budget.max_iterations)
        planner.setup(PlanningContext(agent, goal_valid=env.is_free))
    except (ValueError, TypeError) as e:
        raise EvalConfigError(f"planner={cfg.planner.name}: {e}") from None
    return planner, budget


def _report(cfg, env_name: str, layers: int, source: str, env, starts, goals, ex, wall: float, setup_time: float) -> dict:
    geo = env.geodesic(starts.cpu(), goals.cpu())
    summary = summarize(ex, geo, list(cfg.buckets))
    summary["wall_time_s"], summary["setup_time_s"] = wall, setup_time
    return {
        "planner": cfg.planner.name, "label": _label(cfg), "agent": source, "env": env_name, "layers": layers,
        "pairs": cfg.pairs, "pair_seed": cfg.pair_seed, "config": OmegaConf.to_container(cfg, resolve=True),
        "summary": summary,
        "episodes": {
            "start": starts.tolist(), "goal": goals.tolist(), "geodesic": geo.tolist(), "success": ex.success.tolist(),
            "steps": ex.steps.tolist(), "path_length": ex.path_length.tolist(), "plan_length": ex.plan_length.tolist(),
            "plan_time": ex.plan_time.tolist(), "q_evals": ex.q_evals.tolist(), "status": ex.status,
            "outcome": ex.outcome, "replans": ex.replans.tolist(), "handed_over": ex.handed_over.tolist(),
            "handbacks": ex.handbacks.tolist(), "walked": _walked(ex),
            "waypoints": [p.waypoints.tolist() for p in ex.plans],
        },
    }


def _write_json(report: dict, path: Path) -> Path:
    """Written whole or not at all (a temporary file, then a rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(report, indent=1))
    tmp.replace(path)
    return path


def _log_summary(tracker, s: dict, path: Path) -> None:
    tracker.log_metrics({k: v for k, v in s.items() if isinstance(v, int | float)}, step=0)
    for j, b in enumerate(s["success_by_distance"]):
        if b["success_rate"] is not None:
            tracker.log_metrics({"success_by_distance": b["success_rate"]}, step=j)
    tracker.log_artifact(path)


def _label(cfg: DictConfig) -> str:
    """The name a comparison shows: ``label=...``, else the planner config's ``label``, else its name."""
    return str(cfg.get("label") or cfg.planner.get("label") or cfg.planner.name)


def _walked(ex) -> list[list[list[float]]]:
    """Each episode's walked path in G up to its end, to the millimetre (the cell's thousandth)."""
    return [ex.trajectory[: int(ex.ended[b]) + 1, b].mul(1000).round().div(1000).tolist() for b in range(len(ex.success))]


def _tracker(cfg: DictConfig, source: str, env_name: str):
    if cfg.logger.backend != "mlflow":
        return NullTracker()
    params = {"planner": OmegaConf.to_container(cfg.planner), "budget": OmegaConf.to_container(cfg.budget),
              "execute": OmegaConf.to_container(cfg.execute), "episodes": cfg.episodes, "pairs": cfg.pairs,
              "pair_seed": cfg.pair_seed, "seed": cfg.seed, "checkpoint": source}
    kw = tracker_kwargs(cfg.logger.experiment or f"evaluate_{env_name}", cfg.logger.run_name or _label(cfg), params,
                        {"planner": cfg.planner.name, "checkpoint": source, "env": env_name, "pairs": cfg.pairs})
    return MlflowTracker(tracking_uri=cfg.logger.tracking_uri, **kw)


class EvalRecording:
    """``viz=rerun``: the evaluation's recording. Q-maps for the first goal; then, per recorded
    episode, the tree or roadmap, the rejected samples and the plan (``on_plan``, called by the
    executor), and at the end the walked paths and a PNG of episode 0 (``finish``)."""

    def __init__(self, recorder, starts, goals, episodes: int):
        self.recorder, self.starts, self.goals, self.episodes = recorder, starts, goals, episodes
        self.first_plan_data = None

    @classmethod
    def make(cls, cfg: DictConfig, env, agent, starts, goals, out_dir: Path, run_id: str | None) -> EvalRecording | None:
        if cfg.viz.backend == "none":
            return None
        from analysis.qmap_probe import QMapProbe
        from analysis.rerun_viz import RerunRecorder

        rec = RerunRecorder(out_dir / "recording.rrd", env.walls, agent.k, agent.H, int(cfg.viz.per_cell), recording_id=run_id,
                            to_cells=env.to_cells, walls_3d=env.wall_boxes() if hasattr(env, "wall_boxes") else None,
                            curves=False)
        probe = QMapProbe(env.walls, goals[0].cpu(), env.geodesic, int(cfg.viz.per_cell), env.to_cells, env.from_cells)
        rec.log_geodesic(probe.geodesic)
        q, corr = probe(agent)
        rec.log_qmaps(None, q, goals[0].cpu(), corr)  # static: visible beside the trees on the plan_step timeline
        return cls(rec, starts, goals, int(cfg.viz.episodes))

    def on_plan(self, b: int, plan, planner: Planner) -> None:
        if b == 0 and self.first_plan_data is None:
            self.first_plan_data = planner.planner_data()
        if b < self.episodes:
            self.recorder.log_plan(b, self.starts[b].cpu(), self.goals[b].cpu(), planner.planner_data(), plan.waypoints,
                                   tree=planner.name in ("rrt", "rrt_connect"))

    def finish(self, tracker, env, starts, ex, out_dir: Path, label: str) -> None:
        from analysis.plan_plot import plan_figure

        for b in range(min(len(starts), self.episodes)):
            self.recorder.log_path(b, ex.trajectory[:, b], bool(ex.success[b]), ex.states[:, b])
        tracker.log_artifact(self.recorder.close())
        png = plan_figure(env.walls, self.first_plan_data, starts[0], ex.plans[0].waypoints, ex.trajectory[:, 0],
                          bool(ex.success[0]), out_dir / "plan_episode0.png", f"{label}: episode 0, {ex.status[0]}, {ex.outcome[0]}",
                          to_cells=env.to_cells)
        tracker.log_artifact(png)
