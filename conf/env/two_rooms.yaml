# A small 6x6 maze of two rooms joined by a door: quick learning checks.
defaults:
  - four_rooms
  - _self_
name: point_maze
map:
  - "000100"
  - "000100"
  - "000000"
  - "000100"
  - "000100"
  - "000100"
