"""DP3-style point clouds: depth back-projected to world, fused over cameras, cropped, FPS-sampled."""

from __future__ import annotations

import numpy as np


def backproject(depth: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World xyz [M, 3] of the pixels with depth > 0, and their flat pixel indices [M]."""
    h, w = depth.shape
    v, u = np.indices((h, w))
    valid = depth.ravel() > 0
    z = depth.ravel()[valid]
    x = (u.ravel()[valid] - intrinsics[0, 2]) * z / intrinsics[0, 0]
    y = (v.ravel()[valid] - intrinsics[1, 2]) * z / intrinsics[1, 1]
    cam_points = np.stack([x, y, z], axis=1)
    world = cam_points @ extrinsics[:3, :3].T + extrinsics[:3, 3]
    return world, np.flatnonzero(valid)


def project(points: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (u, v) [M, 2] and camera-frame depth [M] of world points."""
    world_to_cam = np.linalg.inv(extrinsics)
    cam = points @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    uv = cam[:, :2] / cam[:, 2:3] * np.diag(intrinsics)[:2] + intrinsics[:2, 2]
    return uv, cam[:, 2]


def farthest_point_sample(points: np.ndarray, n: int) -> np.ndarray:
    """Indices of n points chosen greedily farthest from those already chosen (deterministic, starts at 0)."""
    m = len(points)
    if m <= n:  # too few points: keep them all and repeat to fill
        return np.resize(np.arange(m), n)
    chosen = np.empty(n, dtype=np.int64)
    distance = np.full(m, np.inf)
    chosen[0] = 0
    for i in range(1, n):
        distance = np.minimum(distance, np.sum((points - points[chosen[i - 1]]) ** 2, axis=1))
        chosen[i] = int(np.argmax(distance))
    return chosen


def fused_point_cloud(views: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], *, num_points: int,
                      workspace_min, workspace_max, use_rgb: bool, presample: int,
                      rng: np.random.Generator) -> np.ndarray:
    """views: (depth, rgb, intrinsics, extrinsics) per camera. Returns [num_points, 3 or 6] float32."""
    xyz_parts, rgb_parts = [], []
    for depth, rgb, intrinsics, extrinsics in views:
        xyz, pixels = backproject(depth, intrinsics, extrinsics)
        xyz_parts.append(xyz)
        rgb_parts.append(rgb.reshape(-1, 3)[pixels] / 255.0)
    xyz, rgb = np.concatenate(xyz_parts), np.concatenate(rgb_parts)
    inside = np.all((xyz >= workspace_min) & (xyz <= workspace_max), axis=1)
    xyz, rgb = xyz[inside], rgb[inside]
    if len(xyz) == 0:
        return np.zeros((num_points, 6 if use_rgb else 3), dtype=np.float32)
    if len(xyz) > presample:  # a random subset first: FPS costs O(points * num_points)
        keep = np.sort(rng.choice(len(xyz), presample, replace=False))
        xyz, rgb = xyz[keep], rgb[keep]
    idx = farthest_point_sample(xyz, num_points)
    cloud = np.concatenate([xyz[idx], rgb[idx]], axis=1) if use_rgb else xyz[idx]
    return cloud.astype(np.float32)
