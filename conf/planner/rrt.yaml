# HAC-RRT (paper Algorithms 1-4) with the best settings we measured (the paper's own: planner=rrt_paper; the
# README's table says what each of ours changes). The tree's nodes are the top layer's subgoals, checked by
# the layer below it, and the layers below the top walk the waypoints (node_layer: -1): on the oracle every
# test maze and the 55x55 FourRooms solves in a few ms, and on the trained ant it succeeds .91 / .97 where
# layer 1's nodes (the paper's granularity, planner=rrt_fine) gave .59 / .62 (README, "Which layer's nodes").
# Every value can be swept:
#   python evaluate.py -m planner=rrt planner.goal_bias=0.5,0.8
name: rrt
replan: true            # the executor's default with this planner (execute.replan, when null): re-plan from where the agent stands
goal_bias: 0.5          # top layer: probability of pursuing the query goal (else a uniform random goal in G)
random_goal_prob: 0.1   # layers below the top: probability of a uniform random goal instead of the given subgoal
thresholds: null        # collision check -Q_i < threshold_i for layers 0..k-2 (a number or a list); null: H - threshold_margin
threshold_margin: 0.5
interp_dist: null       # the node layer's subgoal is moved to at most this far (in G's units: cells, metres on the ant) from
                        # the tree node; null: no cap (the straight line to a part of the way cuts wall corners: with
                        # 2.0 layer 1's plans on a spiral maze were approximate 2 times in 3)
interp_frac: null       # ... and to at most this part of the way (the seed's code: 0.333); null: no cap
scale_threshold: true   # the threshold of the layer below the node layer scaled by the interpolated fraction (ours; the seed's
                        # code: false)
interp_retries: 0       # ours: on rejection retry at half the distance, this many times (0: the paper)
n_steps: 10             # N: expansion steps per layer and call
node_layer: -1          # the layer whose (interpolated) subgoals join the tree, checked by the layer below, which then walks
                        # the waypoints with the layers under it (-1: the top: few nodes, each hop up to H^(k-1) steps;
                        # 1: the paper, planner=rrt_fine)
max_nodes: 20_000
smooth: false           # shortcut the found path with smooth_layer's reachability check (paper section VII)
smooth_layer: null      # the layer whose check shortcuts, and that then executes the waypoints (0 .. the top; -1: the top;
                        # null: the layer below node_layer, whose check the tree's edges passed)
execute_layer: null     # the layer that executes the waypoints (with the layers below); null: smooth_layer if smooth, else
                        # the layer below node_layer (never lower: its hops are what that layer's check passed)
waypoint_steps: null    # primitive steps per waypoint unless execute.waypoint_steps is set; null: H ** (layer + 1)
smooth_threshold: null  # the shortcut's check -Q < this; null: smooth_layer's threshold (H - 0.5 for the top layer)
rewire: false           # RRT*-style best parent and rewiring, by layer 0's distance (needs node_layer 1: planner=rrt_fine)
ensemble_reduce: min    # critic ensemble: min (pessimistic) or mean; q0.9 (agent.critic=distributional): the 0.9-quantile of the actions to go
tie_tol: 0.3            # null: Algorithm 3's plain loop (the oldest of the nearest); nearest node: distances within this of the best are told apart by the layers below (0.3 helps trained agents a lot; 1e-4: the newest of exact ties)
connect: true           # ours (the seed's code adds a target the layer below deems close): the node layer's goal joins the
                        # tree directly when the check of the layer below passes for it from the nearest node
block: true             # ours: a node whose attempt toward a goal added nothing is not picked for that goal again (a
                        # deterministic policy repeats the rejected proposal), and the node layer stops once its goal is in the tree
support_radius: null    # ours: a tree node must lie within this (G's units) of where layer support_layer's replay buffer
                        # has been (the agent's own experience, no map); null: no such test
support_layer: 0
support_points: 20_000  # buffer states kept for the test (evenly strided)
snap_to_support: false  # ours: each waypoint but the goal moved onto the nearest of those buffer states (needs support_radius)
ask_ahead: false        # ours (on in planner=rrt_fine): the round that checks a would-be node also asks its node-layer score
                        # toward the node layer's goal (the next step's nearest node and proposal), and the top's check asks
                        # layer 0 toward its subgoal too and from its subgoal to the query goal: fewer rounds of waiting on
                        # the networks, the oracle's plans unchanged. With the top layer's nodes it saved no round on the
                        # oracle's mazes (2.5-2.9 rounds a solve either way) and cost 0.2-0.4 passes more
lazy: false            # ours: a node joins the tree unchecked; the edges of a found path are checked in one pass, and a
                        # failing edge kills its node and all below it before the search goes on (OMPL's LazyRRT)
