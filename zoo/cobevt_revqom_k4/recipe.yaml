name: cobevt_revqom_k4
label: CoBEVT + ReVQom (K=4, n_q=3)
hypes: hypes_yaml/synthetic/point_pillar_cobevt_revqom_k4.yaml
model_args: {}
init_from: cobevt_raw
epochs: 1
steps_per_epoch: 100
seed: 0
data: data/synthetic_zoo (revqom-make-data --preset zoo)
command: revqom-train --hypes_yaml runs/zoo/hypes/cobevt_revqom_k4.yaml --out runs/zoo/cobevt_revqom_k4
  --epochs 1 --seed 0 --num_workers 1 --max_batches 100 --init_from runs/zoo/cobevt_raw
  --no_validation
make: revqom-zoo --only cobevt_revqom_k4
train_seconds: 582.1821407219977
machine: AMD EPYC, 2 cores, torch 2.13.0+cpu
