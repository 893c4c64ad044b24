generator_version: 1.0.0
config:
  preset: zoo
  seed: 0
  splits:
  - {name: train, scenarios: 100, frames: 20, seed: 1}
  - {name: validate, scenarios: 10, frames: 15, seed: 2}
  - {name: test, scenarios: 15, frames: 20, seed: 3}
  lidar:
    channels: 32
    fov_up: 2.0
    fov_down: -25.0
    azimuth_steps: 1800
    max_range: 120.0
    min_range: 0.5
    range_noise: 0.02
    dropout_base: 0.03
    dropout_far: 0.3
    dropout_weak: 0.5
    weak_intensity: 0.06
    intensity_noise: 0.02
    atmosphere: 0.004
    mount_above_roof: 0.4
    rsu_height: [4.0, 5.0]
    rsu_fov_down: -30.0
  town:
    blocks: [3, 4]
    block_size: [55.0, 95.0]
    lane_width: 3.5
    two_lane_share: 0.35
    parking_lane_share: 0.7
    parking_lane_width: 2.4
    sidewalk: [2.5, 4.0]
    block_kinds: [0.62, 0.18, 0.2]
    building_height: [4.0, 28.0]
    building_gap_share: 0.45
    wall_share: 0.5
    ground_amplitude: 0.5
    ground_wavelength: [140.0, 320.0]
    tree_share: 0.5
    distractor_slot_share: 0.04
    park_bushes: [6, 16]
  traffic:
    moving: [22, 36]
    speed: [3.0, 12.0]
    stopped_share: 0.12
    turn_prob: [0.2, 0.2]
    street_parking: [0.12, 0.3]
    lot_parking: [0.25, 0.55]
    lot_random_yaw_share: 0.12
    van_share: 0.08
    truck_share: 0.04
    cavs: [2, 2]
    rsu: true
    cav_max_distance: 40.0
    box_padding: 0.04
  label_radius: 120.0
  frame_dt: 0.1
  timestamp_start: 68
  timestamp_step: 2
  rsu_negative_id: false
  write_object_ids: true
  max_gt_per_frame: 90
  layout: opv2v
complete: true
layout:
  name: opv2v
  files: '<split>/<scenario>/<agent id>/<6-digit timestamp>.{pcd,yaml} (+ _object_ids.npy:
    int16 global vehicle id per point, -1 elsewhere)'
  frames: x forward, z up; lidar_pose [x, y, z, roll, yaw, pitch] in metres / degrees,
    OpenCOOD x_to_world convention; points in the sensor frame
  ego: 'the first string-sorted agent folder: CAV 1000'
  ids: {ego: 1000, cavs: 1001-1003, moving: 2000+, parked: 4000+, rsu: 9000 (or -1
      with rsu_negative_id)}
  labels: vehicles within label_radius of the agent with >= 1 point from some agent;
    vehicles[id].num_lidar_hits (this scan) and num_lidar_hits_per_agent
  intensity: colors[:, 0] of the PCD (8-bit)
  seeding: 'split seeds in config.splits; scenario i of a split draws from numpy SeedSequence([split.seed,
    i, crc32(split name)]), spawned into town / traffic / sensor streams: every scenario
    builds its own town, so splits share neither seeds nor layouts'
visibility_ranges:
  opv2v_range: [-140.8, -40.0, -3.0, 140.8, 40.0, 1.0]
  square_51m: [-51.2, -51.2, -3.0, 51.2, 51.2, 1.0]
