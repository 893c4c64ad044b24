name: cobevt_raw
label: CoBEVT, raw features, one epoch
hypes: hypes_yaml/synthetic/point_pillar_cobevt.yaml
model_args: {}
init_from: null
epochs: 1
steps_per_epoch: null
seed: 0
lr: null
lr_scheduler: null
data: data/synthetic_zoo (revqom-make-data --preset zoo)
command: revqom-train --hypes_yaml runs/zoo/hypes/cobevt_raw.yaml --out runs/zoo/cobevt_raw
  --epochs 1 --seed 0 --num_workers 1
make: revqom-zoo --only cobevt_raw
train_seconds: 5500.8722735480005
machine: AMD EPYC, 2 cores, torch 2.13.0+cpu
