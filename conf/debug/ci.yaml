# @package _global_
# Tiny budgets for tests and CI: python train.py debug=ci
train:
  total_steps: 4_000
  num_envs: 8
  learning_starts: 500
  updates_per_batch: 5
  eval_every: 2_000
  eval_episodes: 10
  checkpoint_every: 2_000
  progress: false
  collector: sync     # tiny runs: no worker processes to start
  evaluator: inline
logger:
  backend: none
