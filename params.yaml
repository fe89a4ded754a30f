# Every knob of the pipeline. Parsed and validated by vggtdp/config.py (its dataclasses document each key).
# Per-task overrides of `demos` go under the task's name, and `train_steps`, the task's training budget in
# optimizer steps (null: train.epochs); changing one reruns only that task's stages.
# The CPU default is a slice of the ten-task campaign (results/ten-task): disassemble at the campaign's budget
# (1,000 steps) for VGGT-DP, DP and the state policy, the one slice where the methods lie apart outside the
# intervals at CPU scale (with setup 42 minutes on a 2-core AMX CPU, 57 on AVX2 only: README). Others as experiments, e.g.
# DP3 too (`pipeline` names what runs; every method's knobs stay under `methods`), or another task:
#   dvc exp run -S 'pipeline.demo_methods=[dp,dp3,state]'
#   dvc exp run -S '+tasks.pick-out-of-hole-v3={train_steps: 2250}'
tasks:
  disassemble-v3:
    train_steps: 1000        # the ten-task campaign's budget for it (results/ten-task/budget)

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
  view_augment:              # viewpoint augmentation: every frame also rendered from moved cameras
    copies: 0                # K poses per camera, each held for its episode (0: none, the paper)
    degrees: 10.0            # each copy's roll, pitch and yaw uniform in +-degrees
    position: 0.05           # and its offset on each world axis uniform in +-position (metres)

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

methods:                     # a method = an observation encoder and its settings
  vggt_dp:
    width: 128               # projector Transformer width
    layers: 2
    heads: 4
    condition_dim: 64        # C_t
    proprio_dim: 64
    prune_ratio: 0.5         # r_prune: patch tokens dropped per view in training (camera token kept)
    prune_at_inference: false
    proprio_loss_weight: 1.0 # lambda of the proprioception reconstruction loss
    token_norm: center       # center: minus each slot's training mean; none: tokens as the aggregator gives them (paper)
                             # (center: reach 40 % against 12 %, demos 75 % against 15 %, outside the intervals:
                             #  docs/diagnostics.md "Centred tokens, the default")
    pool: mean               # tokens -> one vector: mean (paper) or attention (a learned query per head)
    patch_pool: 1            # k: each view's 8 x 8 patch grid average-pooled over k x k blocks before pruning
                             # (1: off, the paper; 2: 16 patches a view, a cheaper step: results/precision)
    position_embed: false    # a learned embedding per view and token slot, so the projector knows where a centred
    pool_coordinates: false   # attention pooling also pools each token's patch centre (needs pool: attention)
    keypoints: 0             # goal keypoints from pixels: a conv stem's soft-argmax points per view join the
                             # condition (0: off, the paper; docs/pipeline.md)
    keypoint_loss_weight: 1.0  # training only: pulls each view's first keypoint onto the goal's pixel
    keypoint_channels: 16    # the stem's width
    keypoint_frame: image    # or hand: each keypoint minus the hand's pixel (proprioception through the fixed calibration)
    goal_estimator: none     # or frames (the goal_frames stage's), demos (the control)
    estimate_object: false   # the estimator also estimates the object's position (needs goal_estimator)
    token_condition: true    # C_t in the condition; false: views only through the goal estimate / keypoints
                             # token sits in its view (false: the paper's projector; results/precision)
  # The baselines, on the same train/eval/report stages. They train their encoders end to end, which a
  # 2-core CPU cannot afford at the paper's size (DP's three full-width ResNet-18s: about 11 s per batch
  # of 64), so the CPU default gives DP one camera and a quarter-width ResNet-18 (the paper's:
  # cameras null, widths [64, 128, 256, 512]); DP3 is the paper's encoder on 512 points.
  dp:
    cameras: [corner2]       # null: env.cameras
    feature_dim: 64
    pool: spatial_softmax
    num_keypoints: 32
    crop_ratio: 0.9          # random crops in training, centre crop in evaluation
    widths: [16, 32, 64, 128]  # ResNet-18 topology at quarter width (CPU budget)
    share_backbone: false
  dp3:
    out_dim: 64
    state_feature_dim: 64
    use_rgb: false
    normalize_points: false  # min-max normalise the points per coordinate, as DP3's code does
  state:                     # the ceiling: MetaWorld's full 39-d state (object and goal positions included),
    feature_dim: 64          # same U-Net, trainer and evaluator; a visual method should approach it
  vinn:                      # no training: the k nearest demo frames' chunks by pooled tokens (the lookup reference)
    k: 5
    distance: euclidean      # or cosine, on features standardised over the demo frames
    temperature: 1.0         # weights softmax(-distance / temperature), VINN's
  vinn_state:                # the same lookup on the 39-d state
    k: 5
    distance: euclidean
    temperature: 1.0

