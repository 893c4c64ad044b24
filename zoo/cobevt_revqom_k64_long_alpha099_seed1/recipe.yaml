name: cobevt_revqom_k64_long_alpha099_seed1
label: CoBEVT + ReVQom, EMA alpha 0.99, 400 fine-tuning steps, seed 1
hypes: hypes_yaml/synthetic/point_pillar_cobevt_revqom_k64.yaml
model_args:
  revqom:
    ema_alpha: 0.99
init_from: cobevt_raw_decayed
epochs: 1
steps_per_epoch: 400
seed: 1
lr: 0.001
lr_scheduler:
  core_method: cosineannealwarm
  epoches: 1
  warmup_lr: 1.0e-05
  warmup_epoches: 0
  lr_min: 1.0e-05
data: data/synthetic_zoo (revqom-make-data --preset zoo)
command: revqom-train --hypes_yaml runs/zoo/hypes/cobevt_revqom_k64_long_alpha099_seed1.yaml
  --out runs/zoo/cobevt_revqom_k64_long_alpha099_seed1 --epochs 1 --seed 1 --num_workers
  1 --max_batches 400 --init_from runs/zoo/cobevt_raw_decayed --no_validation
make: revqom-zoo --only cobevt_revqom_k64_long_alpha099_seed1
train_seconds: 743.2086358649976
machine: AMD EPYC, 2 cores, torch 2.13.0+cpu
