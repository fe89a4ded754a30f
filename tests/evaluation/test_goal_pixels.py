"""The goal's pixel from calibration: its 3-D position through each camera's matrices lands on the marker
MetaWorld draws, so a pixel label needs no rendering of the goal."""

import numpy as np
import pytest

from tests.training.test_trainer import _params
from vggtdp.envs.metaworld_env import MetaWorldEnv
from vggtdp.evaluation.first_frames import goal_pixels, marker_centroids


@pytest.mark.parametrize("task", ["reach-v3", "pick-out-of-hole-v3", "stick-pull-v3"])
def test_the_projected_goal_lands_on_its_rendered_pixels_within_1_px_in_every_view(task):
    env_cfg = _params({}).env  # params.yaml's views at its image size
    env = MetaWorldEnv(task, env_cfg)
    try:
        seen = 0
        for seed in (200000, 200001, 200002):
            obs = env.reset(seed)
            projected = goal_pixels(env, obs.extrinsics, obs.state[-3:])
            for camera, centroid in marker_centroids(env).items():
                if centroid is None:  # the marker is hidden behind the scene in this view: no label there
                    continue
                assert np.hypot(*(projected[camera] - centroid)) < 1.0, (seed, camera, projected[camera], centroid)
                seen += 1
        assert seen >= 3 * len(env_cfg.cameras) - 1  # at most one view of the nine hides it
    finally:
        env.close()
