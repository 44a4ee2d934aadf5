"""The three ways a run collects its batches: TorchRL's ``Collector`` here, a ``MultiAsyncCollector``
in worker processes, and a ``RayCollector`` over Ray actors (on this machine or a cluster).

Each builder returns a ``hac.training.Collection``: the collector to iterate, how to send it the
trainer's new weights (None: it acts with the trainer's own policy) and how to close it. The remote
workers build their env and acting copy of the hierarchy from an ``ActingSpec`` (``hac.specs.acting``),
so nothing large (the replay buffers the trainer's policy reaches) is ever pickled to them.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Sequence
from typing import Any

from hac.policy import HierarchicalPolicy
from hac.specs import ActingSpec, acting, with_policy_state
from hac.training import Collection

# RayCollector warns at its first batch that its own weight sync was never started: ours (push_weights) was
warnings.filterwarnings("ignore", message="RayCollector iteration started before weight synchronization", category=UserWarning)


def sync_collection(env, policy: HierarchicalPolicy, frames_per_batch: int) -> Collection:
    """TorchRL's ``Collector`` over ``env`` in this process, with ``policy`` itself (bit-reproducible)."""
    from torchrl.collectors import Collector

    collector = Collector(with_policy_state(env, policy), policy, frames_per_batch=frames_per_batch, total_frames=-1,
                          reset_at_each_iter=True, auto_register_policy_transforms=False)
    return Collection(collector, push_weights=None, close=collector.shutdown)


def async_collection(spec: ActingSpec, policy: HierarchicalPolicy, seeds: Sequence[int], num_envs: int,
                     frames_per_batch: int) -> Collection:
    """A ``MultiAsyncCollector`` with one worker process per seed, each with ``num_envs`` envs and
    ``frames_per_batch`` frames a batch; new weights go through shared memory."""
    from torchrl.collectors import MultiAsyncCollector
    from torchrl.weight_update import SharedMemWeightSyncScheme

    scheme = SharedMemWeightSyncScheme(atomic=True)
    try:
        collector = MultiAsyncCollector(
            [functools.partial(worker_env, spec, num_envs, s) for s in seeds], policy=policy,
            policy_factory=[functools.partial(worker_policy, spec, s) for s in seeds],
            weight_sync_schemes={"policy": scheme}, frames_per_batch=frames_per_batch, total_frames=-1,
            reset_at_each_iter=True, num_threads=spec.num_threads,
            # a trainer on the GPU: the scheme keeps a CPU copy of its weights for the CPU workers
            policy_device=None if policy.agent.device.type == "cpu" else "cpu")
    except BaseException:  # e.g. Ctrl-C while the worker starts
        scheme.shutdown()
        raise

    def close() -> None:  # the scheme after the collector: left to garbage collection at exit, its
        try:                # shutdown starts a queue thread that never starts and the process hangs
            collector.shutdown()
        finally:
            scheme.shutdown()

    return Collection(collector, push_weights=collector.update_policy_weights_, close=close)


def ray_collection(spec: ActingSpec, policy: HierarchicalPolicy, seeds: Sequence[int], num_envs: int,
                   frames_per_batch: int, *, init: dict[str, Any], worker_resources: dict[str, Any]) -> Collection:
    """TorchRL's ``RayCollector``: one Ray actor per seed, each running a ``Collector`` over its own
    ``num_envs`` envs and acting hierarchy, yielding its batches of ``frames_per_batch`` frames as
    they come (first ready, first served). ``init``: ``ray.init``'s arguments when this process has
    no Ray runtime yet (``address`` None starts one on this machine; ``"auto"`` or ``"ray://..."``
    joins a cluster); ``worker_resources``: each actor's ``ray.remote`` resources (``num_cpus``, ...).
    New weights are put in Ray's object store once and fetched by every actor."""
    from tensordict import TensorDict
    from torchrl.collectors import Collector
    from torchrl.collectors.distributed import RayCollector

    with warnings.catch_warnings():  # "the policy is not an nn.Module": there is none here, push_weights sends them
        warnings.filterwarnings("ignore", message="The policy is not an nn.Module")
        collector = RayCollector(
            [functools.partial(worker_env, spec, num_envs, s) for s in seeds],
            policy_factory=[functools.partial(worker_policy, spec, s) for s in seeds],
            frames_per_batch=frames_per_batch, total_frames=_ENDLESS, collector_class=Collector,
            collector_kwargs=[{"auto_register_policy_transforms": False} for _ in seeds],  # one dict each: TorchRL
            reset_at_each_iter=True,                                                      # writes each its factory
            num_collectors=len(seeds), sync=False, ray_init_config=init, remote_configs=dict(worker_resources),
            weight_sync_schemes={})  # none: push_weights below goes through Ray's object store
    import ray

    sent: list = []  # the last push's replies: a failed update raises at the next push, not silently

    try:
        def push_weights() -> None:
            ray.get(sent)
            weights = ray.put(TensorDict.from_module(policy).data.cpu())  # one copy in the object store
            # each actor applies it after the batch it is collecting (its calls run in order)
            sent[:] = [actor.update_policy_weights_.remote(weights) for actor in collector.remote_collectors]

        push_weights()  # the actors start from the trainer's weights, not their own fresh ones
    except BaseException:
        collector.shutdown()
        raise
    return Collection(collector, push_weights=push_weights, close=collector.shutdown)


_ENDLESS = 2**62  # RayCollector stops at total_frames (its -1 is "none at all"): the trainer decides when to stop


def worker_policy(spec: ActingSpec, seed: int) -> HierarchicalPolicy:
    """A remote collector worker's acting hierarchy."""
    return acting(spec, 1, seed)[1]


def worker_env(spec: ActingSpec, num_envs: int, seed: int):
    """A remote collector worker's batched env, carrying the policy state."""
    return acting(spec, num_envs, seed)[0]
