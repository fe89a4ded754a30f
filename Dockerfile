# An image with the project's dependencies that runs any pipeline stage of a mounted git clone.
# Build and run it with scripts/container.sh (docker or podman; see its header), or by hand:
#   docker build -t vggtdp .
#   docker run --rm -v "$PWD:$PWD" -w "$PWD" -e PYTHONPATH="$PWD" vggtdp dvc repro demos@disassemble-v3
#
# Build arguments (all optional):
#   BASE_IMAGE        a Debian bookworm image; with or without python3 (a plain debootstrap of bookworm works:
#                     python3 and python3-venv are then installed with apt)
#   TORCH_SPEC        pip requirement for torch (default torch==2.13.0)
#   TORCH_INDEX_URL   the index torch comes from: the CPU build by default, .../whl/cu126 for CUDA. torch is
#                     never taken from PyPI, whose default Linux build is the multi-GB CUDA one.
#   TORCH_FIND_LINKS  a folder inside the build (e.g. mounted with `podman build -v DIR:/wheels:ro`) holding the
#                     torch wheel; it is installed from there, without any index
#   PIP_CERT          a CA bundle inside the build (e.g. `podman build -v BUNDLE:/host-ca.crt:ro`) for a proxy
#                     that intercepts TLS
# Only pyproject.toml and constraints.txt are copied in (.dockerignore): the image holds the dependencies, not the
# project's code, which stages import from the mounted clone (PYTHONPATH). Code changes never rebuild the image.
ARG BASE_IMAGE=python:3.11-slim-bookworm
FROM ${BASE_IMAGE}

ARG TORCH_SPEC="torch==2.13.0"
ARG TORCH_INDEX_URL="https://download.pytorch.org/whl/cpu"
ARG TORCH_FIND_LINKS=""
ARG PIP_CERT=""

# Headless GL for MuJoCo's EGL backend (Mesa's software renderer), git for DVC, and python3 when the base has none.
RUN set -e; py=""; command -v python3 >/dev/null || py="python3 python3-venv"; \
    apt-get update; \
    DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
        libegl1 libopengl0 libegl-mesa0 libgl1-mesa-dri libgbm1 git $py; \
    rm -rf /var/lib/apt/lists/*; \
    git config --system --add safe.directory '*'
RUN python3 -m venv /opt/venv
# PYTHONPATH: stages import the mounted clone's vggtdp (scripts/container.sh points it at the clone's path).
ENV PATH=/opt/venv/bin:$PATH VIRTUAL_ENV=/opt/venv PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 \
    MUJOCO_GL=egl PYOPENGL_PLATFORM=egl PYTHONUNBUFFERED=1 PYTHONDONTWRITEBYTECODE=1 \
    PYTHONPATH=/work/vggtdp VGGTDP_IN_CONTAINER=1

WORKDIR /opt/vggtdp
COPY pyproject.toml constraints.txt ./
# torch alone first (no deps: they come pinned by constraints.txt below), so that the project's install keeps it.
RUN set -e; [ -n "$PIP_CERT" ] || unset PIP_CERT; \
    if [ -n "$TORCH_FIND_LINKS" ]; then \
        pip install --no-deps --no-index --find-links "$TORCH_FIND_LINKS" "$TORCH_SPEC"; \
    else \
        pip install --no-deps --index-url "$TORCH_INDEX_URL" "$TORCH_SPEC"; \
    fi; \
    python -c "from importlib.metadata import version; print('torch==' + version('torch'))" > torch-constraint.txt; cat torch-constraint.txt
# The project's dependencies (and dev extras) at the tested versions, installed with a stub of the package. The
# stub's empty package is removed, its metadata (vggtdp's version, which the demo store records) stays.
RUN set -e; [ -n "$PIP_CERT" ] || unset PIP_CERT; \
    mkdir -p vggtdp && touch vggtdp/__init__.py README.md; \
    pip install ".[dev,cluster]" -c constraints.txt -c torch-constraint.txt; \
    rm -rf "$(python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')/vggtdp" vggtdp README.md build; \
    python -c "import torch, mujoco, metaworld, dvc, mlflow; print('torch', torch.__version__, 'cuda', torch.version.cuda)"

# The repository (a git clone, with dvc.yaml and params.yaml) is mounted here, or at its own path.
WORKDIR /work/vggtdp
CMD ["dvc", "repro"]
