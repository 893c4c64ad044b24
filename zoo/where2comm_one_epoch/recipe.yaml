name: where2comm_one_epoch
label: Where2comm, one epoch
hypes: hypes_yaml/synthetic/point_pillar_where2comm.yaml
model_args: {}
init_from: null
epochs: 1
steps_per_epoch: null
seed: 0
lr: 0.002
lr_scheduler: null
data: data/synthetic_zoo (revqom-make-data --preset zoo)
command: revqom-train --hypes_yaml runs/zoo/hypes/where2comm_one_epoch.yaml --out
  runs/zoo/where2comm_one_epoch --epochs 1 --seed 0 --num_workers 1
make: revqom-zoo --only where2comm_one_epoch
train_seconds: 1381.3362428239998
machine: AMD EPYC, 2 cores, torch 2.13.0+cpu
