# @package _global_
# The ant reacher's agent and training values: the ant's (conf/tuning/ant.yaml), with a shorter budget.
defaults:
  - ant
  - _self_
train:
  total_steps: 1_500_000
  num_envs: 16              # the reacher's figures were measured with 16 envs and 600 updates a batch (four rooms' 4 and 150 are untried here)
  updates_per_batch: 600
agent:                      # the values the reacher's figures were measured with (the four rooms' batch 1024 and
  batch_size: 256           # random_prob 0.1 are untried here)
  n_critics: 2              # the 2-critic ensemble: 90% test success by 504k / 448k env steps on seeds 0 / 1, against
                            # .36 / .80 at 504k with one (bench/results/algo_table_ant_reacher.json)
  exploration:
    random_prob: 0.2
