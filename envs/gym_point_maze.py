"""The point maze as a Gymnasium goal env (``gym.make("hac_rrt/FourRooms-v0")``), one env per instance.

Same dynamics as the batched TorchRL env (``envs.grid_maze.move``); observations are the usual
goal dict of float32 arrays.
"""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from envs import keys
from envs.grid_maze import MAZES, move, parse_maze, sample_free


class PointMazeGymEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, maze: Sequence[str] | str = "four_rooms", resize_factor: int = 1, max_steps: int = 100,
                 goal_threshold: float = 0.5, n_substeps: int = 10):
        if isinstance(maze, str):
            if maze not in MAZES:
                raise ValueError(f"unknown maze {maze!r}: pick one of {sorted(MAZES)} or give the rows")
            maze = MAZES[maze]
        self.walls = parse_maze(list(maze), resize_factor)
        self.max_steps, self.goal_threshold, self.n_substeps = max_steps, goal_threshold, n_substeps
        hi = np.array(self.walls.shape, dtype=np.float32)
        box = spaces.Box(np.zeros(2, np.float32), hi, dtype=np.float32)
        self.observation_space = spaces.Dict({keys.OBS: box, keys.ACHIEVED_GOAL: box, keys.DESIRED_GOAL: box})
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._gen = torch.Generator()
        self._pos = self._goal = None
        self._t = 0

    def _obs(self):
        p = self._pos[0].numpy().astype(np.float32)
        return {keys.OBS: p.copy(), keys.ACHIEVED_GOAL: p.copy(), keys.DESIRED_GOAL: self._goal[0].numpy().astype(np.float32)}

    def compute_reward(self, achieved_goal, desired_goal, info=None):
        ok = (np.abs(np.asarray(achieved_goal) - np.asarray(desired_goal)) < self.goal_threshold).all(-1)
        return ok.astype(np.float32) - 1.0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._gen.manual_seed(int(self.np_random.integers(2**62)))
        self._pos, self._goal = sample_free(self.walls, 1, self._gen), sample_free(self.walls, 1, self._gen)
        self._t = 0
        return self._obs(), {}

    def step(self, action):
        a = torch.as_tensor(np.clip(action, -1.0, 1.0), dtype=torch.float32).reshape(1, 2)
        self._pos = move(self.walls, self._pos, a, self.n_substeps)
        self._t += 1
        obs = self._obs()
        reward = float(self.compute_reward(obs[keys.ACHIEVED_GOAL], obs[keys.DESIRED_GOAL]))
        terminated = reward == 0.0
        truncated = self._t >= self.max_steps and not terminated
        return obs, reward, terminated, truncated, {"is_success": terminated}

