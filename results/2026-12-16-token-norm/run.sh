#!/usr/bin/env bash
# Does `methods.vggt_dp.token_norm: center` beat the paper's `none` outside the intervals? A second
# training seed for the reach and stick-pull pairs of ../2026-12-16-goal-drawn (whose seed-0 rows this
# folder's summary pools with these), the default on pick-out-of-hole (only centred ran there after the
# fix) and a second centred seed there. Two jobs at a time, one thread each, same protocol (curves.py).
#   results/2026-12-16-token-norm/run.sh [CHECKOUT]   (a checkout at or after b45b17e; default: this one)
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
CHECKOUT="$(cd "${1:-$HERE/../..}" && pwd)"
PY="$CHECKOUT/.venv/bin/python"
CURVES="$CHECKOUT/results/2026-12-15-learning-curves/curves.py"
common=(--worker 0 --workers 1 --log "$HERE/curves.jsonl" --out /tmp/vggtdp-curves-token-norm --precision bf16 --methods vggt_dp)
C='--set token_norm="center"'  # word-split from $1/$2: the quotes stay, as JSON wants
N='--set token_norm="none"'    # explicit since e038768 made center the default (the first three pairs ran before it)
LOGS=/tmp/token-norm
source "$HERE/../2026-12-15-learning-curves/pair.sh"
pair "--tasks reach-v3 --seed 1 $N" "--tasks reach-v3 --seed 1 $C"
pair "--tasks pick-out-of-hole-v3 $N" "--tasks stick-pull-v3 --seed 1 $N"
pair "--tasks pick-out-of-hole-v3 --seed 1 $C" "--tasks stick-pull-v3 --seed 1 $C"
pair "--tasks pick-out-of-hole-v3 --seed 1 $N" "--tasks pick-out-of-hole-v3 --seed 2 $C"
"$PY" "$CHECKOUT/results/2026-12-15-learning-curves/plot.py" "$HERE"
"$PY" "$HERE/summary.py"
