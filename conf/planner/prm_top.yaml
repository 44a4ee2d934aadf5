# The roadmap from the top layer's replay buffer (ours, for the ant): nodes are where the top layer's
# windows started, edges and closed-loop waypoints by the top layer's own distance, so the whole
# hierarchy walks the roadmap (waypoints at doors instead of one far goal).
defaults:
  - prm
  - _self_
label: prm_top
layer: -1               # the top layer (negative: counted from the top)
max_dist: 2.5           # in the top layer's actions to go
sparsify: null          # every drawn state a node: how its ant figures were measured
prune_by_reach: false   # every pair scored: how its ant figures were measured
