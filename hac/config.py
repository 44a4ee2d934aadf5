"""Checks on a composed training config: bad values fail at start with a message saying what to change.

Also the config's own resolver (``${hac_horizon:...}``): ``register_resolvers()`` is called where
a config is composed (the entry points, ``bench/``, the tests' conftest), not on import.
"""

from __future__ import annotations

from omegaconf import DictConfig, ListConfig, OmegaConf

from envs.maze_rows import check_rows
from envs.registry import ENVS, KIND, PAIRS
from hac.errors import ConfigError
from hac.loss import ALGOS, CRITIC_LOSSES, CRITICS, UPDATE_DTYPES

AGENT_KINDS = ("hac", "oracle")  # what ``agent.kind`` may name (``analysis.evaluate_run.AGENT_KINDS`` builds each)
STRATEGIES = ("future", "final", "final_future")  # hindsight goals (``hac.transitions.HindsightGoals``)

__all__ = ["ALGOS", "STRATEGIES", "ConfigError", "horizon_for", "register_resolvers", "validate"]


def horizon_for(max_steps: int, layers: int) -> int:
    """The smallest H with ``H ** layers >= max_steps``: the per-layer horizon that lets ``layers``
    layers span an episode (config: ``agent.H: ${hac_horizon:${env.max_steps},${layers}}``)."""
    max_steps, layers = int(max_steps), int(layers)
    if max_steps < 1 or layers < 1:
        raise ValueError(f"hac_horizon needs max_steps >= 1 and layers >= 1, got {max_steps}, {layers}")
    h = max(1, round(max_steps ** (1 / layers)))
    while h**layers < max_steps:
        h += 1
    while h > 1 and (h - 1) ** layers >= max_steps:
        h -= 1
    return h


def register_resolvers() -> None:
    """Make ``${hac_horizon:max_steps,layers}`` resolvable (idempotent); call before a config using it is resolved."""
    OmegaConf.register_new_resolver("hac_horizon", horizon_for, replace=True)


def _require(ok: bool, msg: str) -> None:
    if not ok:
        raise ConfigError(msg)


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _cuda_available() -> bool:
    import torch

    return torch.cuda.is_available()


def _check_device(cfg: DictConfig) -> None:
    _require(_is_int(cfg.num_threads) and cfg.num_threads >= 1, f"num_threads must be >= 1, got {cfg.num_threads!r}")
    dev = str(cfg.device)
    _require(dev.split(":")[0] in ("cpu", "cuda"), f"device must be cpu or cuda[:N], got {dev!r}")
    _require(not dev.startswith("cuda") or _cuda_available(), f"device={dev} but CUDA is not available here: use device=cpu")


def check_map(rows) -> None:
    """A maze map: equally long rows of quoted strings of '0' / '.' (free) and '1' / '#' (wall), whose
    free cells are all connected (else pairs across the parts could never be reached)."""
    try:
        check_rows(list(rows) if isinstance(rows, ListConfig) else rows, "env.map", connected=True)
    except ValueError as e:
        raise ConfigError(str(e)) from None


def validate(cfg: DictConfig) -> None:
    """Checks on a composed ``conf/train.yaml`` config (quick: no heavy imports)."""
    _require(_is_int(cfg.layers) and cfg.layers >= 1, f"layers must be an integer >= 1, got {cfg.layers!r}")
    _require(_is_int(cfg.seed), f"seed must be an integer, got {cfg.seed!r}")
    _check_device(cfg)
    _check_env(cfg.env)
    _check_agent_and_training(cfg)


