"""Planners over a trained hierarchy (vanilla HAC, HAC-RRT, PRM from the replay buffer): see issue 3."""
