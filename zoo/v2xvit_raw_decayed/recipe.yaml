name: v2xvit_raw_decayed
label: V2X-ViT, raw features, one epoch + 300 decaying steps (its fine-tunes' base)
hypes: hypes_yaml/synthetic/point_pillar_transformer.yaml
model_args: {}
init_from: v2xvit_raw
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
command: revqom-train --hypes_yaml runs/zoo/hypes/v2xvit_raw_decayed.yaml --out runs/zoo/v2xvit_raw_decayed
  --epochs 1 --seed 0 --num_workers 1 --max_batches 300 --init_from runs/zoo/v2xvit_raw
  --no_validation
make: revqom-zoo --only v2xvit_raw_decayed
train_seconds: 785.7398373120013
machine: AMD EPYC, 2 cores, torch 2.13.0+cpu
