"""Benchmark (not CI): what HAC's gradient updates cost, and the env steps/s they leave a training run.

    python bench/update_speed.py [--json bench/results/update_speed.json] [--variants "agent.n_critics=1" ...] [overrides ...]

Builds the run's agent from the config (``env=ant layers=3`` unless overridden; ``conf/tuning`` as
``train.py`` applies it), fills each layer's replay buffer with random transitions of its shapes (an
update's cost does not depend on the values) and times, per variant (extra overrides, e.g.
``agent.n_critics=2``): one layer's update (``HACLayer.update`` on a sampled batch; the median of
``--repeats`` rounds of ``--updates`` each), the draw of a batch's training batches
(``sample_batches``), and all layers' updates of one collected batch (``train.updates_per_batch`` x
layers, as the trainer runs them) done in turn and in each of ``--threads`` N Python threads
(``train.update_threads=N``: one layer each at a time; layers the trainer would stack, the point
maze's, are timed one by one all the same). ``ceiling_env_steps_per_s``: a collected
batch's env steps (``train.num_envs`` x the episode limit) over that time, the most a run can collect
per second when its updates take one core and the physics another (with threads, the physics shares
the cores with them). One torch thread (the training default); give ``device=cuda`` for the GPU.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from envs import keys
from hac.config import register_resolvers
from hac.factory import episode_limit, make_agent, make_env, updates_per_layer
from hac.training import layer_updates  # a batch's updates of one layer, as the trainer runs them

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_VARIANTS = ("agent.n_critics=1", "agent.n_critics=2", "agent.n_critics=2 agent.batch_size=256",
                    "agent.n_critics=2 agent.policy_delay=2", "agent.n_critics=2 agent.update_dtype=bfloat16")


def random_transitions(layer, state_dim: int, n: int, gen: torch.Generator) -> TensorDict:
    """``n`` transitions of ``layer``'s shapes, values uniform in [-1, 1] (rewards in {-1, 0}, a tenth done)."""
    def u(*shape):
        return torch.rand(*shape, generator=gen) * 2 - 1
    return TensorDict({keys.T_STATE: u(n, state_dim), keys.T_GOAL: u(n, layer.goal_box.dim),
                       keys.T_ACTION: u(n, layer.action_box.dim), keys.T_NEXT_STATE: u(n, state_dim),
                       keys.T_REWARD: -(torch.rand(n, generator=gen) > 0.1).float(),
                       keys.T_DONE: torch.rand(n, generator=gen) < 0.1}, batch_size=[n]).to(layer.buffer._storage.device)


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def measure(cfg, updates: int, repeats: int, threads: list[int], rows: int) -> dict:
    env = make_env(cfg, 1, int(cfg.seed))
    agent = make_agent(cfg, env.spaces, int(cfg.seed)).train()
    gen = torch.Generator().manual_seed(0)
    for la in agent.layers:
        la.add(random_transitions(la, env.spaces.state.dim, rows, gen))
    device, per_layer = str(cfg.device), updates_per_layer(cfg)
    workers = int(cfg.train.get("collector_workers", 1)) if cfg.train.collector in ("async", "ray") else 1
    # a batch the trainer receives: each collector worker's share of the envs (updates_per_layer gives it its share)
    frames = int(cfg.train.num_envs) * (cfg.train.steps_per_batch or episode_limit(cfg)) // workers
    due = [(la, n) for la, n in zip(agent.layers, per_layer) if n > 0]  # the trainer skips a layer given no updates

    for la in agent.layers:  # warm-up
        layer_updates(la, 3)
    layer_ms = []
    for la in agent.layers:
        times = []
        for _ in range(repeats):
            batches = la.sample_batches(updates)
            _sync(device)
            t = time.perf_counter()
            for j in range(updates):
                la.update(batches[j])
            _sync(device)
            times.append((time.perf_counter() - t) / updates * 1e3)
        layer_ms.append(round(statistics.median(times), 3))
    _sync(device)
    t = time.perf_counter()
    for _ in range(repeats):
        [la.sample_batches(n) for la, n in due]
    _sync(device)
    sample_ms = (time.perf_counter() - t) / repeats * 1e3

    def batch_time(pool: ThreadPoolExecutor | None) -> float:
        out = []
        for _ in range(repeats):
            _sync(device)
            t = time.perf_counter()
            if pool is None:
                for la, n in due:
                    layer_updates(la, n)
            else:
                list(pool.map(layer_updates, *zip(*due)))
            _sync(device)
            out.append(time.perf_counter() - t)
        return statistics.median(out)

    serial = batch_time(None)
    out = {"layer_update_ms": layer_ms, "sample_ms_per_batch": round(sample_ms, 1),
           "updates_per_batch": per_layer, "batch_size": int(cfg.agent.batch_size), "env_steps_per_batch": frames,
           "batch_updates_s": round(serial, 3), "ceiling_env_steps_per_s": round(frames / serial, 1), "threads": {}}
    for n in threads:
        with ThreadPoolExecutor(n, initializer=torch.set_num_threads, initargs=(torch.get_num_threads(),)) as pool:
            t_n = batch_time(pool)
        out["threads"][str(n)] = {"batch_updates_s": round(t_n, 3), "speedup": round(serial / t_n, 2),
                                  "ceiling_env_steps_per_s": round(frames / t_n, 1)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", default="bench/results/update_speed.json")
    ap.add_argument("--variants", nargs="+", default=list(DEFAULT_VARIANTS),
                    help="each a space-separated list of overrides on top of the common ones")
    ap.add_argument("--updates", type=int, default=30, help="updates per timed round of one layer")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, nargs="+", default=[2, 3], help="train.update_threads values to time")
    ap.add_argument("--rows", type=int, default=20_000, help="random transitions in each layer's buffer")
    ap.add_argument("--torch-threads", type=int, default=1)
    ap.add_argument("overrides", nargs="*", help="hydra overrides for every variant (default: env=ant layers=3)")
    args = ap.parse_args()
    if args.updates < 1 or args.repeats < 1 or min(args.threads) < 1:
        ap.error("--updates, --repeats and --threads must be >= 1")
    torch.set_num_threads(args.torch_threads)
    register_resolvers()
    common = args.overrides or ["env=ant", "layers=3"]
    rows = []
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        for variant in args.variants:
            cfg = compose("train", overrides=[*common, *variant.split(), "logger=none", "viz=none"])
            row = {"variant": variant, **measure(cfg, args.updates, args.repeats, args.threads, args.rows)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    out = {"overrides": common, "device": rows and str(cfg.device), "rows": rows,
           "machine": {"python": platform.python_version(), "cpus": __import__("os").cpu_count(), "torch": torch.__version__,
                       "torch_threads": args.torch_threads}}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
