# V2X-ViT (PointPillars backbone) in OpenCOOD main's hypes format:
# model.core_method point_pillar_transformer, fusion block model.args.transformer.encoder.
# Settings as OpenCOOD main's V2X-ViT file; the dataset folders are placeholders.
# With opencoodx 0.1.19 installed, revqom-plugin provides the model
# (revqom_plugin/opencood/models/point_pillar_transformer.py); opencoodx ignores
# `wild_setting` and `fusion.args.cur_ego_pose_flag` (no delay / localisation-noise
# simulation) and its dataset gives no prior_encoding / spatial_correction_matrix, so the
# model uses zeros and identities (with a warning).
name: point_pillar_transformer
root_dir: 'v2xset/train'          # placeholder: your V2XSet / OPV2V train folder
validate_dir: 'v2xset/validate'   # placeholder: your validate folder

wild_setting:       # OpenCOOD main only
  async: false
  async_mode: 'sim'
  async_overhead: 100
  seed: 25
  loc_err: false
  xyz_std: 0.2
  ryp_std: 0.2
  data_size: 1.06 # Mb
  transmission_speed: 27 # Mbps
  backbone_delay: 10 # ms

yaml_parser: "load_point_pillar_params"
train_params:
  batch_size: &batch_size 2
  epoches: 60
  eval_freq: 1
  save_freq: 1
  max_cav: &max_cav 5

fusion:
  core_method: 'IntermediateFusionDataset'
  args:
    # false: collaborators' features are delayed and the ego corrects its own pose change
    # with spatial_correction_matrix (OpenCOOD main only)
    cur_ego_pose_flag: false

preprocess:
  core_method: 'SpVoxelPreprocessor'
  args:
    voxel_size: &voxel_size [0.4, 0.4, 4]
    max_points_per_voxel: 32
    max_voxel_train: 32000
    max_voxel_test: 70000
  # per-agent lidar range; 704 x 192 pillars -> 176 x 48 features, divisible by 16
  cav_lidar_range: &cav_lidar [-140.8, -38.4, -3, 140.8, 38.4, 1]

data_augment:
  - NAME: random_world_flip
    ALONG_AXIS_LIST: [ 'x' ]

  - NAME: random_world_rotation
    WORLD_ROT_ANGLE: [ -0.78539816, 0.78539816 ]

  - NAME: random_world_scaling
    WORLD_SCALE_RANGE: [ 0.95, 1.05 ]

postprocess:
  core_method: 'VoxelPostprocessor'
  anchor_args:
    cav_lidar_range: *cav_lidar
    l: 3.9
    w: 1.6
    h: 1.56
    r: [0, 90]
    feature_stride: 4
    num: &achor_num 2
  target_args:
    pos_threshold: 0.6
    neg_threshold: 0.45
    score_threshold: 0.27
  order: 'hwl'
  max_num: 100 # objects per frame (padding size)
  nms_thresh: 0.15

model:
  core_method: point_pillar_transformer
  args:
    voxel_size: *voxel_size
    lidar_range: *cav_lidar
    anchor_number: *achor_num
    max_cav: *max_cav
    compression: 0 # OpenCOOD's NaiveCompressor ratio (0: none)
    backbone_fix: false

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
    shrink_header:
      kernal_size: [3]
      stride: [2]
      padding: [1]
      dim: [256]
      input_dim: 384 # 3 x 128 upsampled channels

    transformer:
      encoder: &encoder
        num_blocks: 1       # V2X fusion blocks per encoder layer
        depth: 3            # encoder layers
        use_roi_mask: true  # mask pixels outside a collaborator's warped map
        use_RTE: &use_RTE true
        RTE_ratio: &RTE_ratio 2 # table steps per frame of delay (2: 50 ms steps for 100 ms frames)
        cav_att_config: &cav_att_config   # heterogeneous multi-agent attention
          dim: 256
          use_hetero: true
          use_RTE: *use_RTE
          RTE_ratio: *RTE_ratio
          heads: 8
          dim_head: 32
          dropout: 0.3
        pwindow_att_config: &pwindow_att_config   # multi-scale window attention
          dim: 256
          heads: [16, 8, 4]
          dim_head: [16, 32, 64]
          dropout: 0.3
          window_size: [4, 8, 16]
          relative_pos_embedding: true
          fusion_method: 'split_attn'
        feed_forward: &feed_forward
          mlp_dim: 256
          dropout: 0.3
        sttf: &sttf
          voxel_size: *voxel_size
          downsample_rate: 4

loss:
  core_method: point_pillar_loss
  args:
    cls_weight: 1.0
    reg: 2.0

optimizer:
  core_method: Adam
  lr: 0.001
  args:
    eps: 1e-10
    weight_decay: 1e-4

lr_scheduler:
  core_method: multistep
  gamma: 0.1
  step_size: [15, 50]
