"""MetaWorld v3 environment layer: cameras, depth, point clouds, proprioception, experts."""

import os

# Headless rendering: EGL works with Mesa's software driver; must be set before mujoco is imported.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import warnings  # noqa: E402

# MetaWorld's experts warn on every episode that their gains exceed the action range; we clip.
warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high", category=UserWarning)
