# python train.py [env=four_rooms] [layers=3] [seed=0] [train.total_steps=...]
defaults:
  - _self_
  - agent: hac
  - env: four_rooms
  - optional tuning: ${env}   # the env's own agent and training values, if any (conf/tuning/ant.yaml: the ant's H, lr, budget)
  - logger: mlflow
  - viz: none
  - optional debug: null   # debug=ci: tiny budgets (overrides the values below)
  - override hydra/launcher: joblib   # multirun: one job per core at a time (hydra.launcher.n_jobs=N to change)

layers: 3            # k, the number of HAC layers (>= 1)
seed: 0
device: cpu          # or cuda
num_threads: 1       # torch threads: small MLPs run fastest on one

train:
  total_steps: 200_000       # env steps (FourRooms reaches 90% test success at 52k-72k, 34-51 s on 2 cores)
  num_envs: 8                # parallel envs in the batched env (FourRooms: 8 with 100 updates reached 90% in 56k-88k env steps;
                             # 64 with 300 took 328k-376k: fewer envs means more updates per env step)
  collector: async           # async: a worker process collects while this one updates (faster on 2+ cores); sync: in this process,
                             # bit-reproducible; ray: TorchRL's RayCollector, the workers as Ray actors (this machine or a cluster: train.ray)
  collector_workers: 1       # async / ray: workers, each with num_envs / N of the envs (helps when the physics, not the updates, limits)
  ray:                       # train.collector=ray
    address: null            # null: start Ray on this machine (or join the cluster RAY_ADDRESS names); auto | ray://head:10001: a cluster
    num_cpus: null           # a local instance's CPUs (null: all of this machine's)
    cpus_per_worker: 1       # each collector actor's Ray resources
    memory_per_worker_gb: 2
    log_to_driver: false     # the actors' stdout / stderr in this process's
    runtime_env: null        # Ray's runtime_env for the actors (e.g. {working_dir: ., pip: [...]}) where the nodes lack this package
  steps_per_batch: null      # collector steps per env per batch; null: the episode limit. The envs reset every batch, so a value
                             # below the limit also cuts the training episodes to it (on the ant, 100 of 700: .34 best by 1M
                             # against .50-.68); for fresher weights lower num_envs instead
  learning_starts: 2_000     # env steps before updates begin
  updates_per_batch: 100     # gradient steps per layer after each batch (or a list, one per layer): 0.1 per env step here
  stacked_updates: true      # update all layers in one batched pass when their networks have the same shapes
  update_threads: 1          # layers updated one by one (not stacked, e.g. the ant's): this many Python threads update
                             # different layers at once, the same results bit for bit; on 2 cores no gain in a run (the
                             # physics shares the cores: bench/results/train_speed_ant_threads.json, the README's ant section)
  lr_decay: null             # [start, end, factor]: every layer's learning rates fall linearly from their set value at start env
                             # steps to factor x it at end, then stay (e.g. [500000,1500000,0.1]); null: constant
  eval_every: 4_000          # env steps between test runs
  evaluator: async           # async: test runs in another process while training goes on; inline: here, between batches (with sync: bit-reproducible)
  eval_episodes: 50          # fixed, seeded (start, goal) pairs
  eval_seed: 12345
  stop_success: null         # stop once test success reaches this (e.g. 0.9); null: run to total_steps
  max_wall_time: null        # seconds; stop (with a checkpoint) once training has run this long
  checkpoint_every: 20_000   # env steps; last.pt always at the end, best.pt on a new best
  save_buffers: false        # also store the replay buffers' filled rows in checkpoints (ant: ~250 B a transition)
  resume: null               # a checkpoint path or an MLflow run id
  progress: true             # progress bar

hydra:
  callbacks:
    sweep:     # after -m: an MLflow parent run over the jobs' runs, with learning curves across seeds
      _target_: analysis.sweep_tracking.SweepCallback
  job:
    chdir: false
