import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

PROJECT_ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    # Threads oversubscribe badly on a 2-core machine when another process is busy (REFERENCE.md).
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
