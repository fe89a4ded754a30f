# An image that runs any pipeline stage: `docker run -v "$PWD:/work/vggtdp" IMAGE dvc repro STAGE`.
FROM python:3.11-slim-bookworm

ARG TORCH_SPEC="torch==2.13.0"
ARG TORCH_INDEX_URL="https://download.pytorch.org/whl/cpu"

# Headless GL for MuJoCo's EGL backend (Mesa's software renderer), and git for DVC.
RUN apt-get update && apt-get install -y --no-install-recommends \
        libegl1 libopengl0 libegl-mesa0 libgl1-mesa-dri libgbm1 git \
    && rm -rf /var/lib/apt/lists/*
# PYTHONPATH: stages import the mounted checkout's vggtdp, not the copy baked into the image.
ENV MUJOCO_GL=egl PYOPENGL_PLATFORM=egl PYTHONUNBUFFERED=1 PYTHONPATH=/work/vggtdp

WORKDIR /opt/vggtdp
# torch first, from the chosen index, so that the project's install keeps it.
RUN pip install --no-cache-dir "$TORCH_SPEC" --index-url "$TORCH_INDEX_URL"
COPY pyproject.toml constraints.txt README.md ./
COPY vggtdp ./vggtdp
RUN python -c "import torch; print(f'torch=={torch.__version__}')" > /tmp/torch-constraint.txt \
    && pip install --no-cache-dir ".[dev]" -c constraints.txt -c /tmp/torch-constraint.txt

# The repository (a git clone, with dvc.yaml and params.yaml) is mounted here.
WORKDIR /work/vggtdp
RUN git config --global --add safe.directory /work/vggtdp
CMD ["dvc", "repro"]
