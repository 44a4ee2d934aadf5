# The 55x55 FourRooms (resize factor 5).
defaults:
  - four_rooms
  - _self_
resize_factor: 5
