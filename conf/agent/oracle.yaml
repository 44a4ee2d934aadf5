# The exact oracle agent for the point maze (hac/oracle.py): Q and policies from the geodesic
# distance, no training. python evaluate.py agent=oracle planner=rrt
kind: oracle            # the evaluation builds it from this config (analysis.evaluate_run.AGENT_KINDS)
H: 5
corner_margin: 0.15     # paths keep this far from wall corners
reach_fraction: 0.8     # a subgoal of layer i lies this fraction of H^i steps along the path
buffer_states: 2000     # states (uniform over free space) in each layer's buffer, for prm
