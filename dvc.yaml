stages:
  pretrain:                  # geometry pretraining of the CPU aggregator; its checkpoint is kept in git, so a
    cmd: >-                  # fresh `dvc repro` skips this stage (`dvc repro -f pretrain` reruns it)
      scripts/stage.sh python stages/pretrain.py --work-dir data/pretrain
      --checkpoint models/pretrained/cpu-small-geometry.safetensors --figure plots/pretrain_depth.png
      --details details/pretrain.json --metrics metrics/pretrain.json
    deps:
      - stages/pretrain.py
      - vggtdp/__init__.py
      - vggtdp/checks.py
      - vggtdp/config.py
      - vggtdp/data/__init__.py
      - vggtdp/data/zarr_io.py
      - vggtdp/encoders
      - vggtdp/envs/__init__.py
      - vggtdp/envs/cameras.py
      - vggtdp/envs/metaworld_env.py
      - vggtdp/envs/pointcloud.py
      - vggtdp/headlines.py
      - vggtdp/methods/__init__.py
      - vggtdp/outputs.py
      - vggtdp/params_convert.py
      - vggtdp/params_rules.py
      - vggtdp/pipeline.py
      - vggtdp/pretraining
      - vggtdp/runtime.py
      - vggtdp/stage_cli.py
      - vggtdp/tracking.py
    params:
      - pretrain
    outs:
      - models/pretrained/cpu-small-geometry.safetensors:
          cache: false
      - plots/pretrain_depth.png:
          cache: false
      - details/pretrain.json:
          cache: false
    metrics:
      - metrics/pretrain.json:
          cache: false

  demos:
    foreach: ${tasks}
    do:
      cmd: >-
        scripts/stage.sh python stages/demos.py --task ${key} --store data/demos/${key}.zarr
        --details details/demos/${key}.json --metrics metrics/demos/${key}.json
      deps:
        - stages/demos.py
        - vggtdp/__init__.py
        - vggtdp/checks.py
        - vggtdp/config.py
        - vggtdp/data/__init__.py
        - vggtdp/data/demo_store.py
        - vggtdp/data/demos.py
        - vggtdp/data/zarr_io.py
        - vggtdp/envs/__init__.py
        - vggtdp/envs/cameras.py
        - vggtdp/envs/metaworld_env.py
        - vggtdp/envs/pointcloud.py
        - vggtdp/headlines.py
        - vggtdp/methods/__init__.py
        - vggtdp/outputs.py
        - vggtdp/params_convert.py
        - vggtdp/params_rules.py
        - vggtdp/pipeline.py
        - vggtdp/report/__init__.py
        - vggtdp/report/figures.py
        - vggtdp/runtime.py
        - vggtdp/stage_cli.py
        - vggtdp/tracking.py
      params:
        - env
        - point_cloud
        - demos
        - tasks.${key}
      outs:
        - data/demos/${key}.zarr
        - details/demos/${key}.json:
            cache: false
      metrics:
        - metrics/demos/${key}.json:
            cache: false

  tokens:
    foreach: ${tasks}
    do:
      cmd: >-
        scripts/stage.sh python stages/tokens.py --task ${key} --demos data/demos/${key}.zarr
        --store data/tokens/${key}.zarr --details details/tokens/${key}.json --metrics metrics/tokens/${key}.json
      deps:
        - stages/tokens.py
        - vggtdp/__init__.py
        - vggtdp/checks.py
        - vggtdp/config.py
        - vggtdp/data/__init__.py
        - vggtdp/data/demo_store.py
        - vggtdp/data/token_store.py
        - vggtdp/data/zarr_io.py
        - vggtdp/encoders
        - vggtdp/headlines.py
        - vggtdp/methods/__init__.py
        - vggtdp/outputs.py
        - vggtdp/params_convert.py
        - vggtdp/params_rules.py
        - vggtdp/pipeline.py
        - vggtdp/runtime.py
        - vggtdp/stage_cli.py
        - vggtdp/tracking.py
        - data/demos/${key}.zarr
        - models/pretrained/cpu-small-geometry.safetensors   # the default encoder.checkpoint
      params:
        - encoder
        - augment
      outs:
        - data/tokens/${key}.zarr
        - details/tokens/${key}.json:
            cache: false
      metrics:
        - metrics/tokens/${key}.json:
            cache: false

  probe:
    foreach: ${tasks}
    do:
      cmd: >-
        scripts/stage.sh python stages/probe.py --task ${key} --frames data/probe/${key}.npz
        --details details/probe/${key}.json --metrics metrics/probe/${key}.json
      deps:
        - stages/probe.py
        - vggtdp/__init__.py
        - vggtdp/checks.py
        - vggtdp/config.py
        - vggtdp/encoders
        - vggtdp/envs/__init__.py
        - vggtdp/envs/cameras.py
        - vggtdp/envs/metaworld_env.py
        - vggtdp/envs/pointcloud.py
        - vggtdp/evaluation/__init__.py
        - vggtdp/evaluation/first_frames.py
        - vggtdp/evaluation/probes.py
        - vggtdp/evaluation/projector_probe.py
        - vggtdp/headlines.py
        - vggtdp/methods/__init__.py
        - vggtdp/methods/vggt_dp
        - vggtdp/outputs.py
        - vggtdp/params_convert.py
        - vggtdp/params_rules.py
        - vggtdp/pipeline.py
        - vggtdp/policies/__init__.py
        - vggtdp/policies/encoders.py
        - vggtdp/policies/normalizer.py
        - vggtdp/pretraining/__init__.py
        - vggtdp/pretraining/probe.py
        - vggtdp/runtime.py
        - vggtdp/stage_cli.py
        - vggtdp/tracking.py
        - models/pretrained/cpu-small-geometry.safetensors   # the default encoder.checkpoint
      params:
        - diagnose
        - env
        - point_cloud
        - encoder
        - methods.vggt_dp       # the projector-shaped probe has the projector's size
      outs:
        - data/probe/${key}.npz
        - details/probe/${key}.json:
            cache: false
      metrics:
        - metrics/probe/${key}.json:
            cache: false

  goal_frames:               # frames for VGGT-DP's goal estimator (goal_frames.episodes 0: an empty set)
    foreach: ${tasks}
    do:
      cmd: >-
        scripts/stage.sh python stages/goal_frames.py --task ${key} --frames data/goal_frames/${key}.npz
        --details details/goal_frames/${key}.json --metrics metrics/goal_frames/${key}.json
      deps:
        - stages/goal_frames.py
        - vggtdp/__init__.py
        - vggtdp/checks.py
        - vggtdp/config.py
        - vggtdp/data/__init__.py
        - vggtdp/data/demo_store.py
        - vggtdp/data/goal_frames.py
        - vggtdp/data/labels.py
        - vggtdp/data/zarr_io.py
        - vggtdp/encoders
        - vggtdp/envs/__init__.py
        - vggtdp/envs/cameras.py
        - vggtdp/envs/metaworld_env.py
        - vggtdp/envs/pointcloud.py
        - vggtdp/evaluation/__init__.py
        - vggtdp/evaluation/first_frames.py
        - vggtdp/evaluation/probes.py
        - vggtdp/methods/__init__.py
        - vggtdp/outputs.py
        - vggtdp/params_convert.py
        - vggtdp/params_rules.py
        - vggtdp/pipeline.py
        - vggtdp/pretraining/__init__.py
        - vggtdp/pretraining/probe.py
        - vggtdp/runtime.py
        - vggtdp/stage_cli.py
        - vggtdp/tracking.py
        - models/pretrained/cpu-small-geometry.safetensors   # the default encoder.checkpoint
      params:
        - goal_frames
        - env
        - encoder
      outs:
        - data/goal_frames/${key}.npz
        - details/goal_frames/${key}.json:
            cache: false
      metrics:
        - metrics/goal_frames/${key}.json:
            cache: false

  train:                     # methods that read the demo store only (pipeline.demo_methods)
    matrix:
      method: ${pipeline.demo_methods}
      task: ${tasks}
    cmd: >-
      scripts/stage.sh python stages/train.py --method ${item.method} --task ${item.task}
      --demos data/demos/${item.task}.zarr --models models/${item.method}/${item.task}
      --details details/train/${item.method}/${item.task}.json --metrics metrics/train/${item.method}/${item.task}.json
    deps:
      - stages/train.py
      - vggtdp/__init__.py
      - vggtdp/checks.py
      - vggtdp/config.py
      - vggtdp/data/__init__.py
      - vggtdp/data/demo_store.py
      - vggtdp/data/goal_frames.py
      - vggtdp/data/labels.py
      - vggtdp/data/sequence.py
      - vggtdp/data/token_store.py
      - vggtdp/data/zarr_io.py
      - vggtdp/encoders
      - vggtdp/envs/__init__.py
      - vggtdp/envs/pointcloud.py
      - vggtdp/headlines.py
      - vggtdp/methods/__init__.py
      - vggtdp/outputs.py
      - vggtdp/params_convert.py
      - vggtdp/params_rules.py
      - vggtdp/pipeline.py
      - vggtdp/policies
      - vggtdp/runtime.py
      - vggtdp/stage_cli.py
      - vggtdp/tracking.py
      - vggtdp/training
      - vggtdp/methods/${item.method}
      - data/demos/${item.task}.zarr
    params:
      - policy
      - train
      - methods.${item.method}
      - tasks.${item.task}     # its train_steps
      - eval.every_epochs      # when EMA snapshots are saved for evaluation
      - eval.snapshots
    outs:
      - models/${item.method}/${item.task}:
          persist: true      # keeps checkpoint.pt across reruns: a killed stage resumes from it
      - details/train/${item.method}/${item.task}.json:
          cache: false
    metrics:
      - metrics/train/${item.method}/${item.task}.json:
          cache: false

  train_on_tokens:           # methods that read the token store (pipeline.token_methods): the same stage script
    matrix:
      method: ${pipeline.token_methods}
      task: ${tasks}
    cmd: >-
      scripts/stage.sh python stages/train.py --method ${item.method} --task ${item.task}
      --demos data/demos/${item.task}.zarr --tokens data/tokens/${item.task}.zarr --goal-frames data/goal_frames/${item.task}.npz
      --models models/${item.method}/${item.task}
      --details details/train/${item.method}/${item.task}.json --metrics metrics/train/${item.method}/${item.task}.json
    deps:
      - stages/train.py
      - vggtdp/__init__.py
      - vggtdp/checks.py
      - vggtdp/config.py
      - vggtdp/data/__init__.py
      - vggtdp/data/demo_store.py
      - vggtdp/data/goal_frames.py
      - vggtdp/data/labels.py
      - vggtdp/data/sequence.py
      - vggtdp/data/token_store.py
      - vggtdp/data/zarr_io.py
      - vggtdp/encoders
      - vggtdp/envs/__init__.py
      - vggtdp/envs/pointcloud.py
      - vggtdp/headlines.py
      - vggtdp/methods/__init__.py
      - vggtdp/outputs.py
      - vggtdp/params_convert.py
      - vggtdp/params_rules.py
      - vggtdp/pipeline.py
      - vggtdp/policies
      - vggtdp/runtime.py
      - vggtdp/stage_cli.py
      - vggtdp/tracking.py
      - vggtdp/training
      - vggtdp/methods/${item.method}
      - data/demos/${item.task}.zarr
      - data/tokens/${item.task}.zarr
      - data/goal_frames/${item.task}.npz                  # read only by methods.vggt_dp.goal_estimator: frames
      - models/pretrained/cpu-small-geometry.safetensors   # the default encoder.checkpoint (its tokens are checked)
    params:
      - policy
      - train
      - methods.${item.method}
      - tasks.${item.task}
      - eval.every_epochs
      - eval.snapshots
      - encoder
      - augment
    outs:
      - models/${item.method}/${item.task}:
          persist: true
      - details/train/${item.method}/${item.task}.json:
          cache: false
    metrics:
      - metrics/train/${item.method}/${item.task}.json:
          cache: false

  eval:                      # pipeline.demo_methods
    matrix:
      method: ${pipeline.demo_methods}
      task: ${tasks}
    cmd: >-
      scripts/stage.sh python stages/eval.py --method ${item.method} --task ${item.task}
      --models models/${item.method}/${item.task} --demos data/demos/${item.task}.zarr --probe data/probe/${item.task}.npz
      --videos videos/${item.method}/${item.task} --details details/eval/${item.method}/${item.task}.json
      --metrics metrics/eval/${item.method}/${item.task}.json
    deps:
      - stages/eval.py
      - vggtdp/__init__.py
      - vggtdp/checks.py
      - vggtdp/config.py
      - vggtdp/data/__init__.py
      - vggtdp/data/demo_store.py
      - vggtdp/data/labels.py
      - vggtdp/data/sequence.py
      - vggtdp/data/token_store.py
      - vggtdp/data/zarr_io.py
      - vggtdp/encoders
      - vggtdp/envs
      - vggtdp/evaluation/__init__.py
      - vggtdp/evaluation/evaluate.py
      - vggtdp/evaluation/policy_checks.py
      - vggtdp/evaluation/probes.py
      - vggtdp/evaluation/protocol.py
      - vggtdp/evaluation/rollout.py
      - vggtdp/evaluation/rollout_cache.py
      - vggtdp/headlines.py
      - vggtdp/methods/__init__.py
      - vggtdp/outputs.py
      - vggtdp/params_convert.py
      - vggtdp/params_rules.py
      - vggtdp/pipeline.py
      - vggtdp/policies/__init__.py
      - vggtdp/policies/diffusion.py
      - vggtdp/policies/encoders.py
      - vggtdp/policies/lookup.py
      - vggtdp/policies/normalizer.py
      - vggtdp/policies/unet.py
      - vggtdp/pretraining/__init__.py
      - vggtdp/pretraining/probe.py
      - vggtdp/runtime.py
      - vggtdp/stage_cli.py
      - vggtdp/tracking.py
      - vggtdp/training/__init__.py
      - vggtdp/training/trainer.py
      - vggtdp/methods/${item.method}
      - models/${item.method}/${item.task}
      - data/demos/${item.task}.zarr                       # its demo seeds, replayed, and the open loop
      - data/probe/${item.task}.npz                        # first frames its condition is probed on
    params:
      - eval
      - env
      - point_cloud
      - methods.${item.method}  # the views it sees
      - train.seeds
      - diagnose
      - policy.horizon
      - policy.n_obs_steps
      - policy.n_action_steps
    outs:
      - videos/${item.method}/${item.task}   # GIFs of the first eval.video_episodes episodes of every snapshot
      - details/eval/${item.method}/${item.task}.json:
          cache: false
    metrics:
      - metrics/eval/${item.method}/${item.task}.json:
          cache: false

  eval_on_tokens:            # pipeline.token_methods: the closed loop runs the frozen encoder (FTR)
    matrix:
      method: ${pipeline.token_methods}
      task: ${tasks}
    cmd: >-
      scripts/stage.sh python stages/eval.py --method ${item.method} --task ${item.task}
      --models models/${item.method}/${item.task} --demos data/demos/${item.task}.zarr --tokens data/tokens/${item.task}.zarr
      --probe data/probe/${item.task}.npz --videos videos/${item.method}/${item.task}
      --details details/eval/${item.method}/${item.task}.json --metrics metrics/eval/${item.method}/${item.task}.json
    deps:
      - stages/eval.py
      - vggtdp/__init__.py
      - vggtdp/checks.py
      - vggtdp/config.py
      - vggtdp/data/__init__.py
      - vggtdp/data/demo_store.py
      - vggtdp/data/labels.py
      - vggtdp/data/sequence.py
      - vggtdp/data/token_store.py
      - vggtdp/data/zarr_io.py
      - vggtdp/encoders
      - vggtdp/envs
      - vggtdp/evaluation/__init__.py
      - vggtdp/evaluation/evaluate.py
      - vggtdp/evaluation/policy_checks.py
      - vggtdp/evaluation/probes.py
      - vggtdp/evaluation/protocol.py
      - vggtdp/evaluation/rollout.py
      - vggtdp/evaluation/rollout_cache.py
      - vggtdp/headlines.py
      - vggtdp/methods/__init__.py
      - vggtdp/outputs.py
      - vggtdp/params_convert.py
      - vggtdp/params_rules.py
      - vggtdp/pipeline.py
      - vggtdp/policies/__init__.py
      - vggtdp/policies/diffusion.py
      - vggtdp/policies/encoders.py
      - vggtdp/policies/lookup.py
      - vggtdp/policies/normalizer.py
      - vggtdp/policies/unet.py
      - vggtdp/pretraining/__init__.py
      - vggtdp/pretraining/probe.py
      - vggtdp/runtime.py
      - vggtdp/stage_cli.py
      - vggtdp/tracking.py
      - vggtdp/training/__init__.py
      - vggtdp/training/trainer.py
      - vggtdp/methods/${item.method}
      - models/${item.method}/${item.task}
      - data/demos/${item.task}.zarr
      - data/tokens/${item.task}.zarr
      - data/probe/${item.task}.npz
      - models/pretrained/cpu-small-geometry.safetensors   # the default encoder.checkpoint
    params:
      - eval
      - env
      - point_cloud
      - methods.${item.method}
      - encoder
      - train.seeds
      - diagnose
      - policy.horizon
      - policy.n_obs_steps
      - policy.n_action_steps
    outs:
      - videos/${item.method}/${item.task}   # GIFs of the first eval.video_episodes episodes of every snapshot
      - details/eval/${item.method}/${item.task}.json:
          cache: false
    metrics:
      - metrics/eval/${item.method}/${item.task}.json:
          cache: false

  viewpoint:
    cmd: >-
      scripts/stage.sh python stages/viewpoint.py --method ${viewpoint.method} --task ${viewpoint.task}
      --evaluation details/eval/${viewpoint.method}/${viewpoint.task}.json
      --models models/${viewpoint.method}/${viewpoint.task} --details details/viewpoint.json
      --metrics metrics/viewpoint.json --plot plots/viewpoint.json
    deps:
      - stages/viewpoint.py
      - vggtdp/__init__.py
      - vggtdp/checks.py
      - vggtdp/config.py
      - vggtdp/data/__init__.py
      - vggtdp/data/demo_store.py
      - vggtdp/data/labels.py
      - vggtdp/data/sequence.py
      - vggtdp/data/token_store.py
      - vggtdp/data/zarr_io.py
      - vggtdp/encoders
      - vggtdp/envs
      - vggtdp/evaluation/__init__.py
      - vggtdp/evaluation/evaluate.py
      - vggtdp/evaluation/policy_checks.py
      - vggtdp/evaluation/probes.py
      - vggtdp/evaluation/protocol.py
      - vggtdp/evaluation/rollout.py
      - vggtdp/evaluation/rollout_cache.py
      - vggtdp/headlines.py
      - vggtdp/methods/__init__.py
      - vggtdp/outputs.py
      - vggtdp/params_convert.py
      - vggtdp/params_rules.py
      - vggtdp/pipeline.py
      - vggtdp/policies/__init__.py
      - vggtdp/policies/diffusion.py
      - vggtdp/policies/encoders.py
      - vggtdp/policies/lookup.py
      - vggtdp/policies/normalizer.py
      - vggtdp/policies/unet.py
      - vggtdp/pretraining/__init__.py
      - vggtdp/pretraining/probe.py
      - vggtdp/runtime.py
      - vggtdp/stage_cli.py
      - vggtdp/tracking.py
      - vggtdp/training/__init__.py
      - vggtdp/training/trainer.py
      - vggtdp/methods/${viewpoint.method}
      - details/eval/${viewpoint.method}/${viewpoint.task}.json
      - models/${viewpoint.method}/${viewpoint.task}
      - models/pretrained/cpu-small-geometry.safetensors   # the default encoder.checkpoint
    params:
      - viewpoint
      - eval
      - env
      - encoder
      - train.seeds
    outs:
      - details/viewpoint.json:
          cache: false
    metrics:
      - metrics/viewpoint.json:
          cache: false
    plots:
      - plots/viewpoint.json:
          cache: false
          x: degrees
          y: success

  bench:
    cmd: >-
      scripts/stage.sh python stages/bench.py --details bench/latency.json --figure bench/latency.png
      --latency-plot bench/latency_plot.json --speedup-plot bench/ftr_speedup.json --metrics bench/summary.json
    deps:
      - stages/bench.py
      - vggtdp/__init__.py
      - vggtdp/benchmarks
      - vggtdp/checks.py
      - vggtdp/config.py
      - vggtdp/encoders
      - vggtdp/headlines.py
      - vggtdp/methods/__init__.py
      - vggtdp/outputs.py
      - vggtdp/params_convert.py
      - vggtdp/params_rules.py
      - vggtdp/pipeline.py
      - vggtdp/runtime.py
      - vggtdp/stage_cli.py
      - vggtdp/tracking.py
      - models/pretrained/cpu-small-geometry.safetensors   # the default encoder.checkpoint
    params:
      - bench
      - encoder
      - env.cameras
      - policy.n_obs_steps     # the headline speed-up is at the policy's observation frames
    outs:
      - bench/latency.png:
          cache: false
      - bench/latency.json:
          cache: false
    metrics:
      - bench/summary.json:
          cache: false
    plots:
      - bench/latency_plot.json:
          cache: false
          x: batch_size
          y: latency_ms
      - bench/ftr_speedup.json:
          cache: false
          x: batch_size
          y: speedup

  report:
    cmd: >-
      scripts/stage.sh python stages/report.py --eval-dir details/eval --train-dir details/train
      --probe-dir details/probe --videos-dir videos --viewpoint details/viewpoint.json --geometry details/pretrain.json
      --latency bench/latency.png --curves plots/learning_curves.json --out-dir report
    deps:
      - stages/report.py
      - vggtdp/__init__.py
      - vggtdp/checks.py
      - vggtdp/config.py
      - vggtdp/data/__init__.py
      - vggtdp/data/zarr_io.py
      - vggtdp/encoders
      - vggtdp/envs/__init__.py
      - vggtdp/envs/cameras.py
      - vggtdp/envs/metaworld_env.py
      - vggtdp/envs/pointcloud.py
      - vggtdp/evaluation/__init__.py
      - vggtdp/evaluation/protocol.py
      - vggtdp/methods/__init__.py
      - vggtdp/outputs.py
      - vggtdp/params_convert.py
      - vggtdp/params_rules.py
      - vggtdp/pipeline.py
      - vggtdp/pretraining
      - vggtdp/report/__init__.py
      - vggtdp/report/results.py
      - vggtdp/runtime.py
      - vggtdp/stage_cli.py
      - vggtdp/tracking.py
      - details/eval
      - details/probe
      - details/train             # training steps of each snapshot, for the learning curves
      - videos                    # the report links each cell's GIFs
      - details/viewpoint.json
      - details/pretrain.json
      - bench/latency.png
    params:
      - tasks
      - methods
      - encoder.arch
      - encoder.checkpoint
    outs:
      - report:
          cache: false
    plots:
      - plots/learning_curves.json:   # success against training step, every method and task
          cache: false
          x: step
          y: success
