"""DVC stage `eval@<method>-<task>` (and `eval_on_tokens@`): roll out every EMA snapshot of every training
seed in MetaWorld and score them with the paper's protocol (vggtdp.evaluation.evaluate.run_protocol) -> the
record (--details: per seed, snapshot and episode), its headline figures (--metrics), and GIFs of the first
episodes of each snapshot (--videos). Finished rollouts wait in .cache/rollouts until the outputs are written:
a killed run's rerun resumes from them."""

import shutil
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

from vggtdp import headlines, methods
from vggtdp.data.demo_store import open_demo_store
from vggtdp.evaluation.evaluate import run_protocol
from vggtdp.evaluation.rollout_cache import RolloutCache
from vggtdp.stage_cli import parse, run, stage_parser, token_store
from vggtdp.tracking import log_rows, stage_run


def main() -> int:
    parser = stage_parser(__doc__, method=True, task=True, record="the evaluation's record", policy_inputs=True)
    parser.add_argument("--probe", type=Path, help="the probe stage's first frames (with eval.diagnostics)")
    parser.add_argument("--videos", required=True, type=Path, help="the GIFs' folder (emptied first)")
    args, params = parse(parser)
    models, videos = args.models, args.videos
    tokens = token_store(parser, args)
    demos = open_demo_store(args.demos)
    if params.eval.diagnostics and args.probe is None:
        parser.error("eval.diagnostics probes the policy's condition on the probe stage's first frames: pass --probe")
    frames = dict(np.load(args.probe)) if params.eval.diagnostics else None
    shutil.rmtree(videos, ignore_errors=True)  # the GIFs of this evaluation only
    videos.mkdir(parents=True)  # a DVC output even when eval.video_episodes is 0 (then empty)
    name = methods.get(args.method).stage("eval", args.task)

    import mlflow

    with stage_run(name, params.tracking, params={"method": args.method, "task": args.task,
                                                  "eval": asdict(params.eval)}, inputs=[args.params, str(models)], method=args.method) as mlflow_run:
        episodes = []  # every rolled-out episode, one row each: the run's episode table
        cache = RolloutCache()
        result = run_protocol(params, args.method, args.task, models=models, demos=demos, tokens_path=tokens,
                              probe_frames=frames, videos=videos if params.eval.video_episodes else None,
                              log_metric=lambda key, value, step: mlflow.log_metric(key, value, step=step),
                              log_episodes=episodes.extend, cache=cache)
        log_rows(episodes, "episodes.json")
        pooled = {kind: result[kind] for kind in ("demo_seeds", "check_seeds") if kind in result}
        mlflow.log_metrics({"success_mean": result["success_mean"], "success_std": result["success_std"],
                            "last_mean": result["last_mean"], "env_steps_per_s": result["env_steps_per_s"],
                            **{f"success_{kind}": v["rate"] for kind, v in pooled.items()}})
        if videos.is_dir():
            mlflow.log_artifacts(str(videos), artifact_path="videos")
        result["mlflow_run"] = {"experiment_id": mlflow_run.info.experiment_id, "run_id": mlflow_run.info.run_id}  # the report links it
        headlines.write(result, headlines.evaluation(result), details=args.details, metrics=args.metrics)
        cache.clear()
    low, high = result["ci95"]
    print(f"{name}: success {100 * result['success_mean']:.1f} +- {100 * result['success_std']:.1f} % "
          f"(top-{params.eval.top_k} over {result['n_seeds']} seeds; {result['successes']}/{result['episodes']} episodes, "
          f"95 % interval {100 * low:.0f}-{100 * high:.0f} %)"
          + "".join(f"; {kind.replace('_', ' ')} {v['successes']}/{v['episodes']}" for kind, v in pooled.items()))
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
