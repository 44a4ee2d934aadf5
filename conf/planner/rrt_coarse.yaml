# HAC-RRT at the top layer's granularity (ours): the top layer's subgoals join the tree, checked by layer 1,
# and layers 0-1 walk the waypoints (up to H^2 actions each). Far fewer nodes than planner=rrt: on the
# oracle a 1.9-3.0 ms median solve on every test maze and the 55x55 FourRooms (planner=rrt: 3.6-23 ms; the
# README's idle table of 2026-12-21); on the trained FourRooms agent 0.96 success at 0.8 ms (planner=rrt: 0.96
# at 4.0 ms; 200 cross-room pairs) with longer walks (1.45x the geodesic against 1.40x):
#   python evaluate.py planner=rrt_coarse checkpoint=<best.pt>
defaults:
  - rrt
  - _self_
label: rrt_coarse
node_layer: -1          # the top layer
ask_ahead: false        # its nodes are the top layer's: the would-be node's score asked ahead saved no round on the oracle's
                        # mazes (2.5-2.9 rounds a solve either way) and cost 0.2-0.4 passes more
