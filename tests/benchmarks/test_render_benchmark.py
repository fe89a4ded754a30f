"""Render speed: the project's fast offscreen path against MetaWorld's default render, per camera frame.

Both are measured in the same run at the default image size; the ratio goes into the benchmark JSON
(`extra_info`), so `pytest --benchmark-compare` shows it next to earlier runs.
"""

import time

import numpy as np
import pytest

import vggtdp.envs  # noqa: F401
from tests.benchmarks import gate
from vggtdp.config import EnvConfig
from vggtdp.envs.cameras import CameraRig
from vggtdp.envs.metaworld_env import default_render_env

TASK, CAMERA, SIZE = "stick-pull-v3", "corner2", EnvConfig().image_size


@pytest.fixture(scope="module")
def default_env():
    env = default_render_env(TASK, CAMERA, SIZE)
    env.reset()
    yield env
    env.close()


@pytest.fixture(scope="module")
def fast_rig(default_env):
    # A second model copy, so MSAA can be switched off before this rig's GL context exists.
    import mujoco

    model = mujoco.MjModel.from_xml_path(default_env.unwrapped.fullpath)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    rig = CameraRig(model, [CAMERA], SIZE, fast=True)
    yield rig, data
    rig.close()


def _median_ms(fn, repeats=15):
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1000 * float(np.median(times))


@pytest.mark.benchmark(group="render")
def test_fast_render_rgb(benchmark, fast_rig):
    rig, data = fast_rig
    frame = benchmark(lambda: rig.render(data, depth=False)[CAMERA])
    assert frame.rgb.shape == (SIZE, SIZE, 3)


@pytest.mark.benchmark(group="render")
def test_default_metaworld_render_rgb(benchmark, default_env):
    image = benchmark(default_env.render)
    assert image.shape == (SIZE, SIZE, 3)


@pytest.mark.benchmark(group="render")
def test_fast_render_speedup_over_default(benchmark, fast_rig, default_env):
    rig, data = fast_rig
    def default_and_fast_ms():
        return _median_ms(default_env.render), _median_ms(lambda: rig.render(data, depth=False))

    default_ms, fast_ms = default_and_fast_ms()
    fast_with_depth_ms = _median_ms(lambda: rig.render(data, depth=True))
    benchmark.extra_info.update(default_ms=default_ms, fast_ms=fast_ms, fast_with_depth_ms=fast_with_depth_ms,
                                speedup=default_ms / fast_ms, image_size=SIZE)
    benchmark.pedantic(lambda: rig.render(data, depth=True), rounds=5)
    print(f"\nrender per {SIZE}px frame: default {default_ms:.1f} ms, fast {fast_ms:.1f} ms "
          f"({default_ms / fast_ms:.1f}x), fast rgb+depth {fast_with_depth_ms:.1f} ms")
    gate.check(benchmark, "fast_render_speedup", default_ms / fast_ms,
               measure_again=lambda: (lambda ms: ms[0] / ms[1])(default_and_fast_ms()))
