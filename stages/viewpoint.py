"""DVC stage `viewpoint`: rerun the best EMA snapshot of `viewpoint.method` on `viewpoint.task` with
per-step camera orientation noise of +-d degrees (`viewpoint.degrees`) and with each camera turned by a fixed d
degrees for the whole episode (`viewpoint.offsets`) -> the success curves (--details, --plot, each point's
`mode`: noise or offset) and their points as headline figures (--metrics). Each point's rollouts wait in
.cache/rollouts until the outputs are written: a killed run's rerun resumes from the points it finished."""

import json
import sys
from dataclasses import asdict, replace
from pathlib import Path

from vggtdp import headlines
from vggtdp.evaluation.evaluate import Evaluator, snapshot_epochs
from vggtdp.evaluation.rollout_cache import RolloutCache
from vggtdp.outputs import write_json
from vggtdp.tracking import stage_run
from vggtdp.stage_cli import parse, run, stage_parser


def main() -> int:
    parser = stage_parser(__doc__, record="the curve, with the snapshot it comes from")
    parser.add_argument("--method", help="the method scored (default: viewpoint.method; a campaign names each cell's)")
    parser.add_argument("--task", help="the task (default: viewpoint.task)")
    parser.add_argument("--evaluation", required=True, type=Path,
                        help="the eval stage's record of viewpoint.method on viewpoint.task (its best snapshot)")
    parser.add_argument("--models", required=True, type=Path, help="that method's models folder for the task")
    parser.add_argument("--plot", required=True, help="the curve as DVC plot data (JSON)")
    args, params = parse(parser)
    cfg = replace(params.viewpoint, method=args.method or params.viewpoint.method,
                              task=args.task or params.viewpoint.task)
    evaluation = json.loads(args.evaluation.read_text())
    seed = params.train.seeds[0]
    best_epoch = evaluation["per_seed"][str(seed)]["best_epochs"][0]  # the chosen checkpoint
    checkpoint = snapshot_epochs(args.models / f"seed_{seed}")[best_epoch]

    import mlflow

    curve, cache = [], RolloutCache()
    with stage_run("viewpoint", params.tracking, params={"viewpoint": asdict(cfg), "checkpoint": str(checkpoint)},
                   inputs=[args.params, str(checkpoint)], method=cfg.method):
        for mode, angles in (("noise", cfg.degrees), ("offset", cfg.offsets)):
            for degrees in angles:
                if degrees == 0 and cfg.n_episodes == params.eval.n_episodes and not params.eval.fresh_seeds:
                    # the eval stage already rolled this snapshot out, unperturbed, on the same seeds
                    success = evaluation["per_seed"][str(seed)]["by_epoch"][str(best_epoch)]
                    curve.append({"mode": mode, "degrees": degrees, "success": success,
                                  "successes": round(success * cfg.n_episodes), "episodes": cfg.n_episodes})
                    mlflow.log_metric("success", success, step=0)
                    print(f"viewpoint {cfg.method} {cfg.task} +-0 deg: success {success:.2f} (from the eval stage)")
                    continue
                # the policy's provenance names the encoder its tokens came from (checked before it rolls out)
                evaluator = Evaluator(params, cfg.method, cfg.task, noise_degrees=degrees, noise_cameras=cfg.cameras,
                                      noise_held=mode == "offset", nominal_extrinsics=not cfg.calibrated, cache=cache)
                try:
                    summary = evaluator.evaluate(checkpoint, evaluator.protocol_seeds(cfg.n_episodes))
                finally:
                    evaluator.close()
                curve.append({"mode": mode, "degrees": degrees, "success": summary.success_rate,
                              "successes": sum(e.success for e in summary.episodes), "episodes": len(summary.episodes)})
                mlflow.log_metric(f"success_{mode}", summary.success_rate, step=int(degrees))
                print(f"viewpoint {cfg.method} {cfg.task} {mode} {degrees:g} deg: success {summary.success_rate:.2f}")
        headlines.write({"method": cfg.method, "task": cfg.task, "checkpoint": str(checkpoint), "curve": curve},
                        headlines.viewpoint(curve), details=args.details, metrics=args.metrics)
        write_json(args.plot, curve)
        cache.clear()
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
