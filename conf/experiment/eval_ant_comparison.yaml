# @package _global_
# The paper's ant table (section VI-C) with our settings beside it: vanilla HAC, HAC-RRT with the seed's
# settings (layer 0 walks the path, 50 actions a waypoint), HAC-RRT as shipped (the top layer's nodes, walked by
# layers 0-1), HAC-RRT walked by the whole hierarchy,
# and the PRM from layer 1's / the top layer's buffer, on the same 100 cross-room pairs.
#   python evaluate.py -m +experiment=eval_ant_comparison checkpoint=<ant best.pt>
hydra:
  sweeper:
    params:
      planner: vanilla,rrt_paper,rrt,rrt_top,prm,prm_top
execute:
  replan: true   # re-plan when stuck or a waypoint is missed (bench/ant_planners.py has rrt_paper without, as the seed ran it)
budget:
  max_time: 0.1
episodes: 100
pairs: cross_room
pair_seed: 777
