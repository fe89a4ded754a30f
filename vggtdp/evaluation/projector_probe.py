"""A probe shaped like VGGT-DP's projector (its Transformer encoder, mean pool and MLP, with a linear
read-out): can a model of the policy's shape pull the episode's object and goal positions out of frozen
tokens? The probe stage runs it beside the ridge probes of vggtdp.evaluation.probes."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from vggtdp.methods.vggt_dp.configuration import VGGTDPConfig
from vggtdp.methods.vggt_dp.modeling import VGGTDPEncoder
from vggtdp.pretraining.probe import r2_score


def projector_shape(params) -> dict:
    """The probe's width, layers and heads: those of the params' VGGT-DP projector, if it is configured."""
    config = params.methods.get("vggt_dp")
    return dict(width=config.width, layers=config.layers, heads=config.heads) if config else {}


class _ProjectorProbe(nn.Module):
    """VGGT-DP's projector (Linear in, view and token-type embeddings, Transformer, mean pool, MLP) with a
    linear read-out: can a model of the policy's shape pull the targets out of the tokens?"""

    def __init__(self, token_shape: tuple[int, int, int], out_dim: int, config: VGGTDPConfig):
        super().__init__()
        n_views, n_tokens, token_dim = token_shape
        self.encoder = VGGTDPEncoder(config, token_dim=token_dim, n_views=n_views, n_obs_steps=1,
                                     n_patch_tokens=n_tokens - 1)
        self.head = nn.Linear(self.encoder.condition_mlp[-1].out_features, out_dim)

    def forward(self, tokens):  # [B, V, T, D]
        return self.head(self.encoder.visual_condition(tokens[:, None])[:, 0])


def projector_r2(tokens: np.ndarray, targets: dict[str, np.ndarray], n_train: int, *, steps: int = 300,
                 width: int = 128, layers: int = 2, heads: int = 4, token_norm: str = "none", pool: str = "mean",
                 seed: int = 0) -> dict:
    """Train a projector-shaped probe on the first n_train episodes' tokens [N, V, T, D] -> R^2 on the rest.
    The projector is VGGT-DP's of that width, depth and heads, unpruned, with the given token_norm and pool."""
    config = VGGTDPConfig(width=width, layers=layers, heads=heads, prune_ratio=0.0, token_norm=token_norm, pool=pool)
    torch.manual_seed(seed)
    names = list(targets)
    Y = np.concatenate([targets[n] for n in names], axis=1).astype(np.float32)
    mean, std = Y[:n_train].mean(0), Y[:n_train].std(0) + 1e-8
    x = torch.from_numpy(tokens.astype(np.float32))
    y = torch.from_numpy((Y - mean) / std)
    model = _ProjectorProbe(tuple(x.shape[1:]), y.shape[1], config)
    model.encoder.fit({"tokens": x[:n_train]})
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-4)
    generator = torch.Generator().manual_seed(seed)
    model.train()
    for _ in range(steps):
        batch = torch.randint(0, n_train, (min(32, n_train),), generator=generator)
        loss = nn.functional.mse_loss(model(x[batch]), y[batch])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    model.eval()
    with torch.no_grad():
        pred = model(x[n_train:]).numpy() * std + mean
    out, col = {}, 0
    for name in names:
        d = targets[name].shape[1]
        out[name] = round(r2_score(Y[n_train:, col:col + d], pred[:, col:col + d]), 4)
        col += d
    return out
