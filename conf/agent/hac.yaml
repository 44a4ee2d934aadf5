# HAC layers (Levy et al. 2019) with the changes that make FourRooms train reliably on a laptop CPU.
# agent=hac_original gives the original code's settings.
kind: hac            # trained (a checkpoint); agent=oracle: the exact analytic agent
H: 5                 # actions per layer window
algo: ddpg           # ddpg | td3 | sac (agent=td3, agent=sac: their usual companions)
critic: sigmoid      # sigmoid: Q = -H sigmoid(z); distributional: a categorical over the 0..H actions to go (needs actor_objective=q)
critic_loss: mse     # the sigmoid critic's regression: mse (the original) | bce (cross-entropy of sigmoid(z) to -y / H: no
                     # vanishing gradient where a logit saturates)
n_critics: 2         # critic ensemble size (mean of 2: FourRooms 90% at 52k-72k env steps, against 48k-88k with 1)
hidden: 64
depth: 3
fourier_freqs: []    # e.g. [1, 2, 4]: add sin/cos(pi f x) of the normalised inputs (hurt on FourRooms)
lr_actor: 3.0e-3
lr_critic: 3.0e-3
gamma: 0.98
target_tau: 0.005    # Polyak-averaged target networks; null: none (original HAC)
policy_delay: 1
batch_size: 128      # FourRooms, 16 envs x 300 updates: 90% test success at 52k-76k env steps with 128, 88k-108k with 64
buffer_size: 1_000_000
update_dtype: float32   # bfloat16: the updates' matmuls in bfloat16 (torch.autocast; weights, optimiser and acting stay
                        # float32; the Bellman target too), for CPUs with avx512_bf16 / AMX and GPUs; ant seed 0: 49 min
                        # to 1M against 69, best .84 against .92 (README, the ant's wall-time section); off until measured more
actor_reg: 0.05      # squared pre-tanh penalty on the actor (keeps it off tanh saturation)
relative_inputs: false    # also feed each layer the goal's (x, y) relative to the state's (translation-invariant skills)
relative_subgoals: true  # layer i proposes f_{S->V}(s) +- what H^i primitive steps can reach
actor_objective: logit   # q: maximise Q (original); logit: minimise the critic's pre-sigmoid logit (no flat gradient at Q=-H)
exploration:
  random_prob: 0.2   # uniform random action (a number, or a list of one per layer, layer 0 first)
  noise: 0.1         # Gaussian noise, fraction of each dimension's half-range (a number or a list per layer)
  lambda_test: 0.3   # subgoal-testing probability
  in_reach: false    # a relative subgoal layer's random subgoals and noise within its own reach, not the whole box (ours)
hindsight_goals:
  strategy: final_future   # future | final | final_future
  n_goals: 3
