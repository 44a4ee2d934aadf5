# @package _global_
# The 55x55 FourRooms (resize 5): python train.py +experiment=four_rooms_55
defaults:
  - override /env: four_rooms_55

agent:
  H: 7                      # 3 layers: up to 343 steps, enough to cross the maze
  batch_size: 64            # what this maze was trained with (the point maze default is now 128)
train:
  num_envs: 8
  updates_per_batch: 1000   # batches are 8 x 343 steps
  eval_every: 40_000
  checkpoint_every: 100_000
  total_steps: 5_000_000
