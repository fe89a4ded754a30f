"""Training windows over demos: n_obs_steps observations and `horizon` actions, padded at episode edges.

As in Diffusion Policy, a window may start up to n_obs_steps - 1 steps before an episode and end up
to n_action_steps - 1 steps after it; out-of-episode frames repeat the episode's first or last frame.
All arrays a method needs are held in memory (tokens in fp16) and batches are gathered by index, so
the frozen encoder never runs during training. With shifted token copies (augment.shifted_copies), a
training batch (`batch(..., augment=True)`) takes each sample's frame from one of its 1 + K copies. With viewpoint
copies (demos.view_augment, `view_copies=True`), it takes the tokens, images and point clouds of each sample
from one of its 1 + K camera poses, for the whole window or frame by frame (`view_draw`).
Every array read is checked finite before training, and the token store against the demos it was made from.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from vggtdp.data.demo_store import VIEW_COPIES, DemoStore, DemoStoreError
from vggtdp.data.labels import GOAL, OBJECT, camera_calibration, demo_goal_pixels
from vggtdp.data.token_store import TokenStoreError, open_token_store

# obs key -> where it is read from: a demo store array, or the token store's "tokens"
DEMO_ARRAYS = {"proprio": "data/proprio", "gripper": "data/gripper", "state": "data/state",
               "point_cloud": "data/point_cloud"}


def window_indices(episode_ends: np.ndarray, horizon: int, pad_before: int, pad_after: int) -> np.ndarray:
    """[num_windows, horizon] absolute frame indices, clipped to each window's episode."""
    windows = []
    start = 0
    for end in episode_ends.tolist():
        length = end - start
        offsets = np.arange(horizon)
        for first in range(-pad_before, length - horizon + pad_after + 1):
            windows.append(start + np.clip(first + offsets, 0, length - 1))
        start = end
    if not windows:
        raise ValueError(f"no training window fits: episodes {np.diff(episode_ends, prepend=0).tolist()} "
                         f"are shorter than horizon {horizon} minus padding")
    return np.stack(windows).astype(np.int64)


