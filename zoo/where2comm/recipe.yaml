name: where2comm
label: Where2comm
hypes: hypes_yaml/synthetic/point_pillar_where2comm.yaml
model_args: {}
init_from: cobevt_raw
epochs: 1
steps_per_epoch: 400
seed: 0
data: data/synthetic_zoo (revqom-make-data --preset zoo)
command: revqom-train --hypes_yaml runs/zoo/hypes/where2comm.yaml --out runs/zoo/where2comm
  --epochs 1 --seed 0 --num_workers 1 --max_batches 400 --init_from runs/zoo/cobevt_raw
  --no_validation
make: revqom-zoo --only where2comm
train_seconds: 716.8325539049999
machine: AMD EPYC, 2 cores, torch 2.13.0+cpu
