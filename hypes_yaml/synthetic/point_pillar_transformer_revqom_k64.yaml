# V2X-ViT + ReVQom-S (K=64, n_q=3, C_rr=8, alpha=0.8: 18 bits per pixel), the codec
# settings of point_pillar_cobevt_revqom_k64.yaml in V2X-ViT's naive_compressor slot (every
# agent's 128-channel map, before the fusion). Everything else as point_pillar_transformer.yaml
# (see its header); the zoo fine-tunes it from the zoo's raw V2X-ViT (--init_from).
name: synthetic_point_pillar_transformer_revqom_k64
root_dir: 'data/synthetic_opv2v/train'
validate_dir: 'data/synthetic_opv2v/validate'

yaml_parser: "load_point_pillar_params"
train_params:
  batch_size: &batch_size 2
  epoches: &epoches 1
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
  core_method: point_pillar_transformer
  args:
    voxel_size: *voxel_size
    lidar_range: *cav_lidar
    anchor_number: *achor_num
    max_cav: *max_cav
    compression: revqom # codec in the naive_compressor slot (every agent's 128-channel map)
    revqom:
      channel_reduction_ratio: 8
      codebook_size: 64
      num_stages: 3
      ema_alpha: 0.8
      beta_commit: 0.05
      lambda_ortho: 0.0001
      recon_weight: 1.0 # relative feature reconstruction loss (not in the paper; see docs/codec.md)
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

    transformer:
      encoder: &encoder
        num_blocks: 1       # V2X fusion blocks per encoder layer
        depth: 1            # encoder layers (OpenCOOD: 3)
        use_roi_mask: true  # mask pixels outside a collaborator's warped map
        use_RTE: &use_RTE true
        RTE_ratio: &RTE_ratio 2
        cav_att_config: &cav_att_config   # heterogeneous multi-agent attention
          dim: 128
          use_hetero: true
          use_RTE: *use_RTE
          RTE_ratio: *RTE_ratio
          heads: 4
          dim_head: 32
          dropout: 0.0
        pwindow_att_config: &pwindow_att_config   # multi-scale window attention
          dim: 128
          heads: [8, 4, 2]
          dim_head: [16, 32, 64]
          dropout: 0.0
          window_size: [4, 8, 16]
          relative_pos_embedding: true
          fusion_method: 'split_attn'
        feed_forward: &feed_forward
          mlp_dim: 128
          dropout: 0.0
        sttf: &sttf
          voxel_size: *voxel_size
          downsample_rate: 2 # the map's stride (feature_stride)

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
  step_size: [1]