def check_finite(array: torch.Tensor, store: Path, name: str, error: type[Exception], fix: str) -> None:
    """Refuse NaN or inf in an array training reads, naming the store, the array and its first bad index
    (nothing downstream would: a NaN trains a NaN policy where nothing is normalised)."""
    if not array.is_floating_point() or len(array) == 0:
        return
    rows = max(1, 2**24 // max(1, array[0].numel()))  # bounds the mask's memory
    for start in range(0, len(array), rows):
        bad = ~torch.isfinite(array[start:start + rows])
        if bad.any():
            index = bad.nonzero()[0].tolist()
            index[0] += start
            raise error(f"{store}: array {name} holds {float(array[tuple(index)])} at index {index} (step "
                        f"{index[0]}): the arrays a method trains on must be finite; {fix}")


class WindowDataset:
    """Windows of one task's demos. `batch(indices)` -> {"obs": {key: [B, To, ...]}, "action": [B, H, 4]}.
    `task`: the task training is for, checked against the demo store's; the token store is checked against both."""

    def __init__(self, demos: DemoStore, obs_keys: tuple[str, ...], *, horizon: int, n_obs_steps: int,
                 n_action_steps: int, tokens_path: str | Path | None = None, cameras: list[str] | None = None,
                 fingerprint_hash: str | None = None, shifted_copies: int = 0, task: str | None = None,
                 view_copies: bool = False, view_draw: str = "window"):
        demo_task = demos.attrs.get("task")
        if task is not None and demo_task != task:
            raise DemoStoreError(f"demo store {demos.path} holds demos of {demo_task}, but training is for {task}: "
                                 f"pass data/demos/{task}.zarr (`dvc repro demos@{task}`)")
        self.n_obs_steps = n_obs_steps
        self.arrays: dict[str, torch.Tensor] = {}
        self.shifted_tokens: torch.Tensor | None = None  # fp16 [N, K, V, N_tok, 2C], with shifted_copies K
        self.view_arrays: dict[str, torch.Tensor] = {}  # obs key -> [N, K, ...]: its moved-camera copies
        self.fit_arrays: dict[str, torch.Tensor] = {}  # fitted on beside the windows' arrays (e.g. goal frames)
        if view_draw not in ("window", "frame"):
            raise ValueError(f"view_draw is {view_draw!r}; allowed: window, frame (train.view_draw)")
        self.view_draw = view_draw
        copies = demos.view_copies if view_copies else 0
        self.demo_arrays = ["data/action"]  # the demo store arrays read (e.g. for demo_identity)
        remake_demos = f"delete it and rerun `dvc repro demos@{demo_task}`"
        remake_tokens = f"delete it and rerun `dvc repro tokens@{demo_task}`"
        for key in obs_keys:
            if key == "tokens":
                if tokens_path is None:
                    raise ValueError("obs key 'tokens' needs a token store (tokens_path)")
                store = open_token_store(tokens_path, demos=demos, fingerprint_hash=fingerprint_hash,
                                         shifted_copies=shifted_copies or None)
                self.arrays[key] = torch.from_numpy(store["tokens"][:])  # fp16 [N, V, N_tok, 2C]
                check_finite(self.arrays[key], Path(tokens_path), "tokens", TokenStoreError, remake_tokens)
                self.token_attrs = dict(store.attrs)
                if shifted_copies:
                    self.shifted_tokens = torch.from_numpy(store["tokens_shifted"][:])
                    check_finite(self.shifted_tokens, Path(tokens_path), "tokens_shifted", TokenStoreError,
                                 remake_tokens)
                if copies:
                    self.view_arrays[key] = torch.from_numpy(store["tokens_views"][:])  # [N, K, V, N_tok, 2C]
                    check_finite(self.view_arrays[key], Path(tokens_path), "tokens_views", TokenStoreError,
                                 remake_tokens)
            elif key == "rgb":
                views = cameras or demos.cameras
                names = [f"data/rgb/{c}" for c in views]
                self.arrays[key] = torch.from_numpy(np.stack([demos[name][:] for name in names], axis=1))
                self.demo_arrays += names
                if copies:
                    names = [f"{VIEW_COPIES}/rgb/{c}" for c in views]
                    self.view_arrays[key] = torch.from_numpy(np.stack([demos[name][:] for name in names], axis=2))
                    self.demo_arrays += names
            elif key == "goal_pixels":  # a training label (vggtdp.data.labels), in the views `cameras`
                views = cameras or demos.cameras
                labels, names = demo_goal_pixels(demos, views)
                self.arrays[key] = torch.from_numpy(labels)  # [N, V, 3]: u, v in [-1, 1], visible
                self.demo_arrays += [n for n in names if n not in self.demo_arrays]
                if copies:
                    moved = [demo_goal_pixels(demos, views, copy=k) for k in range(copies)]
                    self.view_arrays[key] = torch.from_numpy(np.stack([m[0] for m in moved], axis=1))
                    self.demo_arrays += [n for n in moved[0][1] if n not in self.demo_arrays]
            elif key == "camera_calibration":  # fitted on, not windowed: the views' fixed calibration
                calibration, names = camera_calibration(demos, cameras or demos.cameras)
                self.fit_arrays |= {k: torch.from_numpy(v) for k, v in calibration.items()}
                self.demo_arrays += [n for n in names if n not in self.demo_arrays]
            elif key in ("goal", "object"):  # a training label: the goal's or the object's position [N, 3]
                self.arrays[key] = torch.from_numpy(demos["data/state"][:, GOAL if key == "goal" else OBJECT])
                self.demo_arrays += [n for n in ["data/state"] if n not in self.demo_arrays]
            elif key in DEMO_ARRAYS:
                self.arrays[key] = torch.from_numpy(demos[DEMO_ARRAYS[key]][:])
                check_finite(self.arrays[key], demos.path, DEMO_ARRAYS[key], DemoStoreError, remake_demos)
                self.demo_arrays.append(DEMO_ARRAYS[key])
                if copies and key == "point_cloud":
                    name = f"{VIEW_COPIES}/point_cloud"
                    self.view_arrays[key] = torch.from_numpy(demos[name][:])  # [N, K, P, 3 or 6]
                    check_finite(self.view_arrays[key], demos.path, name, DemoStoreError, remake_demos)
                    self.demo_arrays.append(name)
            else:
                raise ValueError(f"unknown observation key {key!r}; known: tokens, rgb, goal_pixels, goal, "
                                 f"camera_calibration, {sorted(DEMO_ARRAYS)}")
        self.action = torch.from_numpy(demos["data/action"][:])
        check_finite(self.action, demos.path, "data/action", DemoStoreError, remake_demos)
        self.windows = torch.from_numpy(window_indices(demos.episode_ends, horizon, n_obs_steps - 1,
                                                       n_action_steps - 1))

    def __len__(self) -> int:
        return len(self.windows)

    def batch(self, indices: torch.Tensor, augment: bool = False) -> dict:
        """augment (training): each sample's frame tokens from a random one of their 1 + K copies, and its views
        from a random one of its 1 + K camera poses (the global torch RNG, which training seeds and checkpoints);
        without copies, augment changes nothing."""
        frames = self.windows[indices]  # [B, H]
        obs_frames = frames[:, : self.n_obs_steps]
        obs = {}
        for key, array in self.arrays.items():
            obs[key] = array[obs_frames]  # tokens stay fp16: the encoder casts them once, to its compute dtype
        if augment and self.shifted_tokens is not None:
            copy = torch.randint(0, 1 + self.shifted_tokens.shape[1], obs_frames.shape)  # 0: the unshifted views
            shifted = copy > 0
            obs["tokens"][shifted] = self.shifted_tokens[obs_frames[shifted], copy[shifted] - 1]
        if augment and self.view_arrays:
            copies = next(iter(self.view_arrays.values())).shape[1]
            # one pose per sample (every key and frame of its window), or one per sample and frame; 0: nominal
            draw = (len(frames), 1) if self.view_draw == "window" else tuple(obs_frames.shape)
            pose = torch.randint(0, 1 + copies, draw).expand(obs_frames.shape)
            moved = pose > 0
            for key, array in self.view_arrays.items():
                obs[key][moved] = array[obs_frames[moved], pose[moved] - 1].to(obs[key].dtype)
        return {"obs": obs, "action": self.action[frames]}

    def normalizer_arrays(self) -> dict[str, torch.Tensor]:
        """What the policy's normalizer (and its encoder's statistics) are fitted on: actions, low-dimensional
        observations and tokens, and `fit_arrays`."""
        out = {"action": self.action}
        for key in ("proprio", "gripper", "state", "tokens", "goal", "object"):
            if key in self.arrays:
                out[key] = self.arrays[key]
        return out | self.fit_arrays
