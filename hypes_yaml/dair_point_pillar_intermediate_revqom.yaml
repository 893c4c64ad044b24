name: dair_point_pillar_intermediate_revqom
# DAIR-V2X-C cooperative (vehicle + infrastructure), read by revqom_plugin's
# IntermediateFusionDatasetDAIR (call revqom_plugin.opencood.datasets.register_missing_datasets()).
# data_dir: the DAIR-V2X-C root (holds cooperative/, vehicle-side/, infrastructure-side/);
# root_dir / validate_dir: the train / val split json files (lists of vehicle frame ids).
# Placeholders: replace them with your paths.
data_dir: "dataset/dair_v2x/cooperative-vehicle-infrastructure"
root_dir: "dataset/dair_v2x/cooperative-vehicle-infrastructure/train.json"
validate_dir: "dataset/dair_v2x/cooperative-vehicle-infrastructure/val.json"

yaml_parser: "load_point_pillar_params"
train_params:
  batch_size: &batch_size 2
  epoches: 30
  eval_freq: 2
  save_freq: 2
  max_cav: &max_cav 2

fusion:
  core_method: 'IntermediateFusionDatasetDAIR'
  args:
    proj_first: true
    clip_pc: false

# preprocess-related
preprocess:
  core_method: 'SpVoxelPreprocessor'
  args:
    voxel_size: &voxel_size [0.4, 0.4, 4]
    max_points_per_voxel: 32
    max_voxel_train: 32000
    max_voxel_test: 70000
  # lidar range in the ego (vehicle) frame
  cav_lidar_range: &cav_lidar [-100.8, -40, -3, 100.8, 40, 1]

data_augment: # unused by intermediate fusion
  - NAME: random_world_flip
    ALONG_AXIS_LIST: [ 'x' ]

  - NAME: random_world_rotation
    WORLD_ROT_ANGLE: [ -0.78539816, 0.78539816 ]

  - NAME: random_world_scaling
    WORLD_SCALE_RANGE: [ 0.95, 1.05 ]

# anchor box related
postprocess:
  core_method: 'VoxelPostprocessor'
  gt_range: *cav_lidar
  anchor_args:
    cav_lidar_range: *cav_lidar
    l: 4.5
    w: 2
    h: 1.56
    r: [0, 90]
    feature_stride: 2
    num: &achor_num 2
  target_args:
    pos_threshold: 0.6
    neg_threshold: 0.45
    score_threshold: 0.20
  order: 'hwl' # hwl or lwh
  max_num: 100 # maximum number of objects in a single frame
  nms_thresh: 0.15

# model related
model:
  core_method: point_pillar_intermediate
  args:
    voxel_size: *voxel_size
    lidar_range: *cav_lidar
    compression: revqom # ReVQom codec (revqom-plugin); see docs/opencood.md
    revqom:
      channel_reduction_ratio: 16
      codebook_size: 64
      num_stages: 3
      ema_alpha: 0.8
      beta_commit: 0.05
      lambda_ortho: 0.0001
      # one codec per fusion scale (64, 128, 256 channels); bandwidth is summed
    anchor_number: *achor_num

    pillar_vfe:
      use_norm: true
      with_distance: false
      use_absolute_xyz: true
      num_filters: [64]
    point_pillar_scatter:
      num_features: 64

    base_bev_backbone:
      layer_nums: [3, 5, 8]
      layer_strides: [2, 2, 2]
      num_filters: [64, 128, 256]
      upsample_strides: [1, 2, 4]
      num_upsample_filter: [128, 128, 128]
      compression: 0

    anchor_num: *achor_num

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
  core_method: multistep #step, multistep and Exponential support
  gamma: 0.1
  step_size: [15, 25]
