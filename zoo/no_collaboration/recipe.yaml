name: no_collaboration
label: No collaboration (ego only, CoBEVT's network)
hypes: hypes_yaml/synthetic/point_pillar_no_collaboration.yaml
model_args: {}
init_from: cobevt_raw_decayed
epochs: 1
steps_per_epoch: 100
seed: 0
lr: 0.001
lr_scheduler:
  core_method: cosineannealwarm
  epoches: 1
  warmup_lr: 1.0e-05
  warmup_epoches: 0
  lr_min: 1.0e-05
data: data/synthetic_zoo (revqom-make-data --preset zoo)
command: revqom-train --hypes_yaml runs/zoo/hypes/no_collaboration.yaml --out runs/zoo/no_collaboration
  --epochs 1 --seed 0 --num_workers 1 --max_batches 100 --init_from runs/zoo/cobevt_raw_decayed
  --no_validation
make: revqom-zoo --only no_collaboration
train_seconds: 217.37431008500016
machine: AMD EPYC, 2 cores, torch 2.13.0+cpu
