name: cobevt_raw_finetuned_long_seed2
label: CoBEVT, raw features, 400 fine-tuning steps (control), seed 2
hypes: hypes_yaml/synthetic/point_pillar_cobevt.yaml
model_args: {}
init_from: cobevt_raw_decayed
epochs: 1
steps_per_epoch: 400
seed: 2
lr: 0.001
lr_scheduler:
  core_method: cosineannealwarm
  epoches: 1
  warmup_lr: 1.0e-05
  warmup_epoches: 0
  lr_min: 1.0e-05
data: data/synthetic_zoo (revqom-make-data --preset zoo)
command: revqom-train --hypes_yaml runs/zoo/hypes/cobevt_raw_finetuned_long_seed2.yaml
  --out runs/zoo/cobevt_raw_finetuned_long_seed2 --epochs 1 --seed 2 --num_workers
  1 --max_batches 400 --init_from runs/zoo/cobevt_raw_decayed --no_validation
make: revqom-zoo --only cobevt_raw_finetuned_long_seed2
train_seconds: 692.8862724809987
machine: AMD EPYC, 2 cores, torch 2.13.0+cpu
