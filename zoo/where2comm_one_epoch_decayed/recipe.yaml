name: where2comm_one_epoch_decayed
label: Where2comm, one epoch + 300 decaying steps
hypes: hypes_yaml/synthetic/point_pillar_where2comm.yaml
model_args: {}
init_from: where2comm_one_epoch
epochs: 1
steps_per_epoch: 300
seed: 0
lr: 0.001
lr_scheduler:
  core_method: cosineannealwarm
  epoches: 1
  warmup_lr: 1.0e-05
  warmup_epoches: 0
  lr_min: 1.0e-05
data: data/synthetic_zoo (revqom-make-data --preset zoo)
command: revqom-train --hypes_yaml runs/zoo/hypes/where2comm_one_epoch_decayed.yaml
  --out runs/zoo/where2comm_one_epoch_decayed --epochs 1 --seed 0 --num_workers 1
  --max_batches 300 --init_from runs/zoo/where2comm_one_epoch --no_validation
make: revqom-zoo --only where2comm_one_epoch_decayed
train_seconds: 630.3032700280019
machine: AMD EPYC, 2 cores, torch 2.13.0+cpu
