# The PRM walked by layers 0-1 (ours, for the ant): roadmap nodes from layer 1's buffer, edges under 3 of
# its actions; with re-planning and the hand-over to the whole hierarchy when stuck it beat vanilla on both
# ant checkpoints (README, the paper's experiment on the ant):
#   python evaluate.py planner=prm_l1 execute.replan=true execute.fallback=true checkpoint=<ant best.pt>
defaults:
  - prm
  - _self_
label: prm_l1
layer: 1
max_dist: 3.0
