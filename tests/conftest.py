import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

PROJECT_ROOT = Path(__file__).resolve().parent.parent
# A VGGT aggregator small enough for unit tests: 28 px -> 2 x 2 patches, tokens 64 wide.
TINY_AGGREGATOR = {"img_size": 28, "patch_size": 14, "embed_dim": 32, "depth": 2, "num_heads": 2, "mlp_ratio": 2.0,
                   "num_register_tokens": 4, "patch_embed": "conv"}


@pytest.hookimpl(tryfirst=True)
def pytest_configure(config):
    """pytest-benchmark keeps its runs per CPU model, so `--benchmark-compare` compares absolute times only
    with the same CPU's earlier runs (the gate in tests/benchmarks/gate.py compares machine-free ratios)."""
    if getattr(config.option, "benchmark_storage", None) in (".benchmarks", "file://./.benchmarks"):  # not a chosen one
        from tests.benchmarks.gate import cpu_name

        slug = "".join(c if c.isalnum() else "-" for c in cpu_name()).strip("-")
        config.option.benchmark_storage = f"file://./.benchmarks/{slug}"


def pytest_collection_modifyitems(items):
    """The files that hold a `slow` or `faults` test first, each file's tests still together (their module
    fixtures are built once): on parallel workers (scripts/test.sh) the long files start at once instead of last."""
    long_files = {item.path for item in items if item.get_closest_marker("slow") or item.get_closest_marker("faults")}
    items.sort(key=lambda item: item.path not in long_files)  # stable: the order within each group stays


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    # Threads oversubscribe badly on a 2-core machine when another process is busy (REFERENCE.md).
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def load_script(path: Path):
    """A script of scripts/ or results/ as a module (its main() does not run)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"script_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def write_synthetic_demos(path: Path, lengths=(20, 14), cameras=("corner2",), size=28, seed=0) -> Path:
    """A small but valid demo store whose actions follow the proprioception smoothly."""
    from vggtdp.data.demo_store import DemoStoreWriter

    rng = np.random.default_rng(seed)
    writer = DemoStoreWriter(path, cameras=list(cameras), image_size=size, cloud_shape=(16, 3), chunk_steps=8,
                             attrs={"task": "reach-v3", "image_size": size, "point_cloud": {"shape": [16, 3]}})
    for e, n in enumerate(lengths):
        t = np.linspace(0, 1, n)[:, None]
        proprio = np.concatenate([np.sin(3 * t + e + np.arange(7)), np.cos(2 * t + np.arange(3))], axis=1)
        steps = {
            "data/state": rng.normal(size=(n, 39)), "data/proprio": proprio, "data/gripper": t,
            "data/action": np.tanh(np.concatenate([proprio[:, 7:], 2 * t - 1], axis=1)),
            "data/success": t[:, 0] > 0.8, "data/point_cloud": rng.normal(size=(n, 16, 3)),
        }
        for cam in cameras:
            steps[f"data/rgb/{cam}"] = rng.integers(0, 256, size=(n, size, size, 3))
            steps[f"data/depth/{cam}"] = rng.uniform(0.5, 2, size=(n, size, size))
            steps[f"data/extrinsics/{cam}"] = np.tile(np.eye(4), (n, 1, 1))
        writer.add_episode(steps, seed=e)
    return writer.commit({"episodes_kept": len(lengths)})


@pytest.fixture(scope="session")
def synthetic_task(tmp_path_factory):
    """(demo store path, token store path) of a synthetic task, tokens from a tiny random aggregator."""
    from vggtdp.data.demo_store import open_demo_store
    from vggtdp.data.token_store import precompute_tokens
    from vggtdp.encoders.tokens import build_frozen_encoder

    root = tmp_path_factory.mktemp("synthetic")
    demos = write_synthetic_demos(root / "demos" / "reach-v3.zarr")
    encoder = build_frozen_encoder(TINY_AGGREGATOR, None, seed=0, image_size=28, dtype="fp32")
    tokens = root / "tokens" / "reach-v3.zarr"
    precompute_tokens(encoder, open_demo_store(demos), ["corner2"], tokens, batch_size=8, progress=False)
    return demos, tokens
