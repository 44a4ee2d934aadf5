# The PRM walked by layers 0-1 (ours, for the ant): roadmap nodes from layer 1's buffer, edges under 2 of
# its actions (the best of 2, 3, 4 in a sweep on other pairs); with re-planning and the hand-over to the
# whole hierarchy when stuck it beat vanilla by 5 and 16 points on two ant checkpoints, and with 3
# hand-backs by 5 and 17 with 1 stuck episode each (README):
#   python evaluate.py planner=prm_l1 execute.replan=true execute.fallback=true execute.handbacks=3 checkpoint=<ant best.pt>
defaults:
  - prm
  - _self_
label: prm_l1
layer: 1
max_dist: 2.0
sparsify: null          # every drawn state a node: how its ant figures were measured
prune_by_reach: false   # every pair scored: how its ant figures were measured
