# The ten-task campaign's budget curves (issue 27, item 1): the state policy on all ten tasks to 3,000
# optimizer steps, an EMA snapshot every 250 steps (eval.snapshots 12), each rolled out on the 20 curve
# seeds 400000.. (neither the protocol's 100000.. nor the check seeds 200000..; nothing scored in the
# table is chosen on them). Everything else is params.yaml's default. Run through the stage scripts:
#   .venv/bin/python scripts/campaign.py --params results/ten-task/budget-params.yaml \
#       --out results/ten-task/budget --work data/ten-task/budget --commit
tasks:
  disassemble-v3: {train_steps: 3000}
  peg-unplug-side-v3: {train_steps: 3000}
  pick-out-of-hole-v3: {train_steps: 3000}
  shelf-place-v3: {train_steps: 3000}
  reach-v3: {train_steps: 3000}
  soccer-v3: {train_steps: 3000}
  sweep-into-v3: {train_steps: 3000}
  hand-insert-v3: {train_steps: 3000}
  pick-place-v3: {train_steps: 3000}
  stick-pull-v3: {train_steps: 3000}

env:
  cameras: [corner, corner2, corner3]   # the V views every method records
  image_size: 112                       # pixels, square; VGGT needs a multiple of 14 (see encoder.image_size)
  fast_render: true                     # MSAA, shadows and reflections off
  max_depth: 3.0                        # metres; the background beyond is stored as depth 0

point_cloud:                            # DP3's input
  cameras: [corner2]
  num_points: 512
  use_rgb: false
  workspace_min: [-0.6, 0.25, -0.01]    # metres, world frame; the table top is z = 0
  workspace_max: [0.6, 1.0, 0.6]
  presample: 8192

demos:
  n_episodes: 10             # paper: 10 scripted demos per task
  max_attempts: 50           # running out of attempts is an error naming how many succeeded
  min_success_steps: 5       # keep an episode only if it is successful for at least this many steps
  max_steps: 300
  stop_after_success: 20     # stop 20 steps after the first success (null: run to max_steps)
  seed: 0                    # attempt i uses episode seed seed + i
  chunk_steps: 100
  workers: 2                 # processes rendering kept episodes in parallel (one per core)

encoder:                     # the frozen VGGT aggregator (tokens stage, FTR, bench)
  arch: cpu-small            # preset of vggtdp.encoders.vggt (vggt-1b: the official model)
  checkpoint: models/pretrained/cpu-small-geometry.safetensors  # the pretrain stage's output (kept in git);
                             # any .pt/.safetensors in the official layout, or hf://facebook/VGGT-1B/model.pt
                             # (with arch vggt-1b); null: seeded random weights, labelled "random-seed-N"
  seed: 0
  image_size: 112            # views are resized to this; a multiple of 14
  layer: -1                  # aggregator layer whose tokens are used (-1: the last)
  keep_register_tokens: false
  view_mode: joint           # joint: the V views are the S frames of one aggregator call (the paper)
  dtype: auto                # auto: bf16 autocast where fast (AMX CPUs, CUDA), else fp32
  cameras: null              # views fed to the encoder (null: all of env.cameras)
  batch_size: 32             # frames per call when precomputing tokens
  device: auto
  threads: 2                 # torch threads of the tokens stage (the only process running then)

augment:                     # the token methods' training frames, as DP's random crops (tokens@, train_on_tokens@)
  shifted_copies: 0          # per demo frame also this many token copies of its views shifted by up to shift_px
                             # pixels (edges repeated); training draws one of the 1 + K per sample (0: none, the paper)
  shift_px: 6                # the largest shift per axis, in rendered pixels (DP's crop_ratio 0.9 leaves it 11)

policy:                      # the diffusion policy all methods share (paper: down_dims [512, 1024, 2048])
  horizon: 16
  n_obs_steps: 2
  n_action_steps: 8          # <= horizon - n_obs_steps + 1
  down_dims: [64, 128, 256]  # a CPU-sized FiLM 1D U-Net
  kernel_size: 5
  n_groups: 8
  diffusion_step_embed_dim: 128
  num_train_timesteps: 100
  num_inference_steps: 10    # DDIM
  beta_schedule: squaredcos_cap_v2
  clip_sample: true
  prediction_type: sample    # or epsilon; sample (the public VGGT-DP code) learns faster on a CPU budget

methods:
  state:
    feature_dim: 64

pipeline:
  token_methods: []
  demo_methods: [state]

train:                       # paper: 3000 epochs, batch 128, lr 1e-4, 500 warm-up steps
  epochs: 20
  batch_size: 64
  lr: 3.0e-4                 # CPU profile: a few hundred steps, so a higher rate and a short warm-up
  betas: [0.95, 0.999]
  eps: 1.0e-8
  weight_decay: 1.0e-6
  warmup_steps: 50
  ema_power: 0.75
  ema_max_decay: 0.9999
  checkpoint_every: 5        # epochs; a killed stage resumes from the latest checkpoint
  seeds: [0]                 # one training run per seed (paper: [0, 1, 2])
  threads: 1                 # one core: the campaign may share the machine
  device: auto
  precision: fp32            # bf16: autocast forward, 1.0-1.7x the samples/s of fp32 on an AMX CPU, but 12-35x
                             # slower where it is emulated (AVX2-only CPUs; it warns): docs/diagnostics.md
  log_every: 10

