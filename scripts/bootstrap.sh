#!/usr/bin/env bash
# Idempotent setup of a fresh machine: Debian packages for headless GL, a virtual environment at .venv,
# torch first (so the project's install keeps it), then the project with its dev extras, then the
# MLflow experiment. Safe to rerun: finished steps are skipped.
#
#   TORCH_SPEC       pip requirement for torch (default torch==2.13.0, the CPU build on PyPI's index here)
#   TORCH_INDEX_URL  index for torch, e.g. https://download.pytorch.org/whl/cu126 for a CUDA build
#   PYTHON           interpreter that creates .venv (default python3; 3.10 or newer)
set -euo pipefail
cd "$(dirname "$0")/.."

TORCH_SPEC=${TORCH_SPEC:-torch==2.13.0}
PYTHON=${PYTHON:-python3}
GL_PACKAGES=(libegl1 libopengl0 libegl-mesa0 libgl1-mesa-dri libgbm1)

missing=()
for pkg in "${GL_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "ok installed" || missing+=("$pkg")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "bootstrap: installing Debian packages for headless GL: ${missing[*]}"
  if [ "$(id -u)" = 0 ]; then SUDO=""; elif sudo -n true 2>/dev/null; then SUDO="sudo"; else
    echo "bootstrap: need root to install ${missing[*]} (apt-get install ${missing[*]})" >&2; exit 1
  fi
  $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

if [ ! -x .venv/bin/python ]; then
  echo "bootstrap: creating .venv with $($PYTHON --version)"
  "$PYTHON" -m venv .venv
fi
PIP=(.venv/bin/python -m pip --disable-pip-version-check -q)

if ! .venv/bin/python -c "import torch" 2>/dev/null; then
  echo "bootstrap: installing $TORCH_SPEC ${TORCH_INDEX_URL:+from $TORCH_INDEX_URL}"
  "${PIP[@]}" install "$TORCH_SPEC" ${TORCH_INDEX_URL:+--index-url "$TORCH_INDEX_URL"}
fi
torch_version=$(.venv/bin/python -c "import torch; print(torch.__version__)")

# Reinstall the project only when its requirements changed since the last bootstrap.
stamp=".venv/.vggtdp-installed-$(cat pyproject.toml constraints.txt | sha256sum | cut -c1-16)-$torch_version"
if [ ! -f "$stamp" ]; then
  echo "bootstrap: installing vggtdp[dev] (keeping torch $torch_version)"
  echo "torch==$torch_version" > .venv/torch-constraint.txt
  "${PIP[@]}" install -e ".[dev]" -c constraints.txt -c .venv/torch-constraint.txt
  rm -f .venv/.vggtdp-installed-* && touch "$stamp"
fi

[ -d .git ] || { echo "bootstrap: this is not a git clone; DVC needs git (git init && git add -A && git commit)" >&2; exit 1; }
.venv/bin/python -m vggtdp.tracking
