# @package _global_
# The agent and training values the ant needs (chosen with env=ant: tuning follows the env's name).
agent:
  relative_inputs: true     # every layer also sees the goal's (x, y) relative to the ant's: reacher at 92% by 520k
                            # env steps (the best run without it: 78% at 624k)
  H: ${hac_horizon:${env.max_steps},${layers}}   # the smallest H with H ** layers >= max_steps: 700, 27, 9 for 1-3 layers
  lr_actor: 1.0e-3          # the original HAC's; locomotion is less forgiving than the point maze
  lr_critic: 1.0e-3
  batch_size: 1024          # with random_prob 0.1 (below), four rooms at 1M env steps: .50 / .62 (seeds 0 / 1; best .68 / .62)
                            # against .48 / .32 with batch 256 and 0.2 (bench/results/train_ant_b1024_r01_s*.json)
  exploration:
    random_prob: 0.1        # uniform random actions (the point maze's 0.2; 0.3 with noise 0.2 collapsed, 0.05 stalled near .3)
  n_critics: 2              # the 2-critic ensemble with 300 updates a batch (below): four rooms best .92 / .94 / .72 by 1M on
                            # seeds 0 / 1 / 2 against .60 / .68 / .72 with one critic and 150 (bench/results/train_ant_ens_u300_s*.json);
                            # the ant checkpoints before 2026-12-21 were trained with 1 (each checkpoint keeps its own)
train:
  total_steps: 4_000_000    # four rooms first reached 80% test success at ~3.0M env steps (63 min on 2 cores)
  num_envs: 4               # with 150 updates a batch (below): the same updates per env step as 16 envs and 600, with weights
                            # 4x fresher (2,800 env steps a batch); four rooms first at 50% at 0.60M / 0.50M env steps (seeds 0 / 1)
                            # against 0.9M / 0.71M, the same peaks (.60 / .68 against .68 / .62), 509-583 env steps/s against 624
                            # (bench/results/train_ant_b1024_r01_envs4_u150_s*.json)
  collector: async          # MuJoCo stepping in a worker process while this one updates
  collector_workers: 1      # 2 gave the same env steps/s here (457 vs 451): the updates are what limits it
  evaluator: async          # 50 test episodes of 500 actions: in another process, off the trainer's path
  learning_starts: 8_000
  updates_per_batch: 300     # with 2 critics (above): 80% test success at 0.71M / 0.60M env steps, 90% at 0.91M / 0.71M on seeds
                            # 0 / 1 (seed 2: best .72); twice the updates of the 150 the num_envs comment was measured with, so
                            # about half the env steps/s (243 against 394-583): the trainer bounds the wall time
                            # 450 rescues seed 2 (80% at 0.81M, 90% at 1.21M) but costs seeds 0 / 1 (no 90% by 1.5M; seed 1 no 80%
                            # by 1M), at 105 env steps/s (bench/results/algo_table_ant_four_rooms_updates.json): 300 stays
  eval_every: 100_000
  eval_episodes: 50
  checkpoint_every: 50_000
