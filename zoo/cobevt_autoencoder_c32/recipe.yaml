name: cobevt_autoencoder_c32
label: CoBEVT + OpenCOOD autoencoder (C/32), from the one-epoch model (release 3)
hypes: hypes_yaml/synthetic/point_pillar_cobevt.yaml
model_args:
  compression: 32
init_from: cobevt_raw
epochs: 1
steps_per_epoch: 400
seed: 0
lr: 0.001
lr_scheduler: null
data: data/synthetic_zoo (revqom-make-data --preset zoo)
command: revqom-train --hypes_yaml runs/zoo/hypes/cobevt_autoencoder_c32.yaml --out
  runs/zoo/cobevt_autoencoder_c32 --epochs 1 --seed 0 --num_workers 1 --max_batches
  400 --init_from runs/zoo/cobevt_raw --no_validation
make: revqom-zoo --only cobevt_autoencoder_c32
train_seconds: 1173.7693186010001
machine: AMD EPYC, 2 cores, torch 2.13.0+cpu
