"""Env names a config can give (``env.name``) and how each is built from its settings.

``EnvSpec(name, settings, max_steps, device)`` says which env a run uses (``hac.factory.env_spec``
reads it from the config; worker processes get the spec). ``build_env(name, settings, num_envs,
max_steps, seed, device)`` passes the settings (the ``env`` config as a plain mapping) to the env's
constructor by name: ``map`` is the constructor's ``maze``, lists become tuples, ``name`` and
``test_pairs`` are the spec's; every default lives in the constructor. ``KIND[name]`` says which
family of settings an env reads.
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from envs.names import PAIRS

__all__ = ["ENVS", "KIND", "PAIRS", "EnvSpec", "build_env"]

KIND = {"four_rooms": "point", "point_maze": "point", "ant": "ant", "ant_reacher": "ant"}
ENVS = tuple(KIND)
_NOT_SETTINGS = ("name", "test_pairs")  # chosen by the recipe, not given to the env


def _env_class(name: str):
    if KIND[name] == "point":
        from envs.point_maze import PointMazeEnv

        return PointMazeEnv
    from envs.ant_maze import AntMazeEnv

    return AntMazeEnv


def build_env(name: str, settings: Mapping[str, Any], num_envs: int, max_steps: int, seed: int, device):
    """The batched env ``name`` with ``settings``; an unknown setting is an error that names it."""
    if name not in KIND:
        raise ValueError(f"unknown env.name {name!r}: pick one of {sorted(KIND)}")
    cls = _env_class(name)
    accepted = set(inspect.signature(cls.__init__).parameters) - {"self"}
    kwargs = {}
    for key, value in settings.items():
        if key in _NOT_SETTINGS:
            continue
        arg = "maze" if key == "map" else key
        if arg not in accepted:
            raise ValueError(f"env.{key} is not a setting of {cls.__name__}: drop it (its settings: {sorted(accepted)})")
        kwargs[arg] = tuple(value) if isinstance(value, list | tuple) else value
    kwargs.update(num_envs=num_envs, max_steps=max_steps, seed=seed, device=device)
    return cls(**kwargs)


@dataclass(frozen=True)
class EnvSpec:
    """A run's env: its ``name`` (``KIND``), its ``settings`` (constructor arguments by name, plus
    ``test_pairs``: the test envs' draw, None for the training one's), the episode limit and the device."""

    name: str
    settings: Mapping[str, Any]
    max_steps: int
    device: str = "cpu"

    def build(self, num_envs: int, seed: int, test: bool = False):
        """The batched env; ``test``: the one test pairs are drawn from: ``test_pairs`` when set, else
        the pairs a switch (``switch_pairs_at``) leads to, else ``pairs``; a test env never switches."""
        settings = dict(self.settings)
        if test:
            if settings.pop("switch_pairs_at", None) is not None:
                settings["pairs"] = settings.get("switch_pairs_to", "rooms")
            settings.pop("switch_pairs_to", None)
            if settings.get("test_pairs") is not None:
                settings["pairs"] = settings["test_pairs"]
        return build_env(self.name, settings, num_envs, self.max_steps, seed, self.device)

    def for_worker(self, start_step: int, workers: int) -> EnvSpec:
        """The spec of one of ``workers`` collector workers that share a run's envs from its env step
        ``start_step`` on: each counts only its own env steps, so a pairs switch (``switch_pairs_at``,
        the run's env steps) comes at its share of those still to go."""
        at = self.settings.get("switch_pairs_at")
        if at is None:
            return self
        left = max(0, int(at) - int(start_step))
        return dataclasses.replace(self, settings={**self.settings, "switch_pairs_at": -(-left // int(workers))})

    def with_max_steps(self, max_steps: int) -> EnvSpec:
        return dataclasses.replace(self, max_steps=int(max_steps))
