# python evaluate.py checkpoint=<path|run id> planner=rrt episodes=50
# python evaluate.py -m planner=vanilla,rrt,prm checkpoint=...      (same pairs for every planner)
# python evaluate.py agent=oracle planner=prm                       (no training needed)
defaults:
  - _self_
  - agent: hac
  - env: four_rooms
  - optional tuning: ${env}   # as in train.yaml (a checkpoint brings its own run's values)
  - planner: rrt
  - logger: mlflow
  - viz: none
  - optional debug: null
  - override hydra/launcher: joblib   # multirun: one job per core at a time (hydra.launcher.n_jobs=N to change)

checkpoint: null      # a checkpoint file or an MLflow run id (its env, agent and layers are used); null: agent=oracle
layers: 3             # only for agent=oracle (a checkpoint brings its own)
seed: 0               # planner randomness
device: cpu
num_threads: 1
episodes: 50
pairs: cross_room     # cross_room: start and goal in different rooms; uniform: anywhere in free space
pair_seed: 2024       # the (start, goal) list: the same seed gives every planner the same pairs
budget:
  max_time: 2.0       # seconds per solve
  max_iterations: null
execute:
  max_steps: null     # episode limit; null: the env's own (a checkpoint's run: its env.max_steps, 700 on the ant; the point maze: H ** layers)
  waypoint_steps: null  # primitive steps per waypoint; null: H ** (layer + 1)
  replan: null        # re-plan from the current state when a waypoint is missed or the agent is stuck; null: the
                      # planner config's own default (its `replan` key: true for planner=rrt and the configs built on it,
                      # rrt_fine, rrt_top, rrt_l1, rrt_connect; false for rrt_paper, vanilla and the PRMs)
  max_replans: 3
  stuck_window: null  # stuck: this many actions within stuck_radius of one point (null: H ** 2)
  reset_on_waypoint: true   # each new waypoint restarts the executing layers; false: the layers below finish their subgoals
  fallback: false     # stuck with no re-plan left: the whole hierarchy takes the episode over toward its goal (vanilla HAC)
  handbacks: 0        # fallback: a handed-over episode stuck again is re-planned from where it stands, up to this many times
  stuck_radius: null  # in G's units (cells; metres for the ant); null: twice the goal threshold
buckets: [0, 5, 10, 20, 40, 80]   # geodesic start-goal distance bucket edges, for success by distance
label: null           # the name tables and MLflow runs show (null: the planner config's label, else its name)
progress: true        # progress bar over the plans
out: null             # JSON path; null: <run dir>/evaluation.json

hydra:
  callbacks:
    sweep:     # after -m: an MLflow parent run over the jobs' runs, with the sweep table and heatmap
      _target_: analysis.sweep_tracking.SweepCallback
    compare:   # after -m: comparison.md + success_by_distance.png in the sweep dir (and MLflow)
      _target_: analysis.compare.CompareCallback
  job:
    chdir: false
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}_${planner.name}
  sweep:
    dir: outputs/evaluate_multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${planner.name}
