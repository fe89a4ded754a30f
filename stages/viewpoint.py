"""DVC stage `viewpoint`: rerun the best EMA snapshot of `viewpoint.method` on `viewpoint.task` with
per-step camera orientation noise of +-d degrees -> metrics/viewpoint.json, plots/viewpoint.json."""

import argparse
import json
import logging
import sys
from dataclasses import asdict
from pathlib import Path

from vggtdp.config import load_params
from vggtdp.evaluation.evaluate import Evaluator, snapshot_epochs
from vggtdp.policies.methods import METHODS
from vggtdp.outputs import write_json
from vggtdp.tracking import stage_run


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--models-dir", default="models")
    parser.add_argument("--tokens-dir", default="data/tokens")
    parser.add_argument("--eval-dir", default="metrics/eval")
    parser.add_argument("--out", default="metrics/viewpoint.json")
    parser.add_argument("--plot", default="plots/viewpoint.json")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")

    params = load_params(args.params)
    cfg = params.viewpoint
    evaluation = json.loads((Path(args.eval_dir) / cfg.method / f"{cfg.task}.json").read_text())
    seed = params.train.seeds[0]
    best_epoch = evaluation["per_seed"][str(seed)]["best_epochs"][0]  # the chosen checkpoint
    checkpoint = snapshot_epochs(Path(args.models_dir) / cfg.method / cfg.task / f"seed_{seed}")[best_epoch]
    tokens = Path(args.tokens_dir) / f"{cfg.task}.zarr" if "tokens" in METHODS[cfg.method].obs_keys else None

    import mlflow

    curve = []
    with stage_run("viewpoint", params.tracking, params={"viewpoint": asdict(cfg), "checkpoint": str(checkpoint)},
                   inputs=[args.params, str(checkpoint)]):
        for degrees in cfg.degrees:
            if degrees == 0 and cfg.n_episodes == params.eval.n_episodes:
                # the eval stage already rolled this snapshot out, unperturbed, on the same seeds
                success = evaluation["per_seed"][str(seed)]["by_epoch"][str(best_epoch)]
                curve.append({"degrees": degrees, "success": success})
                mlflow.log_metric("success", success, step=0)
                print(f"viewpoint {cfg.method} {cfg.task} +-0 deg: success {success:.2f} (from the eval stage)")
                continue
            evaluator = Evaluator(params, cfg.method, cfg.task, tokens_path=tokens, noise_degrees=degrees,
                                  noise_cameras=cfg.cameras)
            try:
                summary = evaluator.evaluate(checkpoint, evaluator.protocol_seeds(cfg.n_episodes))
            finally:
                evaluator.close()
            curve.append({"degrees": degrees, "success": summary.success_rate})
            mlflow.log_metric("success", summary.success_rate, step=int(degrees))
            print(f"viewpoint {cfg.method} {cfg.task} +-{degrees:g} deg: success {summary.success_rate:.2f}")
        for path, data in ((args.out, {"method": cfg.method, "task": cfg.task, "checkpoint": str(checkpoint),
                                        "curve": curve}), (args.plot, curve)):
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            write_json(path, data)
    return 0


if __name__ == "__main__":
    sys.exit(main())
