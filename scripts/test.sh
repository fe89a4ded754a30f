#!/usr/bin/env bash
# The test suite: set up (if needed), then pytest (unit tests, benchmarks, one pipeline smoke run).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/bootstrap.sh
export PATH="$PWD/.venv/bin:$PATH"
exec python -m pytest "$@"
