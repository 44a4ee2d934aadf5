"""A batched TorchRL env: a point agent in a grid maze (FourRooms by default), on torch tensors
(``grid_maze.move`` runs the motion in NumPy on a CPU, with torch's bits).

Batch size = number of parallel envs. Observation = position ``(row, col)``; the goal is a
position too. Reward -1 per step, 0 (and terminated) when every coordinate is within
``goal_threshold`` of the goal; truncated after ``max_steps``. Resets can be partial (``_reset``
mask) and can be given explicit starts / goals for the next reset (``queue_reset``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from envs import keys
from envs.geodesic import GeodesicDistance
from envs.grid_maze import MAZES, is_free, move, padded_walls, parse_maze, room_labels, room_of, sample_free
from envs.spaces import Box, PointMazeSpaces, reached


class PointMazeEnv(EnvBase):
    """Point agent in a grid maze; see the module docstring."""

    def __init__(
        self,
        maze: Sequence[str] | str = "four_rooms",
        resize_factor: int = 1,
        num_envs: int = 1,
        max_steps: int = 100,
        goal_threshold: float = 0.5,
        n_substeps: int = 10,
        action_noise: float = 0.0,
        seed: int | None = None,
        device: str | torch.device = "cpu",
    ):
        if isinstance(maze, str):
            if maze not in MAZES:
                raise ValueError(f"unknown maze {maze!r}: pick one of {sorted(MAZES)} or give the map as a list of rows")
            maze = MAZES[maze]
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        if goal_threshold <= 0:
            raise ValueError(f"goal_threshold must be > 0, got {goal_threshold}")
        if n_substeps < 1:
            raise ValueError(f"n_substeps must be >= 1, got {n_substeps}")
        if action_noise < 0:
            raise ValueError(f"action_noise must be >= 0, got {action_noise}")
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.walls = parse_maze(list(maze), resize_factor).to(self.device)
        self.rooms = room_labels(list(maze), resize_factor)  # (n_rows, n_cols) room index of every cell, -1: wall or door
        self._blocked = padded_walls(self.walls)
        self.max_steps = max_steps
        self.n_substeps = n_substeps
        self.action_noise = action_noise
        n_rows, n_cols = self.walls.shape
        hi = torch.tensor([n_rows, n_cols], dtype=torch.float32, device=self.device)
        pos_box = Box(torch.zeros(2, device=self.device), hi)
        thr = torch.full((2,), float(goal_threshold), device=self.device)
        self.spaces = PointMazeSpaces(
            state=pos_box, goal=pos_box, subgoal=pos_box,
            action=Box(-torch.ones(2, device=self.device), torch.ones(2, device=self.device)),
            goal_threshold=thr, subgoal_threshold=thr,
        )
        self._geodesic: GeodesicDistance | None = None
        self.rng = torch.Generator(device=self.device)
        self._set_seed(seed)
        self._make_specs(hi)
        self._pos = torch.zeros(num_envs, 2, device=self.device)
        self._goal = torch.zeros(num_envs, 2, device=self.device)
        self._steps = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        self._queued: tuple[torch.Tensor | None, torch.Tensor | None] = (None, None)

    def _make_specs(self, hi: torch.Tensor) -> None:
        b = self.batch_size
        pos = Bounded(low=torch.zeros(*b, 2), high=hi.expand(*b, 2), shape=(*b, 2), device=self.device)
        self.observation_spec = Composite(
            {keys.OBS: pos.clone(), keys.ACHIEVED_GOAL: pos.clone(), keys.DESIRED_GOAL: pos.clone()}, shape=b
        )
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=(*b, 2), device=self.device)
        self.reward_spec = Unbounded(shape=(*b, 1), device=self.device)
        flag = Binary(n=1, shape=(*b, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            {keys.DONE: flag.clone(), keys.TERMINATED: flag.clone(), keys.TRUNCATED: flag.clone()}, shape=b
        )

    @property
    def geodesic(self) -> GeodesicDistance:
        """Exact shortest-path distance between positions (built on first use)."""
        if self._geodesic is None:
            self._geodesic = GeodesicDistance(self.walls.cpu())
        return self._geodesic

    def to_cells(self, g: torch.Tensor) -> torch.Tensor:
        """Positions in G -> (row, col) cell coordinates: the same here (drawing, Q-map grids)."""
        return g

    def from_cells(self, c: torch.Tensor) -> torch.Tensor:
        """(row, col) cell coordinates -> positions in G: the same here."""
        return c

    def is_free(self, g: torch.Tensor) -> torch.Tensor:
        """``(..., 2) -> (...)``: the position lies in a free cell (the planners' query check)."""
        return is_free(self.walls, g.to(self.walls.device))

    def room_of(self, g: torch.Tensor) -> torch.Tensor:
        """``(..., 2) -> (...)``: the room of each position (-1 in walls and doors)."""
        return room_of(self.rooms, g.cpu())

    def sample_free(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``(n, 2)`` goals uniform over free space."""
        return sample_free(self.walls, n, generator or self.rng).to(self.device)

    sample_start = sample_free  # starts are drawn as goals (a point needs no room to stand)

    def sample_pairs(self, n: int, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``n`` (start, goal) pairs, both uniform over free space: ``(n, 2), (n, 2)``."""
        g = generator or self.rng
        return self.sample_free(n, g), self.sample_free(n, g)

    def queue_reset(self, start: torch.Tensor | None = None, goal: torch.Tensor | None = None) -> None:
        """Use these ``(num_envs, 2)`` starts / goals at the next reset (then sample again).

        Goes through any TorchRL transform stack, which forwards only reset keys to ``_reset``.
        """
        for name, x in (("start", start), ("goal", goal)):
            if x is None:
                continue
            if tuple(x.shape) != (*self.batch_size, 2):
                raise ValueError(f"queue_reset {name} must have shape {(*self.batch_size, 2)}, got {tuple(x.shape)}")
            if not bool(is_free(self.walls, x.to(self.device)).all()):
                raise ValueError(f"queue_reset {name} holds a position inside a wall or outside the maze")
        self._queued = (None if start is None else start.to(self.device, torch.float32),
                        None if goal is None else goal.to(self.device, torch.float32))

    def _obs(self) -> TensorDict:
        return TensorDict(
            {keys.OBS: self._pos.clone(), keys.ACHIEVED_GOAL: self._pos.clone(), keys.DESIRED_GOAL: self._goal.clone()},
            batch_size=self.batch_size, device=self.device,
        )

    def _reset(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        mask = torch.ones(self.batch_size, dtype=torch.bool, device=self.device)
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(self.batch_size)
        start, goal = self._queued
        self._queued = (None, None)
        n = int(mask.sum())
        new_start = self.sample_free(n) if start is None else start[mask]
        new_goal = self.sample_free(n) if goal is None else goal[mask]
        self._pos[mask] = new_start
        self._goal[mask] = new_goal
        self._steps[mask] = 0
        out = self._obs()
        false = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        out.update({"done": false, "terminated": false.clone(), "truncated": false.clone()})
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(keys.ACTION).clamp(-1.0, 1.0)
        if self.action_noise > 0:
            noise = torch.randn(action.shape, generator=self.rng, device=self.device) * self.action_noise
            action = (action + noise).clamp(-1.0, 1.0)
        self._pos = move(self.walls, self._pos, action, self.n_substeps, blocked=self._blocked)
        self._steps += 1
        success = reached(self._pos, self._goal, self.spaces.goal_threshold).unsqueeze(-1)
        truncated = (self._steps >= self.max_steps).unsqueeze(-1) & ~success
        out = self._obs()
        out.update({
            keys.REWARD: success.float() - 1.0,
            "terminated": success,
            "truncated": truncated,
            "done": success | truncated,
        })
        return out

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.rng.manual_seed(int(seed))
