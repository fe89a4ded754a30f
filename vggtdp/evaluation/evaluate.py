"""Evaluating saved policies: what the eval and viewpoint stages share."""

from __future__ import annotations

from pathlib import Path

import torch

from vggtdp.config import Params
from vggtdp.data.token_store import TokenStoreError
from vggtdp.encoders.tokens import FrozenVGGTEncoder, encoder_from_config
from vggtdp.evaluation.rollout import RolloutSummary, make_vector_env, run_episodes
from vggtdp.policies.diffusion import DiffusionPolicy, load_policy
from vggtdp.policies.methods import METHODS
from vggtdp.runtime import resolve_device
from vggtdp.training.trainer import SNAPSHOTS


def closed_loop_encoder(params: Params, tokens_path: str | Path | None) -> FrozenVGGTEncoder:
    """The frozen encoder for rollouts; refuses one whose tokens differ from those the policy learned on."""
    import zarr

    encoder = encoder_from_config(params.encoder)
    if tokens_path is not None:
        trained_on = zarr.open_group(tokens_path, mode="r").attrs["fingerprint_hash"]
        if trained_on != encoder.fingerprint_hash():
            raise TokenStoreError(f"the policy was trained on tokens of encoder {trained_on} ({tokens_path}), "
                                  f"but params.yaml's encoder is {encoder.fingerprint_hash()}: rerun tokens and train")
    return encoder.to(resolve_device(params.eval.device))


def require_same_encoder(policy: DiffusionPolicy, encoder: FrozenVGGTEncoder, checkpoint: Path) -> None:
    """A policy reads tokens only of the encoder whose tokens it was trained on (its provenance says which)."""
    trained_on = policy.provenance.get("data", {}).get("tokens")
    if trained_on != encoder.fingerprint_hash():
        raise TokenStoreError(f"{checkpoint} was trained on tokens of encoder {trained_on}, but the params' "
                              f"encoder is {encoder.fingerprint_hash()}: rerun its tokens and train stages")


def snapshot_epochs(seed_dir: Path) -> dict[int, Path]:
    snapshots = sorted((seed_dir / SNAPSHOTS).glob("epoch_*.pt"))
    if not snapshots:
        raise FileNotFoundError(f"{seed_dir / SNAPSHOTS} has no EMA snapshots: rerun the train stage")
    return {int(p.stem.split("_")[1]): p for p in snapshots}


class Evaluator:
    """One vector env (parallel processes) reused for every checkpoint of a (method, task)."""

    def __init__(self, params: Params, method: str, task: str, *, tokens_path: str | Path | None = None,
                 noise_degrees: float = 0.0, noise_cameras: list[str] | None = None):
        torch.set_num_threads(params.eval.threads)
        self.params, self.method = params, METHODS[method]
        needs_cloud = "point_cloud" in self.method.obs_keys
        self.encoder = closed_loop_encoder(params, tokens_path) if "tokens" in self.method.obs_keys else None
        self.vec_env = make_vector_env(task, params.env, self.method.cameras(params), n_envs=params.eval.n_envs,
                                       max_steps=params.eval.max_steps,
                                       point_cloud=params.point_cloud if needs_cloud else None,
                                       noise_degrees=noise_degrees, noise_cameras=noise_cameras)

    def protocol_seeds(self, n_episodes: int) -> list[int]:
        """The evaluation seeds eval.seed ... of the paper's protocol (disjoint from the demo seeds)."""
        return list(range(self.params.eval.seed, self.params.eval.seed + n_episodes))

    def evaluate(self, checkpoint: Path, seeds: list[int]) -> RolloutSummary:
        """Roll out `checkpoint` once from each of `seeds`."""
        policy = load_policy(checkpoint, map_location=resolve_device(self.params.eval.device))
        if self.encoder is not None:
            require_same_encoder(policy, self.encoder, checkpoint)
        return run_episodes(policy, self.method.obs_keys, self.vec_env, seeds, encoder=self.encoder)

    def close(self) -> None:
        self.vec_env.close()
