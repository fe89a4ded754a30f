"""Training-only labels computed from a demo store: what a policy may learn from but never sees in closed loop."""

from __future__ import annotations

import numpy as np

from vggtdp.data.demo_store import VIEW_COPIES
from vggtdp.envs.pointcloud import project

GOAL = slice(36, 39)  # MetaWorld v3's observation ends with the goal's world position
OBJECT = slice(4, 7)  # after the hand (3) and gripper (1): the first object's world position
OCCLUSION_M = 0.03  # a surface this much in front of the goal's depth hides it (the marker's own radius is less)


def normalized_pixels(uv: np.ndarray, size: int) -> np.ndarray:
    """Pixel coordinates (centres at integers) -> [-1, 1] across the image, the frame of a spatial soft-argmax
    over any map covering it: pixel 0 spans [-1, -1 + 2 / size], its centre at -1 + 1 / size."""
    return (np.asarray(uv, dtype=np.float64) + 0.5) / size * 2 - 1


def goal_pixel_labels(goal: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray,
                      depth: np.ndarray) -> np.ndarray:
    """Per frame, the goal's pixel in one view: goal [N, 3] world positions, extrinsics [N, 4, 4] camera-to-world,
    depth [N, H, W] metres (0: nothing) -> [N, 3] float32 (u, v in [-1, 1], visible 1 or 0). Hidden: behind the
    camera, outside the image, or a surface more than OCCLUSION_M in front of it at its pixel."""
    n, size = len(goal), depth.shape[-1]
    out = np.zeros((n, 3), dtype=np.float32)
    for i in range(n):
        uv, z = project(goal[i][None].astype(np.float64), intrinsics, extrinsics[i])
        u, v = uv[0]
        col, row = int(round(u)), int(round(v))
        inside = z[0] > 0 and 0 <= col < size and 0 <= row < size
        seen = inside and (depth[i, row, col] == 0 or depth[i, row, col] >= z[0] - OCCLUSION_M)
        out[i] = (*normalized_pixels([u, v], size), float(seen))
    return out


def demo_goal_pixels(demos, cameras: list[str], copy: int | None = None) -> tuple[np.ndarray, list[str]]:
    """The goal-pixel labels of every frame of a demo store in each of `cameras` -> ([N, V, 3], the arrays read);
    `copy` k: in the k-th moved-camera copy of each frame (demos.view_augment), through its own extrinsics and depth."""
    goal = demos["data/state"][:, GOAL]
    views, names = [], ["data/state"]
    for cam in cameras:
        intrinsics = np.asarray(demos.attrs["cameras"][cam]["intrinsics"])
        if copy is None:
            pose, depth = f"data/extrinsics/{cam}", f"data/depth/{cam}"
            views.append(goal_pixel_labels(goal, intrinsics, demos[pose][:], demos[depth][:].astype(np.float32)))
        else:
            pose, depth = f"{VIEW_COPIES}/extrinsics/{cam}", f"{VIEW_COPIES}/depth/{cam}"
            views.append(goal_pixel_labels(goal, intrinsics, demos[pose][:, copy],
                                           demos[depth][:, copy].astype(np.float32)))
        names += [pose, depth]
    return np.stack(views, axis=1), names


def camera_calibration(demos, cameras: list[str]) -> tuple[dict[str, np.ndarray], list[str]]:
    """The views' fixed calibration, as a robot would have measured it once -> ({"camera_intrinsics": [V, 3, 3],
    "camera_extrinsics": [V, 4, 4] camera-to-world}, the arrays read). A camera whose pose moves during the demos (one
    on the hand) has no fixed calibration: refused by name."""
    poses = []
    for cam in cameras:
        pose = demos[f"data/extrinsics/{cam}"][:]
        if not np.allclose(pose, pose[0], atol=1e-6):
            raise ValueError(f"camera {cam} moves during the demos of {demos.path} (its extrinsics change), so it has "
                             f"no fixed calibration for methods.vggt_dp.keypoint_frame hand: use fixed cameras "
                             f"(env.cameras) or keypoint_frame image")
        poses.append(pose[0])
    intrinsics = [np.asarray(demos.attrs["cameras"][cam]["intrinsics"]) for cam in cameras]
    arrays = {"camera_intrinsics": np.stack(intrinsics).astype(np.float32),
              "camera_extrinsics": np.stack(poses).astype(np.float32)}
    return arrays, [f"data/extrinsics/{cam}" for cam in cameras]
