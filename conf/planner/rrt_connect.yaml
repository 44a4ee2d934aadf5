# HAC-RRT-Connect (ours): planner=rrt's tree from the start plus a tree grown from the goal with the same
# learned reachability checks (the goal tree keeps a point only if the layer below reaches the goal-tree
# node from it); the trees join when a node of one reaches a node of the other:
#   python evaluate.py planner=rrt_connect checkpoint=<best.pt>
defaults:
  - rrt
  - _self_
name: rrt_connect
label: rrt_connect
