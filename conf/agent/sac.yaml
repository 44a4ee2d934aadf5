# HAC layers trained with SAC: a tanh-squashed Gaussian actor (its mean acts at test time), twin
# critics (min), an entropy bonus with a learned temperature, inside HAC's bounded-Q form.
defaults:
  - hac
  - _self_
algo: sac
n_critics: 2
target_tau: 0.005
policy_delay: 1
actor_objective: q     # SAC weighs its entropy against Q (logit is refused: it is in other units)
alpha_init: 0.1        # the temperature's start
lr_alpha: null         # null: lr_actor
target_entropy: null   # null: -2 dim(action), per layer (FourRooms: 90% at 72k-100k env steps on 5 seeds; SAC's usual -dim: 0.68-0.88 by 150k)
exploration:
  random_prob: 0.1     # still HAC's uniform random actions; otherwise each layer samples its own Gaussian
