#!/usr/bin/env bash
# The main job: set up (if needed), then `dvc repro` with the project's environment. Arguments go to dvc repro.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/bootstrap.sh
export PATH="$PWD/.venv/bin:$PATH"
exec dvc repro "$@"
