"""Pose encoding, the pretraining losses and the geometry metrics."""

import math

import pytest
import torch

from vggtdp.envs.cameras import rotation_from_rpy
from vggtdp.pretraining.geometry import (
    camera_loss,
    camera_ray_directions,
    depth_loss,
    depth_metrics,
    matrix_to_quaternion,
    mean_rotation,
    pose_encoding,
    pose_errors,
    quaternion_to_matrix,
    ray_loss,
    relative_pose_encoding,
    rotation_angle_deg,
    rotation_from_rays,
    with_relative_rotations,
    world_ray_directions,
)


def random_rotations(n, seed=0):
    gen = torch.Generator().manual_seed(seed)
    q = torch.randn(n, 4, generator=gen, dtype=torch.float64)
    return quaternion_to_matrix(q)


def random_poses(B, S, seed=0):
    pose = torch.eye(4, dtype=torch.float64).repeat(B, S, 1, 1)
    pose[..., :3, :3] = random_rotations(B * S, seed).reshape(B, S, 3, 3)
    pose[..., :3, 3] = torch.randn(B, S, 3, generator=torch.Generator().manual_seed(seed + 1), dtype=torch.float64)
    return pose


def intrinsics(B, S, focal=100.0, size=112):
    K = torch.tensor([[focal, 0, (size - 1) / 2], [0, focal, (size - 1) / 2], [0, 0, 1]], dtype=torch.float64)
    return K.repeat(B, S, 1, 1)


def test_quaternion_round_trip_including_half_turns():
    rotations = torch.cat([random_rotations(200), torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))[None]])
    quat = matrix_to_quaternion(rotations)
    assert torch.all(quat[:, 3] >= 0)
    torch.testing.assert_close(quaternion_to_matrix(quat), rotations, atol=1e-9, rtol=0)


def test_rotation_angle_of_a_known_turn():
    turn = torch.tensor(rotation_from_rpy(30.0, 0.0, 0.0))
    assert float(rotation_angle_deg(torch.eye(3, dtype=torch.float64), turn)) == pytest.approx(30.0, abs=1e-6)


def test_first_view_is_the_identity_and_others_are_relative_to_it():
    poses = random_poses(2, 3)
    enc = pose_encoding(poses, intrinsics(2, 3), (112, 112))
    torch.testing.assert_close(enc[:, 0, :7], torch.tensor([0, 0, 0, 0, 0, 0, 1.0], dtype=torch.float64).expand(2, 7))
    # moving the whole rig rigidly changes nothing: the encoding is relative to view 0
    rigid = random_poses(1, 1, seed=7)[0, 0]
    torch.testing.assert_close(pose_encoding(rigid @ poses, intrinsics(2, 3), (112, 112)), enc, atol=1e-9, rtol=0)
    assert enc[0, 0, 7] == pytest.approx(2 * math.atan(112 / 200))


def test_camera_loss_is_zero_on_exact_predictions_and_positive_otherwise():
    enc = pose_encoding(random_poses(2, 3), intrinsics(2, 3), (112, 112)).float()
    assert float(camera_loss(enc, enc)) == 0.0
    flipped = enc.clone()
    flipped[..., 3:7] *= -1  # the same rotations
    assert float(camera_loss(flipped, enc)) == 0.0
    for index in (0, 4, 8):  # translation, rotation, field of view
        wrong = enc.clone()
        wrong[..., index] += 0.1
        assert float(camera_loss(wrong, enc)) > 0


def test_depth_loss_is_zero_on_exact_depth_at_unit_confidence_and_positive_otherwise():
    gen = torch.Generator().manual_seed(0)
    target = torch.rand(3, 16, 16, generator=gen) + 0.5
    valid = torch.rand(3, 16, 16, generator=gen) > 0.2
    ones = torch.ones_like(target)
    kwargs = {"gradient_weight": 1.0, "confidence_alpha": 0.05}
    assert float(depth_loss(target, ones, target, valid, **kwargs)["depth"]) == 0.0
    assert float(depth_loss(target + 0.05, ones, target, valid, **kwargs)["depth"]) > 0
    bumpy = target.clone()
    bumpy[:, ::2] += 0.05
    parts = depth_loss(bumpy, ones, target, valid, **kwargs)
    assert float(parts["depth_grad"]) > 0
    # invalid pixels are ignored entirely
    garbage = torch.where(valid, target, torch.full_like(target, 100.0))
    assert float(depth_loss(garbage, ones, target, valid, **{**kwargs, "gradient_weight": 0.0})["depth"]) == 0.0


