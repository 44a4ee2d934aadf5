# HAC-RRT at the paper's granularity: layer 1's (interpolated) subgoals join the tree, checked by layer 0,
# which walks the waypoints (H actions each). Many more nodes than planner=rrt (8-12 on a 55x55 path, each a
# round of waiting on the networks): on the oracle a 4-29 ms median solve where planner=rrt takes 2-4 ms,
# and on the trained ant .59 / .62 success against .91 / .97 (the README's tables). The configs built on
# the paper's tree (rrt_top, rrt_l1, rrt_paper, rrt_connect) start from this one:
#   python evaluate.py planner=rrt_fine checkpoint=<best.pt>
defaults:
  - rrt
  - _self_
label: rrt_fine
node_layer: 1           # layer 1's subgoals are the nodes
ask_ahead: true         # a joining node's next layer-1 score asked in its check's round: one round a node instead of two
