# HAC layers trained with SAC: a tanh-squashed Gaussian actor (its mean acts at test time), twin
# critics (min), an entropy bonus with a learned temperature, inside HAC's bounded-Q form.
defaults:
  - hac
  - _self_
algo: sac
n_critics: 2
target_tau: 0.005
policy_delay: 1
actor_objective: q     # SAC's own objective: min Q + alpha * log pi (logit also works: max z)
alpha_init: 0.1        # the temperature's start
lr_alpha: null         # null: lr_actor
target_entropy: null   # null: -dim(action), per layer
exploration:
  random_prob: 0.1     # still HAC's uniform random actions; otherwise each layer samples its own Gaussian
