# HAC-RRT whose path the whole hierarchy walks (ours, for the ant): the tree grows as in planner=rrt_fine (layer 1's nodes);
# its path is shortcut to the hops the top layer deems within smooth_threshold of its own actions, and
# those waypoints (doors, corners) become the top layer's goals in turn, with re-planning when stuck:
#   python evaluate.py planner=rrt_top execute.replan=true checkpoint=<ant best.pt>
defaults:
  - rrt_fine
  - _self_
label: rrt_top
smooth: true
smooth_layer: -1        # the top layer (negative: counted from the top)
smooth_threshold: 2.0   # hops the top layer reaches in < 2 of its actions
tie_tol: 0.3
interp_dist: 1.0        # m on the ant: layer 1's subgoal at most 1 m from the node (2 m: most samples rejected)
scale_threshold: false  # layer 0's check at its full threshold (scaled, a 1 m hop was rejected half the time)
