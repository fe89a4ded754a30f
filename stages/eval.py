"""DVC stage `eval@<method>-<task>` (and `eval_on_tokens@`): roll out every EMA snapshot of every training
seed in MetaWorld and score them with the paper's protocol (vggtdp.evaluation.evaluate.run_protocol) ->
metrics/eval/<method>/<task>.json, and GIFs of the first episodes of each snapshot -> videos/<method>/<task>/."""

import argparse
import logging
import shutil
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

from vggtdp.config import load_params
from vggtdp.data.demo_store import open_demo_store
from vggtdp.evaluation.evaluate import run_protocol
from vggtdp.policies.methods import METHODS
from vggtdp.outputs import write_json
from vggtdp.tracking import stage_run


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--method", required=True, choices=sorted(METHODS))
    parser.add_argument("--task", required=True)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--models-dir", default="models")
    parser.add_argument("--tokens-dir", default="data/tokens")
    parser.add_argument("--demos-dir", default="data/demos")
    parser.add_argument("--probe-dir", default="data/probe")
    parser.add_argument("--metrics-dir", default="metrics/eval")
    parser.add_argument("--videos-dir", default="videos")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")

    params = load_params(args.params)
    models = Path(args.models_dir) / args.method / args.task
    tokens = Path(args.tokens_dir) / f"{args.task}.zarr" if METHODS[args.method].reads_tokens else None
    demos = open_demo_store(Path(args.demos_dir) / f"{args.task}.zarr")
    # the probe stage's first frames, for the diagnostics
    frames = dict(np.load(Path(args.probe_dir) / f"{args.task}.npz")) if params.eval.diagnostics else None
    videos = Path(args.videos_dir) / args.method / args.task
    shutil.rmtree(videos, ignore_errors=True)  # the GIFs of this evaluation only
    name = METHODS[args.method].stage("eval", args.task)

    import mlflow

    with stage_run(name, params.tracking, params={"method": args.method, "task": args.task,
                                                  "eval": asdict(params.eval)}, inputs=[args.params, str(models)]):
        result = run_protocol(params, args.method, args.task, models=models, demos=demos, tokens_path=tokens,
                              probe_frames=frames, videos=videos if params.eval.video_episodes else None,
                              log_metric=lambda key, value, step: mlflow.log_metric(key, value, step=step))
        pooled = {kind: result[kind] for kind in ("demo_seeds", "check_seeds") if kind in result}
        mlflow.log_metrics({"success_mean": result["success_mean"], "success_std": result["success_std"],
                            "last_mean": result["last_mean"], "env_steps_per_s": result["env_steps_per_s"],
                            **{f"success_{kind}": v["rate"] for kind, v in pooled.items()}})
        if videos.is_dir():
            mlflow.log_artifacts(str(videos), artifact_path="videos")
        out = Path(args.metrics_dir) / args.method / f"{args.task}.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        write_json(out, result)
    low, high = result["ci95"]
    print(f"{name}: success {100 * result['success_mean']:.1f} +- {100 * result['success_std']:.1f} % "
          f"(top-{params.eval.top_k} over {result['n_seeds']} seeds; {result['successes']}/{result['episodes']} episodes, "
          f"95 % interval {100 * low:.0f}-{100 * high:.0f} %)"
          + "".join(f"; {kind.replace('_', ' ')} {v['successes']}/{v['episodes']}" for kind, v in pooled.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
