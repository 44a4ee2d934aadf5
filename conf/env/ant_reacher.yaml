# @package _global_
# HAC's ant reacher: the same ant in an open 16 m x 16 m arena, starts and goals anywhere.
# python train.py env=ant_reacher layers=3 (the stepping stone to env=ant).
defaults:
  - ant
  - _self_
env:
  name: ant_reacher
  map:
    - "111111"
    - "100001"
    - "100001"
    - "100001"
    - "100001"
    - "111111"
  pairs: uniform
  cell: 4.0                 # a 16 m x 16 m arena (HAC's reacher: about 19 m)
  max_steps: 500            # HAC's ant reacher (H 8 for 3 layers, 23 for 2)