def _check_env(e: DictConfig) -> None:
    _require(e.name in ENVS, f"unknown env.name {e.name!r}: pick one of {sorted(ENVS)} (env=<name>)")
    check_map(e.get("map"))
    _require(e.goal_threshold > 0, f"env.goal_threshold must be > 0, got {e.goal_threshold!r}")
    _require(e.max_steps is None or (_is_int(e.max_steps) and e.max_steps >= 1),
             f"env.max_steps must be null or an integer >= 1, got {e.max_steps!r}")
    if KIND[e.name] == "point":
        _require(_is_int(e.resize_factor) and e.resize_factor >= 1, f"env.resize_factor must be an integer >= 1, got {e.resize_factor!r}")
        _require(e.action_noise >= 0, f"env.action_noise must be >= 0, got {e.action_noise!r}")
    else:
        _require(e.max_steps is not None, "env.max_steps must be set for the ant (actions per episode)")
        _require(_is_int(e.frame_skip) and e.frame_skip >= 1, f"env.frame_skip must be an integer >= 1, got {e.frame_skip!r}")
        _require(0 < e.timestep <= 0.05, f"env.timestep must be in (0, 0.05] s, got {e.timestep}")
        thr = list(e.subgoal_threshold)
        _require(len(thr) == 5 and all(x > 0 for x in thr),
                 f"env.subgoal_threshold must be 5 positive values (x, y, z, vx, vy), got {thr!r}")
        _require(e.pairs in PAIRS, f"env.pairs must be one of {PAIRS}, got {e.pairs!r}")
        at, to = e.get("switch_pairs_at"), e.get("switch_pairs_to", "rooms")
        _require(at is None or (_is_int(at) and at >= 0), f"env.switch_pairs_at must be null or an integer >= 0 (env steps), got {at!r}")
        _require(to in PAIRS, f"env.switch_pairs_to must be one of {PAIRS}, got {to!r}")
        tp = e.get("test_pairs")
        _require(tp is None or tp in PAIRS,
                 f"env.test_pairs must be null (as env.switch_pairs_to with a switch, else env.pairs) or one of {PAIRS}, got {tp!r}")
        _require(e.max_speed > 0, f"env.max_speed must be > 0 (m/s), got {e.max_speed!r}")
        _require(e.gear > 0, f"env.gear must be > 0 (the motors' torque per unit of control), got {e.gear!r}")
        _require(e.get("cell", 4.0) > 0, f"env.cell must be > 0 m, got {e.get('cell')!r}")
        fu, fh = e.get("fail_up", 0.0), e.get("fail_height")
        _require(-1 <= fu < 1, f"env.fail_up must be in [-1, 1) (the up axis' vertical component; 0: flipped), got {fu!r}")
        _require(fh is None or fh > 0.6, f"env.fail_height must be null or above the standing torso height (~0.6 m), got {fh!r}")



def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_reduce(v) -> bool:
    """``mean``, ``min`` or ``q<level>`` with level in (0, 1) (``HACLayer.Q``)."""
    if v in ("mean", "min"):
        return True
    try:
        return isinstance(v, str) and v.startswith("q") and 0 < float(v[1:]) < 1
    except ValueError:
        return False


