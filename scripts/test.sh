#!/usr/bin/env bash
# The test suite: set up (if needed), then pytest (unit tests, one pipeline smoke run, benchmarks).
# With no arguments: every test but the benchmarks on all cores (a test file stays on one worker, so its module
# fixtures are built once), then the benchmarks alone, as a timing needs. With arguments: one pytest run of them.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/bootstrap.sh
export PATH="$PWD/.venv/bin:$PATH"
if [ $# -gt 0 ]; then exec python -m pytest "$@"; fi
status=0
python -m pytest -n auto --dist loadfile --no-loadscope-reorder --ignore=tests/benchmarks || status=$?
python -m pytest -p no:xdist tests/benchmarks || status=$?
exit $status
