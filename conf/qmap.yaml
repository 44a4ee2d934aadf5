# python -m analysis.qmap checkpoint=<path|run id> goal=[9.5,9.5]     (or agent=oracle)
# Writes qmaps.png (every layer + the oracle's geodesic map) and recording.rrd in the run folder.
defaults:
  - _self_
  - agent: hac
  - env: four_rooms
  - optional tuning: ${env}   # as in train.yaml
  - logger: none

checkpoint: null   # a checkpoint file or an MLflow run id; null with agent=oracle
layers: 3          # agent=oracle only
seed: 0
device: cpu
num_threads: 1
goal: null         # [row, col]; null: the free cell farthest from the first free cell
per_cell: 8        # pixels per maze cell and axis

hydra:
  job:
    chdir: false
  run:
    dir: outputs/qmap/${now:%Y-%m-%d_%H-%M-%S}
