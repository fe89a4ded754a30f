#!/usr/bin/env bash
# Idempotent setup of a fresh machine: Debian packages for headless GL (and Chromium for the MLflow UI test),
# a virtual environment at .venv, torch first (so the project's install keeps it), then the project with its
# dev extras, then the MLflow experiment. Safe to rerun: finished steps are skipped.
#
#   TORCH_SPEC       pip requirement for torch (default torch==2.13.0, the CPU build on PyPI's index here)
#   TORCH_INDEX_URL  index for torch, e.g. https://download.pytorch.org/whl/cu126 for a CUDA build
#   PYTHON           interpreter that creates .venv (default python3; 3.10 or newer)
set -euo pipefail
cd "$(dirname "$0")/.."

TORCH_SPEC=${TORCH_SPEC:-torch==2.13.0}
PYTHON=${PYTHON:-python3}
GL_PACKAGES=(libegl1 libopengl0 libegl-mesa0 libgl1-mesa-dri libgbm1)

# apt_install NEEDED WHAT PACKAGE...: install the packages not yet there; without root, stop if NEEDED is yes,
# else only say so
apt_install() {
  local needed=$1 what=$2 missing=() pkg
  shift 2
  for pkg in "$@"; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "ok installed" || missing+=("$pkg")
  done
  [ ${#missing[@]} -gt 0 ] || return 0
  echo "bootstrap: installing Debian packages for $what: ${missing[*]}"
  if [ "$(id -u)" = 0 ]; then SUDO=""; elif sudo -n true 2>/dev/null; then SUDO="sudo"; else
    echo "bootstrap: need root to install ${missing[*]} (apt-get install ${missing[*]})" >&2
    if [ "$needed" = yes ]; then exit 1; else return 0; fi
  fi
  $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
}
apt_install yes "headless GL" "${GL_PACKAGES[@]}"
# the stages run without it; tests/test_mlflow_ui.py reads the MLflow UI in it and is skipped where it is missing
apt_install no "the MLflow UI test" chromium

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
  echo "bootstrap: installing vggtdp[dev,cluster] (keeping torch $torch_version)"
  echo "torch==$torch_version" > .venv/torch-constraint.txt
  "${PIP[@]}" install -e ".[dev,cluster]" -c constraints.txt -c .venv/torch-constraint.txt
  rm -f .venv/.vggtdp-installed-* && touch "$stamp"
fi

[ -d .git ] || { echo "bootstrap: this is not a git clone; DVC needs git (git init && git add -A && git commit)" >&2; exit 1; }
.venv/bin/python -m vggtdp.tracking