def _check_agent_and_training(cfg: DictConfig) -> None:
    a = cfg.agent
    _require(a.get("kind", "hac") == "hac", f"agent={a.get('kind')} is not trained: it is for evaluate.py (train agent=hac or agent=td3)")
    _require(isinstance(a.get("relative_inputs", False), bool),
             f"agent.relative_inputs must be true or false, got {a.get('relative_inputs')!r}")
    _require(_is_int(a.H) and a.H >= 1, f"agent.H must be an integer >= 1, got {a.H!r}")
    _require(a.algo in ALGOS, f"agent.algo must be one of {ALGOS}, got {a.algo!r}")
    _require(_is_int(a.n_critics) and a.n_critics >= 1, f"agent.n_critics must be >= 1, got {a.n_critics!r}")
    _require(a.algo != "td3" or a.n_critics >= 2, f"agent.algo=td3 needs agent.n_critics >= 2, got {a.n_critics}")
    _require(0 < a.gamma <= 1, f"agent.gamma must be in (0, 1], got {a.gamma!r}")
    _require(a.target_tau is None or 0 < a.target_tau <= 1, f"agent.target_tau must be null or in (0, 1], got {a.target_tau!r}")
    _require(_is_int(a.policy_delay) and a.policy_delay >= 1, f"agent.policy_delay must be >= 1, got {a.policy_delay!r}")
    for name in ("hidden", "depth", "batch_size", "buffer_size"):
        v = a[name]
        _require(_is_int(v) and v >= 1, f"agent.{name} must be an integer >= 1, got {v!r}")
    _require(a.lr_actor > 0 and a.lr_critic > 0, "agent.lr_actor and agent.lr_critic must be > 0")
    _require(a.actor_objective in ("q", "logit"), f"agent.actor_objective must be q or logit, got {a.actor_objective!r}")
    critic = a.get("critic", "sigmoid")
    _require(critic in CRITICS, f"agent.critic must be one of {CRITICS}, got {critic!r}")
    closs = a.get("critic_loss", "mse")
    _require(closs in CRITIC_LOSSES, f"agent.critic_loss must be one of {CRITIC_LOSSES}, got {closs!r}")
    _require(critic != "distributional" or closs == "mse",
             "agent.critic_loss applies to the sigmoid critic (agent.critic=distributional has its own cross-entropy): drop it")
    _require(critic != "distributional" or a.actor_objective == "q",
             "agent.critic=distributional has no sigmoid logit to descend: set agent.actor_objective=q")
    ai, la, te = a.get("alpha_init", 0.1), a.get("lr_alpha"), a.get("target_entropy")
    _require(_is_number(ai) and ai > 0, f"agent.alpha_init must be a number > 0, got {ai!r}")
    _require(la is None or (_is_number(la) and la > 0), f"agent.lr_alpha must be null or a number > 0, got {la!r}")
    _require(te is None or _is_number(te), f"agent.target_entropy must be null (-2 dim of the action) or a number, got {te!r}")
    _require(a.algo != "sac" or a.actor_objective == "q",
             "agent.algo=sac weighs its entropy against Q: set agent.actor_objective=q (or use agent=sac)")
    _require(a.algo != "sac" or a.target_tau is not None,
             "agent.algo=sac bootstraps from target critics: set agent.target_tau (e.g. 0.005; agent=sac has it)")
    _require(isinstance(a.relative_subgoals, bool), f"agent.relative_subgoals must be true or false, got {a.relative_subgoals!r}")
    freqs = list(a.fourier_freqs)
    _require(all(isinstance(f, (int, float)) and f > 0 for f in freqs),
             f"agent.fourier_freqs must be a list of positive numbers (or []), got {freqs!r}")
    ud = a.get("update_dtype", "float32")
    _require(ud in UPDATE_DTYPES, f"agent.update_dtype must be one of {', '.join(UPDATE_DTYPES)} (the matmuls of an update), got {ud!r}")
    _require(a.actor_reg >= 0, f"agent.actor_reg must be >= 0, got {a.actor_reg!r}")
    x = a.exploration
    _require(_is_number(x.lambda_test) and 0 <= x.lambda_test <= 1,
             f"agent.exploration.lambda_test is a probability: give a value in [0, 1], got {x.lambda_test!r}")
    _require(isinstance(x.get("in_reach", False), bool), f"agent.exploration.in_reach must be true or false, got {x.get('in_reach')!r}")
    checks = (("random_prob", 0, 1, "is a probability: give a value in [0, 1]"), ("noise", 0, float("inf"), "must be >= 0"))
    for name, lo, hi, what in checks:
        v = x[name]
        vals = list(v) if isinstance(v, ListConfig) else [v]
        _require(all(_is_number(y) and lo <= y <= hi for y in vals) and (not isinstance(v, ListConfig) or len(vals) == cfg.layers),
                 f"agent.exploration.{name} {what}, or a list of {cfg.layers} such values (one per layer, layer 0 first), got {v!r}")
    h = a.hindsight_goals
    _require(h.strategy in STRATEGIES, f"agent.hindsight_goals.strategy must be one of {STRATEGIES}, got {h.strategy!r}")
    _require(_is_int(h.n_goals) and h.n_goals >= 0, f"agent.hindsight_goals.n_goals must be >= 0, got {h.n_goals!r}")

    t = cfg.train
    for name in ("total_steps", "num_envs", "eval_every", "eval_episodes", "checkpoint_every"):
        _require(_is_int(t[name]) and t[name] >= 1, f"train.{name} must be an integer >= 1, got {t[name]!r}")
    _require(_is_int(t.learning_starts) and t.learning_starts >= 0,
             f"train.learning_starts must be an integer >= 0, got {t.learning_starts!r}")
    u = t.updates_per_batch
    per_layer = [u] if _is_int(u) else list(u) if isinstance(u, ListConfig) else None
    _require(per_layer is not None and all(_is_int(x) and x >= 0 for x in per_layer)
             and (_is_int(u) or len(per_layer) == cfg.layers),
             f"train.updates_per_batch must be an integer >= 0 or a list of {cfg.layers} of them (one per layer), got {u!r}")
    _require(t.steps_per_batch is None or (_is_int(t.steps_per_batch) and t.steps_per_batch >= 1),
             f"train.steps_per_batch must be null or an integer >= 1, got {t.steps_per_batch!r}")
    _require(t.stop_success is None or 0 < t.stop_success <= 1, f"train.stop_success must be null or in (0, 1], got {t.stop_success!r}")
    _require(t.max_wall_time is None or t.max_wall_time > 0, f"train.max_wall_time must be null or > 0 seconds, got {t.max_wall_time!r}")
    _require(t.collector in ("sync", "async", "ray"), f"train.collector must be sync, async or ray, got {t.collector!r}")
    w = t.get("collector_workers", 1)
    _require(_is_int(w) and w >= 1, f"train.collector_workers must be an integer >= 1, got {w!r}")
    _require(w == 1 or t.collector != "sync",
             f"train.collector_workers={w} needs train.collector=async or ray (the sync collector runs in this process)")
    if t.collector == "ray":
        _check_ray(t.get("ray"))
    _require(t.num_envs % w == 0, f"train.num_envs ({t.num_envs}) must be a multiple of train.collector_workers ({w})")
    _require(t.evaluator in ("inline", "async"), f"train.evaluator must be inline or async, got {t.evaluator!r}")
    _require(isinstance(t.stacked_updates, bool), f"train.stacked_updates must be true or false, got {t.stacked_updates!r}")
    n = t.get("update_threads", 1)
    _require(_is_int(n) and n >= 1, f"train.update_threads must be an integer >= 1, got {n!r}")
    d = t.get("lr_decay")
    _require(d is None or (isinstance(d, ListConfig) and len(d) == 3 and _is_int(d[0]) and _is_int(d[1]) and _is_number(d[2])
                           and 0 <= d[0] < d[1] and 0 < d[2] <= 1),
             f"train.lr_decay must be null or [start, end, factor] with 0 <= start < end env steps and factor in (0, 1] "
             f"(e.g. [500000,1500000,0.1]), got {d!r}")
    _require(cfg.logger.backend in ("mlflow", "none"), f"logger.backend must be mlflow or none, got {cfg.logger.backend!r}")