eval:                        # the paper's protocol (every 200 epochs, 20 episodes, top-5 mean)
  n_episodes: 20
  max_steps: 200
  every_epochs: 20
  snapshots: 12              # every 250 of the 3,000 steps
  top_k: 5
  n_envs: 2                  # parallel env processes
  seed: 400000               # the curve seeds
  demo_episodes: 0
  check_episodes: 0
  check_seed: 200000
  diagnostics: false
  video_episodes: 0
  device: auto
  threads: 1

viewpoint:                   # per-step camera orientation noise of +-degrees (paper: stick-pull)
  task: stick-pull-v3
  method: state
  degrees: [0, 5, 10, 15]
  cameras: null              # null: every camera the policy sees
  n_episodes: 20

diagnose:                    # where the episode's information is lost (docs/diagnostics.md): probe@<task>, eval
  n_episodes: 100            # first frames of new episodes (seeds seed ...), one row per episode
  train_fraction: 0.75       # probes are fitted on the first 75 % and scored (R^2) on the rest
  seed: 300000
  projector_steps: 200       # training steps of the projector-shaped probe (0: skip it)
  threads: 2

bench:                       # encoder latency with/without FTR; the paper's grid: batch_sizes [1, 2, 4, ..., 128]
  n_obs_steps: [1, 2, 3, 4, 5, 6]
  batch_sizes: [1, 2, 4, 8, 16, 32]
  warmup: 1
  repeats: 3
  threads: 2

tracking:
  uri: null                  # null: $MLFLOW_TRACKING_URI, else sqlite:///mlflow.db in the project root
  experiment: vggtdp

pretrain:                    # geometry pretraining of encoder.arch on multi-view renders (stage `pretrain`)
  arch: cpu-small
  tasks: [disassemble-v3, peg-unplug-side-v3, pick-out-of-hole-v3, shelf-place-v3, reach-v3, soccer-v3,
          sweep-into-v3, hand-insert-v3, pick-place-v3, stick-pull-v3]
  cameras: [corner, corner2, corner3, corner4, topview]   # each view: one of these, moved and turned at random
  views_per_scene: 4         # rendered per scene; training draws min_views..views_per_scene of them per step
  min_views: 2
  image_size: 112
  max_depth: 3.0             # metres; farther pixels get no depth supervision
  position_jitter: 0.1       # metres, uniform per axis
  rotation_jitter: 15.0      # degrees, uniform roll, pitch and yaw
  episodes_per_task: 40      # objects placed by the task's random reset; arm driven by ...
  action_noise: 0.3          # ... the expert plus Gaussian noise of this std, or
  random_action_episodes: 0.3  # (this fraction of episodes) by smoothed random actions
  frames_per_episode: 8      # scenes per episode, at random steps below max_episode_steps
  max_episode_steps: 200
  heldout_episodes: 4        # per task: the last 4 episodes are the held-out split
  seed: 1000000              # episode seeds, apart from demo and evaluation seeds
  workers: 2                 # render processes
  steps: 3700                # training steps (16-19 minutes in bf16 on 2 cores, with the machine's speed)
  low_res_fraction: 0.75     # the first 75 % of the steps see the scenes resized by low_res_scale (84 px):
  low_res_scale: 0.75        # 0.7x the time per step; the last steps are at image_size (issue 7 notes)
  batch_size: 8              # scenes per step
  lr: 5.0e-4
  weight_decay: 0.05
  warmup_steps: 100
  camera_weight: 2.0         # loss = camera_weight * camera loss + depth_weight * depth loss
  rotation_weight: 4.0       # camera loss = |dT| + rotation_weight * |dq| + |dfov| (means over components)
  depth_weight: 1.0
  gradient_weight: 1.0       # depth loss: |d - d*| + gradient_weight * |grad d - grad d*|, confidence-weighted
  confidence_alpha: 0.05     # ... - alpha * log(confidence)
  depth_layers: [0, 1, 2, 3] # aggregator layers the depth head reads
  head_features: 64
  camera_hidden: 256
  camera_attention_pool: false  # the camera head also attends over its view's patch tokens
  camera_per_view: true      # each view's pose in a scene frame the model learns, composed to the relative
                             # encoding: 10.7 vs 17.4 degrees after 600 steps (issue 7 notes)
  camera_rays: true          # a ray head (an MLP of camera_hidden) predicts each patch's ray direction and the
                             # rotation is fitted to the rays: 8.5-9.5 vs 11.1-11.6 degrees after 600 steps
  ray_weight: 64.0           # loss += ray_weight * L1 of the unit ray directions
  dtype: bf16                # bf16 matmuls and depth-head convolutions, float32 attention, camera head and
                             # losses: 1.3-1.5x faster than fp32 on an AMX CPU (issue 7 notes), far slower on
                             # AVX2-only CPUs (it warns; use auto there); auto = bf16 on AMX CPUs only
  threads: 2
  checkpoint_every: 200      # steps; a killed stage resumes from data/pretrain/*_state.pt
  log_every: 20
  eval_batch_size: 4
  baseline_steps: 800        # baseline: heads trained on the frozen random-weight aggregator
  init_seed: 0               # = encoder.seed: the baseline's random weights are the pipeline's random default
  probe:                     # frozen tokens -> end-effector and object positions, ridge regression
    task: stick-pull-v3
    cameras: [corner, corner2, corner3]
    train_episodes: 2        # few training frames
    test_episodes: 4
    frame_stride: 4
    max_steps: 200
    token_grids: [1, 2, 4]   # patch tokens pooled to g x g per view; chosen per target by cross-validation
    pixel_sizes: [4, 8, 16]  # raw-pixel baseline: views resized to s x s; chosen the same way
    seed: 900000