pipeline:                    # the methods that run, by the stage family that reads what they read (a method
                             # under `methods` in neither list is configured but not run, as DP3 in the CPU default)
  token_methods: [vggt_dp]   # train_on_tokens@ / eval_on_tokens@: depend on data/tokens and the encoder
  demo_methods: [dp, state]  # train@ / eval@: the demo store only (an encoder change leaves them up to date)
                             # DP3 too: [dp, dp3, state] (its training is the slowest: about 15 more minutes at
                             # 1,000 steps, beyond the default's hour)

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
  threads: 2                 # torch threads (DVC runs one stage at a time; use 1 per process under torchrun)
  device: auto
  precision: fp32            # bf16: autocast forward, 1.0-1.7x the samples/s of fp32 on an AMX CPU, but 12-35x
                             # slower where it is emulated (AVX2-only CPUs; it warns): docs/diagnostics.md
  log_every: 10
  view_draw: window          # with view copies: one camera pose per window, or `frame`: one per frame

eval:                        # the paper's protocol (every 200 epochs, 20 episodes, top-5 mean)
  n_episodes: 20
  max_steps: 200
  every_epochs: 20           # an EMA snapshot is evaluated every this many epochs (with snapshots: null)
  snapshots: 1               # N evenly spaced snapshots, the last at the end of training (1: the final one, so
                             # nothing is chosen on the protocol seeds); null: one every every_epochs
  top_k: 1                   # paper: the mean of the 5 best snapshots
  n_envs: 2                  # parallel env processes
  seed: 100000               # evaluation episode seeds, disjoint from the demo seeds
  fresh_seeds: false         # true: each snapshot on its own seeds (the paper's unseeded env; needs snapshots)
  demo_episodes: 10          # the best snapshot also replays this many of its demo seeds (0: off) ...
  check_episodes: 50         # ... and this many check seeds from check_seed, on which nothing was chosen
  check_seed: 200000
  diagnostics: true          # the best snapshot's condition probed and run open loop (needs probe@<task>)
  video_episodes: 4          # the first 4 episodes of every snapshot, rendered every step -> videos/<method>/<task>/*.gif
  n_action_steps: null       # actions run per policy call in evaluation (null: policy.n_action_steps, as trained)
  device: auto
  threads: 1

viewpoint:                   # per-step camera orientation noise of +-degrees (paper: stick-pull)
  task: disassemble-v3
  method: vggt_dp
  degrees: [0, 5, 10, 15]
  offsets: []                # fixed offsets (degrees), each camera turned once for the whole episode ([]: none)
  cameras: null              # null: every camera the policy sees
  calibrated: true           # extrinsics (DP3's point clouds) from the moved pose; false: the nominal pose
  n_episodes: 20

diagnose:                    # where the episode's information is lost (docs/diagnostics.md): probe@<task>, eval
  n_episodes: 100            # first frames of new episodes (seeds seed ...), one row per episode
  train_fraction: 0.75       # probes are fitted on the first 75 % and scored (R^2) on the rest
  seed: 300000
  projector_steps: 200       # training steps of the projector-shaped probe (0: skip it)
  threads: 2

goal_frames:                 # frames for VGGT-DP's goal estimator (methods.vggt_dp.goal_estimator: frames): new
  episodes: 0                # episodes (seeds seed ...) reset and moved at random, their frames encoded and labelled
  frames_per_episode: 4      # with the goal's position; 0 episodes: an empty set (the paper's ten demos only)
  random_steps: 10           # random actions between two kept frames
  seed: 3000000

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
