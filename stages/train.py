"""DVC stage `train@<method>-<task>` (and `train_on_tokens@`): train one method on one task's demos -> its
models folder (one seed_<s>/ per training seed), the runs' summary (--details) and headline (--metrics).

Multi-process data parallel: `torchrun --nproc_per_node N stages/train.py --method M --task T`.
"""

import sys
from pathlib import Path

from vggtdp import headlines, methods
from vggtdp.stage_cli import parse, run, stage_parser, token_store
from vggtdp.tracking import stage_run
from vggtdp.training.run import FINAL_POLICY, SNAPSHOTS, train_method


def main() -> int:
    parser = stage_parser(__doc__, method=True, task=True, record="the training runs' summary", policy_inputs=True)
    parser.add_argument("--goal-frames", type=Path, help="the task's goal frames (read by a method that fits on "
                                                         "them: methods.vggt_dp.goal_estimator: frames)")
    args, params = parse(parser)
    name = methods.get(args.method).stage("train", args.task)

    import mlflow

    def start_run(logged, tags):
        return stage_run(name, params.tracking, params=logged, tags=tags, inputs=[args.params, str(args.demos)],
                         method=args.method)

    def log_seed(seed, result, folder):
        mlflow.log_metrics({f"seed{seed}/samples_per_s": result["samples_per_s"], f"seed{seed}/wall_s": result["wall_s"]})
        # the policy and its EMA snapshots, so a run found in the UI loads with
        # load_policy("runs:/<run id>/seed<s>/policy.pt")
        mlflow.log_artifact(str(folder / FINAL_POLICY), artifact_path=f"seed{seed}")
        mlflow.log_artifacts(str(folder / SNAPSHOTS), artifact_path=f"seed{seed}/{SNAPSHOTS}")
        print(f"{name} seed {seed}: {result['steps']} steps, {result['samples_per_s']:.0f} samples/s, "
              f"{result['wall_s']:.0f} s, final loss {result['final_losses'].get('total', float('nan')):.4f}")

    def on_done(summary):
        mlflow.log_params({f"parameters.{k}": v for k, v in summary["parameters"].items()})
        headlines.write(summary, headlines.train(summary), details=args.details, metrics=args.metrics)

    train_method(params, args.method, args.task, demos=args.demos, tokens=token_store(parser, args), models=args.models,
                 params_file=args.params, goal_frames=args.goal_frames, start_run=start_run, log_metrics=lambda metrics, step: mlflow.log_metrics(metrics, step=step),
                 log_seed=log_seed, on_done=on_done)
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
