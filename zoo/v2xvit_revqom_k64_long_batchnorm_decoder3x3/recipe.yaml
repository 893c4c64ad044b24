name: v2xvit_revqom_k64_long_batchnorm_decoder3x3
label: V2X-ViT + ReVQom-S, BatchNorm and a 3x3 post-affine conv (the two best tries
  together), 400 fine-tuning steps, seed 0
hypes: hypes_yaml/synthetic/point_pillar_transformer_revqom_k64.yaml
model_args:
  revqom:
    normalization: batch
    decoder_kernel_size: 3
init_from: v2xvit_raw_decayed
epochs: 1
steps_per_epoch: 400
seed: 0
lr: 0.001
lr_scheduler:
  core_method: cosineannealwarm
  epoches: 1
  warmup_lr: 1.0e-05
  warmup_epoches: 0
  lr_min: 1.0e-05
data: data/synthetic_zoo (revqom-make-data --preset zoo)
command: revqom-train --hypes_yaml runs/zoo/hypes/v2xvit_revqom_k64_long_batchnorm_decoder3x3.yaml
  --out runs/zoo/v2xvit_revqom_k64_long_batchnorm_decoder3x3 --epochs 1 --seed 0 --num_workers
  1 --max_batches 400 --init_from runs/zoo/v2xvit_raw_decayed --no_validation
make: revqom-zoo --only v2xvit_revqom_k64_long_batchnorm_decoder3x3
train_seconds: 1185.3547321000005
machine: AMD EPYC, 2 cores, torch 2.13.0+cpu
