# @package _global_
# Training sweep: 4 seeds x 2 and 3 layers; the parent MLflow run gets learning curves with a band across seeds.
#   python train.py -m +experiment=train_seeds_layers
#   python train.py -m +experiment=train_seeds_layers hydra/launcher=submitit_slurm hydra.launcher.partition=<p>
hydra:
  sweeper:
    params:
      seed: 0,1,2,3
      layers: 2,3