def _check_ray(r) -> None:
    """``train.ray`` (read by ``hac.factory.ray_options``), checked before Ray starts."""
    _require(r is not None, "train.collector=ray needs a train.ray block (address, num_cpus, cpus_per_worker, ...): see conf/train.yaml")
    a = r.get("address")
    _require(a is None or (isinstance(a, str) and a != ""),
             f"train.ray.address must be null (a Ray instance on this machine), 'auto' or 'ray://host:port', got {a!r}")
    n = r.get("num_cpus")
    _require(n is None or (_is_int(n) and n >= 1), f"train.ray.num_cpus must be null (all of this machine's) or an integer >= 1, got {n!r}")
    for name in ("cpus_per_worker", "memory_per_worker_gb"):
        v = r.get(name)
        _require(_is_number(v) and v > 0, f"train.ray.{name} must be a number > 0, got {v!r}")


PLANNER_NAMES = ("vanilla", "rrt", "rrt_connect", "prm")  # ``planners.PLANNERS`` (checked there too)
QUERY_PAIRS = ("cross_room", "uniform")


def validate_evaluation(cfg: DictConfig) -> None:
    """Checks on a composed ``conf/evaluate.yaml`` config that need no checkpoint (quick: before the
    heavy imports). The planner's own values are checked when it is built."""
    _check_device(cfg)
    _require(_is_int(cfg.seed), f"seed must be an integer, got {cfg.seed!r}")
    _require(_is_int(cfg.layers) and cfg.layers >= 1, f"layers must be an integer >= 1, got {cfg.layers!r}")
    _require(_is_int(cfg.episodes) and cfg.episodes >= 1, f"episodes must be an integer >= 1, got {cfg.episodes!r}")
    _require(cfg.pairs in QUERY_PAIRS, f"pairs={cfg.pairs!r} is unknown: pick one of {QUERY_PAIRS}")
    _require(_is_int(cfg.pair_seed), f"pair_seed must be an integer, got {cfg.pair_seed!r}")
    _require(cfg.planner.name in PLANNER_NAMES, f"planner={cfg.planner.name!r} is unknown: pick one of {PLANNER_NAMES}")
    b = cfg.budget
    _require(b.max_time is not None or b.max_iterations is not None,
             "a planning budget needs budget.max_time or budget.max_iterations (or both); got neither")
    _require(b.max_time is None or (isinstance(b.max_time, (int, float)) and b.max_time > 0),
             f"budget.max_time must be null or > 0 seconds, got {b.max_time!r}")
    _require(b.max_iterations is None or (_is_int(b.max_iterations) and b.max_iterations >= 1),
             f"budget.max_iterations must be null or an integer >= 1, got {b.max_iterations!r}")
    x = cfg.execute
    for name in ("max_steps", "waypoint_steps", "stuck_window"):
        v = x.get(name)
        _require(v is None or (_is_int(v) and v >= 1), f"execute.{name} must be null or an integer >= 1, got {v!r}")
    _require(_is_int(x.max_replans) and x.max_replans >= 0, f"execute.max_replans must be an integer >= 0, got {x.max_replans!r}")
    hb = x.get("handbacks", 0)
    _require(_is_int(hb) and hb >= 0, f"execute.handbacks must be an integer >= 0, got {hb!r}")
    _require(hb == 0 or x.get("fallback", False) is True,
             f"execute.handbacks={hb} hands back episodes the fallback took over: set execute.fallback=true too")
    red = cfg.planner.get("ensemble_reduce")
    _require(red is None or _is_reduce(red),
             f"planner.ensemble_reduce must be mean, min or q<level> with level in (0, 1) (e.g. q0.9), got {red!r}")
    for name in ("replan", "fallback", "reset_on_waypoint"):
        v = x.get(name, False)
        _require(isinstance(v, bool) or (name == "replan" and v is None),
                 f"execute.{name} must be true or false{' (or null: the planner config decides)' if name == 'replan' else ''}, got {v!r}")
    pr = cfg.planner.get("replan", False)
    _require(isinstance(pr, bool), f"planner.replan (the executor's default for this planner) must be true or false, got {pr!r}")
    r = x.get("stuck_radius")
    _require(r is None or (isinstance(r, (int, float)) and r > 0), f"execute.stuck_radius must be null or > 0, got {r!r}")
    edges = list(cfg.buckets)
    _require(len(edges) >= 2 and all(isinstance(e, (int, float)) for e in edges) and edges == sorted(edges),
             f"buckets must be >= 2 increasing distance edges, got {edges!r}")
    _require(cfg.logger.backend in ("mlflow", "none"), f"logger.backend must be mlflow or none, got {cfg.logger.backend!r}")
    kind = cfg.agent.get("kind", "hac")
    _require(kind in AGENT_KINDS, f"agent.kind must be one of {AGENT_KINDS} (agent=hac or agent=oracle), got {kind!r}")
    if cfg.checkpoint is None and kind == "oracle":
        _check_env(cfg.env)  # the oracle's env comes from this config (a checkpoint brings its own)
