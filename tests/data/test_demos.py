import dataclasses
from pathlib import Path

import numpy as np
import pytest

import vggtdp.envs  # noqa: F401
from vggtdp.config import DemosConfig, EnvConfig, PointCloudConfig
from vggtdp.data.demo_store import open_demo_store, partial_paths
from vggtdp.data.demos import DemoGenerationError, generate_demos

ENV = EnvConfig(cameras=["corner2", "topview"], image_size=28)
CLOUD = PointCloudConfig(cameras=["corner2"], num_points=32, presample=512)
TINY = DemosConfig(n_episodes=2, max_attempts=6, max_steps=200, stop_after_success=6, min_success_steps=3,
                   workers=1)


@pytest.fixture(scope="module")
def reach_store(tmp_path_factory):
    path = tmp_path_factory.mktemp("demos") / "reach-v3.zarr"
    summary = generate_demos("reach-v3", path, demos=TINY, env_cfg=ENV, point_cloud=CLOUD, progress=False)
    return open_demo_store(path), summary


def test_store_holds_every_array_the_methods_need(reach_store):
    store, summary = reach_store
    assert store.n_episodes == 2 == summary.episodes_kept
    n = store.n_steps
    for cam in ["corner2", "topview"]:
        assert store[f"data/rgb/{cam}"].shape == (n, 28, 28, 3)
        assert store[f"data/depth/{cam}"].shape == (n, 28, 28)
        assert len(store.attrs["cameras"][cam]["intrinsics"]) == 3
    assert store["data/point_cloud"].shape == (n, 32, 3)
    assert store["data/proprio"].shape == (n, 10) and store["data/state"].shape == (n, 39)
    assert np.abs(store["data/action"][:]).max() <= 1.0
    assert store.attrs["versions"]["metaworld"] == "3.1.1"
    assert len(store["meta/episode_seeds"][:]) == 2


def test_episodes_follow_the_keep_and_stop_rules(reach_store):
    store, _ = reach_store
    success = store["data/success"][:]
    for i in range(store.n_episodes):
        episode = success[store.episode_slice(i)]
        first = int(np.argmax(episode))
        assert episode[first], "every kept episode succeeds"
        assert episode.sum() >= TINY.min_success_steps
        assert len(episode) == first + TINY.stop_after_success + 1  # stopped m steps after the first success


def test_same_params_give_identical_arrays_also_when_rendered_in_parallel(reach_store, tmp_path):
    store, _ = reach_store
    again = tmp_path / "reach-v3.zarr"
    parallel = dataclasses.replace(TINY, workers=2)
    generate_demos("reach-v3", again, demos=parallel, env_cfg=ENV, point_cloud=CLOUD, progress=False)
    other = open_demo_store(again)
    names = [n for n, _ in store.root.arrays()] + ["data/" + n for n, _ in store.root["data"].arrays()]
    names += [f"data/{kind}/{cam}" for kind in ("rgb", "depth", "extrinsics") for cam in store.cameras]
    names += ["meta/episode_ends", "meta/episode_seeds"]
    for name in names:
        np.testing.assert_array_equal(store[name][:], other[name][:], err_msg=name)


def test_the_same_params_make_the_same_bytes_so_what_reads_the_store_stays_done(reach_store, tmp_path):
    store, _ = reach_store
    again = tmp_path / "reach-v3.zarr"
    generate_demos("reach-v3", again, demos=TINY, env_cfg=ENV, point_cloud=CLOUD, progress=False)
    first = Path(store.path)
    files = sorted(f.relative_to(first) for f in first.rglob("*") if f.is_file())
    assert files == sorted(f.relative_to(again) for f in again.rglob("*") if f.is_file())
    assert [f for f in files if (first / f).read_bytes() != (again / f).read_bytes()] == []


def test_running_out_of_attempts_is_a_clear_error_and_leaves_no_store(tmp_path):
    impossible = DemosConfig(n_episodes=2, max_attempts=3, max_steps=5, min_success_steps=5, stop_after_success=None)
    path = tmp_path / "reach-v3.zarr"
    with pytest.raises(DemoGenerationError, match=r"only 0 of 2 .* in 3 attempts .*max_attempts"):
        generate_demos("reach-v3", path, demos=impossible, env_cfg=ENV, point_cloud=CLOUD, progress=False)
    assert not path.exists() and not partial_paths(path)


def test_a_stopped_recording_does_not_wait_for_the_queued_episodes():
    """The consumer stopping (SIGTERM's exception in the stage, or close()) cancels what the workers have not
    started: closing returns in well under the time of the 14 episodes still queued."""
    import time

    from vggtdp.data.demos import _recordings

    cfg = dataclasses.replace(TINY, workers=2, stop_after_success=20)
    seeds = list(range(16))
    names = [f"data/{k}" for k in ("state", "proprio", "gripper", "action", "success", "point_cloud")]
    names += [f"data/{k}/{cam}" for cam in ENV.cameras for k in ("rgb", "depth", "extrinsics")]
    recordings = _recordings("reach-v3", seeds, cfg, ENV, CLOUD, names, env=None)
    started = time.perf_counter()
    next(recordings), next(recordings)
    two_episodes = time.perf_counter() - started  # on two workers: with worker start-up; the 14 left take longer
    started = time.perf_counter()
    recordings.close()
    assert time.perf_counter() - started < max(two_episodes, 1.0)
