"""The results report: success per task and method against the paper, the viewpoint curve, latency."""

from __future__ import annotations

import json
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from vggtdp import methods  # noqa: E402
from vggtdp.config import TASKS_WITHOUT_PHASE_FLAGS  # noqa: E402
from vggtdp.evaluation.protocol import intervals_overlap, wilson_interval  # noqa: E402
from vggtdp.outputs import save_figure  # noqa: E402
from vggtdp.pretraining.run import rotation_summary  # noqa: E402
from vggtdp.tracking import ui_url  # noqa: E402

PAPER = json.loads((Path(__file__).with_name("paper_results.json")).read_text())


def method_label(method: str) -> str:
    """The paper's name for a method it reports, else the method's own label (vggtdp/methods/<name>/)."""
    return PAPER["methods"].get(method) or methods.get(method).label


SEED_SETS = {"eval": "evaluation seeds (protocol)", "demo_seeds": "its demo seeds", "check_seeds": "check seeds"}


def summary_cli(doc: str, summarise, markdown, figure, names: tuple[str, str]) -> int:
    """The command line of a campaign's summary script: `script.py FOLDER` -> FOLDER/summary.json, FOLDER/<names[0]>
    (markdown(summary)) and FOLDER/<names[1]> (figure(summary, path)), from summarise(FOLDER)."""
    import argparse

    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path, help="the campaign's folder (holding cells/)")
    folder = parser.parse_args().folder
    summary = summarise(folder)
    (folder / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (folder / names[0]).write_text(markdown(summary))
    figure(summary, folder / names[1])
    print(f"{len(summary['tasks'])} tasks -> {folder / names[0]}")
    return 0


def results_table(tasks: list[str], methods: list[str], eval_dir: Path) -> dict:
    """{"rows": [{task, ours: {method: [mean, std] %}, ci95: {method: [low, high] %}, episodes: {...},
    seed_sets: {method: {set: [successes, episodes]}}, runs: {method: MLflow run}, paper: {...}}],
    "average": {...}}; missing -> None."""
    rows = []
    for task in tasks:
        ours, ci95, episodes, seed_sets, runs = {}, {}, {}, {}, {}
        for method in methods:
            path = eval_dir / method / f"{task}.json"
            if path.exists():
                m = json.loads(path.read_text())
                ours[method] = [100 * m["success_mean"], 100 * m["success_std"]]
                ci95[method] = [100 * v for v in m["ci95"]]
                episodes[method] = m["episodes"]
                seed_sets[method] = {"eval": [m["successes"], m["episodes"]],
                                     **{k: [m[k]["successes"], m[k]["episodes"]] for k in SEED_SETS if k in m}}
                runs[method] = m.get("mlflow_run")
            else:
                ours[method] = ci95[method] = episodes[method] = seed_sets[method] = runs[method] = None
        paper = {m: PAPER["success"].get(task, {}).get(m) for m in methods}
        rows.append({"task": task, "ours": ours, "ci95": ci95, "episodes": episodes, "seed_sets": seed_sets,
                     "runs": runs, "paper": paper})
    average = {}
    for method in methods:
        values = [r["ours"][method][0] for r in rows if r["ours"][method] is not None]
        paper = [r["paper"][method][0] for r in rows if r["paper"][method] is not None]
        average[method] = {"ours": float(np.mean(values)) if values else None,
                           "paper": float(np.mean(paper)) if paper else None}
    return {"rows": rows, "average": average}


def comparisons(table: dict, methods: list[str]) -> list[str]:
    """Per task, every pair of methods: told apart by the 95 % intervals, or inside each other's noise."""
    lines = []
    for row in table["rows"]:
        done = [m for m in methods if row["ci95"][m] is not None]
        apart, noise = [], []
        for i, a in enumerate(done):
            for b in done[i + 1:]:
                if intervals_overlap(row["ci95"][a], row["ci95"][b]):
                    noise.append(f"{method_label(a)} ~ {method_label(b)}")
                else:
                    hi, lo = (a, b) if row["ours"][a][0] > row["ours"][b][0] else (b, a)
                    apart.append(f"{method_label(hi)} > {method_label(lo)}")
        if apart or noise:
            lines.append(f"{row['task']}: " + "; ".join(
                ([f"outside the intervals: {', '.join(apart)}"] if apart else [])
                + ([f"inside each other's intervals (no difference can be claimed): {', '.join(noise)}"]
                   if noise else [])))
    return lines


def _cell(value, ci=None, episodes=None) -> str:
    if value is None:
        return "n/a"
    text = f"{value[0]:.1f} ± {value[1]:.1f}"
    return text if ci is None else f"{text} [{ci[0]:.0f}–{ci[1]:.0f}] (n={episodes})"


def _count(pair) -> str:
    return "n/a" if pair is None else f"{pair[0]}/{pair[1]} ({100 * pair[0] / pair[1]:.0f} %)"


def _run_link(run: dict | None) -> str:
    if not run:
        return "n/a"
    return f"[{run['run_id'][:8]}]({ui_url(run['experiment_id'], page='runs/' + run['run_id'])})"


def markdown(table: dict, methods: list[str], notes: list[str], labels: dict[str, str] | None = None,
             geometry: dict | None = None, diagnostics: list[str] | None = None) -> str:
    """`labels`: extra text for a method's column (VGGT-DP: the encoder weights it used);
    `geometry`: the pretrain stage's metrics, shown as a table; `diagnostics`: diagnostics_table's lines."""
    labels = labels or {}
    head = "| task | " + " | ".join(f"{method_label(m)}{' ' + labels[m] if m in labels else ''} (ours) | {method_label(m)} (paper)"
                                    for m in methods) + " |"
    lines = ["# Results", "",
             "Success rate (%), mean ± std over training seeds of each seed's top-k evaluations, "
             "[95 % Wilson interval] over the n episodes behind it.", "",
             head, "|---|" + "---|---|" * len(methods)]
    for row in table["rows"]:
        cells = " | ".join(f"{_cell(row['ours'][m], row['ci95'][m], row['episodes'][m])} | {_cell(row['paper'][m])}"
                           for m in methods)
        lines.append(f"| {row['task']} | {cells} |")
    avg = table["average"]
    fmt = lambda v: "n/a" if v is None else f"{v:.1f}"  # noqa: E731
    lines.append("| **average** | " + " | ".join(f"**{fmt(avg[m]['ours'])}** | {fmt(avg[m]['paper'])}"
                                              for m in methods) + " |")
    lines += ["", *[f"- {n}" for n in notes + comparisons(table, methods)], ""]
    lines += ["## Beyond the protocol: the best snapshot from other seeds", "",
              "Successes / episodes. Demo seeds: the episodes it was trained on (does it replay them?); "
              "check seeds: episodes no choice was made on (was the snapshot picked by luck?). "
              "The eval stage's MLflow run (with `mlflow ui` serving the project's store).", "",
              "| task | method | " + " | ".join(SEED_SETS.values()) + " | MLflow run |",
              "|---|---|" + "---|" * (len(SEED_SETS) + 1)]
    for row in table["rows"]:
        for m in methods:
            sets = row["seed_sets"][m] or {}
            lines.append(f"| {row['task']} | {method_label(m)} | " + " | ".join(_count(sets.get(k)) for k in SEED_SETS)
                         + f" | {_run_link(row.get('runs', {}).get(m))} |")
    lines.append("")
    lines += diagnostics or []
    if geometry:
        lines += geometry_table(geometry)
    lines += ["![success](success.png)", "", "![learning curves](learning_curves.png)", "",
              "![viewpoint](viewpoint.png)", "", "![latency](latency.png)", ""]
    return "\n".join(lines)


def phase_lines(tasks: list[str], methods: list[str], eval_dir: Path, videos_dir: Path, report_dir: Path) -> list[str]:
    """How far the best snapshot's failing protocol episodes got (the eval JSON's `phases`), with links to
    the GIFs of its recorded episodes."""
    lines = ["## How far the failures got", "",
             "The best snapshot's failing protocol episodes (of n): the share that came near the object and "
             "that grasped it (MetaWorld's 0/1 flags; reach reports distances there, so `-`), and medians of how "
             "far the object moved and of its final distance to the goal (reach: the hand's), in cm; videos: the "
             "first episodes of each snapshot, rendered every step.", "",
             "| task | method | failures (n) | near object | grasped | object moved | final distance to goal | videos |",
             "|---|---|---|---|---|---|---|---|"]
    share = lambda table, key: "-" if key not in table or table[key] > 1 else f"{100 * table[key]:.0f} %"  # noqa: E731
    for task in tasks:
        for method in methods:
            path = eval_dir / method / f"{task}.json"
            phases = json.loads(path.read_text()).get("phases") if path.exists() else None
            if not phases:
                continue
            failures, everything = phases["best"]["failures"], phases["best"]["all"]
            flags = {} if task in TASKS_WITHOUT_PHASE_FLAGS else failures  # reach's "flags" are not flags
            gifs = sorted((videos_dir / method / task).glob("*.gif"))
            links = " ".join(f"[{'✓' if g.stem.endswith('success') else '✗'}]({os.path.relpath(g, report_dir)})"
                             for g in gifs[-4:])
            lines.append(f"| {task} | {method_label(method)} | {failures['episodes']} ({everything['episodes']}) | "
                         f"{share(flags, 'near_object')} | {share(flags, 'grasp_success')} | "
                         f"{failures.get('object_moved_cm', '-')} | {failures.get('final_to_goal_cm', '-')} | "
                         f"{links or '-'} |")
    return lines + [""]


def diagnostics_table(tasks: list[str], methods: list[str], eval_dir: Path, probe_dir: Path) -> list[str]:
    """Where the episode's information goes, per task: R^2 (held-out episodes) of what differs between
    episodes from the frozen features and from each policy's condition, and the open-loop check."""
    lines = ["## Where the episode's information goes", "",
             "R² on held-out episodes of what differs between them (object / goal position; n/a: does not vary), "
             "from frozen features (ridge; projector-shaped probe on raw and centred tokens) and from each "
             "trained policy's condition vector; open loop on its demos: chunk error and the spread of its first "
             "action over episodes against the demos' spread (0: the same first action for every episode).", "",
             "| task | features or policy | object R² | goal R² | open-loop chunk error | first-action spread (demos) |",
             "|---|---|---|---|---|---|"]
    r2 = lambda scores, key: f"{scores[key]:.2f}" if key in scores else "n/a"  # noqa: E731
    for task in tasks:
        path = probe_dir / f"{task}.json"
        if path.exists():
            probe = json.loads(path.read_text())
            for kind, features in (("ridge", probe["ridge"]), ("projector", probe.get("projector", {}))):
                for feature, scores in features.items():
                    lines.append(f"| {task} | {kind}: {feature.replace('_', ' ')} | {r2(scores, 'object')} | "
                                 f"{r2(scores, 'goal')} | | |")
        for method in methods:
            path = eval_dir / method / f"{task}.json"
            d = json.loads(path.read_text()).get("diagnostics") if path.exists() else None
            if d:
                ol = d["open_loop"]
                lines.append(f"| {task} | {method_label(method)} condition | {r2(d['condition_probe'], 'object')} | "
                             f"{r2(d['condition_probe'], 'goal')} | {ol['chunk_mae']:.3f} | "
                             f"{ol['first_action_spread']:.3f} ({ol['demo_first_action_spread']:.3f}) |")
    return lines + [""]


def geometry_table(metrics: dict) -> list[str]:
    """The encoder's geometry evidence (metrics/pretrain.json of the pretrain stage)."""
    rows = [("pretrained (shipped weights)", metrics.get("pretrained")),
            ("per-camera mean depth and pose", metrics.get("mean_baseline")),
            ("random weights + trained heads", metrics.get("random_weights_trained_heads"))]
    lines = ["## Encoder geometry (held-out pretraining scenes)", "",
             "| encoder | depth AbsRel | depth δ<1.25 | rotation error (median °) | translation error (median m) |",
             "|---|---|---|---|---|"]
    for name, m in rows:
        if m:
            lines.append(f"| {name} | {m['depth_abs_rel']:.3f} | {m['depth_delta1']:.3f} | "
                         f"{rotation_summary(m)} | {m['translation_error_m_median']:.3f} |")
    probe = metrics.get("probe")
    if probe:
        lines += ["", f"Linear probe R² (frozen tokens → end-effector and object positions, {probe['task']}, "
                      f"{probe['pretrained']['train_frames']} training frames): pretrained "
                      f"{probe['pretrained']['mean_r2']:.3f}, random weights {probe['random_weights']['mean_r2']:.3f}, "
                      f"raw pixels {probe['raw_pixels']['mean_r2']:.3f}."]
    return lines + [""]


def success_figure(table: dict, methods: list[str], out: Path) -> Path:
    tasks = [r["task"] for r in table["rows"]]
    x = np.arange(len(tasks))
    width = 0.8 / (2 * len(methods))
    fig, ax = plt.subplots(figsize=(max(6, 1.3 * len(tasks)), 3.8))
    colors = plt.get_cmap("tab10")
    for i, method in enumerate(methods):
        ours = [r["ours"][method] or [np.nan, 0] for r in table["rows"]]
        ci = [r["ci95"][method] or [np.nan, np.nan] for r in table["rows"]]
        paper = [r["paper"][method] or [np.nan, 0] for r in table["rows"]]
        errors = [[o[0] - c[0] for o, c in zip(ours, ci)], [c[1] - o[0] for o, c in zip(ours, ci)]]
        ax.bar(x + (2 * i) * width, [o[0] for o in ours], width, yerr=errors, capsize=2, color=colors(i),
               label=f"{method_label(method)} (ours, 95 % interval)")
        ax.bar(x + (2 * i + 1) * width, [p[0] for p in paper], width, color=colors(i), alpha=0.35,
               label=f"{method_label(method)} (paper)")
    ax.set_xticks(x + width * (len(methods) - 0.5), [t.replace("-v3", "") for t in tasks], rotation=20, fontsize=8)
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7, ncol=2)
    ax.grid(axis="y", alpha=0.3)
    return save_figure(fig, out)


