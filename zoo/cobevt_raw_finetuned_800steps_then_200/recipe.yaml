name: cobevt_raw_finetuned_800steps_then_200
label: CoBEVT, raw features, 800 + 200 steps (the second stage's control), seed 0
hypes: hypes_yaml/synthetic/point_pillar_cobevt.yaml
model_args: {}
init_from: cobevt_raw_finetuned_800steps
epochs: 1
steps_per_epoch: 200
seed: 0
lr: 0.0002
lr_scheduler:
  core_method: cosineannealwarm
  epoches: 1
  warmup_lr: 1.0e-05
  warmup_epoches: 0
  lr_min: 1.0e-05
data: data/synthetic_zoo (revqom-make-data --preset zoo)
command: revqom-train --hypes_yaml runs/zoo/hypes/cobevt_raw_finetuned_800steps_then_200.yaml
  --out runs/zoo/cobevt_raw_finetuned_800steps_then_200 --epochs 1 --seed 0 --num_workers
  1 --max_batches 200 --init_from runs/zoo/cobevt_raw_finetuned_800steps --no_validation
make: revqom-zoo --only cobevt_raw_finetuned_800steps_then_200
train_seconds: 316.614613062
machine: AMD EPYC, 2 cores, torch 2.13.0+cpu
