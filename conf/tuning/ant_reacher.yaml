# @package _global_
# The ant reacher's agent and training values: the ant's (conf/tuning/ant.yaml), with a shorter budget.
defaults:
  - ant
  - _self_
train:
  total_steps: 1_500_000
