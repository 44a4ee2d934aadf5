# @package _global_
# HAC-RRT at the paper's granularity: collision-check threshold x layer-1 interpolation distance (12 jobs, one per core at a time).
#   python evaluate.py -m +experiment=eval_rrt_threshold_interp checkpoint=<path|run id>
#   python -m analysis.sweep outputs/evaluate_multirun/<stamp>      (table + heatmap, also on the parent run)
defaults:
  - override /planner: rrt_fine   # layer 1 interpolates (Algorithm 4), checked by layer 0
hydra:
  sweeper:
    params:
      planner.thresholds: 2.0,3.0,4.0,4.5
      planner.interp_dist: 0.5,1.0,2.0
episodes: 50
pairs: cross_room
