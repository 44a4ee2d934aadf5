# Point agent in the FourRooms maze of "Search on the Replay Buffer".
name: four_rooms
# The map: rows top to bottom, '1' wall, '0' free. Any grid maze can be given here.
map:
  - "00000100000"
  - "00000100000"
  - "00000000000"
  - "00000100000"
  - "00000100000"
  - "10111100000"
  - "00000111011"
  - "00000100000"
  - "00000100000"
  - "00000000000"
  - "00000100000"
resize_factor: 1      # 5 gives the 55x55 maze
max_steps: null       # episode limit; null: H ** layers
goal_threshold: 0.5   # goal reached when every coordinate is within this
n_substeps: 10
action_noise: 0.0
