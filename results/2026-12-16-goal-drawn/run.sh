#!/usr/bin/env bash
# The learning curves of this folder: run from a checkout whose data/demos and data/tokens the default
# `dvc repro` made (so the demos' first frames draw the goal where it is), two jobs at a time, one thread
# each; rows go to this folder's curves.jsonl, then plot.py draws curves.png / curves.md.
#   results/2026-12-16-goal-drawn/run.sh CHECKOUT   (CHECKOUT: that checkout; default: this one)
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
CHECKOUT="$(cd "${1:-$HERE/../..}" && pwd)"
PY="$CHECKOUT/.venv/bin/python"
CURVES="$CHECKOUT/results/2026-12-15-learning-curves/curves.py"
common=(--worker 0 --workers 1 --log "$HERE/curves.jsonl" --out /tmp/vggtdp-curves-goal-drawn)
LOGS=/tmp/goal-drawn
source "$HERE/../2026-12-15-learning-curves/pair.sh"
# token_norm none: the default when these ran (b45b17e); explicit since e038768 made center the default
pair "--precision bf16 --tasks reach-v3 --methods vggt_dp --set token_norm=\"none\"" "--precision bf16 --tasks reach-v3 --methods vggt_dp --set token_norm=\"center\""
pair "--precision bf16 --tasks stick-pull-v3 --methods vggt_dp --set token_norm=\"none\"" "--precision bf16 --tasks stick-pull-v3 --methods vggt_dp --set token_norm=\"center\""
pair "--precision bf16 --tasks pick-out-of-hole-v3 --methods vggt_dp --set token_norm=\"center\"" "--precision fp32 --tasks reach-v3 --methods dp"
"$PY" "$HERE/../2026-12-15-learning-curves/plot.py" "$HERE"
