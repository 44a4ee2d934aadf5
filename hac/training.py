"""The HAC training loop: TorchRL collector -> per-layer transitions -> replay buffers -> updates."""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import torch
from tqdm.auto import tqdm

from hac.agent import HACAgent
from hac.checkpoint import rng_state, save_checkpoint, set_rng_state
from hac.evaluator import reached, run_test_episodes
from hac.policy import HierarchicalPolicy
from hac.stacked import StackedUpdate, can_stack
from hac.transitions import HindsightGoals, layer_transitions


class CurvePoint(NamedTuple):
    env_steps: int
    wall_time: float
    success: float


class Collection(NamedTuple):
    """What ``make_collector(start_step)`` returns (``hac.collectors``): the TorchRL collector to
    iterate; ``push_weights()``: send the trainer's new weights to the copy the collector's workers
    act with, called after each update (None: it acts with the trainer's policy itself); ``close()``
    shuts it and whatever it holds down."""

    collector: Any
    push_weights: Callable[[], None] | None
    close: Callable[[], None]

    @property
    def remote(self) -> bool:
        """The collector acts with a copy of the weights, elsewhere (worker processes, Ray actors)."""
        return self.push_weights is not None


class TrainResult(NamedTuple):
    curve: list[CurvePoint]
    env_steps: int
    wall_time: float
    best_success: float
    last_checkpoint: Path
    run_id: str | None


class TrainingStopped(KeyboardInterrupt):
    """A run stopped by Ctrl-C or SIGTERM, after ``last.pt`` was written; ``str()`` says how to resume."""

    def __init__(self, env_steps: int, checkpoint: Path, signum: int = signal.SIGINT):
        self.env_steps, self.checkpoint, self.signum = env_steps, checkpoint, int(signum)
        super().__init__(f"stopped at {env_steps} env steps; last.pt written ({checkpoint}); "
                         f"resume with train.resume={checkpoint}")

    @property
    def exit_code(self) -> int:
        return 128 + self.signum  # the shell's convention: 130 for Ctrl-C, 143 for SIGTERM


@dataclass(frozen=True)
class Schedule:
    """How long and how often: env-step budgets and counts (``train.*`` in the config).

    ``updates_per_batch[i]``: layer i's gradient steps after each collected batch, once
    ``learning_starts`` env steps are in; ``stacked_updates``: all layers at once where they allow
    (``hac.stacked``); the run stops at ``total_steps``, at ``stop_success`` test success or after
    ``max_wall_time`` seconds, whichever comes first. ``update_threads`` > 1: where the layers update one by
    one (not stacked), that many Python threads update different layers at once (with ``num_threads=1``,
    torch runs each thread's operations on its calling thread, so on its own core); each layer's updates
    stay in order on its own batches, networks and generators (``AgentSpec.build`` gives every layer its
    own replay and noise generators; a layer built with ``None``, torch's global RNG, would draw in
    thread order), so the results are those of one thread, bit for bit."""

    total_steps: int
    learning_starts: int
    updates_per_batch: list[int]
    eval_every: int
    checkpoint_every: int
    stop_success: float | None = None
    max_wall_time: float | None = None
    stacked_updates: bool = True
    save_buffers: bool = False
    update_threads: int = 1
    lr_decay: tuple[int, int, float] | None = None

    def __post_init__(self):
        if self.update_threads < 1:
            raise ValueError(f"train.update_threads must be >= 1, got {self.update_threads}")
        if self.lr_decay is not None:
            start, end, factor = self.lr_decay
            if not (0 <= start < end and 0 < factor <= 1):
                raise ValueError(f"train.lr_decay must be [start, end, factor] with 0 <= start < end env steps and factor in (0, 1], "
                                 f"got {list(self.lr_decay)}")

    def lr_factor(self, env_steps: int) -> float:
        """``lr_decay`` ``(start, end, factor)``: every learning rate is its configured value times 1 until
        ``start`` env steps, then falls linearly to ``factor`` times it at ``end`` and stays there (1 without)."""
        if self.lr_decay is None:
            return 1.0
        start, end, factor = self.lr_decay
        if env_steps >= end:
            return factor
        return 1.0 + (factor - 1.0) * max((env_steps - start) / (end - start), 0.0)


