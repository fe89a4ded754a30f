stages:
  pretrain:                  # geometry pretraining of the CPU aggregator; its checkpoint is kept in git, so a
    cmd: scripts/stage.sh python stages/pretrain.py   # fresh `dvc repro` skips this stage (`dvc repro -f pretrain` reruns it)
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
      - vggtdp/methods
      - vggtdp/outputs.py
      - vggtdp/pipeline.py
      - vggtdp/pretraining
      - vggtdp/runtime.py
      - vggtdp/tracking.py
    params:
      - pretrain
    outs:
      - models/pretrained/cpu-small-geometry.safetensors:
          cache: false
      - plots/pretrain_depth.png:
          cache: false
    metrics:
      - metrics/pretrain.json:
          cache: false

  demos:
    foreach: ${tasks}
    do:
      cmd: scripts/stage.sh python stages/demos.py --task ${key}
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
        - vggtdp/methods
        - vggtdp/outputs.py
        - vggtdp/pipeline.py
        - vggtdp/report/__init__.py
        - vggtdp/report/figures.py
        - vggtdp/runtime.py
        - vggtdp/tracking.py
      params:
        - env
        - point_cloud
        - demos
        - tasks.${key}
      outs:
        - data/demos/${key}.zarr
      metrics:
        - metrics/demos/${key}.json:
            cache: false

  tokens:
    foreach: ${tasks}
    do:
      cmd: scripts/stage.sh python stages/tokens.py --task ${key}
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
        - vggtdp/methods
        - vggtdp/outputs.py
        - vggtdp/pipeline.py
        - vggtdp/runtime.py
        - vggtdp/tracking.py
        - data/demos/${key}.zarr
        - models/pretrained/cpu-small-geometry.safetensors   # the default encoder.checkpoint
      params:
        - encoder
      outs:
        - data/tokens/${key}.zarr
      metrics:
        - metrics/tokens/${key}.json:
            cache: false

  probe:
    foreach: ${tasks}
    do:
      cmd: scripts/stage.sh python stages/probe.py --task ${key}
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
        - vggtdp/evaluation/diagnostics.py
        - vggtdp/methods
        - vggtdp/outputs.py
        - vggtdp/pipeline.py
        - vggtdp/policies/__init__.py
        - vggtdp/policies/baseline_encoders.py
        - vggtdp/policies/diffusion.py
        - vggtdp/policies/normalizer.py
        - vggtdp/policies/obs_encoders.py
        - vggtdp/policies/unet.py
        - vggtdp/pretraining/__init__.py
        - vggtdp/pretraining/probe.py
        - vggtdp/runtime.py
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
      metrics:
        - metrics/probe/${key}.json:
            cache: false

  train:                     # methods that read the demo store only (pipeline.demo_methods)
    matrix:
      method: ${pipeline.demo_methods}
      task: ${tasks}
    cmd: scripts/stage.sh python stages/train.py --method ${item.method} --task ${item.task}
    deps:
      - stages/train.py
      - vggtdp/__init__.py
      - vggtdp/checks.py
      - vggtdp/config.py
      - vggtdp/data/__init__.py
      - vggtdp/data/demo_store.py
      - vggtdp/data/sequence.py
      - vggtdp/data/token_store.py
      - vggtdp/data/zarr_io.py
      - vggtdp/encoders
      - vggtdp/methods
      - vggtdp/outputs.py
      - vggtdp/pipeline.py
      - vggtdp/policies
      - vggtdp/runtime.py
      - vggtdp/tracking.py
      - vggtdp/training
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
    metrics:
      - metrics/train/${item.method}/${item.task}.json:
          cache: false

  train_on_tokens:           # methods that read the token store (pipeline.token_methods): the same stage script
    matrix:
      method: ${pipeline.token_methods}
      task: ${tasks}
    cmd: scripts/stage.sh python stages/train.py --method ${item.method} --task ${item.task}
    deps:
      - stages/train.py
      - vggtdp/__init__.py
      - vggtdp/checks.py
      - vggtdp/config.py
      - vggtdp/data/__init__.py
      - vggtdp/data/demo_store.py
      - vggtdp/data/sequence.py
      - vggtdp/data/token_store.py
      - vggtdp/data/zarr_io.py
      - vggtdp/encoders
      - vggtdp/methods
      - vggtdp/outputs.py
      - vggtdp/pipeline.py
      - vggtdp/policies
      - vggtdp/runtime.py
      - vggtdp/tracking.py
      - vggtdp/training
      - data/demos/${item.task}.zarr
      - data/tokens/${item.task}.zarr
      - models/pretrained/cpu-small-geometry.safetensors   # the default encoder.checkpoint (its tokens are checked)
    params:
      - policy
      - train
      - methods.${item.method}
      - tasks.${item.task}
      - eval.every_epochs
      - eval.snapshots
      - encoder
    outs:
      - models/${item.method}/${item.task}:
          persist: true
    metrics:
      - metrics/train/${item.method}/${item.task}.json:
          cache: false

  eval:                      # pipeline.demo_methods
    matrix:
      method: ${pipeline.demo_methods}
      task: ${tasks}
    cmd: scripts/stage.sh python stages/eval.py --method ${item.method} --task ${item.task}
    deps:
      - stages/eval.py
      - vggtdp/__init__.py
      - vggtdp/checks.py
      - vggtdp/config.py
      - vggtdp/data/__init__.py
      - vggtdp/data/demo_store.py
      - vggtdp/data/sequence.py
      - vggtdp/data/token_store.py
      - vggtdp/data/zarr_io.py
      - vggtdp/encoders
      - vggtdp/envs
      - vggtdp/evaluation
      - vggtdp/methods
      - vggtdp/outputs.py
      - vggtdp/pipeline.py
      - vggtdp/policies
      - vggtdp/pretraining/__init__.py
      - vggtdp/pretraining/probe.py
      - vggtdp/runtime.py
      - vggtdp/tracking.py
      - vggtdp/training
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
    metrics:
      - metrics/eval/${item.method}/${item.task}.json:
          cache: false

  eval_on_tokens:            # pipeline.token_methods: the closed loop runs the frozen encoder (FTR)
    matrix:
      method: ${pipeline.token_methods}
      task: ${tasks}
    cmd: scripts/stage.sh python stages/eval.py --method ${item.method} --task ${item.task}
    deps:
      - stages/eval.py
      - vggtdp/__init__.py
      - vggtdp/checks.py
      - vggtdp/config.py
      - vggtdp/data/__init__.py
      - vggtdp/data/demo_store.py
      - vggtdp/data/sequence.py
      - vggtdp/data/token_store.py
      - vggtdp/data/zarr_io.py
      - vggtdp/encoders
      - vggtdp/envs
      - vggtdp/evaluation
      - vggtdp/methods
      - vggtdp/outputs.py
      - vggtdp/pipeline.py
      - vggtdp/policies
      - vggtdp/pretraining/__init__.py
      - vggtdp/pretraining/probe.py
      - vggtdp/runtime.py
      - vggtdp/tracking.py
      - vggtdp/training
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
    metrics:
      - metrics/eval/${item.method}/${item.task}.json:
          cache: false

  viewpoint:
    cmd: scripts/stage.sh python stages/viewpoint.py
    deps:
      - stages/viewpoint.py
      - vggtdp/__init__.py
      - vggtdp/checks.py
      - vggtdp/config.py
      - vggtdp/data/__init__.py
      - vggtdp/data/demo_store.py
      - vggtdp/data/sequence.py
      - vggtdp/data/token_store.py
      - vggtdp/data/zarr_io.py
      - vggtdp/encoders
      - vggtdp/envs
      - vggtdp/evaluation
      - vggtdp/methods
      - vggtdp/outputs.py
      - vggtdp/pipeline.py
      - vggtdp/policies
      - vggtdp/pretraining/__init__.py
      - vggtdp/pretraining/probe.py
      - vggtdp/runtime.py
      - vggtdp/tracking.py
      - vggtdp/training
      - metrics/eval/${viewpoint.method}/${viewpoint.task}.json
      - models/${viewpoint.method}/${viewpoint.task}
      - models/pretrained/cpu-small-geometry.safetensors   # the default encoder.checkpoint
    params:
      - viewpoint
      - eval
      - env
      - encoder
      - train.seeds
    metrics:
      - metrics/viewpoint.json:
          cache: false
    plots:
      - plots/viewpoint.json:
          cache: false
          x: degrees
          y: success

  bench:
    cmd: scripts/stage.sh python stages/bench.py
    deps:
      - stages/bench.py
      - vggtdp/__init__.py
      - vggtdp/benchmarks
      - vggtdp/checks.py
      - vggtdp/config.py
      - vggtdp/encoders
      - vggtdp/methods
      - vggtdp/outputs.py
      - vggtdp/pipeline.py
      - vggtdp/runtime.py
      - vggtdp/tracking.py
      - models/pretrained/cpu-small-geometry.safetensors   # the default encoder.checkpoint
    params:
      - bench
      - encoder
      - env.cameras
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
    cmd: scripts/stage.sh python stages/report.py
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
      - vggtdp/methods
      - vggtdp/outputs.py
      - vggtdp/pipeline.py
      - vggtdp/pretraining
      - vggtdp/report/__init__.py
      - vggtdp/report/results.py
      - vggtdp/runtime.py
      - vggtdp/tracking.py
      - metrics/eval
      - metrics/probe
      - metrics/train             # training steps of each snapshot, for the learning curves
      - videos                    # the report links each cell's GIFs
      - metrics/viewpoint.json
      - metrics/pretrain.json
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
