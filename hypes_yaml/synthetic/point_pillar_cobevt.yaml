# CoBEVT with raw (uncompressed) intermediate features on the synthetic OPV2V data
# (revqom-make-data --preset zoo), sized for 2 CPU cores. Shared by every file in
# hypes_yaml/synthetic/ (one grid, one backbone; docs/results.md "Setup"):
#   range [-32, -32, -3, 32, 32, 1], 0.5 m pillars -> 128 x 128 pillar grid, at most
#   8 points per pillar; BaseBEVBackbone with one conv per stage ([32, 64, 128] filters,
#   3 x 64 upsampled = 192 channels), shrink_header (3 x 3, stride 1) -> 128 channels
#   at stride 2: a 64 x 64 map (1 m anchor spacing; divisible by CoBEVT's window 4).
#   Raw features: 32 x 128 = 4096 bits per pixel, 2 097 152 bytes per agent and frame.
#   max_cav 3: every agent of a zoo scene (ego, one other CAV, the RSU).
#   Measured on 2 CPU cores (AMD EPYC, 2026-12-17, nothing else running): 2.3 s per
#   training step (batch of 2 frames of 3 agents) and 0.4-0.7 s loading per frame.
# Evaluate on the test split: revqom-infer --model_dir DIR --dataset_dir data/synthetic_opv2v/test
name: synthetic_point_pillar_cobevt
root_dir: 'data/synthetic_opv2v/train'
validate_dir: 'data/synthetic_opv2v/validate'

yaml_parser: "load_point_pillar_params"
train_params:
  batch_size: &batch_size 2
  epoches: &epoches 3
  eval_freq: 1
  save_freq: 1
  max_cav: &max_cav 3
  num_workers: 1

fusion:
  core_method: 'IntermediateFusionDataset'
  args:
    proj_first: true

preprocess:
  core_method: 'SpVoxelPreprocessor'
  args:
    voxel_size: &voxel_size [0.5, 0.5, 4]
    max_points_per_voxel: 8
    max_voxel_train: 16000
    max_voxel_test: 24000
  cav_lidar_range: &cav_lidar [-32, -32, -3, 32, 32, 1]

data_augment:
  - NAME: random_world_flip
    ALONG_AXIS_LIST: [ 'x' ]

  - NAME: random_world_rotation
    WORLD_ROT_ANGLE: [ -0.78539816, 0.78539816 ]

  - NAME: random_world_scaling
    WORLD_SCALE_RANGE: [ 0.95, 1.05 ]

postprocess:
  core_method: 'VoxelPostprocessor'
  gt_range: *cav_lidar
  anchor_args:
    cav_lidar_range: *cav_lidar
    l: 3.9
    w: 1.6
    h: 1.56
    r: [0, 90]
    feature_stride: 2 # shrink_header keeps the backbone's H/2 x W/2 map
    num: &achor_num 2
  target_args:
    pos_threshold: 0.6
    neg_threshold: 0.45
    score_threshold: 0.20
  order: 'hwl'
  max_num: 100
  nms_thresh: 0.15

model:
  core_method: point_pillar_cobevt
  args:
    voxel_size: *voxel_size
    lidar_range: *cav_lidar
    anchor_number: *achor_num
    max_cav: *max_cav
    compression: 0
    backbone_fix: false

    pillar_vfe:
      use_norm: true
      with_distance: false
      use_absolute_xyz: true
      num_filters: [64]
    point_pillar_scatter:
      num_features: 64

    base_bev_backbone:
      layer_nums: [1, 1, 1]
      layer_strides: [2, 2, 2]
      num_filters: [32, 64, 128]
      upsample_strides: [1, 2, 4]
      num_upsample_filter: [64, 64, 64]
    shrink_header:
      kernal_size: [3]
      stride: [1]
      padding: [1]
      dim: [128]
      input_dim: 192 # 64 * 3

    fax_fusion:
      input_dim: 128
      mlp_dim: 128
      agent_size: *max_cav
      window_size: 4
      dim_head: 32
      drop_out: 0.0 # dropout costs 10 % of a CPU step; no gain at this budget
      depth: 1
      mask: true

loss:
  core_method: point_pillar_loss
  args:
    cls_weight: 1.0
    reg: 2.0

optimizer:
  core_method: Adam
  lr: 0.002
  args:
    eps: 1e-10
    weight_decay: 1e-4

lr_scheduler:
  core_method: multistep
  gamma: 0.1
  step_size: [2]
