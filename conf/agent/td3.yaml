# HAC layers trained with TD3: twin critics (min), target networks, target smoothing, delayed actor.
defaults:
  - hac
  - _self_
algo: td3
n_critics: 2
target_tau: 0.005
policy_delay: 2
