"""DVC stage `train@<method>-<task>` (and `train_on_tokens@`): train one method on one task's demos -> its
models folder (one seed_<s>/ per training seed), the runs' summary (--details) and headline (--metrics).

Multi-process data parallel: `torchrun --nproc_per_node N stages/train.py --method M --task T`.
"""

import contextlib
import os
import sys
from dataclasses import asdict
from pathlib import Path

import torch
import torch.distributed as dist

from vggtdp import headlines
from vggtdp.data.demo_store import open_demo_store
from vggtdp.data.sequence import WindowDataset
from vggtdp.encoders.tokens import encoder_from_config
from vggtdp.policies.methods import METHODS, build_policy
from vggtdp.stage_cli import parse, stage_parser, token_store
from vggtdp.tracking import stage_run
from vggtdp.training.trainer import FINAL_POLICY, SNAPSHOTS, train_policy


def main() -> int:
    parser = stage_parser(__doc__, method=True, task=True, record="the training runs' summary", policy_inputs=True)
    args, params = parse(parser)
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1:
        dist.init_process_group("nccl" if torch.cuda.is_available() and params.train.device != "cpu" else "gloo")
    rank = dist.get_rank() if world > 1 else 0

    demos = open_demo_store(args.demos)
    method = METHODS[args.method]
    tokens = token_store(parser, args)
    data = WindowDataset(demos, method.obs_keys, horizon=params.policy.horizon,
                         n_obs_steps=params.policy.n_obs_steps, n_action_steps=params.policy.n_action_steps,
                         tokens_path=tokens if method.reads_tokens else None, cameras=method.cameras(params),
                         shifted_copies=params.augment.shifted_copies if method.reads_tokens else 0)
    token_hash = getattr(data, "token_attrs", {}).get("fingerprint_hash")
    if token_hash is not None and token_hash != (configured := encoder_from_config(params.encoder).fingerprint_hash()):
        raise SystemExit(f"{tokens} holds tokens of encoder {token_hash}, but {args.params}'s encoder is {configured}: "
                         f"rerun its tokens stage (`dvc repro tokens@{args.task}`), then train")
    cfg, snapshot_epochs = params.schedule_for(args.task, len(data))
    identity = {"demos": demos.attrs.get("summary"), "episode_seeds": demos["meta/episode_seeds"][:].tolist(),
                "tokens": token_hash}
    if data.shifted_tokens is not None:  # only then, so the runs without copies keep their checkpoints' hash
        identity["shifted"] = {k: data.token_attrs[k] for k in ("shifted_copies", "shift_px", "shift_seed")}
    out = args.models
    name = method.stage("train", args.task)
    logged = {"method": args.method, "task": args.task, "policy": asdict(params.policy), "train": asdict(cfg),
              "method_config": asdict(params.method(args.method)), "world_size": world, "windows": len(data),
              "snapshot_epochs": snapshot_epochs,
              **({"augment": asdict(params.augment)} if method.reads_tokens else {})}

    import mlflow

    tags = {"encoder_weights": data.token_attrs["weights"]} if hasattr(data, "token_attrs") else {}
    run = (stage_run(name, params.tracking, params=logged, tags=tags,
                     inputs=[args.params, str(demos.path)])
           if rank == 0 else contextlib.nullcontext())
    summary = {"world_size": world, "seeds": {}}
    with run:
        for seed in cfg.seeds:  # one training run per seed, in models/<method>/<task>/seed_<seed>/
            torch.manual_seed(seed)  # the policy's initial weights
            policy = build_policy(args.method, params, data)
            log = (lambda metrics, step, s=seed: mlflow.log_metrics({f"seed{s}/{k}": v for k, v in metrics.items()},
                                                                    step=step)) if rank == 0 else None
            result = train_policy(policy, data, cfg, out / f"seed_{seed}", data_identity=identity, seed=seed,
                                  snapshot_epochs=snapshot_epochs, log_metrics=log)
            summary["seeds"][seed] = asdict(result)
            summary["parameters"] = policy.parameter_counts()
            if rank == 0:
                mlflow.log_metrics({f"seed{seed}/samples_per_s": result.samples_per_s,
                                    f"seed{seed}/wall_s": result.wall_s})
                # the policy and its EMA snapshots, so a run found in the UI loads with
                # load_policy("runs:/<run id>/seed<s>/policy.pt")
                mlflow.log_artifact(str(out / f"seed_{seed}" / FINAL_POLICY), artifact_path=f"seed{seed}")
                mlflow.log_artifacts(str(out / f"seed_{seed}" / SNAPSHOTS), artifact_path=f"seed{seed}/{SNAPSHOTS}")
                print(f"{name} seed {seed}: {result.steps} steps, {result.samples_per_s:.0f} samples/s, "
                      f"{result.wall_s:.0f} s, final loss {result.final_losses.get('total', float('nan')):.4f}")
        if rank == 0:
            mlflow.log_params({f"parameters.{k}": v for k, v in summary["parameters"].items()})
            headlines.write(summary, headlines.train(summary), details=args.details, metrics=args.metrics)
    if world > 1:
        dist.destroy_process_group()
    return 0


if __name__ == "__main__":
    sys.exit(main())
