# @package _global_
# HAC's ant four rooms (paper VI-B): MuJoCo ants (gymnasium-robotics' AntMaze model) in a four-rooms
# maze, python train.py env=ant layers=3. The agent and training values it needs: conf/tuning/ant.yaml.
env:
  name: ant
  # rows top to bottom, '1' wall, '0' free; cell m a side: 3 gives HAC's four rooms (6 m rooms, 3 m doors,
  # 15 m inside the walls; HAC's is 16.5 m). AntMaze's 4 m (20 m inside) left the ants at 0% through 700k steps.
  cell: 3.0
  map:
    - "1111111"
    - "1001001"
    - "1000001"
    - "1101011"
    - "1000001"
    - "1001001"
    - "1111111"
  max_steps: 700            # actions per episode (210 s), as HAC's ant four rooms: at 500 a trained ant
                            # (~0.2 m/s) timed out on the longer room pairs (geodesic median 14 m, p90 19 m)
  frame_skip: 15            # MuJoCo steps per action: 15 x 0.02 s = 0.3 s, as HAC's ant (0.1 s gave layer 0 windows too short to move)
  timestep: 0.02            # s per MuJoCo step (RK4), as HAC's ant; Gymnasium's 0.01 s is twice the simulation cost
  gear: 16                  # motor gear, HAC's ant's: Gymnasium's 150 flips every ant within 15 s of random actions,
                            # and trained gaits at 30 still flipped (all failures); at 16 none did
  fail_up: 0.0               # the episode fails once the torso's up axis' vertical component drops below this (0: flipped)
  fail_height: null         # ... or the torso rises above this (m; null: never), as Gymnasium's healthy_z_range
  goal_threshold: 0.5       # m, on x and y
  subgoal_threshold: [0.4, 0.4, 0.2, 0.8, 0.8]   # x, y, z (m), vx, vy (m/s), as HAC's ant
  pairs: rooms              # rooms: goal in a random room, start in another; uniform: anywhere; mixed: half each
  switch_pairs_at: null     # env steps (the run's) from which resets draw switch_pairs_to pairs instead: a curriculum,
  switch_pairs_to: rooms    # e.g. env.pairs=uniform env.switch_pairs_at=400000 (the test pairs then: rooms)
  test_pairs: null          # the test pairs' draw (rooms | uniform | mixed); null: as switch_pairs_to with a switch, else as pairs
  start_margin: 1.0         # m a start keeps from its cell's edges
  goal_margin: 0.5
  max_speed: 1.0            # m/s a torso can reach: bounds how far a relative subgoal may lie
  subgoal_height: [0.0, 1.0]   # m, the subgoals' torso height range (HAC's)
  subgoal_speed: 3.0        # m/s, the subgoals' velocity bound (HAC's)
