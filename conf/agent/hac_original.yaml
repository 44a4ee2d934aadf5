# The original HAC code's settings (Levy et al. 2019): DDPG, no target networks, lr 1e-3,
# batch 1024, the actor maximises Q directly, absolute subgoals. Use with train.updates_per_batch.
defaults:
  - hac
  - _self_
lr_actor: 1.0e-3
lr_critic: 1.0e-3
target_tau: null
batch_size: 1024
actor_reg: 0.0
relative_subgoals: false
actor_objective: q
