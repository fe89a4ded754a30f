"""A committed ten-task cell against its recompute through the campaign: which keys agree less what no rerun
repeats (vggtdp.records.VOLATILE), and which differ.

    .venv/bin/python results/2026-12-23-campaigns/compare_cell.py COMMIT CELL RECOMPUTED --how "..." --out OUT.json

COMMIT: the commit whose CELL (results/ten-task/cells/<method>/<task>.json) is compared; RECOMPUTED: the cell the
campaign wrote for it (e.g. in a worktree's results/ten-task/cells/).
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from vggtdp.records import VOLATILE, stable  # noqa: E402


def leaves(d, prefix=""):
    if isinstance(d, dict):
        return {k: v for key, value in d.items() for k, v in leaves(value, f"{prefix}.{key}" if prefix else key).items()}
    return {prefix: d}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("commit")
    parser.add_argument("cell")
    parser.add_argument("recomputed", type=Path)
    parser.add_argument("--how", required=True, help="the command that recomputed it")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    committed = json.loads(subprocess.check_output(["git", "-C", str(ROOT), "show", f"{args.commit}:{args.cell}"]))
    recomputed = json.loads(args.recomputed.read_text())
    a, b = leaves(stable(committed)), leaves(stable(recomputed))
    shared = sorted(set(committed) & set(recomputed))
    result = {"cell": args.cell, "committed_commit": committed["commit"], "recomputed_commit": recomputed["commit"],
              "machine": recomputed.get("machine"), "committed_machine": committed.get("machine"),
              "recomputed_through": args.how, "keys_compared": shared,
              "keys_only_recomputed": sorted(set(recomputed) - set(committed)),
              "keys_only_committed": sorted(set(committed) - set(recomputed)),
              "leaves_compared": sum(k.split(".")[0] in shared for k in a),
              "differ_less_volatile": sorted(k for k in a if k.split(".")[0] in shared and a[k] != b.get(k, "<absent>")),
              "volatile": list(VOLATILE),
              "check_seed_successes": [committed["check_seeds"]["successes"], recomputed["check_seeds"]["successes"]],
              "protocol_mean": [committed["success_mean"], recomputed["success_mean"]]}
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{result['leaves_compared']} values compared, {len(result['differ_less_volatile'])} differ -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
