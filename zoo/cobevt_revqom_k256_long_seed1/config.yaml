name: synthetic_cobevt_revqom_k256_long_seed1
root_dir: data/synthetic_zoo/train
validate_dir: data/synthetic_zoo/validate
yaml_parser: load_point_pillar_params
train_params:
  batch_size: 2
  epoches: 1
  eval_freq: 1
  save_freq: 1
  max_cav: 3
  num_workers: 1
fusion:
  core_method: IntermediateFusionDataset
  args:
    proj_first: true
preprocess:
  core_method: SpVoxelPreprocessor
  args:
    voxel_size:
    - 0.5
    - 0.5
    - 4
    max_points_per_voxel: 8
    max_voxel_train: 16000
    max_voxel_test: 24000
  cav_lidar_range:
  - -32
  - -32
  - -3
  - 32
  - 32
  - 1
data_augment:
- NAME: random_world_flip
  ALONG_AXIS_LIST:
  - x
- NAME: random_world_rotation
  WORLD_ROT_ANGLE:
  - -0.78539816
  - 0.78539816
- NAME: random_world_scaling
  WORLD_SCALE_RANGE:
  - 0.95
  - 1.05
postprocess:
  core_method: VoxelPostprocessor
  gt_range:
  - -32
  - -32
  - -3
  - 32
  - 32
  - 1
  anchor_args:
    cav_lidar_range:
    - -32
    - -32
    - -3
    - 32
    - 32
    - 1
    l: 3.9
    w: 1.6
    h: 1.56
    r:
    - 0
    - 90
    feature_stride: 2
    num: 2
    vw: 0.5
    vh: 0.5
    vd: 4
    W: 128
    H: 128
    D: 1
  target_args:
    pos_threshold: 0.6
    neg_threshold: 0.45
    score_threshold: 0.2
  order: hwl
  max_num: 100
  nms_thresh: 0.15
model:
  core_method: point_pillar_cobevt
  args:
    voxel_size:
    - 0.5
    - 0.5
    - 4
    lidar_range:
    - -32
    - -32
    - -3
    - 32
    - 32
    - 1
    anchor_number: 2
    max_cav: 3
    compression: revqom
    revqom:
      channel_reduction_ratio: 8
      codebook_size: 256
      num_stages: 3
      ema_alpha: 0.8
      beta_commit: 0.05
      lambda_ortho: 0.0001
      recon_weight: 1.0
      groups: null
      normalization: group
      decoder_kernel_size: 1
      kmeans_init: true
      lstsq_init: null
      dead_code_threshold: 1.0
      wire_in_eval: true
      quantizer_dropout: 0.0
      keep_ego_features: false
      codec_warmup_steps: 0
      freeze_network: false
    backbone_fix: false
    pillar_vfe:
      use_norm: true
      with_distance: false
      use_absolute_xyz: true
      num_filters:
      - 64
    point_pillar_scatter:
      num_features: 64
      grid_size:
      - 128
      - 128
      - 1
    base_bev_backbone:
      layer_nums:
      - 1
      - 1
      - 1
      layer_strides:
      - 2
      - 2
      - 2
      num_filters:
      - 32
      - 64
      - 128
      upsample_strides:
      - 1
      - 2
      - 4
      num_upsample_filter:
      - 64
      - 64
      - 64
    shrink_header:
      kernal_size:
      - 3
      stride:
      - 1
      padding:
      - 1
      dim:
      - 128
      input_dim: 192
    fax_fusion:
      input_dim: 128
      mlp_dim: 128
      agent_size: 3
      window_size: 4
      dim_head: 32
      drop_out: 0.0
      depth: 1
      mask: true
loss:
  core_method: point_pillar_loss
  args:
    cls_weight: 1.0
    reg: 2.0
optimizer:
  core_method: Adam
  lr: 0.001
  args:
    eps: 1.0e-10
    weight_decay: 0.0001
lr_scheduler:
  core_method: cosineannealwarm
  epoches: 1
  warmup_lr: 1.0e-05
  warmup_epoches: 0
  lr_min: 1.0e-05