def learning_curves(tasks: list[str], methods: list[str], eval_dir: Path, train_dir: Path) -> list[dict]:
    """Success of every evaluated EMA snapshot against its training step, with its 95 % interval:
    [{task, method, seed, epoch, step, success, ci95}] (a DVC plot and the learning-curve figure)."""
    rows = []
    for task in tasks:
        for method in methods:
            evaluation, training = eval_dir / method / f"{task}.json", train_dir / method / f"{task}.json"
            if not (evaluation.exists() and training.exists()):
                continue
            m, t = json.loads(evaluation.read_text()), json.loads(training.read_text())
            for seed, score in m["per_seed"].items():
                run = t["seeds"][seed]
                for epoch, rate in score["by_epoch"].items():
                    n = m["episodes_per_evaluation"]
                    rows.append({"task": task, "method": method, "seed": int(seed), "epoch": int(epoch),
                                 "step": round(int(epoch) * run["steps"] / run["epochs"]), "success": rate,
                                 "ci95": wilson_interval(round(rate * n), n)})
    return rows


def learning_curve_figure(rows: list[dict], tasks: list[str], methods: list[str], out: Path) -> Path:
    fig, axes = plt.subplots(1, len(tasks), figsize=(4 * len(tasks), 3.2), squeeze=False)
    colors = plt.get_cmap("tab10")
    for ax, task in zip(axes[0], tasks):
        for i, method in enumerate(methods):
            points = sorted((r["step"], r["success"], r["ci95"]) for r in rows if r["task"] == task and r["method"] == method)
            if points:
                steps = [p[0] for p in points]
                ax.plot(steps, [100 * p[1] for p in points], "o-", color=colors(i), label=method_label(method))
                ax.fill_between(steps, [100 * p[2][0] for p in points], [100 * p[2][1] for p in points],
                                color=colors(i), alpha=0.12)
        ax.set_title(task, fontsize=9)
        ax.set_xlabel("training step")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("success (%), 95 % interval")
    labelled = {}  # every method once, whichever panel drew it (a task may lack some methods)
    for ax in axes[0]:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            labelled.setdefault(label, handle)
    # beside the last panel, so that no curve is hidden however many methods there are
    axes[0][-1].legend(labelled.values(), labelled.keys(), fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1))
    return save_figure(fig, out, bbox_inches="tight")


def viewpoint_figure(curve: list[dict] | None, out: Path) -> Path:
    fig, ax = plt.subplots(figsize=(4.5, 3))
    paper = PAPER["viewpoint"]["curve"]
    ax.plot([p[0] for p in paper], [p[1] for p in paper], "o--", color="gray", label="paper (VGGT-DP)")
    noise = [c for c in curve or [] if c.get("mode", "noise") == "noise"]
    offset = [c for c in curve or [] if c.get("mode") == "offset"]
    if noise:
        ax.plot([c["degrees"] for c in noise], [100 * c["success"] for c in noise], "o-", color="tab:blue",
                label="ours, per-step noise")
    if offset:
        ax.plot([c["degrees"] for c in offset], [100 * c["success"] for c in offset], "s-", color="tab:orange",
                label="ours, fixed offset")
    ax.set_xlabel("viewpoint rotation: per-step noise (± degrees) or fixed offset (degrees)")
    ax.set_ylabel("success (%)")
    ax.set_title(f"viewpoint robustness, {PAPER['viewpoint']['task']}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(fig, out)
