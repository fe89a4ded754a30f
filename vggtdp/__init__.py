"""vggtdp: VGGT-DP and its baselines on MetaWorld, as a reproducible DVC pipeline."""

import os

__version__ = "0.1.0"

# Headless rendering: MuJoCo picks its GL backend when first imported, and the config's task check
# imports MetaWorld (and so MuJoCo) before any env module, so the default must be set here.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
