name: cobevt_revqom_k64_frozen_network_then_joint200_seed2
label: CoBEVT + ReVQom-S trained alone, then 200 steps with the network, seed 2
hypes: hypes_yaml/synthetic/point_pillar_cobevt_revqom_k64.yaml
model_args:
  revqom: {}
init_from: cobevt_revqom_k64_frozen_network_seed2
epochs: 1
steps_per_epoch: 200
seed: 2
lr: 0.0002
lr_scheduler:
  core_method: cosineannealwarm
  epoches: 1
  warmup_lr: 1.0e-05
  warmup_epoches: 0
  lr_min: 1.0e-05
data: data/synthetic_zoo (revqom-make-data --preset zoo)
command: revqom-train --hypes_yaml runs/zoo/hypes/cobevt_revqom_k64_frozen_network_then_joint200_seed2.yaml
  --out runs/zoo/cobevt_revqom_k64_frozen_network_then_joint200_seed2 --epochs 1 --seed
  2 --num_workers 1 --max_batches 200 --init_from runs/zoo/cobevt_revqom_k64_frozen_network_seed2
  --no_validation
make: revqom-zoo --only cobevt_revqom_k64_frozen_network_then_joint200_seed2
train_seconds: 311.2023830319995
machine: AMD EPYC, 2 cores, torch 2.13.0+cpu
