"""Offscreen cameras: fast upright RGB, metric depth, OpenCV intrinsics/extrinsics, orientation noise."""

from __future__ import annotations

from dataclasses import dataclass, replace

import mujoco
import numpy as np

# These cameras render upside-down in MetaWorld: a 180-degree rotation (not a flip) makes them upright.
UPSIDE_DOWN_CAMERAS = frozenset({"corner", "corner2", "corner3", "corner4"})
# MuJoCo cameras look down -z with y up; OpenCV cameras look down +z with y down.
_MUJOCO_TO_OPENCV = np.diag([1.0, -1.0, -1.0])
# Rotating the image by 180 degrees = rotating the camera by 180 degrees about its optical axis.
_ROTATE_180 = np.diag([-1.0, -1.0, 1.0])


@dataclass
class CameraFrame:
    rgb: np.ndarray  # [H, W, 3] uint8, upright
    depth: np.ndarray | None  # [H, W] float32 metres along the optical axis, 0 where nothing is seen
    extrinsics: np.ndarray  # [4, 4] float64 camera-to-world, OpenCV axes, for the upright image


def rotation_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation about the camera's own axes, degrees: roll about the optical axis, pitch about x, yaw about y."""
    r, p, y = np.deg2rad([roll, pitch, yaw])
    rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    return rz @ rx @ ry


def rotation_about(axis: np.ndarray, degrees: float) -> np.ndarray:
    """The rotation of `degrees` about the unit `axis` (Rodrigues)."""
    x, y, z = axis
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    angle = np.deg2rad(degrees)
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


ViewPose = tuple[np.ndarray, np.ndarray]  # (offset in metres, world axes; roll/pitch/yaw in degrees)
_VIEW_POSE_STREAM = 0x7669657773  # keeps the pose draws apart from every other use of an episode's seed


def draw_view_poses(seed: int, cameras: list[str], copies: int, degrees: float, position: float) -> dict[str, list[ViewPose]]:
    """camera -> `copies` poses around it: each axis's offset uniform in +-position, each of roll, pitch and yaw
    uniform in +-degrees; a function of `seed` alone (the episode's), so a rerun renders the same copies."""
    rng = np.random.default_rng([_VIEW_POSE_STREAM, seed])
    return {cam: [(rng.uniform(-position, position, size=3), rng.uniform(-degrees, degrees, size=3))
                  for _ in range(copies)] for cam in cameras}


