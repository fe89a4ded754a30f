"""Camera pose encoding, the VGGT pretraining losses and the held-out geometry metrics.

Pose encoding (VGGT's "absT_quaR_FoV", 9 numbers per view): the view's world-to-camera extrinsics
expressed with the FIRST view's camera frame as the world (so view 0 is the identity), as
translation (3, metres), rotation quaternion (4, x y z w) and field of view (2, vertical then
horizontal, radians). Cameras follow OpenCV axes (x right, y down, z forward).

Camera rays (as RayDiffusion's "cameras as rays"): the unit direction, in the world frame, of the ray
through each patch centre. A view's rotation is the Kabsch fit of its camera-frame rays to them.
"""

from __future__ import annotations

import torch

POSE_ENCODING_DIM = 9


# ----------------------------------------------------------------------------- rotations


def matrix_to_quaternion(rot: torch.Tensor) -> torch.Tensor:
    """[..., 3, 3] rotation matrices -> [..., 4] unit quaternions (x, y, z, w) with w >= 0."""
    m = rot.to(torch.float64)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # Shepperd: take the largest of the four |q_i| from the diagonal, the rest from off-diagonals.
    q_abs = torch.sqrt(torch.clamp(torch.stack([1 + m00 - m11 - m22, 1 - m00 + m11 - m22,
                                                1 - m00 - m11 + m22, 1 + m00 + m11 + m22], dim=-1), min=0.0))
    candidates = torch.stack([
        torch.stack([q_abs[..., 0] ** 2, m[..., 1, 0] + m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                     m[..., 2, 1] - m[..., 1, 2]], dim=-1),
        torch.stack([m[..., 1, 0] + m[..., 0, 1], q_abs[..., 1] ** 2, m[..., 2, 1] + m[..., 1, 2],
                     m[..., 0, 2] - m[..., 2, 0]], dim=-1),
        torch.stack([m[..., 0, 2] + m[..., 2, 0], m[..., 2, 1] + m[..., 1, 2], q_abs[..., 2] ** 2,
                     m[..., 1, 0] - m[..., 0, 1]], dim=-1),
        torch.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1],
                     q_abs[..., 3] ** 2], dim=-1),
    ], dim=-2) / (2.0 * q_abs.clamp(min=0.1)[..., None])
    best = q_abs.argmax(dim=-1)
    quat = torch.gather(candidates, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    quat = quat / quat.norm(dim=-1, keepdim=True)
    quat = torch.where(quat[..., 3:] < 0, -quat, quat)
    return quat.to(rot.dtype)


def quaternion_to_matrix(quat: torch.Tensor) -> torch.Tensor:
    """[..., 4] quaternions (x, y, z, w), normalised here -> [..., 3, 3] rotation matrices."""
    x, y, z, w = (quat / quat.norm(dim=-1, keepdim=True).clamp(min=1e-8)).unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(*quat.shape[:-1], 3, 3)


def quaternion_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a * b of [..., 4] quaternions (x, y, z, w): the rotation b, then a."""
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                        aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], dim=-1)


def relative_pose_encoding(per_view: torch.Tensor) -> torch.Tensor:
    """[B, S, 9] per-view camera-to-scene poses (t, q, fov) in any common frame -> the pose encoding
    relative to view 0: extrinsics_i = inv(P_i) P_0, i.e. q_i^-1 q_0 and R_i^T (t_0 - t_i)."""
    t, q, fov = per_view[..., :3], per_view[..., 3:7], per_view[..., 7:]
    q = q / q.norm(dim=-1, keepdim=True).clamp(min=1e-6)
    q_inv = q * q.new_tensor([-1.0, -1.0, -1.0, 1.0])
    q_rel = quaternion_multiply(q_inv, q[:, :1].expand_as(q))
    rot_t = quaternion_to_matrix(q).transpose(-1, -2)
    t_rel = (rot_t @ (t[:, :1] - t)[..., None])[..., 0]
    return torch.cat((t_rel, q_rel, fov), dim=-1)


def rotation_angle_deg(rot_a: torch.Tensor, rot_b: torch.Tensor) -> torch.Tensor:
    """Geodesic angle between [..., 3, 3] rotations, degrees."""
    relative = rot_a.transpose(-1, -2).to(torch.float64) @ rot_b.to(torch.float64)
    cos = ((relative.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1.0, 1.0)
    return torch.rad2deg(torch.arccos(cos)).to(rot_a.dtype)


# ----------------------------------------------------------------------------- pose encoding


def relative_world_to_camera(cam_to_world: torch.Tensor) -> torch.Tensor:
    """[B, S, 4, 4] camera-to-world -> [B, S, 4, 4] world-to-camera with view 0's camera as the world."""
    first = cam_to_world[:, :1].to(torch.float64)
    return (torch.linalg.inv(cam_to_world.to(torch.float64)) @ first).to(cam_to_world.dtype)


def pose_encoding(cam_to_world: torch.Tensor, intrinsics: torch.Tensor, image_hw: tuple[int, int]) -> torch.Tensor:
    """[B, S, 4, 4] camera-to-world + [B, S, 3, 3] intrinsics -> [B, S, 9] (T, quat xyzw, fov_v, fov_h)."""
    extrinsics = relative_world_to_camera(cam_to_world)
    height, width = image_hw
    fov_v = 2 * torch.atan(height / (2 * intrinsics[..., 1, 1]))
    fov_h = 2 * torch.atan(width / (2 * intrinsics[..., 0, 0]))
    quat = matrix_to_quaternion(extrinsics[..., :3, :3])
    return torch.cat((extrinsics[..., :3, 3], quat, fov_v[..., None], fov_h[..., None]), dim=-1)


def pose_errors(pred: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per view (views 1.., relative to view 0): rotation error (deg), translation error (m) and the
    translation direction error (deg), each [B, S-1]."""
    rot_pred = quaternion_to_matrix(pred[:, 1:, 3:7].double())
    rot_true = quaternion_to_matrix(target[:, 1:, 3:7].double())
    t_pred, t_true = pred[:, 1:, :3].double(), target[:, 1:, :3].double()
    cos = torch.nn.functional.cosine_similarity(t_pred, t_true, dim=-1).clamp(-1.0, 1.0)
    return {"rotation_deg": rotation_angle_deg(rot_pred, rot_true),
            "translation_m": (t_pred - t_true).norm(dim=-1),
            "translation_deg": torch.rad2deg(torch.arccos(cos))}


# ----------------------------------------------------------------------------- camera rays


def patch_centres(image_hw: tuple[int, int], patch_size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel coordinates (u, v), each [N], of the patch centres in row-major patch order (pixel centres at
    integer coordinates, as the intrinsics)."""
    rows, cols = image_hw[0] // patch_size, image_hw[1] // patch_size
    centre = (patch_size - 1) / 2
    v = torch.arange(rows, dtype=torch.float64) * patch_size + centre
    u = torch.arange(cols, dtype=torch.float64) * patch_size + centre
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    return uu.flatten(), vv.flatten()


def _unit(x: torch.Tensor) -> torch.Tensor:
    return x / x.norm(dim=-1, keepdim=True).clamp(min=1e-12)


def _patch_rays(fx, fy, cx, cy, image_hw: tuple[int, int], patch_size: int) -> torch.Tensor:
    """Focal lengths and principal point, each [..., 1] -> [..., N, 3] unit camera-frame rays (OpenCV)
    through the patch centres."""
    u, v = (c.to(fx.device) for c in patch_centres(image_hw, patch_size))
    x, y = (u - cx) / fx, (v - cy) / fy
    return _unit(torch.stack((x, y, torch.ones_like(x)), dim=-1))


def camera_ray_directions(fov: torch.Tensor, image_hw: tuple[int, int], patch_size: int) -> torch.Tensor:
    """[..., 2] fields of view (vertical, horizontal; radians) -> [..., N, 3] unit rays through the patch
    centres in the camera frame, with the principal point at the image centre."""
    height, width = image_hw
    fy = height / (2 * torch.tan(fov[..., 0:1].double() / 2))
    fx = width / (2 * torch.tan(fov[..., 1:2].double() / 2))
    return _patch_rays(fx, fy, (width - 1) / 2, (height - 1) / 2, image_hw, patch_size)


def world_ray_directions(cam_to_world: torch.Tensor, intrinsics: torch.Tensor, image_hw: tuple[int, int],
                         patch_size: int) -> torch.Tensor:
    """[..., 4, 4] camera-to-world + [..., 3, 3] intrinsics -> [..., N, 3] unit directions, in the world
    frame, of the rays through the patch centres: the ray head's targets."""
    k = intrinsics.double()
    rays = _patch_rays(k[..., 0, 0, None], k[..., 1, 1, None], k[..., 0, 2, None], k[..., 1, 2, None], image_hw,
                       patch_size)
    return rays @ cam_to_world[..., :3, :3].double().transpose(-1, -2)


def rotation_from_rays(world_rays: torch.Tensor, camera_rays: torch.Tensor) -> torch.Tensor:
    """[..., N, 3] ray directions in the world and in the camera frame -> [..., 3, 3] the camera-to-world
    rotation R minimising sum_n |world_n - R camera_n|^2 (Kabsch). Not for backpropagation: a square
    image's ray bundle has two equal singular values, where the SVD's gradient is unbounded."""
    cross = world_rays.double().transpose(-1, -2) @ camera_rays.double()
    u, _, vh = torch.linalg.svd(cross)
    det = torch.det(u @ vh)
    fix = torch.diag_embed(torch.stack((torch.ones_like(det), torch.ones_like(det), det), dim=-1))
    return u @ fix @ vh


def with_relative_rotations(encoding: torch.Tensor, cam_to_world_rotations: torch.Tensor) -> torch.Tensor:
    """[B, S, 9] pose encoding with its rotation replaced by the one the [B, S, 3, 3] camera-to-world
    rotations give relative to view 0 (R_i^T R_0, as `pose_encoding`)."""
    relative = cam_to_world_rotations.transpose(-1, -2) @ cam_to_world_rotations[:, :1]
    quat = matrix_to_quaternion(relative).to(encoding.dtype)
    return torch.cat((encoding[..., :3], quat, encoding[..., 7:]), dim=-1)


# ----------------------------------------------------------------------------- losses


def camera_loss(pred: torch.Tensor, target: torch.Tensor, rotation_weight: float = 1.0) -> torch.Tensor:
    """L1 on the pose encoding, translation + rotation_weight * rotation + field of view (VGGT's camera
    loss, L1 form, each term a mean over its components). q and -q are the same rotation, so the
    rotation term takes the closer of the two."""
    pred, target = pred.float(), target.float()
    translation = (pred[..., :3] - target[..., :3]).abs().mean()
    q_pred, q_true = pred[..., 3:7], target[..., 3:7]
    rotation = torch.minimum((q_pred - q_true).abs().sum(-1), (q_pred + q_true).abs().sum(-1)).mean() / 4
    fov = (pred[..., 7:] - target[..., 7:]).abs().mean()
    return translation + rotation_weight * rotation + fov


def ray_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L1 between predicted and true unit ray directions [..., N, 3] (mean over components)."""
    return (pred.float() - target.float()).abs().mean()


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return (values * mask).sum() / mask.sum().clamp(min=1)


def depth_loss(depth: torch.Tensor, confidence: torch.Tensor, target: torch.Tensor, valid: torch.Tensor, *,
               gradient_weight: float, confidence_alpha: float) -> dict[str, torch.Tensor]:
    """VGGT's aleatoric depth loss on [N, H, W] maps, over valid pixels only:
        mean(c * |d - d*|) + w_g * mean(c * |grad d - grad d*|) - alpha * mean(log c).
    Zero for exact depth at unit confidence; the depth head's confidence c >= 1 learns where depth is easy."""
    depth, confidence, target = depth.float(), confidence.float(), target.float()
    mask = valid.float()
    absolute = _masked_mean(confidence * (depth - target).abs(), mask)
    gradient = depth.new_zeros(())
    for axis in (-1, -2):
        n = depth.shape[axis]

        def diff(x):
            return x.narrow(axis, 1, n - 1) - x.narrow(axis, 0, n - 1)

        pair_mask = mask.narrow(axis, 1, n - 1) * mask.narrow(axis, 0, n - 1)  # both pixels valid
        pair_conf = confidence.narrow(axis, 1, n - 1)
        gradient = gradient + _masked_mean(pair_conf * (diff(depth) - diff(target)).abs(), pair_mask)
    regulariser = _masked_mean(torch.log(confidence.clamp(min=1e-6)), mask)
    total = absolute + gradient_weight * gradient - confidence_alpha * regulariser
    return {"depth": total, "depth_abs": absolute, "depth_grad": gradient}


# ----------------------------------------------------------------------------- metrics


def depth_metrics(depth: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per image [N] AbsRel and delta<1.25 over valid pixels, metric depth (no scale alignment)."""
    depth = depth.float().clamp(min=1e-6)
    target = target.float()
    mask = valid.float()
    count = mask.flatten(1).sum(1).clamp(min=1)
    safe_target = torch.where(valid, target, torch.ones_like(target))
    abs_rel = ((depth - safe_target).abs() / safe_target * mask).flatten(1).sum(1) / count
    ratio = torch.maximum(depth / safe_target, safe_target / depth)
    delta1 = ((ratio < 1.25).float() * mask).flatten(1).sum(1) / count
    return {"abs_rel": abs_rel, "delta1": delta1}


def mean_rotation(rotations: torch.Tensor) -> torch.Tensor:
    """Chordal L2 mean of [N, 3, 3] rotations: the rotation nearest to their arithmetic mean."""
    u, _, vh = torch.linalg.svd(rotations.double().mean(0))
    fix = torch.diag(torch.tensor([1.0, 1.0, float(torch.sign(torch.det(u @ vh)))], dtype=torch.float64))
    return (u @ fix @ vh).to(rotations.dtype)