splits:
  train:
    seed: 1
    scenarios: 100
    frames_per_scenario: 20
    frames: 2000
    scans: 6000
    scenario_list:
    - scenario: scenario_000
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50290.5
      cavs: 2
      moving: 35
      parked: 143
      distractors: 59
      rsu: true
      thinned_parked: 0
    - scenario: scenario_001
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50642.5
      cavs: 2
      moving: 34
      parked: 152
      distractors: 48
      rsu: true
      thinned_parked: 0
    - scenario: scenario_002
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48740.9
      cavs: 2
      moving: 31
      parked: 101
      distractors: 57
      rsu: true
      thinned_parked: 0
    - scenario: scenario_003
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 47422.3
      cavs: 2
      moving: 24
      parked: 207
      distractors: 42
      rsu: true
      thinned_parked: 10
    - scenario: scenario_004
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48870.6
      cavs: 2
      moving: 22
      parked: 246
      distractors: 31
      rsu: true
      thinned_parked: 0
    - scenario: scenario_005
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 51397.3
      cavs: 2
      moving: 28
      parked: 126
      distractors: 33
      rsu: true
      thinned_parked: 0
    - scenario: scenario_006
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 51137.2
      cavs: 2
      moving: 28
      parked: 341
      distractors: 32
      rsu: true
      thinned_parked: 0
    - scenario: scenario_007
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50574.8
      cavs: 2
      moving: 30
      parked: 111
      distractors: 85
      rsu: true
      thinned_parked: 0
    - scenario: scenario_008
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49304.2
      cavs: 2
      moving: 27
      parked: 231
      distractors: 16
      rsu: true
      thinned_parked: 0
    - scenario: scenario_009
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50740.7
      cavs: 2
      moving: 35
      parked: 137
      distractors: 41
      rsu: true
      thinned_parked: 0
    - scenario: scenario_010
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50461.1
      cavs: 2
      moving: 22
      parked: 106
      distractors: 24
      rsu: true
      thinned_parked: 0
    - scenario: scenario_011
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50633.9
      cavs: 2
      moving: 28
      parked: 172
      distractors: 25
      rsu: true
      thinned_parked: 0
    - scenario: scenario_012
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 47302.0
      cavs: 2
      moving: 22
      parked: 424
      distractors: 60
      rsu: true
      thinned_parked: 0
    - scenario: scenario_013
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 51740.7
      cavs: 2
      moving: 28
      parked: 116
      distractors: 30
      rsu: true
      thinned_parked: 0
    - scenario: scenario_014
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48077.3
      cavs: 2
      moving: 25
      parked: 145
      distractors: 81
      rsu: true
      thinned_parked: 0
    - scenario: scenario_015
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50164.9
      cavs: 2
      moving: 29
      parked: 324
      distractors: 52
      rsu: true
      thinned_parked: 0
    - scenario: scenario_016
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48514.5
      cavs: 2
      moving: 31
      parked: 301
      distractors: 37
      rsu: true
      thinned_parked: 0
    - scenario: scenario_017
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49408.4
      cavs: 2
      moving: 30
      parked: 208
      distractors: 37
      rsu: true
      thinned_parked: 0
    - scenario: scenario_018
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50175.9
      cavs: 2
      moving: 25
      parked: 185
      distractors: 43
      rsu: true
      thinned_parked: 0
    - scenario: scenario_019
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49527.3
      cavs: 2
      moving: 33
      parked: 270
      distractors: 40
      rsu: true
      thinned_parked: 0
    - scenario: scenario_020
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50064.5
      cavs: 2
      moving: 35
      parked: 139
      distractors: 36
      rsu: true
      thinned_parked: 0
    - scenario: scenario_021
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50555.3
      cavs: 2
      moving: 23
      parked: 141
      distractors: 52
      rsu: true
      thinned_parked: 0
    - scenario: scenario_022
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 47579.3
      cavs: 2
      moving: 29
      parked: 200
      distractors: 39
      rsu: true
      thinned_parked: 0
    - scenario: scenario_023
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49138.2
      cavs: 2
      moving: 29
      parked: 173
      distractors: 30
      rsu: true
      thinned_parked: 0
    - scenario: scenario_024
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48990.2
      cavs: 2
      moving: 28
      parked: 175
      distractors: 77
      rsu: true
      thinned_parked: 0
    - scenario: scenario_025
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48823.6
      cavs: 2
      moving: 36
      parked: 144
      distractors: 48
      rsu: true
      thinned_parked: 0
    - scenario: scenario_026
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 51897.9
      cavs: 2
      moving: 34
      parked: 317
      distractors: 36
      rsu: true
      thinned_parked: 0
    - scenario: scenario_027
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48677.1
      cavs: 2
      moving: 24
      parked: 203
      distractors: 93
      rsu: true
      thinned_parked: 0
    - scenario: scenario_028
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 47948.2
      cavs: 2
      moving: 27
      parked: 138
      distractors: 41
      rsu: true
      thinned_parked: 0
    - scenario: scenario_029
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49904.6
      cavs: 2
      moving: 24
      parked: 162
      distractors: 51
      rsu: true
      thinned_parked: 0
    - scenario: scenario_030
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50906.3
      cavs: 2
      moving: 36
      parked: 241
      distractors: 35
      rsu: true
      thinned_parked: 0
    - scenario: scenario_031
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48860.2
      cavs: 2
      moving: 25
      parked: 185
      distractors: 75
      rsu: true
      thinned_parked: 0
    - scenario: scenario_032
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49739.3
      cavs: 2
      moving: 24
      parked: 147
      distractors: 62
      rsu: true
      thinned_parked: 0
    - scenario: scenario_033
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48707.6
      cavs: 2
      moving: 31
      parked: 127
      distractors: 58
      rsu: true
      thinned_parked: 0
    - scenario: scenario_034
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50923.9
      cavs: 2
      moving: 34
      parked: 204
      distractors: 76
      rsu: true
      thinned_parked: 0
    - scenario: scenario_035
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49834.1
      cavs: 2
      moving: 30
      parked: 259
      distractors: 43
      rsu: true
      thinned_parked: 0
    - scenario: scenario_036
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50457.2
      cavs: 2
      moving: 24
      parked: 183
      distractors: 53
      rsu: true
      thinned_parked: 0
    - scenario: scenario_037
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48283.1
      cavs: 2
      moving: 22
      parked: 174
      distractors: 43
      rsu: true
      thinned_parked: 0
    - scenario: scenario_038
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49521.8
      cavs: 2
      moving: 26
      parked: 190
      distractors: 46
      rsu: true
      thinned_parked: 0
    - scenario: scenario_039
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49596.4
      cavs: 2
      moving: 26
      parked: 178
      distractors: 105
      rsu: true
      thinned_parked: 0
    - scenario: scenario_040
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50418.5
      cavs: 2
      moving: 31
      parked: 453
      distractors: 56
      rsu: true
      thinned_parked: 0
    - scenario: scenario_041
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 47521.9
      cavs: 2
      moving: 30
      parked: 376
      distractors: 41
      rsu: true
      thinned_parked: 0
    - scenario: scenario_042
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49609.1
      cavs: 2
      moving: 27
      parked: 378
      distractors: 53
      rsu: true
      thinned_parked: 0
    - scenario: scenario_043
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50265.3
      cavs: 2
      moving: 30
      parked: 417
      distractors: 33
      rsu: true
      thinned_parked: 0
    - scenario: scenario_044
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50584.9
      cavs: 2
      moving: 31
      parked: 204
      distractors: 56
      rsu: true
      thinned_parked: 0
    - scenario: scenario_045
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50180.1
      cavs: 2
      moving: 27
      parked: 101
      distractors: 51
      rsu: true
      thinned_parked: 0
    - scenario: scenario_046
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49768.7
      cavs: 2
      moving: 23
      parked: 296
      distractors: 37
      rsu: true
      thinned_parked: 26
    - scenario: scenario_047
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 51703.3
      cavs: 2
      moving: 29
      parked: 92
      distractors: 16
      rsu: true
      thinned_parked: 0
    - scenario: scenario_048
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50055.1
      cavs: 2
      moving: 32
      parked: 47
      distractors: 67
      rsu: true
      thinned_parked: 0
    - scenario: scenario_049
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50722.0
      cavs: 2
      moving: 31
      parked: 62
      distractors: 15
      rsu: true
      thinned_parked: 0
    - scenario: scenario_050
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49668.2
      cavs: 2
      moving: 22
      parked: 259
      distractors: 44
      rsu: true
      thinned_parked: 0
    - scenario: scenario_051
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48858.4
      cavs: 2
      moving: 25
      parked: 231
      distractors: 40
      rsu: true
      thinned_parked: 0
    - scenario: scenario_052
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49956.0
      cavs: 2
      moving: 30
      parked: 101
      distractors: 56
      rsu: true
      thinned_parked: 0
    - scenario: scenario_053
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49508.8
      cavs: 2
      moving: 30
      parked: 205
      distractors: 33
      rsu: true
      thinned_parked: 0
    - scenario: scenario_054
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48825.3
      cavs: 2
      moving: 31
      parked: 55
      distractors: 21
      rsu: true
      thinned_parked: 0
    - scenario: scenario_055
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50259.2
      cavs: 2
      moving: 27
      parked: 103
      distractors: 76
      rsu: true
      thinned_parked: 0
    - scenario: scenario_056
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50256.2
      cavs: 2
      moving: 25
      parked: 164
      distractors: 36
      rsu: true
      thinned_parked: 0
    - scenario: scenario_057
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 47846.1
      cavs: 2
      moving: 23
      parked: 248
      distractors: 69
      rsu: true
      thinned_parked: 0
    - scenario: scenario_058
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48489.7
      cavs: 2
      moving: 29
      parked: 180
      distractors: 74
      rsu: true
      thinned_parked: 0
    - scenario: scenario_059
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 52525.9
      cavs: 2
      moving: 36
      parked: 59
      distractors: 49
      rsu: true
      thinned_parked: 0
    - scenario: scenario_060
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49247.9
      cavs: 2
      moving: 31
      parked: 200
      distractors: 68
      rsu: true
      thinned_parked: 0
    - scenario: scenario_061
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50579.9
      cavs: 2
      moving: 23
      parked: 276
      distractors: 82
      rsu: true
      thinned_parked: 0
    - scenario: scenario_062
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 51231.4
      cavs: 2
      moving: 33
      parked: 108
      distractors: 35
      rsu: true
      thinned_parked: 0
    - scenario: scenario_063
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49995.8
      cavs: 2
      moving: 25
      parked: 313
      distractors: 76
      rsu: true
      thinned_parked: 0
    - scenario: scenario_064
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49588.3
      cavs: 2
      moving: 24
      parked: 226
      distractors: 26
      rsu: true
      thinned_parked: 0
    - scenario: scenario_065
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 51221.4
      cavs: 2
      moving: 32
      parked: 276
      distractors: 56
      rsu: true
      thinned_parked: 0
    - scenario: scenario_066
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49650.3
      cavs: 2
      moving: 33
      parked: 269
      distractors: 62
      rsu: true
      thinned_parked: 0
    - scenario: scenario_067
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50415.1
      cavs: 2
      moving: 32
      parked: 265
      distractors: 64
      rsu: true
      thinned_parked: 0
    - scenario: scenario_068
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49286.3
      cavs: 2
      moving: 24
      parked: 230
      distractors: 37
      rsu: true
      thinned_parked: 0
    - scenario: scenario_069
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49777.2
      cavs: 2
      moving: 33
      parked: 198
      distractors: 31
      rsu: true
      thinned_parked: 0
    - scenario: scenario_070
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50191.8
      cavs: 2
      moving: 32
      parked: 142
      distractors: 49
      rsu: true
      thinned_parked: 0
    - scenario: scenario_071
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50048.9
      cavs: 2
      moving: 25
      parked: 86
      distractors: 50
      rsu: true
      thinned_parked: 0
    - scenario: scenario_072
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49989.9
      cavs: 2
      moving: 34
      parked: 206
      distractors: 140
      rsu: true
      thinned_parked: 0
    - scenario: scenario_073
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48184.6
      cavs: 2
      moving: 29
      parked: 204
      distractors: 80
      rsu: true
      thinned_parked: 0
    - scenario: scenario_074
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49265.7
      cavs: 2
      moving: 31
      parked: 156
      distractors: 59
      rsu: true
      thinned_parked: 0
    - scenario: scenario_075
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49746.8
      cavs: 2
      moving: 24
      parked: 186
      distractors: 32
      rsu: true
      thinned_parked: 0
    - scenario: scenario_076
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48468.0
      cavs: 2
      moving: 25
      parked: 239
      distractors: 82
      rsu: true
      thinned_parked: 0
    - scenario: scenario_077
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 51847.9
      cavs: 2
      moving: 29
      parked: 130
      distractors: 27
      rsu: true
      thinned_parked: 0
    - scenario: scenario_078
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48162.8
      cavs: 2
      moving: 26
      parked: 143
      distractors: 32
      rsu: true
      thinned_parked: 0
    - scenario: scenario_079
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49489.7
      cavs: 2
      moving: 22
      parked: 141
      distractors: 35
      rsu: true
      thinned_parked: 0
    - scenario: scenario_080
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 51059.3
      cavs: 2
      moving: 29
      parked: 250
      distractors: 55
      rsu: true
      thinned_parked: 0
    - scenario: scenario_081
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49282.6
      cavs: 2
      moving: 23
      parked: 130
      distractors: 38
      rsu: true
      thinned_parked: 0
    - scenario: scenario_082
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49186.1
      cavs: 2
      moving: 23
      parked: 159
      distractors: 31
      rsu: true
      thinned_parked: 0
    - scenario: scenario_083
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 51688.8
      cavs: 2
      moving: 36
      parked: 189
      distractors: 27
      rsu: true
      thinned_parked: 0
    - scenario: scenario_084
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49323.9
      cavs: 2
      moving: 31
      parked: 463
      distractors: 46
      rsu: true
      thinned_parked: 0
    - scenario: scenario_085
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50233.9
      cavs: 2
      moving: 22
      parked: 276
      distractors: 63
      rsu: true
      thinned_parked: 0
    - scenario: scenario_086
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50227.1
      cavs: 2
      moving: 28
      parked: 160
      distractors: 60
      rsu: true
      thinned_parked: 0
    - scenario: scenario_087
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 51804.7
      cavs: 2
      moving: 32
      parked: 239
      distractors: 27
      rsu: true
      thinned_parked: 0
    - scenario: scenario_088
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50355.3
      cavs: 2
      moving: 34
      parked: 190
      distractors: 62
      rsu: true
      thinned_parked: 0
    - scenario: scenario_089
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49118.8
      cavs: 2
      moving: 28
      parked: 305
      distractors: 61
      rsu: true
      thinned_parked: 0
    - scenario: scenario_090
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50342.1
      cavs: 2
      moving: 33
      parked: 226
      distractors: 30
      rsu: true
      thinned_parked: 0
    - scenario: scenario_091
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48128.8
      cavs: 2
      moving: 36
      parked: 199
      distractors: 55
      rsu: true
      thinned_parked: 0
    - scenario: scenario_092
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48046.3
      cavs: 2
      moving: 25
      parked: 142
      distractors: 56
      rsu: true
      thinned_parked: 0
    - scenario: scenario_093
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48679.1
      cavs: 2
      moving: 23
      parked: 386
      distractors: 77
      rsu: true
      thinned_parked: 0
    - scenario: scenario_094
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 51006.2
      cavs: 2
      moving: 26
      parked: 165
      distractors: 60
      rsu: true
      thinned_parked: 0
    - scenario: scenario_095
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49955.4
      cavs: 2
      moving: 26
      parked: 493
      distractors: 73
      rsu: true
      thinned_parked: 0
    - scenario: scenario_096
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49733.0
      cavs: 2
      moving: 24
      parked: 225
      distractors: 33
      rsu: true
      thinned_parked: 0
    - scenario: scenario_097
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 52216.9
      cavs: 2
      moving: 25
      parked: 58
      distractors: 25
      rsu: true
      thinned_parked: 0
    - scenario: scenario_098
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48411.5
      cavs: 2
      moving: 34
      parked: 178
      distractors: 56
      rsu: true
      thinned_parked: 0
    - scenario: scenario_099
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49153.2
      cavs: 2
      moving: 25
      parked: 136
      distractors: 36
      rsu: true
      thinned_parked: 0
    visibility:
      opv2v_range: {gt_vehicles: 64842, gt_per_frame_mean: 32.42, gt_per_frame_max: 90,
        share_ego_below_5: 0.4332, share_fused_below_5: 0.1297, share_recovered_by_fusion: 0.3035}
      square_51m: {gt_vehicles: 41302, gt_per_frame_mean: 20.65, gt_per_frame_max: 83,
        share_ego_below_5: 0.2632, share_fused_below_5: 0.0191, share_recovered_by_fusion: 0.244}
  validate:
    seed: 2
    scenarios: 10
    frames_per_scenario: 15
    frames: 150
    scans: 450
    scenario_list:
    - scenario: scenario_000
      frames: 15
      agents: [1000, 1001, 9000]
      points_per_scan: 48893.4
      cavs: 2
      moving: 33
      parked: 336
      distractors: 57
      rsu: true
      thinned_parked: 0
    - scenario: scenario_001
      frames: 15
      agents: [1000, 1001, 9000]
      points_per_scan: 47948.1
      cavs: 2
      moving: 28
      parked: 144
      distractors: 85
      rsu: true
      thinned_parked: 0
    - scenario: scenario_002
      frames: 15
      agents: [1000, 1001, 9000]
      points_per_scan: 49734.0
      cavs: 2
      moving: 27
      parked: 394
      distractors: 56
      rsu: true
      thinned_parked: 0
    - scenario: scenario_003
      frames: 15
      agents: [1000, 1001, 9000]
      points_per_scan: 49690.4
      cavs: 2
      moving: 28
      parked: 526
      distractors: 33
      rsu: true
      thinned_parked: 0
    - scenario: scenario_004
      frames: 15
      agents: [1000, 1001, 9000]
      points_per_scan: 49127.1
      cavs: 2
      moving: 29
      parked: 81
      distractors: 28
      rsu: true
      thinned_parked: 0
    - scenario: scenario_005
      frames: 15
      agents: [1000, 1001, 9000]
      points_per_scan: 48922.5
      cavs: 2
      moving: 24
      parked: 148
      distractors: 13
      rsu: true
      thinned_parked: 0
    - scenario: scenario_006
      frames: 15
      agents: [1000, 1001, 9000]
      points_per_scan: 48108.7
      cavs: 2
      moving: 29
      parked: 300
      distractors: 68
      rsu: true
      thinned_parked: 0
    - scenario: scenario_007
      frames: 15
      agents: [1000, 1001, 9000]
      points_per_scan: 50880.8
      cavs: 2
      moving: 31
      parked: 173
      distractors: 58
      rsu: true
      thinned_parked: 0
    - scenario: scenario_008
      frames: 15
      agents: [1000, 1001, 9000]
      points_per_scan: 51674.0
      cavs: 2
      moving: 27
      parked: 128
      distractors: 47
      rsu: true
      thinned_parked: 0
    - scenario: scenario_009
      frames: 15
      agents: [1000, 1001, 9000]
      points_per_scan: 49307.4
      cavs: 2
      moving: 24
      parked: 371
      distractors: 64
      rsu: true
      thinned_parked: 0
    visibility:
      opv2v_range: {gt_vehicles: 5561, gt_per_frame_mean: 37.07, gt_per_frame_max: 75,
        share_ego_below_5: 0.3357, share_fused_below_5: 0.1052, share_recovered_by_fusion: 0.2305}
      square_51m: {gt_vehicles: 4083, gt_per_frame_mean: 27.22, gt_per_frame_max: 62,
        share_ego_below_5: 0.2123, share_fused_below_5: 0.0157, share_recovered_by_fusion: 0.1967}
  test:
    seed: 3
    scenarios: 15
    frames_per_scenario: 20
    frames: 300
    scans: 900
    scenario_list:
    - scenario: scenario_000
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49583.5
      cavs: 2
      moving: 30
      parked: 220
      distractors: 39
      rsu: true
      thinned_parked: 0
    - scenario: scenario_001
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50301.0
      cavs: 2
      moving: 27
      parked: 171
      distractors: 29
      rsu: true
      thinned_parked: 0
    - scenario: scenario_002
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50358.3
      cavs: 2
      moving: 34
      parked: 140
      distractors: 66
      rsu: true
      thinned_parked: 0
    - scenario: scenario_003
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 51920.8
      cavs: 2
      moving: 22
      parked: 331
      distractors: 72
      rsu: true
      thinned_parked: 0
    - scenario: scenario_004
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 49408.9
      cavs: 2
      moving: 32
      parked: 354
      distractors: 57
      rsu: true
      thinned_parked: 0
    - scenario: scenario_005
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 47844.7
      cavs: 2
      moving: 25
      parked: 105
      distractors: 53
      rsu: true
      thinned_parked: 0
    - scenario: scenario_006
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48145.6
      cavs: 2
      moving: 26
      parked: 154
      distractors: 46
      rsu: true
      thinned_parked: 0
    - scenario: scenario_007
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 51395.2
      cavs: 2
      moving: 27
      parked: 138
      distractors: 40
      rsu: true
      thinned_parked: 0
    - scenario: scenario_008
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50424.7
      cavs: 2
      moving: 26
      parked: 151
      distractors: 60
      rsu: true
      thinned_parked: 0
    - scenario: scenario_009
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50397.1
      cavs: 2
      moving: 30
      parked: 361
      distractors: 80
      rsu: true
      thinned_parked: 0
    - scenario: scenario_010
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 47798.1
      cavs: 2
      moving: 25
      parked: 109
      distractors: 43
      rsu: true
      thinned_parked: 0
    - scenario: scenario_011
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50456.7
      cavs: 2
      moving: 30
      parked: 309
      distractors: 71
      rsu: true
      thinned_parked: 0
    - scenario: scenario_012
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50852.5
      cavs: 2
      moving: 27
      parked: 154
      distractors: 64
      rsu: true
      thinned_parked: 0
    - scenario: scenario_013
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 48883.9
      cavs: 2
      moving: 36
      parked: 144
      distractors: 53
      rsu: true
      thinned_parked: 0
    - scenario: scenario_014
      frames: 20
      agents: [1000, 1001, 9000]
      points_per_scan: 50420.4
      cavs: 2
      moving: 34
      parked: 381
      distractors: 69
      rsu: true
      thinned_parked: 0
    visibility:
      opv2v_range: {gt_vehicles: 9010, gt_per_frame_mean: 30.03, gt_per_frame_max: 67,
        share_ego_below_5: 0.4648, share_fused_below_5: 0.1138, share_recovered_by_fusion: 0.3511}
      square_51m: {gt_vehicles: 5298, gt_per_frame_mean: 17.66, gt_per_frame_max: 57,
        share_ego_below_5: 0.2697, share_fused_below_5: 0.0157, share_recovered_by_fusion: 0.2541}
run: {seconds: 240.4, workers: 2}
