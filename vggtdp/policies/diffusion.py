"""Diffusion Policy (Chi et al. 2023) with a swappable observation encoder.

The policy predicts `horizon` normalised actions by denoising with a 1D U-Net conditioned on the
encoding of the first `n_obs_steps` observation frames ("global cond"). Actions are executed from
the last observed frame on: action_pred[n_obs_steps - 1 : n_obs_steps - 1 + n_action_steps].

The normalizer lives inside the policy (buffers in its state_dict); batches come in, and actions go
out, in dataset units. Training adds noise and sampling denoises with diffusers' DDIMScheduler,
rebuilt from the policy's hyper-parameters, so `checkpoint_dict()` (hparams + state_dict) is all
that evaluation needs.
"""

from __future__ import annotations

import copy
import pickle
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler
from torch import Tensor, nn

from vggtdp import methods
from vggtdp.config import PolicyConfig
from vggtdp.outputs import save_atomic
from vggtdp.policies.normalizer import NormalizerDict
from vggtdp.policies.encoders import ObservationEncoder, build_obs_encoder
from vggtdp.policies.unet import ConditionalUnet1D

CHECKPOINT_FORMAT = "vggtdp.diffusion_policy/1"
PREDICTION_TYPES = ("epsilon", "sample")
_P = PolicyConfig()


