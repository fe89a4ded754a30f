"""DVC stage `eval@<method>-<task>`: roll out every EMA snapshot of every training seed in MetaWorld
and score them with the paper's protocol -> metrics/eval/<method>/<task>.json. Each seed's best snapshot
is also rolled out from the demo seeds it was trained on and from check seeds no choice was made on."""

import argparse
import json
import logging
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

from vggtdp.config import load_params
from vggtdp.data.demo_store import open_demo_store
from vggtdp.data.sequence import WindowDataset
from vggtdp.evaluation.diagnostics import policy_diagnostics
from vggtdp.evaluation.evaluate import Evaluator, snapshot_epochs
from vggtdp.evaluation.protocol import aggregate_seeds, rate_summary, seed_score
from vggtdp.policies.diffusion import load_policy
from vggtdp.policies.methods import METHODS
from vggtdp.tracking import git_commit, stage_run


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
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")

    params = load_params(args.params)
    cfg = params.eval
    models = Path(args.models_dir) / args.method / args.task
    tokens = Path(args.tokens_dir) / f"{args.task}.zarr" if "tokens" in METHODS[args.method].obs_keys else None
    snapshots = {seed: snapshot_epochs(models / f"seed_{seed}") for seed in params.train.seeds}
    name = f"eval@{args.method}-{args.task}"
    demos = open_demo_store(Path(args.demos_dir) / f"{args.task}.zarr")
    demo_seeds = demos["meta/episode_seeds"][:].tolist()
    other_seeds = {"demo_seeds": demo_seeds[:cfg.demo_episodes],
                   "check_seeds": list(range(cfg.check_seed, cfg.check_seed + cfg.check_episodes))}
    p, method = params.policy, METHODS[args.method]
    data = WindowDataset(demos, method.obs_keys, horizon=p.horizon, n_obs_steps=p.n_obs_steps,
                         n_action_steps=p.n_action_steps, tokens_path=tokens, cameras=method.cameras(params))
    # the probe stage's first frames, for the diagnostics
    frames = dict(np.load(Path(args.probe_dir) / f"{args.task}.npz")) if cfg.diagnostics else None

    import mlflow

    with stage_run(name, params.tracking, params={"method": args.method, "task": args.task, "eval": asdict(cfg)},
                   inputs=[args.params, str(models)]):
        evaluator = Evaluator(params, args.method, args.task, tokens_path=tokens)
        per_seed, steps, wall = {}, 0, 0.0
        try:
            for seed, by_epoch in snapshots.items():
                success = {}
                for epoch, path in by_epoch.items():
                    summary = evaluator.evaluate(path, evaluator.protocol_seeds(cfg.n_episodes))
                    success[epoch] = summary.success_rate
                    steps, wall = steps + summary.env_steps, wall + summary.wall_s
                    mlflow.log_metric(f"seed{seed}/success", summary.success_rate, step=epoch)
                    print(f"{name} seed {seed} epoch {epoch}: success {summary.success_rate:.2f} "
                          f"({summary.env_steps_per_s:.1f} env steps/s, {summary.frames_encoded} frames encoded)")
                per_seed[seed] = seed_score(success, cfg.top_k, cfg.n_episodes)
                best = by_epoch[per_seed[seed]["best_epochs"][0]]
                for kind, seeds in other_seeds.items():
                    if seeds:
                        summary = evaluator.evaluate(best, seeds)
                        per_seed[seed][kind] = rate_summary(sum(e.success for e in summary.episodes), len(seeds))
                        print(f"{name} seed {seed} epoch {per_seed[seed]['best_epochs'][0]} from its {kind}: "
                              f"success {per_seed[seed][kind]['rate']:.2f} of {len(seeds)}")
                # where the episode's information goes: open loop on its demos, its condition probed
                if cfg.diagnostics:
                    per_seed[seed]["diagnostics"] = policy_diagnostics(
                        load_policy(best), method.obs_keys, data, demos.episode_ends, frames,
                        params.diagnose.n_train, env_cameras=params.env.cameras, cameras=method.cameras(params),
                        encoder=evaluator.encoder)
        finally:
            evaluator.close()
        pooled = {kind: rate_summary(sum(s[kind]["successes"] for s in per_seed.values()),
                                     sum(s[kind]["episodes"] for s in per_seed.values()))
                  for kind, seeds in other_seeds.items() if seeds}
        result = {**aggregate_seeds(per_seed), **pooled,
                  "diagnostics": per_seed[params.train.seeds[0]].get("diagnostics"),
                  "per_seed": {str(k): v for k, v in per_seed.items()},
                  "env_steps_per_s": steps / max(wall, 1e-9), "episodes_per_evaluation": cfg.n_episodes,
                  "encoder_weights": evaluator.encoder.weights if evaluator.encoder else None,
                  "seed_ranges": {"protocol": [cfg.seed, cfg.seed + cfg.n_episodes - 1], **{
                      kind: [min(seeds), max(seeds)] for kind, seeds in other_seeds.items() if seeds}},
                  "rollout_wall_s": wall, "commit": git_commit(Path.cwd())}
        mlflow.log_metrics({"success_mean": result["success_mean"], "success_std": result["success_std"],
                            "last_mean": result["last_mean"], "env_steps_per_s": result["env_steps_per_s"],
                            **{f"success_{kind}": v["rate"] for kind, v in pooled.items()}})
        out = Path(args.metrics_dir) / args.method / f"{args.task}.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2) + "\n")
    low, high = result["ci95"]
    print(f"{name}: success {100 * result['success_mean']:.1f} +- {100 * result['success_std']:.1f} % "
          f"(top-{cfg.top_k} over {len(per_seed)} seeds; {result['successes']}/{result['episodes']} episodes, "
          f"95 % interval {100 * low:.0f}-{100 * high:.0f} %)"
          + "".join(f"; {kind.replace('_', ' ')} {v['successes']}/{v['episodes']}" for kind, v in pooled.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
