"""The observation encoder's interface, shared by every method (vggtdp/methods/<name>/modeling.py):
the one swappable piece of the diffusion policy.

An encoder turns a batch of observation windows (dict of [B, To, ...] tensors, To = n_obs_steps) into the
U-Net's global condition [B, output_dim], and in the same pass any auxiliary losses (`encode`). It is built
from its method's config object (`from_config`), and a checkpoint stores (name, hparams), so
`build_obs_encoder(name, hparams)` rebuilds it. The policy min-max normalises the obs fields an encoder
lists in `normalized_keys` before calling it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from vggtdp import methods


def build_obs_encoder(name: str, hparams: Mapping[str, Any]) -> ObservationEncoder:
    """The encoder of method `name` (found by convention in vggtdp/methods/<name>/) from its saved hparams."""
    return methods.get(name).encoder_class().from_hparams(hparams)


class ObservationEncoder(nn.Module):
    """Base class. Subclasses set `output_dim`, `n_obs_steps`, `hparams` (their constructor kwargs,
    plain values) and implement `encode`."""

    name: ClassVar[str] = ""  # the method's name (its folder in vggtdp/methods)
    config_class: ClassVar[type]  # its methods.<name> dataclass
    normalized_keys: tuple[str, ...] = ()  # obs fields the policy normalises before encoding
    fit_keys: tuple[str, ...] = ()  # training arrays `fit` reads; DiffusionPolicy.fit_normalizer checks them
    fit_keys_reason: str = ""  # why, and the way out, for that check's error
    # weight of each auxiliary loss of `encode` in the policy's total (a loss not listed weighs 1)
    aux_loss_weights: dict[str, float] = {}
    output_dim: int
    n_obs_steps: int
    hparams: dict[str, Any]  # {"config": its config as plain data, and the shapes it was built for}

    @classmethod
    def from_config(cls, config: Any, n_obs_steps: int, data: Any) -> ObservationEncoder:
        """The encoder for `config` with the shapes of the training data (a WindowDataset's arrays)."""
        raise NotImplementedError

    @classmethod
    def of(cls, **kwargs: Any) -> ObservationEncoder:
        """Config fields and shapes as keywords, sorted apart (the config's defaults for the fields not
        given): `VGGTDPEncoder.of(token_dim=8, n_views=3, n_obs_steps=2, n_patch_tokens=16, width=32)`."""
        fields = {f.name for f in dataclasses.fields(cls.config_class)}
        config = {k: kwargs.pop(k) for k in list(kwargs) if k in fields}
        return cls(cls.config_class(**config), **kwargs)

    @classmethod
    def from_hparams(cls, hparams: Mapping[str, Any]) -> ObservationEncoder:
        """Rebuild a saved encoder. Policies saved before a method was one folder (format 1) kept the config's
        fields beside the shapes, flat: `of` sorts them apart."""
        hparams = dict(hparams)
        config = hparams.pop("config", None)
        return cls.of(**hparams) if config is None else cls(cls.config_class(**config), **hparams)

    def _config_hparams(self, config: Any, **shapes: Any) -> dict[str, Any]:
        return {"config": dataclasses.asdict(config), **shapes}

    def fit(self, arrays: Mapping[str, Tensor]) -> None:
        """Fit statistics the encoder keeps (as buffers) on the training arrays; most encoders keep none."""

    def encode(self, obs: Mapping[str, Tensor], with_aux: bool = True) -> tuple[Tensor, dict[str, Tensor]]:
        """-> (condition [B, output_dim], auxiliary losses {name: scalar}; empty when with_aux=False)."""
        raise NotImplementedError

    def forward(self, obs: Mapping[str, Tensor]) -> Tensor:
        return self.encode(obs, with_aux=False)[0]


def mlp(in_dim: int, hidden_dim: int, out_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, hidden_dim), nn.Mish(), nn.Linear(hidden_dim, out_dim))


def window(obs: Mapping[str, Tensor], key: str, n_obs_steps: int) -> Tensor:
    if key not in obs:
        raise KeyError(f"observation has no {key!r} (has {sorted(obs)})")
    x = obs[key]
    if x.ndim < 3 or x.shape[1] != n_obs_steps:
        raise ValueError(f"obs[{key!r}] must be [B, {n_obs_steps} (n_obs_steps), ...], got {tuple(x.shape)}")
    return x


def state_vector(obs: Mapping[str, Tensor], keys: tuple[str, ...], n_obs_steps: int, dim: int) -> Tensor:
    state = torch.cat([window(obs, k, n_obs_steps).float() for k in keys], dim=-1)
    if state.shape[-1] != dim:
        raise ValueError(f"obs {list(keys)} concatenate to {state.shape[-1]} dims, encoder expects {dim}")
    return state
