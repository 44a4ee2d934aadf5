# HAC-RRT-Connect (ours): planner=rrt_fine's tree from the start plus a tree grown from the goal with the same
# learned reachability checks (the goal tree keeps a point only if the layer below reaches the goal-tree
# node from it); the trees join when a node of one reaches a node of the other:
#   python evaluate.py planner=rrt_connect checkpoint=<best.pt>
defaults:
  - rrt_fine
  - _self_
name: rrt_connect
label: rrt_connect
threshold_margin: 0.9   # its checks at H - 0.9 (rrt_fine's at H - 0.5): grown in lockstep its plans are shorter (1.30x the
                        # geodesic against rrt_fine's 1.40x) and at H - 0.5 got stuck more often. Trained FourRooms agent (H=5),
                        # 200 cross-room pairs, pair seeds 2024 / 7:
                        # 0.96 / 0.98 success (7 / 3 stuck) against 0.93 / 0.93 (14 / 14) at H - 0.5, and 0.97 / 0.98 at
                        # H - 1, where the oracle's full-reach subgoals (-Q_0 = H - 1 exactly) fail: 40 rounds a spiral solve