class CameraRig:
    """Renders a fixed set of named cameras of one MuJoCo model. One GL context per rig (and process)."""

    def __init__(self, model: mujoco.MjModel, cameras: list[str], image_size: int, *,
                 fast: bool = True, max_depth: float = 3.0):
        self.model = model
        self.cameras = list(cameras)
        self.height = self.width = image_size
        self.max_depth = max_depth
        self.ids = {}
        for name in self.cameras:
            cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
            if cid < 0:
                raise ValueError(f"camera {name!r} is not in the MuJoCo model")
            self.ids[name] = cid
        self.fast = fast
        if fast:
            model.vis.quality.offsamples = 0  # MSAA off; must happen before the GL context exists
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        self.renderer = mujoco.Renderer(model, self.height, self.width)
        self.noise_degrees: dict[str, float] = {}
        self.noise_rng = np.random.default_rng(0)
        self.held_rotations: dict[str, np.ndarray] = {}  # camera -> the rotation it is knocked by, every render
        self.nominal_extrinsics = False  # frames report the unperturbed pose (a rig out of calibration)

    def intrinsics(self, name: str) -> np.ndarray:
        """3x3 pinhole matrix in OpenCV convention (pixel centres at integer coordinates)."""
        fovy = np.deg2rad(self.model.cam_fovy[self.ids[name]])
        f = 0.5 * self.height / np.tan(fovy / 2)
        return np.array([[f, 0, (self.width - 1) / 2], [0, f, (self.height - 1) / 2], [0, 0, 1.0]])

    def extrinsics(self, data: mujoco.MjData, name: str) -> np.ndarray:
        """Camera-to-world 4x4 in OpenCV axes, matching the upright image."""
        cid = self.ids[name]
        rot = data.cam_xmat[cid].reshape(3, 3) @ _MUJOCO_TO_OPENCV
        if name in UPSIDE_DOWN_CAMERAS:
            rot = rot @ _ROTATE_180
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = rot, data.cam_xpos[cid]
        return pose

    def set_orientation_noise(self, degrees: dict[str, float], seed: int, *, held: bool = False,
                              nominal_extrinsics: bool = False) -> None:
        """Roll/pitch/yaw noise for the named cameras: per render, each uniform in [-d, +d] degrees; or, `held`, one
        rotation of exactly d degrees about an axis drawn from `seed`, kept for every render (a camera knocked
        once). `nominal_extrinsics`: the frames report the unperturbed pose, as a rig whose calibration predates
        the knock; otherwise the moved camera's true one."""
        for name in degrees:
            if name not in self.ids:
                raise ValueError(f"noise camera {name!r} is not rendered by this rig ({self.cameras})")
        self.noise_rng = np.random.default_rng(seed)
        self.nominal_extrinsics = nominal_extrinsics
        active = {k: float(v) for k, v in degrees.items() if v > 0}
        self.noise_degrees = {} if held else active
        self.held_rotations = {}
        for name, angle in (active.items() if held else ()):
            axis = self.noise_rng.normal(size=3)
            self.held_rotations[name] = rotation_about(axis / np.linalg.norm(axis), angle)

    def render(self, data: mujoco.MjData, *, depth: bool = True) -> dict[str, CameraFrame]:
        frames = {}
        for name, cid in self.ids.items():
            original = data.cam_xmat[cid].copy()
            delta = self.noise_degrees.get(name, 0.0)
            turn = self.held_rotations.get(name)
            if delta:
                # update_scene reads the camera pose from data.cam_xmat, so perturb it there for this
                # render only; the next mj_forward/mj_step recomputes it anyway, we restore it now.
                turn = rotation_from_rpy(*self.noise_rng.uniform(-delta, delta, size=3))
            if turn is not None:
                data.cam_xmat[cid] = (original.reshape(3, 3) @ turn).ravel()
            try:
                frames[name] = self._render_one(data, name, cid, depth)
            finally:
                data.cam_xmat[cid] = original
            if turn is not None and self.nominal_extrinsics:
                frames[name] = replace(frames[name], extrinsics=self.extrinsics(data, name))
        return frames

    def render_moved(self, data: mujoco.MjData, name: str, *, offset=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0),
                     depth: bool = True) -> CameraFrame:
        """One render of camera `name` moved by `offset` (metres, world axes) and turned by roll/pitch/yaw
        (degrees, about its own axes); the frame's extrinsics are the moved camera's. The pose is restored."""
        cid = self.ids[name]
        position, orientation = data.cam_xpos[cid].copy(), data.cam_xmat[cid].copy()
        data.cam_xpos[cid] = position + np.asarray(offset, dtype=np.float64)
        data.cam_xmat[cid] = (orientation.reshape(3, 3) @ rotation_from_rpy(*rpy)).ravel()
        try:
            return self._render_one(data, name, cid, depth)
        finally:
            data.cam_xpos[cid], data.cam_xmat[cid] = position, orientation

    def _render_one(self, data, name, cid, depth) -> CameraFrame:
        self.renderer.update_scene(data, camera=cid)
        if self.fast:
            self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        rgb = self.renderer.render()
        depth_map = None
        if depth:
            self.renderer.enable_depth_rendering()
            depth_map = self.renderer.render().astype(np.float32)
            self.renderer.disable_depth_rendering()
            depth_map[depth_map > self.max_depth] = 0.0
        if name in UPSIDE_DOWN_CAMERAS:
            rgb = rgb[::-1, ::-1]
            depth_map = depth_map[::-1, ::-1] if depth_map is not None else None
        return CameraFrame(np.ascontiguousarray(rgb),
                           None if depth_map is None else np.ascontiguousarray(depth_map),
                           self.extrinsics(data, name))

    def close(self) -> None:
        self.renderer.close()
