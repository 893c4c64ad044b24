name: cobevt_raw_finetuned
label: CoBEVT, raw features, the same fine-tuning (control)
hypes: hypes_yaml/synthetic/point_pillar_cobevt.yaml
model_args: {}
init_from: cobevt_raw
epochs: 1
steps_per_epoch: 100
seed: 0
data: data/synthetic_zoo (revqom-make-data --preset zoo)
command: revqom-train --hypes_yaml runs/zoo/hypes/cobevt_raw_finetuned.yaml --out
  runs/zoo/cobevt_raw_finetuned --epochs 1 --seed 0 --num_workers 1 --max_batches
  100 --init_from runs/zoo/cobevt_raw --no_validation
make: revqom-zoo --only cobevt_raw_finetuned
train_seconds: 556.1080174190029
machine: AMD EPYC, 2 cores, torch 2.13.0+cpu
