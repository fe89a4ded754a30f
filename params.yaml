# Every knob of the pipeline. Parsed and validated by vggtdp/config.py (its dataclasses document each key).
# Per-task overrides of `demos` go under the task's name; changing one reruns only that task's stages.
# The CPU default runs three of the paper's ten tasks (about 45 minutes on 2 cores); all ten, see README:
#   dvc exp run -S '+tasks.disassemble-v3={}' -S '+tasks.peg-unplug-side-v3={}' -S '+tasks.shelf-place-v3={}' \
#     -S '+tasks.soccer-v3={}' -S '+tasks.sweep-into-v3={}' -S '+tasks.hand-insert-v3={}' -S '+tasks.pick-place-v3={}'
tasks:
  reach-v3: {}
  pick-out-of-hole-v3: {}
  stick-pull-v3: {}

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
  checkpoint: null           # local .pt/.safetensors in the official layout, or hf://facebook/VGGT-1B/model.pt;
                             # null: seeded random weights (labelled "random-seed-N" in every output)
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
  # The baselines run on the same pipeline when listed here (each adds train@/eval@ stages per task).
  # They train their encoders end to end, which is slow on a 2-core CPU (DP's three ResNet-18s: about
  # 11 s per batch of 64; see the issue notes), so the CPU default lists VGGT-DP only:
  # dp:
  #   cameras: [corner2]     # null: env.cameras
  #   feature_dim: 64
  #   pool: spatial_softmax
  #   num_keypoints: 32
  #   crop_ratio: 0.9
  #   widths: [64, 128, 256, 512]   # ResNet-18
  #   share_backbone: false
  # dp3:
  #   out_dim: 64
  #   state_feature_dim: 64
  #   use_rgb: false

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
  log_every: 10

eval:                        # the paper's protocol (every 200 epochs, 20 episodes, top-5 mean)
  n_episodes: 20
  max_steps: 200
  every_epochs: 10           # an EMA snapshot is evaluated every this many epochs
  top_k: 5
  n_envs: 2                  # parallel env processes
  seed: 100000               # evaluation episode seeds, disjoint from the demo seeds
  device: auto
  threads: 1

viewpoint:                   # per-step camera orientation noise of +-degrees (paper: stick-pull)
  task: stick-pull-v3
  method: vggt_dp
  degrees: [0, 5, 10, 15]
  cameras: null              # null: every camera the policy sees
  n_episodes: 20

bench:                       # encoder latency with/without FTR; the paper's grid: batch_sizes [1, 2, 4, ..., 128]
  n_obs_steps: [1, 2, 3, 4, 5, 6]
  batch_sizes: [1, 2, 4, 8, 16, 32]
  warmup: 1
  repeats: 3
  threads: 2

tracking:
  uri: null                  # null: $MLFLOW_TRACKING_URI, else sqlite:///mlflow.db in the project root
  experiment: vggtdp
