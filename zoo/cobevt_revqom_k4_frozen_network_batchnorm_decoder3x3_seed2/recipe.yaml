name: cobevt_revqom_k4_frozen_network_batchnorm_decoder3x3_seed2
label: CoBEVT + ReVQom K=4, BatchNorm and a 3x3 post-affine conv (the two best tries
  together), trained alone, 800 steps, against the 800-step control's frozen network,
  seed 2
hypes: hypes_yaml/synthetic/point_pillar_cobevt_revqom_k4.yaml
model_args:
  revqom:
    normalization: batch
    decoder_kernel_size: 3
    freeze_network: true
init_from: cobevt_raw_finetuned_800steps
epochs: 1
steps_per_epoch: 800
seed: 2
lr: 0.001
lr_scheduler:
  core_method: cosineannealwarm
  epoches: 1
  warmup_lr: 1.0e-05
  warmup_epoches: 0
  lr_min: 1.0e-05
data: data/synthetic_zoo (revqom-make-data --preset zoo)
command: revqom-train --hypes_yaml runs/zoo/hypes/cobevt_revqom_k4_frozen_network_batchnorm_decoder3x3_seed2.yaml
  --out runs/zoo/cobevt_revqom_k4_frozen_network_batchnorm_decoder3x3_seed2 --epochs
  1 --seed 2 --num_workers 1 --max_batches 800 --init_from runs/zoo/cobevt_raw_finetuned_800steps
  --no_validation
make: revqom-zoo --only cobevt_revqom_k4_frozen_network_batchnorm_decoder3x3_seed2
train_seconds: 2601.3933855959986
machine: AMD EPYC, 2 cores, torch 2.13.0+cpu
