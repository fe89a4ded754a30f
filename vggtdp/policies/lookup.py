"""A policy that is a lookup of the demo frames, no weights: VINN's (Pari et al. 2021, "The Surprising
Effectiveness of Representation Learning for Visual Imitation"). A method's folder names the features it
compares (vggtdp/methods/vinn: pooled tokens; vggtdp/methods/vinn_state: the state vector).

The trainer remembers every training window's features (its current frame) and action chunk; in closed loop
the observation's features are compared with all of them and the chunk returned is the softmax(-d / T)
weighted mean of the k nearest. It has the diffusion policy's interface (predict_action, n_obs_steps,
n_action_steps, a checkpoint rebuilt by `load_policy`), so the one trainer and evaluator run it.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping
from typing import Any, ClassVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn

CHECKPOINT_FORMAT = "vggtdp.lookup_policy/1"


def pooled_tokens(tokens: Tensor) -> Tensor:
    """[B, V, 1 + N_p, D] -> [B, V * D]: each view's patch tokens averaged (the camera token left out), views
    concatenated."""
    return tokens[:, :, 1:].float().mean(dim=2).flatten(1)


class LookupPolicy(nn.Module):
    """The k nearest demo frames' action chunks, distance-weighted. Its memory (features, chunks and the
    features' standardisation) is buffers, so its state_dict is the whole policy. Subclasses (one per method
    folder) set `name`, `config_class` (with `k`, `distance`, `temperature`), `feature_key` and
    `frame_features`."""

    name: ClassVar[str] = ""
    config_class: ClassVar[type]
    feature_key: ClassVar[str]  # the observation key the lookup compares
    is_policy: ClassVar[bool] = True  # the method is this policy, not an encoder under the diffusion policy

    def __init__(self, config, *, action_dim: int, horizon: int, n_obs_steps: int, n_action_steps: int,
                 feature_dim: int, memory_size: int = 0):
        super().__init__()
        if not 1 <= n_action_steps <= horizon - n_obs_steps + 1:
            raise ValueError(f"n_action_steps {n_action_steps} must be in [1, horizon - n_obs_steps + 1 = "
                             f"{horizon - n_obs_steps + 1}]")
        self.config = config
        self.hparams: dict[str, Any] = dict(config=dataclasses.asdict(config), action_dim=action_dim, horizon=horizon,
                                            n_obs_steps=n_obs_steps, n_action_steps=n_action_steps,
                                            feature_dim=feature_dim)
        self.action_dim, self.horizon = action_dim, horizon
        self.n_obs_steps, self.n_action_steps = n_obs_steps, n_action_steps
        self.provenance: dict[str, Any] = {}
        self.register_buffer("features", torch.zeros(memory_size, feature_dim))
        self.register_buffer("chunks", torch.zeros(memory_size, horizon, action_dim))
        self.register_buffer("feature_mean", torch.zeros(feature_dim))
        self.register_buffer("feature_scale", torch.ones(feature_dim))

    @property
    def method(self) -> str:
        return self.name

    @property
    def device(self) -> torch.device:
        return self.features.device

    @classmethod
    def from_config(cls, config, policy, data) -> LookupPolicy:
        """Shaped for the training data (a WindowDataset) and params.yaml's `policy` section's chunk."""
        sample = data.batch(torch.arange(1))
        dim = cls.frame_features(sample["obs"][cls.feature_key][:, -1]).shape[-1]
        return cls(config, action_dim=sample["action"].shape[-1], horizon=policy.horizon,
                   n_obs_steps=policy.n_obs_steps, n_action_steps=policy.n_action_steps, feature_dim=dim)

    @staticmethod
    def frame_features(frame: Tensor) -> Tensor:
        """One frame of the feature key, [B, ...] -> [B, feature_dim]."""
        raise NotImplementedError

    # ---- "training": remembering the demos ---------------------------------------------------------
    @torch.no_grad()
    def remember(self, data, batch_size: int = 256) -> None:
        """Every training window of `data` (a WindowDataset): its current frame's features and its chunk."""
        features, chunks = [], []
        for start in range(0, len(data), batch_size):
            batch = data.batch(torch.arange(start, min(start + batch_size, len(data))))
            features.append(self.frame_features(batch["obs"][self.feature_key][:, self.n_obs_steps - 1]))
            chunks.append(batch["action"].float())
        features, chunks = torch.cat(features), torch.cat(chunks)
        if chunks.shape[1:] != (self.horizon, self.action_dim):
            raise ValueError(f"the data's chunks are {tuple(chunks.shape[1:])}, the policy's "
                             f"{(self.horizon, self.action_dim)}")
        self.feature_mean = features.mean(0)
        self.feature_scale = features.std(0, unbiased=False).clamp_min(1e-6)
        self.features = (features - self.feature_mean) / self.feature_scale
        self.chunks = chunks

    # ---- inference ------------------------------------------------------------------------------
    def distances(self, query: Tensor) -> Tensor:
        """query [B, feature_dim] (standardised) -> [B, memory] distances to every remembered frame."""
        if self.config.distance == "cosine":
            return 1.0 - F.normalize(query, dim=-1) @ F.normalize(self.features, dim=-1).T
        return torch.cdist(query, self.features)

    @torch.no_grad()
    def predict_action(self, obs: Mapping[str, Tensor], generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """obs {key: [B, >= n_obs_steps, ...]} -> {"action": [B, n_action_steps, A], "action_pred": [B, horizon, A]}
        in dataset units, as the diffusion policy's (`generator` is unused: the lookup draws nothing)."""
        if len(self.features) == 0:
            raise RuntimeError(f"the {self.name} policy remembers no demo frame: its train stage did not run")
        frames = obs[self.feature_key]
        if frames.ndim < 2 or frames.shape[1] < self.n_obs_steps:
            raise ValueError(f"obs[{self.feature_key!r}] must be [B, >= {self.n_obs_steps} frames, ...], "
                             f"got {tuple(frames.shape)}")
        query = (self.frame_features(frames[:, self.n_obs_steps - 1]).to(self.device) - self.feature_mean) \
            / self.feature_scale
        distance, nearest = self.distances(query).topk(min(self.config.k, len(self.features)), largest=False)
        weights = torch.softmax(-distance / self.config.temperature, dim=-1)  # [B, k]
        action_pred = (weights[:, :, None, None] * self.chunks[nearest]).sum(1)
        start = self.n_obs_steps - 1
        return {"action": action_pred[:, start:start + self.n_action_steps], "action_pred": action_pred}

    def replan_every(self, n_action_steps: int) -> LookupPolicy:
        """Execute `n_action_steps` of each chunk before the next lookup (a deployment choice); returns self."""
        limit = self.horizon - self.n_obs_steps + 1
        if not 1 <= n_action_steps <= limit:
            raise ValueError(f"n_action_steps {n_action_steps} must be in [1, horizon - n_obs_steps + 1 = {limit}]")
        self.n_action_steps = n_action_steps
        return self

    # ---- bookkeeping ----------------------------------------------------------------------------
    def parameter_counts(self) -> dict[str, int]:
        return {"total": 0, "remembered_frames": len(self.features)}

    def checkpoint_dict(self) -> dict[str, Any]:
        return {"format": CHECKPOINT_FORMAT, "method": self.name, "hparams": copy.deepcopy(self.hparams),
                "provenance": copy.deepcopy(self.provenance),
                "state_dict": {k: v.detach().cpu().clone() for k, v in self.state_dict().items()}}

    @classmethod
    def from_checkpoint_dict(cls, d: Mapping[str, Any]) -> LookupPolicy:
        hparams = dict(d["hparams"])
        config = cls.config_class(**hparams.pop("config"))
        policy = cls(config, memory_size=len(d["state_dict"]["features"]), **hparams)
        policy.load_state_dict(d["state_dict"], strict=True)
        policy.provenance = dict(d.get("provenance", {}))
        return policy
