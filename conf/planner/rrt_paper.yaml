# HAC-RRT with the seed's own settings (its public code, see ../shared/NOTES.md), the ones behind the
# paper's ant table (HAC-RRT 50% against vanilla 90%). Run it as the paper did:
#   python evaluate.py planner=rrt_paper checkpoint=<ant best.pt>
# (only layer 0 walks the path, at most 50 actions a waypoint, no re-planning).
defaults:
  - rrt_fine
  - _self_
goal_bias: 0.85         # the seed's goal bias
thresholds: [6.3, 8.5]  # layer 0: "not reachable when Q_0 < -7" with H=10, scaled to our ant's H=9; layer 1: H - 0.5
interp_dist: null       # no distance cap ...
interp_frac: 0.333      # ... layer 1 steps a third of the way to its policy's proposal (delta / 3)
scale_threshold: false  # the check uses the plain threshold
tie_tol: null           # Algorithm 3's plain loop: the first node with the least -Q
connect: false          # (ours, off: Algorithms 2-4 as written)
block: false
replan: false           # no re-planning (execute.replan null follows this)
smooth: false
waypoint_steps: 50      # layer 0 gets at most 50 actions a waypoint
label: rrt_paper