@dataclass
class TestRuns:
    """The fixed test: ``env`` (a TransformedEnv carrying the policy state, one env per pair) runs the
    ``starts`` / ``goals`` pairs for at most ``episode_limit`` steps. ``evaluator``: an
    ``AsyncEvaluator`` running them in another process (None: here, between batches); its results
    come back a batch or two later: the curve point keeps the env steps of the weights tested and
    takes the wall time at which the result arrived, and ``best.pt`` holds the weights tested
    (with the optimiser state of that later moment)."""

    __test__ = False  # not a pytest test class, whatever its name

    env: Any
    starts: torch.Tensor
    goals: torch.Tensor
    episode_limit: int
    evaluator: Any = None


def scale_learning_rates(layers, factor: float) -> None:
    """Set every optimiser group's learning rate to ``factor`` times the one it was built with (kept in
    the group as ``initial_lr``, torch's own scheduler key, so it travels in checkpoints and a resumed run
    scales the same base)."""
    for la in layers:
        for g in la.optimizer.param_groups:
            g["lr"] = g.setdefault("initial_lr", g["lr"]) * factor


class Trainer:
    """Runs training; every argument is explicit (the recipe reads the config).

    The loop (``_run``) is the paper's story: collect a batch with the hierarchy, write each layer's
    transitions, update, send the new weights to a remote collector; the rest happens between
    batches (``_between_batches``: timing, metrics, viz, tests, checkpoints). ``make_collector(start_step)``
    returns a ``Collection`` (``hac.collectors``, chosen by ``hac.factory.make_collector_factory``); ``tracker`` (MLflow or
    nothing) and ``viz`` (a Rerun recording or None) are the run's two observers.
    """

    def __init__(self, *, agent: HACAgent, policy: HierarchicalPolicy, make_collector: Callable[[int], Collection],
                 her: HindsightGoals, schedule: Schedule, tests: TestRuns, out_dir: str | Path, tracker,
                 generators: dict[str, torch.Generator], config: dict[str, Any] | None = None, progress: bool = True,
                 viz=None):
        self.agent, self.policy, self.make_collector, self.her = agent, policy, make_collector, her
        self.schedule, self.tests = schedule, tests
        self.out_dir = Path(out_dir)
        self.tracker, self.generators, self.config = tracker, generators, config or {}
        self.progress, self.viz = progress, viz
        self._tested = {}  # env steps -> the weights submitted for testing
        self.env_steps, self.wall_time, self.best_success = 0, 0.0, -1.0
        self.curve: list[CurvePoint] = []
        self._next_eval, self._next_ckpt = 0, schedule.checkpoint_every
        self._resume_rng: dict[str, torch.Tensor] | None = None
        self._resume_tests: list[tuple[int, dict]] = []  # test runs a checkpoint left out: run again at resume
        self._success, self._t_last = float("nan"), 0.0
        self._stacked: StackedUpdate | None = None  # built at the first stacked update
        self._pool: ThreadPoolExecutor | None = None  # schedule.update_threads > 1: built at the first update

    @property
    def evaluator(self):
        return self.tests.evaluator

    # -- checkpoints ------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        layers = self.agent.layers
        state = {
            "agent": self.agent.state_dict(),
            "optim": [{"optimizer": la.optimizer.state_dict(), "n_updates": la.n_updates} for la in layers],
            "counters": {"env_steps": self.env_steps, "wall_time": self.wall_time, "best_success": self.best_success,
                         "next_eval": self._next_eval, "next_ckpt": self._next_ckpt},
            "curve": [tuple(p) for p in self.curve],
            "rng": rng_state(self.generators),
            "config": self.config,
            "run_id": self.tracker.run_id,
            # test runs submitted but not back yet (async evaluator): a resume runs them again, so a stop
            # between a test's start and its result loses no curve point
            # (those of the resume itself too, until each is queued again or recorded)
            "pending_tests": list({**dict(self._resume_tests), **self._tested}.items()),  # once each, in order
        }
        if self.schedule.save_buffers:
            state["buffers"] = [la.buffer_state() for la in layers]
        return state

    def load_state(self, state: dict[str, Any]) -> None:
        self.agent.load_state_dict(state["agent"])
        for la, opt in zip(self.agent.layers, state["optim"]):
            la.optimizer.load_state_dict(opt["optimizer"])
            la.n_updates = opt["n_updates"]
        c = state["counters"]
        self.env_steps, self.wall_time, self.best_success = c["env_steps"], c["wall_time"], c["best_success"]
        self._next_eval, self._next_ckpt = c["next_eval"], c["next_ckpt"]
        self.curve = [CurvePoint(*p) for p in state["curve"]]
        self.tracker.restore_metric("test/success", [(p.env_steps, p.success) for p in self.curve])
        set_rng_state(self.generators, state["rng"])
        self._resume_rng = state["rng"]  # again once the collector is built (building it draws)
        self._resume_tests = list(state.get("pending_tests", []))  # (checkpoints before them hold none)
        for la, buf in zip(self.agent.layers, state.get("buffers", [])):
            la.load_buffer_state(buf)  # this gives the buffer a new generator, from its saved state:
            if la.generator is not None and buf.get("_rng") is not None:  # sample from ours again (the one
                la.generator.set_state(buf["_rng"][0])                      # the checkpoint's rng holds)
                la.buffer.set_rng(generator=la.generator)

    def _checkpoint(self, name: str) -> Path:
        self.tracker.flush()  # the store holds every metric the checkpoint covers
        path = save_checkpoint(self.state(), self.out_dir / "checkpoints" / f"{name}.pt")
        self.tracker.log_artifact(path, "checkpoints")
        return path

    # -- the loop ------------------------------------------------------------------------------
    def _evaluate(self, success: float, wait: bool = False) -> float:
        """Start a test run of the current weights if one is due (inline: run it now); record every
        result that has come back. Returns the latest test success (``success`` if none came)."""
        due = self.env_steps >= self._next_eval
        if due:
            self._next_eval = self.env_steps + self.schedule.eval_every
        if self.evaluator is None:
            if not due:
                return success
            record = getattr(self.viz, "test_episodes", 0) if self.viz is not None else 0
            t = self.tests
            res = run_test_episodes(self.policy, t.env, t.starts, t.goals, t.episode_limit, record)
            return self._record(self.env_steps, res, None)
        if due:
            weights = {k: v.detach().clone() for k, v in self.agent.state_dict().items()}
            self._tested[self.env_steps] = weights
            self.evaluator.submit(self.env_steps, weights)
        for step, res in self.evaluator.results(wait=wait):
            success = self._record(step, res, self._tested.pop(step))
        return success

    def _record(self, step: int, res, weights: dict | None) -> float:
        point = CurvePoint(step, self.wall_time, res.success_rate)
        self.curve.append(point)
        metrics = {"test/success": res.success_rate, "test/steps_mean": float(res.steps.float().mean())}
        if res.failed is not None:  # (an env with failures: the share of test episodes that ended in one, e.g. flipped ants)
            metrics["test/failed"] = float(res.failed.float().mean())
        self.tracker.log_metrics(metrics, step)
        if self.viz is not None:
            self.viz.on_eval(step, self.agent, self.tracker, res.success_rate, res, self.tests.goals)
        if not reached(self.best_success, res.success_rate):  # better, not a tie with a float32-rounded best saved before
            self.best_success = res.success_rate
            state = {**self.state(), "pending_tests": []}  # (for evaluation: its own weights only)
            if weights is not None:
                state["agent"] = weights
            self.tracker.flush()
            save_checkpoint(state, self.out_dir / "checkpoints" / "best.pt")
        return res.success_rate

    def _update(self) -> dict[str, float]:
        layers, per_layer = list(self.agent.layers), self.schedule.updates_per_batch
        scale_learning_rates(layers, self.schedule.lr_factor(self.env_steps))  # (1 without train.lr_decay: a resumed
        # run that decayed and now has none goes back to its configured rates)
        counts = set(per_layer)
        if (self.schedule.stacked_updates and len(counts) == 1 and can_stack(layers)
                and all(len(la.buffer) >= la.batch_size for la in layers)):
            n = counts.pop()
            batches = torch.stack([la.sample_batches(n) for la in layers], 1)  # (n, k, B): one draw per layer
            self._stacked = self._stacked or StackedUpdate(layers)
            steps = [self._stacked.step(batches[j]) for j in range(n)]
            means = {name: torch.stack([st[name] for st in steps if name in st]).mean(0).tolist()
                     for name in steps[0]} if steps else {}  # name -> one mean per layer
            return {f"layer{la.index}/{name}": m[la.index] for name, m in means.items() for la in layers}
        due = [la for la in layers if per_layer[la.index] > 0 and len(la.buffer) >= la.batch_size]
        if self.schedule.update_threads > 1 and len(due) > 1:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(self.schedule.update_threads, thread_name_prefix="hac-update",
                                                initializer=torch.set_num_threads, initargs=(torch.get_num_threads(),))
            futures = [self._pool.submit(layer_updates, la, per_layer[la.index]) for la in due]
            try:
                done = [f.result() for f in futures]
            except BaseException:  # Ctrl-C, SIGTERM or a layer's error: no checkpoint while a layer is mid-update
                for f in futures:
                    f.cancel()
                wait(futures)
                raise
        else:
            done = [layer_updates(la, per_layer[la.index]) for la in due]
        return {f"layer{la.index}/{name}": v for la, stats in zip(due, done) for name, v in stats.items()}

    def run(self) -> TrainResult:
        """Train; SIGTERM (a scheduler's stop, or ``kill``) ends the run like Ctrl-C: ``last.pt`` is
        written, the MLflow run is closed as KILLED and ``TrainingStopped`` is raised (its message
        says how to resume). Another error closes the run as FAILED and propagates."""
        previous = None
        if threading.current_thread() is threading.main_thread():
            previous = signal.signal(signal.SIGTERM, _raise_interrupt)
        try:
            return self._run()
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)

    def _run(self) -> TrainResult:
        bar = tqdm(total=self.schedule.total_steps, initial=self.env_steps, unit="step", disable=not self.progress,
                   dynamic_ncols=True)
        self._success = self.curve[-1].success if self.curve else float("nan")
        status, collection, stopped = "FINISHED", None, None
        try:
            collection = self._start()
            for frames in collection.collector:
                t_collect = time.perf_counter() - self._t_last
                frames = frames.to(self.agent.device)  # one copy a batch: remote workers act on the CPU
                for i in range(self.agent.k):  # hindsight action / goal and subgoal-testing transitions
                    self.agent.layers[i].add(layer_transitions(frames, i, self.agent, self.her, self.generators.get("her")))
                self.env_steps += frames.numel()
                metrics = self._update() if self.env_steps >= self.schedule.learning_starts else {}
                if collection.remote and metrics:
                    collection.push_weights()
                self._between_batches(frames.numel(), t_collect, metrics, bar)
                if self._done():
                    break
            if self.evaluator is not None and self.evaluator.pending:  # the test runs still out
                self._timed(lambda: self._evaluate(self._success, wait=True))
        except KeyboardInterrupt as e:
            status, stopped = "KILLED", e
        except BaseException:
            status = "FAILED"
            raise
        finally:
            bar.close()
            last = self._close(collection, status)
        if stopped is not None:
            raise TrainingStopped(self.env_steps, last, getattr(stopped, "signum", signal.SIGINT)) from None
        return TrainResult(self.curve, self.env_steps, self.wall_time, self.best_success, last, self.tracker.run_id)

    def _start(self) -> Collection:
        """The collector (a worker process's start-up counts as training time), the RNG as the
        checkpoint left it, and the test run that is due."""
        t_start = time.perf_counter()
        collection = self.make_collector(self.env_steps)
        if self._resume_rng is not None:  # the collector's first reset draws from the env's and policy's
            set_rng_state(self.generators, self._resume_rng)  # streams: as they were at the checkpoint
            self._resume_rng = None
        self.wall_time += time.perf_counter() - t_start
        if self._resume_tests:
            self._timed(self._rerun_pending_tests)
        self._timed(lambda: self._evaluate(self._success))
        self._t_last = time.perf_counter()
        return collection

    def _rerun_pending_tests(self) -> float:
        """The test runs the checkpoint left pending, with the weights they were submitted with (in
        their order, before any new one): queued again on the evaluator, or run here when inline."""
        success = self._success
        while self._resume_tests:  # each leaves the list once queued or recorded: a stop before keeps it
            step, weights = self._resume_tests[0]
            if self.evaluator is not None:
                self.evaluator.submit(step, weights)
                self._tested[step] = weights
                self._resume_tests.pop(0)
                continue
            now = {k: v.detach().clone() for k, v in self.agent.state_dict().items()}
            self.agent.load_state_dict(weights)
            try:
                t = self.tests
                res = run_test_episodes(self.policy, t.env, t.starts, t.goals, t.episode_limit, 0)
            finally:
                self.agent.load_state_dict(now)
            self._resume_tests.pop(0)
            success = self._record(step, res, weights)
        return success

    def _timed(self, test) -> None:
        """Run ``test`` (a test-run step) and count its time as training time."""
        t0 = time.perf_counter()
        self._success = test()
        self.wall_time += time.perf_counter() - t0

    def _between_batches(self, new_steps: int, t_collect: float, metrics: dict, bar) -> None:
        """Timing and metrics, the viz, the test runs due, the progress bar and the periodic checkpoint."""
        now = time.perf_counter()
        self.wall_time += now - self._t_last
        metrics.update({"perf/env_steps_per_s": new_steps / max(now - self._t_last, 1e-9),
                        # the seconds this process waited for the batch: all of its collection with a sync
                        # collector, only what the worker had left with an async one (which collects during updates)
                        "perf/collect_wait_s": t_collect,
                        "perf/wall_time": self.wall_time})
        for la in self.agent.layers:
            metrics[f"layer{la.index}/buffer"] = len(la.buffer)
        self.tracker.log_metrics(metrics, self.env_steps)
        if self.viz is not None:
            self.viz.on_metrics(self.env_steps, metrics)
        self._timed(lambda: self._evaluate(self._success))
        bar.update(new_steps)
        bar.set_postfix(success=f"{self._success:.2f}", steps_per_s=f"{metrics['perf/env_steps_per_s']:.0f}")
        if self.env_steps >= self._next_ckpt:
            self._checkpoint("last")
            self._next_ckpt = self.env_steps + self.schedule.checkpoint_every
        self._t_last = time.perf_counter()

    def _done(self) -> bool:
        sc = self.schedule
        return (self.env_steps >= sc.total_steps
                or (sc.stop_success is not None and reached(self._success, sc.stop_success))
                or (sc.max_wall_time is not None and self.wall_time >= sc.max_wall_time))

    def _close(self, collection: Collection | None, status: str) -> Path:
        """``last.pt`` first (before anything that could hang, like a worker's shutdown), then the
        evaluator, the collector, the artifacts, the viz and the tracker run (``status``)."""
        last = self._checkpoint("last")
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        if self.evaluator is not None:
            self.evaluator.close()
        if collection is not None:
            collection.close()
        best = self.out_dir / "checkpoints" / "best.pt"
        if best.exists():
            self.tracker.log_artifact(best, "checkpoints")
        if self.viz is not None:
            self.viz.close(self.tracker)
        self.tracker.close(status)
        return last


def layer_updates(layer, n: int) -> dict[str, float]:
    """Layer ``layer``'s ``n`` gradient steps of a batch (one draw of their batches), and each statistic's mean."""
    batches = layer.sample_batches(n)
    stats = [layer.update(batches[j]) for j in range(n)]
    return {name: float(torch.stack([s[name] for s in stats if name in s]).mean()) for name in stats[0]}


class _Signalled(KeyboardInterrupt):
    def __init__(self, signum: int):
        super().__init__(f"signal {signum}")
        self.signum = signum


def _raise_interrupt(signum, frame):
    raise _Signalled(signum)
