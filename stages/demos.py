"""DVC stage `demos@<task>`: scripted-expert demonstrations of one task -> a demo store (zarr), with the
recording's summary (--details) and its headline figure (--metrics)."""

import sys
import tempfile
from dataclasses import asdict
from pathlib import Path

import vggtdp.envs  # noqa: F401  (headless GL settings, before mujoco loads)
from vggtdp import headlines
from vggtdp.data.demo_store import open_demo_store
from vggtdp.data.demos import generate_demos
from vggtdp.report.figures import demo_preview
from vggtdp.tracking import stage_run
from vggtdp.stage_cli import parse, run, stage_parser


def main() -> int:
    parser = stage_parser(__doc__, task=True, record="the recording's summary")
    parser.add_argument("--store", required=True, type=Path, help="the demo store to write (<task>.zarr)")
    args, params = parse(parser)
    if args.task not in params.tasks:
        sys.exit(f"task {args.task!r} is not under `tasks` in {args.params} ({sorted(params.tasks)})")
    demos = params.demos_for(args.task)
    out = args.store
    logged = {"task": args.task, "demos": asdict(demos), "env": asdict(params.env),
              "point_cloud": asdict(params.point_cloud)}
    inputs = [args.params]

    import mlflow

    with stage_run(f"demos@{args.task}", params.tracking, params=logged, inputs=inputs):
        summary = generate_demos(args.task, out, demos=demos, env_cfg=params.env, point_cloud=params.point_cloud)
        mlflow.log_metrics({k: v for k, v in asdict(summary).items() if isinstance(v, (int, float))})
        store = open_demo_store(out)
        with tempfile.TemporaryDirectory() as tmp:
            mlflow.log_artifact(str(demo_preview(store, Path(tmp) / f"{args.task}_frames.png")))
        headlines.write(asdict(summary), headlines.demos(asdict(summary)), details=args.details, metrics=args.metrics)
    print(f"{args.task}: kept {summary.episodes_kept}/{summary.attempts} attempts, mean length "
          f"{summary.mean_length:.0f}, {summary.recorded_steps_per_s:.1f} recorded steps/s, "
          f"{summary.wall_s:.0f} s -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(run(main))