def test_depth_metrics():
    target = torch.full((2, 8, 8), 2.0)
    valid = torch.ones_like(target, dtype=torch.bool)
    exact = depth_metrics(target, target, valid)
    assert torch.all(exact["abs_rel"] == 0) and torch.all(exact["delta1"] == 1)
    off = depth_metrics(target * 1.3, target, valid)
    assert torch.allclose(off["abs_rel"], torch.tensor(0.3)) and torch.all(off["delta1"] == 0)


def test_pose_errors_measure_the_perturbation():
    poses = random_poses(1, 2)
    enc = pose_encoding(poses, intrinsics(1, 2), (112, 112))
    moved = poses.clone()
    moved[0, 1, :3, :3] = moved[0, 1, :3, :3] @ torch.tensor(rotation_from_rpy(0.0, 5.0, 0.0))
    errors = pose_errors(pose_encoding(moved, intrinsics(1, 2), (112, 112)), enc)
    assert float(errors["rotation_deg"][0, 0]) == pytest.approx(5.0, abs=1e-6)


def test_mean_rotation_of_symmetric_turns_is_the_middle():
    turns = torch.stack([torch.tensor(rotation_from_rpy(0.0, 0.0, d)) for d in (-10.0, 10.0)])
    assert float(rotation_angle_deg(mean_rotation(turns), torch.eye(3, dtype=torch.float64))) < 1e-6


def test_per_view_poses_compose_into_the_relative_encoding():
    poses = random_poses(2, 3, seed=3)
    K = intrinsics(2, 3)
    expected = pose_encoding(poses, K, (112, 112))
    fov = expected[..., 7:]
    per_view = torch.cat((poses[..., :3, 3], matrix_to_quaternion(poses[..., :3, :3]), fov), dim=-1)
    composed = relative_pose_encoding(per_view)
    assert float(camera_loss(composed.float(), expected.float())) < 1e-5


def test_exact_rays_fit_back_to_each_camera_rotation_and_the_relative_encoding():
    """The ray head's targets, fitted with the camera-frame rays that the field of view gives, recover each
    view's rotation; with those rotations the pose encoding is unchanged."""
    poses = random_poses(2, 3, seed=5)
    K = intrinsics(2, 3, focal=97.0)
    K[1, 2, 0, 0] = K[1, 2, 1, 1] = 135.0  # views with another field of view
    expected = pose_encoding(poses, K, (112, 112))
    world = world_ray_directions(poses, K, (112, 112), 14)
    assert world.shape == (2, 3, 64, 3)
    torch.testing.assert_close(world.norm(dim=-1), torch.ones(2, 3, 64, dtype=torch.float64))
    camera = camera_ray_directions(expected[..., 7:], (112, 112), 14)
    torch.testing.assert_close(rotation_from_rays(world, camera), poses[..., :3, :3])
    # the ray through the image centre is the optical axis (one patch as large as the image is centred there)
    centre = camera_ray_directions(expected[..., 7:], (113, 113), 113)
    torch.testing.assert_close(centre[..., 0, :], torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(2, 3, 3))
    noisy = expected.clone()
    noisy[..., 3:7] = torch.tensor([0.3, 0.1, 0.2, 0.9])
    refitted = with_relative_rotations(noisy, rotation_from_rays(world, camera))
    assert float(camera_loss(refitted.float(), expected.float())) < 1e-5


def test_ray_fit_averages_independent_ray_errors():
    """Each ray off by about 3 degrees at random: the fitted rotation is much closer than that."""
    poses = random_poses(4, 1, seed=7)
    K = intrinsics(4, 1)
    world = world_ray_directions(poses, K, (112, 112), 14)
    gen = torch.Generator().manual_seed(0)
    noisy = world + 0.05 * torch.randn(world.shape, generator=gen, dtype=torch.float64)
    camera = camera_ray_directions(pose_encoding(poses, K, (112, 112))[..., 7:], (112, 112), 14)
    error = rotation_angle_deg(rotation_from_rays(noisy, camera), poses[..., :3, :3])
    assert float(error.max()) < 1.5


def test_ray_loss_is_zero_on_exact_rays_and_positive_otherwise():
    rays = world_ray_directions(random_poses(1, 2), intrinsics(1, 2), (56, 56), 14).float()
    assert float(ray_loss(rays, rays)) == 0.0
    assert float(ray_loss(rays.flip(-1), rays)) > 0
