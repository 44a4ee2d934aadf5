# HAC-RRT at the top layer's granularity (ours): the top layer's subgoals join the tree, checked by layer 1,
# and layers 0-1 walk the waypoints (up to H^2 actions each). Far fewer nodes than planner=rrt: on the
# oracle 1-2 iterations and 3-4 ms a solve on every test maze and the 55x55 FourRooms (planner=rrt: 6-66 ms);
# on the trained FourRooms agent 0.98 success at 1.1 ms (planner=rrt: 1.00 at 3.6 ms) with longer walks:
#   python evaluate.py planner=rrt_coarse checkpoint=<best.pt>
defaults:
  - rrt
  - _self_
label: rrt_coarse
node_layer: -1          # the top layer
ask_ahead: false        # its nodes are the top layer's: the would-be node's score asked ahead saved no round on the oracle's
                        # mazes (2.5-2.9 rounds a solve either way) and cost 0.2-0.4 passes more
