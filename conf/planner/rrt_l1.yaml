# HAC-RRT walked by layers 0-1 (ours, for the ant): rrt_top's tree with its nodes kept within 0.25 m of
# where layer 0's buffer has been (no waypoint pressed against a wall), shortcut to hops layer 1 deems
# within 2 of its actions (the best of a sweep on other pairs). With the search fixes of planner=rrt
# (connect, block), the hand-over at the first stuck, 3 hand-backs and an iteration budget it beat
# vanilla by 5 and 9 points on two ant checkpoints (0.97 / 0.87 against 0.92 / 0.78; README):
#   python evaluate.py planner=rrt_l1 execute.replan=true execute.max_replans=0 execute.fallback=true execute.handbacks=3 budget.max_time=null budget.max_iterations=150 checkpoint=<ant best.pt>
defaults:
  - rrt_top
  - _self_
label: rrt_l1
smooth_layer: 1
smooth_threshold: 2.0
support_radius: 0.25
