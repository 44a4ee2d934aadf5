"""Env names a config can give (``env.name``) and how each is built."""

from __future__ import annotations

from envs.four_rooms import PointMazeEnv


def make_point_maze(map, resize_factor, num_envs, max_steps, goal_threshold, n_substeps, action_noise, seed, device):
    return PointMazeEnv(maze=list(map), resize_factor=resize_factor, num_envs=num_envs, max_steps=max_steps,
                        goal_threshold=goal_threshold, n_substeps=n_substeps, action_noise=action_noise,
                        seed=seed, device=device)


ENVS = {"four_rooms": make_point_maze, "point_maze": make_point_maze}