class DiffusionPolicy(nn.Module):
    # defaults: params.yaml's `policy` section's (vggtdp.config.PolicyConfig), the one source of them
    def __init__(self, obs_encoder: ObservationEncoder, action_dim: int = 4, horizon: int = _P.horizon,
                 n_obs_steps: int = _P.n_obs_steps, n_action_steps: int = _P.n_action_steps,
                 down_dims: tuple[int, ...] = tuple(_P.down_dims), kernel_size: int = _P.kernel_size,
                 n_groups: int = _P.n_groups, diffusion_step_embed_dim: int = _P.diffusion_step_embed_dim,
                 num_train_timesteps: int = _P.num_train_timesteps, num_inference_steps: int = _P.num_inference_steps,
                 beta_schedule: str = _P.beta_schedule, clip_sample: bool = _P.clip_sample,
                 prediction_type: str = _P.prediction_type):
        super().__init__()
        if prediction_type not in PREDICTION_TYPES:
            raise ValueError(f"prediction_type {prediction_type!r}; allowed: {list(PREDICTION_TYPES)}")
        if not 1 <= n_obs_steps <= horizon:
            raise ValueError(f"n_obs_steps {n_obs_steps} must be in [1, horizon={horizon}]")
        if not 1 <= n_action_steps <= horizon - n_obs_steps + 1:
            raise ValueError(f"n_action_steps {n_action_steps} must be in [1, horizon - n_obs_steps + 1 = "
                             f"{horizon - n_obs_steps + 1}]")
        if horizon % 2 ** (len(down_dims) - 1):
            raise ValueError(f"horizon {horizon} must be a multiple of 2 ** (len(down_dims) - 1) = "
                             f"{2 ** (len(down_dims) - 1)}")
        if not 1 <= num_inference_steps <= num_train_timesteps:
            raise ValueError(f"num_inference_steps {num_inference_steps} must be in [1, {num_train_timesteps}]")
        if getattr(obs_encoder, "n_obs_steps", n_obs_steps) != n_obs_steps:
            raise ValueError(f"obs encoder was built for n_obs_steps={obs_encoder.n_obs_steps}, "
                             f"policy has {n_obs_steps}")
        self.hparams: dict[str, Any] = dict(
            action_dim=action_dim, horizon=horizon, n_obs_steps=n_obs_steps, n_action_steps=n_action_steps,
            down_dims=[int(d) for d in down_dims], kernel_size=kernel_size, n_groups=n_groups,
            diffusion_step_embed_dim=diffusion_step_embed_dim, num_train_timesteps=num_train_timesteps,
            num_inference_steps=num_inference_steps, beta_schedule=beta_schedule, clip_sample=clip_sample,
            prediction_type=prediction_type,
            obs_encoder={"name": obs_encoder.name, "kwargs": copy.deepcopy(obs_encoder.hparams)})
        self.action_dim, self.horizon = action_dim, horizon
        self.n_obs_steps, self.n_action_steps = n_obs_steps, n_action_steps
        self.num_inference_steps, self.prediction_type = num_inference_steps, prediction_type
        # what it was trained on (the trainer sets it: the data identity, token-store fingerprint included),
        # saved with the weights so evaluation can refuse observations from another encoder
        self.provenance: dict[str, Any] = {}

        self.obs_encoder = obs_encoder
        self.unet = ConditionalUnet1D(action_dim, obs_encoder.output_dim, diffusion_step_embed_dim,
                                      down_dims, kernel_size, n_groups)
        self.normalizer = NormalizerDict()
        # Not a module: no state beyond these arguments (set_timesteps only caches the step list).
        self.noise_scheduler = DDIMScheduler(
            num_train_timesteps=num_train_timesteps, beta_schedule=beta_schedule, clip_sample=clip_sample,
            prediction_type=prediction_type, set_alpha_to_one=True, steps_offset=0)

    @property
    def method(self) -> str:
        """The method it is (its observation encoder's)."""
        return self.obs_encoder.name

    # ---- normalisation -------------------------------------------------------------------------
    @property
    def normalized_fields(self) -> tuple[str, ...]:
        return ("action",) + tuple(self.obs_encoder.normalized_keys)

    def fit_normalizer(self, dataset_arrays: Mapping[str, Tensor]) -> None:
        """Fit min-max stats on the training set: {"action": [N, action_dim], "proprio": [N, 10], ...}, and
        whatever statistics the observation encoder keeps (e.g. VGGT-DP's token centring on "tokens")."""
        encoder = self.obs_encoder
        needed = list(dict.fromkeys(self.normalized_fields + tuple(encoder.fit_keys)))
        missing = [k for k in needed if k not in dataset_arrays]
        if missing:  # checked before anything is fitted, so a failed call leaves the policy as it was
            reason = encoder.fit_keys_reason if set(missing) & set(encoder.fit_keys) else ""
            raise KeyError(f"fit_normalizer needs {needed}; missing {missing}" + (f" ({reason})" if reason else ""))
        if torch.as_tensor(dataset_arrays["action"]).shape[-1] != self.action_dim:
            raise ValueError(f"actions have {torch.as_tensor(dataset_arrays['action']).shape[-1]} dims, "
                             f"policy action_dim is {self.action_dim}")
        self.normalizer.fit({k: dataset_arrays[k] for k in self.normalized_fields})
        self.normalizer.to(self.device)
        self.obs_encoder.fit(dataset_arrays)
        self.obs_encoder.to(self.device)

    def _prepare_obs(self, obs: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """Keep the first n_obs_steps frames of every field and normalise the encoder's state fields."""
        out = {}
        for key, value in obs.items():
            if value.ndim < 2 or value.shape[1] < self.n_obs_steps:
                raise ValueError(f"obs[{key!r}] must be [B, >= {self.n_obs_steps} frames, ...], "
                                 f"got {tuple(value.shape)}")
            value = value[:, :self.n_obs_steps]
            if key in self.obs_encoder.normalized_keys:
                value = self.normalizer.normalize(key, value)
            out[key] = value
        return out

    @property
    def device(self) -> torch.device:
        return next(self.unet.parameters()).device

    # ---- training -------------------------------------------------------------------------------
    def compute_loss(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        """batch = {"obs": {...}, "action": [B, horizon, action_dim]} in dataset units ->
        {"diffusion", "proprio", "total"} (+ any other auxiliary loss of the encoder), each auxiliary loss
        weighted in the total by the encoder's `aux_loss_weights` (1 where it names none)."""
        action = batch["action"]
        if action.ndim != 3 or tuple(action.shape[1:]) != (self.horizon, self.action_dim):
            raise ValueError(f"batch['action'] must be [B, {self.horizon}, {self.action_dim}], "
                             f"got {tuple(action.shape)}")
        action = self.normalizer.normalize("action", action)
        cond, aux = self.obs_encoder.encode(self._prepare_obs(batch["obs"]), with_aux=True)

        noise = torch.randn_like(action)
        steps = torch.randint(0, self.noise_scheduler.config.num_train_timesteps, (action.shape[0],),
                              device=action.device)
        noisy = self.noise_scheduler.add_noise(action, noise, steps)
        pred = self.unet(noisy, steps, cond)
        target = noise if self.prediction_type == "epsilon" else action
        losses = {"diffusion": F.mse_loss(pred, target)}
        losses["proprio"] = torch.zeros((), device=action.device)  # logged for every method, 0 where it has none
        total = losses["diffusion"]
        for name, value in aux.items():
            losses[name] = value
            total = total + self.obs_encoder.aux_loss_weights.get(name, 1.0) * value
        losses["total"] = total
        return losses

    def replan_every(self, n_action_steps: int) -> "DiffusionPolicy":
        """Execute `n_action_steps` of each predicted chunk before the next call (fewer: more closed-loop
        correction, more calls). A deployment choice: the weights do not change; returns self."""
        limit = self.horizon - self.n_obs_steps + 1
        if not 1 <= n_action_steps <= limit:
            raise ValueError(f"n_action_steps {n_action_steps} must be in [1, horizon - n_obs_steps + 1 = {limit}]")
        self.n_action_steps = n_action_steps
        return self

    # ---- inference ------------------------------------------------------------------------------
    @torch.no_grad()
    def predict_action(self, obs: Mapping[str, Tensor],
                       generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """obs {key: [B, >= n_obs_steps, ...]} in dataset units -> {"action": [B, n_action_steps, A],
        "action_pred": [B, horizon, A]} in dataset units. Call .eval() first (token pruning and other
        training-only behaviour follow the module mode)."""
        cond = self.obs_encoder(self._prepare_obs(obs))
        scheduler = self.noise_scheduler
        scheduler.set_timesteps(self.num_inference_steps)
        traj = torch.randn((cond.shape[0], self.horizon, self.action_dim), generator=generator,
                           device=cond.device, dtype=cond.dtype)
        for t in scheduler.timesteps:
            model_output = self.unet(traj, t, cond)
            traj = scheduler.step(model_output, t, traj, generator=generator).prev_sample
        action_pred = self.normalizer.unnormalize("action", traj)
        start = self.n_obs_steps - 1
        return {"action": action_pred[:, start:start + self.n_action_steps], "action_pred": action_pred}

    # ---- bookkeeping ----------------------------------------------------------------------------
    def parameter_counts(self) -> dict[str, int]:
        def count(module: nn.Module) -> int:
            return sum(p.numel() for p in module.parameters())

        counts = {"obs_encoder": count(self.obs_encoder), "unet": count(self.unet), "total": count(self)}
        for name, child in self.obs_encoder.named_children():
            counts[f"obs_encoder.{name}"] = count(child)
        direct = sum(p.numel() for p in self.obs_encoder.parameters(recurse=False))
        if direct:
            counts["obs_encoder.embeddings"] = direct
        return counts

    def checkpoint_dict(self) -> dict[str, Any]:
        """Everything needed to rebuild the policy: `policy_from_checkpoint_dict(d)`."""
        return {"format": CHECKPOINT_FORMAT, "hparams": copy.deepcopy(self.hparams),
                "provenance": copy.deepcopy(self.provenance),
                "state_dict": {k: v.detach().cpu().clone() for k, v in self.state_dict().items()}}


def policy_from_hparams(hparams: Mapping[str, Any]) -> DiffusionPolicy:
    hparams = dict(hparams)
    hparams.pop("proprio_loss_weight", None)  # format 1 kept VGGT-DP's loss weight here; training reads the config's
    encoder_spec = hparams.pop("obs_encoder")
    encoder = build_obs_encoder(encoder_spec["name"], encoder_spec["kwargs"])
    return DiffusionPolicy(encoder, **hparams)


def policy_from_checkpoint_dict(d: Mapping[str, Any],
                                map_location: str | torch.device = "cpu") -> DiffusionPolicy:
    """The policy a checkpoint_dict holds: a diffusion policy, or a method's own (its "method" names it)."""
    if d.get("format") != CHECKPOINT_FORMAT and "method" in d:
        own = methods.get(d["method"]).policy_class()
        if own is None:
            raise ValueError(f"checkpoint of method {d['method']!r} (format {d.get('format')!r}), which has no policy "
                             f"class of its own")
        return own.from_checkpoint_dict(d).to(map_location)
    if d.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"not a policy checkpoint: format {d.get('format')!r}, expected {CHECKPOINT_FORMAT!r}")
    policy = policy_from_hparams(d["hparams"])
    policy.load_state_dict(d["state_dict"], strict=True)
    policy.provenance = dict(d.get("provenance", {}))
    return policy.to(map_location)


def save_policy(policy: DiffusionPolicy, path: str | Path) -> None:
    """Atomic: a kill mid-write leaves the previous file (or none), never a truncated one."""
    save_atomic(policy.checkpoint_dict(), path)


def load_policy(path: str | Path, map_location: str | torch.device = "cpu",
                tracking_uri: str | None = None) -> DiffusionPolicy:
    """Rebuild a policy saved by save_policy, in eval mode. `path` is a file, or an MLflow artifact URI:
    a train stage's run logs its policies (`runs:/<run id>/seed0/policy.pt`, `.../seed0/snapshots/...`),
    fetched from the store at `tracking_uri` (default: MLflow's, e.g. $MLFLOW_TRACKING_URI)."""
    if str(path).startswith(("runs:/", "mlflow-artifacts:/", "models:/")):
        import mlflow

        path = mlflow.artifacts.download_artifacts(artifact_uri=str(path), tracking_uri=tracking_uri)
    if Path(path).is_file() and Path(path).stat().st_size == 0:
        raise ValueError(f"policy file {path} is damaged (it is empty: 0 bytes); delete it and rerun its train stage")
    try:
        d = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError) as err:  # truncated or not a torch file
        raise ValueError(f"policy file {path} is damaged ({err}); delete it and rerun its train stage") from None
    return policy_from_checkpoint_dict(d, map_location).eval()
