# @package _global_
# The paper's comparison (section VI-C): vanilla HAC vs HAC-RRT vs PRM on the same 50 cross-room pairs, each as
# shipped (planner=rrt: the top layer's nodes; the paper's own HAC-RRT is planner=rrt_paper).
#   python evaluate.py -m +experiment=eval_paper_comparison checkpoint=<path|run id>
hydra:
  sweeper:
    params:
      planner: vanilla,rrt,prm
episodes: 50
pairs: cross_room
