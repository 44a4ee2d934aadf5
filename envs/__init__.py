"""Environments and their space mappings. Importing this registers the Gymnasium forms."""

import gymnasium as gym

if "hac_rrt/FourRooms-v0" not in gym.registry:
    gym.register("hac_rrt/FourRooms-v0", entry_point="envs.gym_point_maze:PointMazeGymEnv", kwargs={"max_steps": 125})
    gym.register("hac_rrt/FourRooms55-v0", entry_point="envs.gym_point_maze:PointMazeGymEnv",
                 kwargs={"resize_factor": 5, "max_steps": 1000})
