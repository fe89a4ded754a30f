# Lever 'goal_object_frames_only_seeds_23' of results/precision/levers.yaml, written by scripts/precision.py: params.yaml, the file's base and {'methods': {'vggt_dp': {'goal_estimator': 'frames', 'estimate_object': True, 'token_condition': False}}, 'goal_frames': {'episodes': 500}, 'train': {'seeds': [2, 3]}, 'eval': {'seed': 600000}}; budgets from results/ten-task/budget/budget.json.
tasks:
  reach-v3:
    train_steps: 1000
  stick-pull-v3:
    train_steps: 2250
  pick-out-of-hole-v3:
    train_steps: 2250
env:
  cameras:
  - corner
  - corner2
  - corner3
  image_size: 112
  fast_render: true
  max_depth: 3.0
point_cloud:
  cameras:
  - corner2
  num_points: 512
  use_rgb: false
  workspace_min:
  - -0.6
  - 0.25
  - -0.01
  workspace_max:
  - 0.6
  - 1.0
  - 0.6
  presample: 8192
demos:
  n_episodes: 10
  max_attempts: 50
  min_success_steps: 5
  max_steps: 300
  stop_after_success: 20
  seed: 0
  chunk_steps: 100
  workers: 2
  view_augment:
    copies: 0
    degrees: 10.0
    position: 0.05
encoder:
  arch: cpu-small
  checkpoint: models/pretrained/cpu-small-geometry.safetensors
  seed: 0
  image_size: 112
  layer: -1
  keep_register_tokens: false
  view_mode: joint
  dtype: auto
  cameras: null
  batch_size: 32
  device: auto
  threads: 1
augment:
  shifted_copies: 0
  shift_px: 6
policy:
  horizon: 16
  n_obs_steps: 2
  n_action_steps: 8
  down_dims:
  - 64
  - 128
  - 256
  kernel_size: 5
  n_groups: 8
  diffusion_step_embed_dim: 128
  num_train_timesteps: 100
  num_inference_steps: 10
  beta_schedule: squaredcos_cap_v2
  clip_sample: true
  prediction_type: sample
methods:
  vggt_dp:
    width: 128
    layers: 2
    heads: 4
    condition_dim: 64
    proprio_dim: 64
    prune_ratio: 0.5
    prune_at_inference: false
    proprio_loss_weight: 1.0
    token_norm: center
    pool: mean
    patch_pool: 1
    position_embed: false
    pool_coordinates: false
    keypoints: 0
    keypoint_loss_weight: 1.0
    keypoint_channels: 16
    keypoint_frame: image
    goal_estimator: frames
    estimate_object: true
    token_condition: false
  dp:
    cameras:
    - corner2
    feature_dim: 64
    pool: spatial_softmax
    num_keypoints: 32
    crop_ratio: 0.9
    widths:
    - 16
    - 32
    - 64
    - 128
    share_backbone: false
  dp3:
    out_dim: 64
    state_feature_dim: 64
    use_rgb: false
    normalize_points: false
  state:
    feature_dim: 64
  vinn:
    k: 5
    distance: euclidean
    temperature: 1.0
  vinn_state:
    k: 5
    distance: euclidean
    temperature: 1.0
pipeline:
  token_methods:
  - vggt_dp
  demo_methods:
  - dp
  - dp3
  - state
train:
  epochs: 20
  batch_size: 64
  lr: 0.0003
  betas:
  - 0.95
  - 0.999
  eps: 1.0e-08
  weight_decay: 1.0e-06
  warmup_steps: 50
  ema_power: 0.75
  ema_max_decay: 0.9999
  checkpoint_every: 5
  seeds:
  - 2
  - 3
  threads: 1
  device: auto
  precision: fp32
  log_every: 10
  view_draw: window
eval:
  n_episodes: 20
  max_steps: 200
  every_epochs: 20
  snapshots: 1
  top_k: 1
  n_envs: 2
  seed: 600000
  fresh_seeds: false
  demo_episodes: 10
  check_episodes: 0
  check_seed: 200000
  diagnostics: false
  video_episodes: 2
  n_action_steps: null
  device: auto
  threads: 1
viewpoint:
  task: reach-v3
  method: vggt_dp
  degrees:
  - 0
  - 5
  - 10
  - 15
  offsets: []
  cameras: null
  calibrated: true
  n_episodes: 20
diagnose:
  n_episodes: 100
  train_fraction: 0.75
  seed: 300000
  projector_steps: 200
  threads: 2
goal_frames:
  episodes: 500
  frames_per_episode: 4
  random_steps: 10
  seed: 3000000
bench:
  n_obs_steps:
  - 1
  - 2
  - 3
  - 4
  - 5
  - 6
  batch_sizes:
  - 1
  - 2
  - 4
  - 8
  - 16
  - 32
  warmup: 1
  repeats: 3
  threads: 2
tracking:
  uri: null
  experiment: vggtdp
pretrain:
  arch: cpu-small
  tasks:
  - disassemble-v3
  - peg-unplug-side-v3
  - pick-out-of-hole-v3
  - shelf-place-v3
  - reach-v3
  - soccer-v3
  - sweep-into-v3
  - hand-insert-v3
  - pick-place-v3
  - stick-pull-v3
  cameras:
  - corner
  - corner2
  - corner3
  - corner4
  - topview
  views_per_scene: 4
  min_views: 2
  image_size: 112
  max_depth: 3.0
  position_jitter: 0.1
  rotation_jitter: 15.0
  episodes_per_task: 40
  action_noise: 0.3
  random_action_episodes: 0.3
  frames_per_episode: 8
  max_episode_steps: 200
  heldout_episodes: 4
  seed: 1000000
  workers: 2
  steps: 3700
  low_res_fraction: 0.75
  low_res_scale: 0.75
  batch_size: 8
  lr: 0.0005
  weight_decay: 0.05
  warmup_steps: 100
  camera_weight: 2.0
  rotation_weight: 4.0
  depth_weight: 1.0
  gradient_weight: 1.0
  confidence_alpha: 0.05
  depth_layers:
  - 0
  - 1
  - 2
  - 3
  head_features: 64
  camera_hidden: 256
  camera_attention_pool: false
  camera_per_view: true
  camera_rays: true
  ray_weight: 64.0
  dtype: bf16
  threads: 2
  checkpoint_every: 200
  log_every: 20
  eval_batch_size: 4
  baseline_steps: 800
  init_seed: 0
  probe:
    task: stick-pull-v3
    cameras:
    - corner
    - corner2
    - corner3
    train_episodes: 2
    test_episodes: 4
    frame_stride: 4
    max_steps: 200
    token_grids:
    - 1
    - 2
    - 4
    pixel_sizes:
    - 4
    - 8
    - 16
    seed: 900000
