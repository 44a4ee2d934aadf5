"""Env names a config can give (``env.name``) and how each is built from its ``env`` config group.

A builder takes the env config (a mapping), the number of parallel envs, the episode limit, a
seed and a device; ``KIND[name]`` says which family of config values it reads.
"""

from __future__ import annotations

from envs.names import PAIRS

__all__ = ["ENVS", "KIND", "PAIRS"]


def make_point_maze(e, num_envs, max_steps, seed, device):
    from envs.point_maze import PointMazeEnv

    return PointMazeEnv(maze=list(e["map"]), resize_factor=e["resize_factor"], num_envs=num_envs, max_steps=max_steps,
                        goal_threshold=e["goal_threshold"], n_substeps=e["n_substeps"], action_noise=e["action_noise"],
                        seed=seed, device=device)


def make_ant_maze(e, num_envs, max_steps, seed, device):
    from envs.ant_maze import CELL, AntMazeEnv

    return AntMazeEnv(maze=list(e["map"]), num_envs=num_envs, max_steps=max_steps, goal_threshold=e["goal_threshold"],
                      subgoal_threshold=tuple(e["subgoal_threshold"]), frame_skip=e["frame_skip"],
                      timestep=e["timestep"], pairs=e["pairs"],
                      start_margin=e["start_margin"], goal_margin=e["goal_margin"], max_speed=e["max_speed"],
                      subgoal_height=tuple(e.get("subgoal_height", (0.0, 1.0))), subgoal_speed=e.get("subgoal_speed", 3.0),
                      gear=e["gear"], fail_up=e.get("fail_up", 0.0), fail_height=e.get("fail_height"),
                      cell=e.get("cell", CELL),
                      seed=seed, device=device)


ENVS = {"four_rooms": make_point_maze, "point_maze": make_point_maze, "ant": make_ant_maze, "ant_reacher": make_ant_maze}
KIND = {"four_rooms": "point", "point_maze": "point", "ant": "ant", "ant_reacher": "ant"}
