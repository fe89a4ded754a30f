"""Evaluating saved policies: the eval stage's protocol (`run_protocol`) and what the viewpoint stage shares."""

from __future__ import annotations

import hashlib
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import torch
import zarr

from vggtdp import methods
from vggtdp.config import Params, to_dict
from vggtdp.data.sequence import WindowDataset
from vggtdp.data.token_store import TokenStoreError
from vggtdp.encoders.tokens import FrozenVGGTEncoder, encoder_from_config
from vggtdp.evaluation.policy_checks import goal_estimate_errors, keypoint_errors, policy_diagnostics
from vggtdp.evaluation.protocol import aggregate_seeds, rate_summary, seed_score
from vggtdp.evaluation.rollout import RolloutSummary, make_vector_env, run_episodes
from vggtdp.evaluation.rollout_cache import RolloutCache
from vggtdp.policies.diffusion import DiffusionPolicy, load_policy
from vggtdp.runtime import resolve_device
from vggtdp.tracking import git_commit
from vggtdp.training.trainer import SNAPSHOTS


class PolicyMismatch(ValueError):
    """A policy file of another method or task than the evaluation is for."""


def closed_loop_encoder(params: Params, tokens_path: str | Path | None) -> FrozenVGGTEncoder:
    """The frozen encoder for rollouts; refuses one whose tokens differ from those the policy learned on."""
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


def require_policy_for(policy: DiffusionPolicy, method: str, task: str, checkpoint: Path) -> None:
    """The policy at `checkpoint` was trained for `method` on `task` (its file records both)."""
    learned = policy.method
    trained_task = policy.provenance.get("data", {}).get("task")  # absent in policies saved before it was recorded
    if learned != method or trained_task not in (None, task):
        raise PolicyMismatch(f"{checkpoint} is a {learned} policy trained on {trained_task or 'an unrecorded task'}, "
                             f"but this evaluation is of {method} on {task}: pass --models models/{method}/{task}")


def weights_digest(policy) -> str:
    """What the policy computes from: its state_dict's bytes (VINN's snapshots are one policy, saved each time)."""
    digest = hashlib.sha256()
    for name, value in sorted(policy.state_dict().items()):
        digest.update(name.encode())
        digest.update(value.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


def snapshot_epochs(seed_dir: Path) -> dict[int, Path]:
    snapshots = sorted((seed_dir / SNAPSHOTS).glob("epoch_*.pt"))
    if not snapshots:
        raise FileNotFoundError(f"{seed_dir / SNAPSHOTS} has no EMA snapshots: rerun the train stage")
    return {int(p.stem.split("_")[1]): p for p in snapshots}


class Evaluator:
    """One vector env (parallel processes) reused for every checkpoint of a (method, task); with a `cache`,
    each finished rollout is kept there and one already kept is read instead of rolled out again."""

    def __init__(self, params: Params, method: str, task: str, *, tokens_path: str | Path | None = None,
                 noise_degrees: float = 0.0, noise_cameras: list[str] | None = None, noise_held: bool = False,
                 nominal_extrinsics: bool = False, cache: RolloutCache | None = None,
                 digests: dict[Path, str] | None = None):
        torch.set_num_threads(params.eval.threads)
        self.params, self.method, self.task, self.cache = params, methods.get(method), task, cache
        self.digests = dict(digests or {})  # checkpoint -> weights_digest (the cache's keys), hashed once each
        needs_cloud = self.method.reads_point_cloud
        self.encoder = closed_loop_encoder(params, tokens_path) if self.method.reads_tokens else None
        self.context = {"params": to_dict(params), "method": method, "task": task,
                        "cameras": [noise_degrees, noise_cameras, noise_held, nominal_extrinsics],
                        "encoder": self.encoder.fingerprint_hash() if self.encoder is not None else None}
        self.vec_env = make_vector_env(task, params.env, self.method.cameras(params), n_envs=params.eval.n_envs,
                                       max_steps=params.eval.max_steps,
                                       point_cloud=params.point_cloud if needs_cloud else None,
                                       noise_degrees=noise_degrees, noise_cameras=noise_cameras,
                                       noise_held=noise_held, nominal_extrinsics=nominal_extrinsics)

    def protocol_seeds(self, n_episodes: int) -> list[int]:
        """The evaluation seeds eval.seed ... of the paper's protocol (disjoint from the demo seeds)."""
        return list(range(self.params.eval.seed, self.params.eval.seed + n_episodes))

    def load(self, checkpoint: Path) -> DiffusionPolicy:
        """The policy at `checkpoint` as evaluation runs it (eval.n_action_steps, if set, per call)."""
        policy = load_policy(checkpoint, map_location=resolve_device(self.params.eval.device))
        require_policy_for(policy, self.method.name, self.task, checkpoint)
        if self.params.eval.n_action_steps is not None:
            policy.replan_every(self.params.eval.n_action_steps)
        return policy

    def evaluate(self, checkpoint: Path, seeds: list[int], record: set[int] = frozenset()) -> RolloutSummary:
        """Roll out `checkpoint` once from each of `seeds` (the episodes of `record` as videos)."""
        policy = self.load(checkpoint)
        if self.encoder is not None:
            require_same_encoder(policy, self.encoder, checkpoint)
        if self.cache is not None and checkpoint not in self.digests:
            self.digests[checkpoint] = weights_digest(policy)
        key = self.cache.key(self.context, self.digests[checkpoint], seeds, record) if self.cache is not None else None
        if key is not None and (kept := self.cache.get(key)) is not None:
            print(f"{checkpoint} on seeds {seeds[0]}-{seeds[-1]}: resumed from {self.cache.path(key)}")
            return kept
        summary = run_episodes(policy, self.method.keys(self.params.method(self.method.name)), self.vec_env, seeds,
                               encoder=self.encoder, record=record)
        if key is not None:
            self.cache.put(key, summary)
        return summary

    def close(self) -> None:
        self.vec_env.close()


def phase_table(episodes) -> dict:
    """How far the episodes got, their failures apart: the share ever near the object and ever grasping
    it (MetaWorld's 0/1 flags on the grasping tasks), and medians in cm of how far the object moved and
    of its final and closest distance to the goal (reach: the hand's)."""
    def summary(group) -> dict:
        out = {"episodes": len(group)}
        for key in ("near_object", "grasp_success"):
            values = [e.phases[key] for e in group if key in e.phases]
            if values:
                out[key] = float(np.mean(values))
        for key, name in (("object_moved_m", "object_moved_cm"), ("final_obj_to_target_m", "final_to_goal_cm"),
                          ("min_obj_to_target_m", "closest_to_goal_cm")):
            values = [e.phases[key] for e in group if key in e.phases]
            if values:
                out[name] = round(100 * float(np.median(values)), 1)
        return out

    return {"all": summary(episodes), "failures": summary([e for e in episodes if not e.success]),
            "successes": summary([e for e in episodes if e.success])}


def episode_rows(summary: RolloutSummary, **columns) -> list[dict]:
    """One row per episode of `summary` for the eval run's episode table: `columns` (which policy, which
    seed set), then the episode's seed, outcome, length and phase measures."""
    return [{**columns, "seed": e.seed, "success": e.success, "success_step": e.success_step, "length": e.length,
             **e.phases} for e in summary.episodes]


def write_videos(summary: RolloutSummary, folder: Path, prefix: str, every: int = 2) -> list[Path]:
    """The summary's recorded episodes as GIFs `<prefix>_seed<s>_<success|failure>.gif` (every `every`-th
    frame, 10 frames/s), the policy's views side by side."""
    folder.mkdir(parents=True, exist_ok=True)
    outcome = {e.seed: "success" if e.success else "failure" for e in summary.episodes}
    paths = []
    for seed, frames in sorted(summary.videos.items()):
        path = folder / f"{prefix}_seed{seed}_{outcome[seed]}.gif"
        iio.imwrite(path, frames[::every], duration=100 * every, loop=0)
        paths.append(path)
    return paths


def run_protocol(params: Params, method: str, task: str, *, models: Path, demos, tokens_path: Path | None,
                 probe_frames: dict | None, videos: Path | None, log=print, log_metric=None,
                 log_episodes=None, cache: RolloutCache | None = None) -> dict:
    """The eval stage's protocol: every EMA snapshot of every training seed on the protocol seeds, the
    paper's top-k score per seed, then each seed's best snapshot from its demo seeds and from check seeds
    nothing was chosen on; each set's phase table; the first `eval.video_episodes` episodes of every
    snapshot recorded as GIFs under `videos`; with `eval.diagnostics`, the best snapshot's open loop and
    condition probe; `log_episodes` gets each evaluation's `episode_rows`; rollouts kept in `cache` are
    read, not rolled out again (a killed run's). Returns the eval JSON."""
    cfg, p, spec = params.eval, params.policy, methods.get(method)
    snapshots = {seed: snapshot_epochs(models / f"seed_{seed}") for seed in params.train.seeds}
    digests = {}  # snapshots of equal weights on equal seeds are rolled out once (the rollout is seeded)
    for by_epoch in snapshots.values():  # every file loads and is this method's on this task, before any rollout
        for path in by_epoch.values():
            policy = load_policy(path)
            require_policy_for(policy, method, task, path)
            digests[path] = weights_digest(policy)
    if cfg.fresh_seeds and (more := max(len(e) for e in snapshots.values())) > cfg.snapshots:
        raise ValueError(f"{models} has {more} snapshots per training seed but eval.snapshots is {cfg.snapshots}: "
                         f"fresh seeds beyond them would reach other seed sets; rerun its train stage")
    demo_seeds = demos["meta/episode_seeds"][:].tolist()
    other_seeds = {"demo_seeds": demo_seeds[:cfg.demo_episodes],
                   "check_seeds": list(range(cfg.check_seed, cfg.check_seed + cfg.check_episodes))}
    name = f"{method} on {task}"
    evaluator = Evaluator(params, method, task, tokens_path=tokens_path, cache=cache, digests=digests)
    per_seed, steps, wall, rolled_out, protocol_seeds = {}, 0, 0.0, {}, set()
    try:
        for seed, by_epoch in snapshots.items():
            success, phases = {}, {}
            for index, (epoch, path) in enumerate(by_epoch.items()):
                seeds = cfg.snapshot_seeds(index)
                protocol_seeds.update(seeds)
                record = set(seeds[:cfg.video_episodes]) if videos is not None else set()
                key = (digests[path], tuple(seeds), tuple(sorted(record)))
                if key not in rolled_out:
                    rolled_out[key] = evaluator.evaluate(path, seeds, record=record)
                    steps, wall = steps + rolled_out[key].env_steps, wall + rolled_out[key].wall_s
                summary = rolled_out[key]
                success[epoch], phases[epoch] = summary.success_rate, phase_table(summary.episodes)
                if videos is not None:
                    write_videos(summary, videos, f"trainseed{seed}_epoch{epoch:05d}")
                if log_metric:
                    log_metric(f"seed{seed}/success", summary.success_rate, epoch)
                if log_episodes:
                    log_episodes(episode_rows(summary, train_seed=seed, epoch=epoch, seeds="protocol"))
                log(f"{name} seed {seed} epoch {epoch}: success {summary.success_rate:.2f} "
                    f"({summary.env_steps_per_s:.1f} env steps/s, {summary.frames_encoded} frames encoded)")
            per_seed[seed] = seed_score(success, cfg.top_k, cfg.n_episodes)
            best_epoch = per_seed[seed]["best_epochs"][0]
            per_seed[seed]["phases"] = {"best": phases[best_epoch], "by_epoch": {str(e): t for e, t in phases.items()}}
            best = by_epoch[best_epoch]
            for kind, seeds in other_seeds.items():
                if seeds:
                    summary = evaluator.evaluate(best, seeds)
                    per_seed[seed][kind] = rate_summary(sum(e.success for e in summary.episodes), len(seeds))
                    per_seed[seed]["phases"][kind] = phase_table(summary.episodes)
                    if log_episodes:
                        log_episodes(episode_rows(summary, train_seed=seed, epoch=best_epoch, seeds=kind))
                    log(f"{name} seed {seed} epoch {best_epoch} from its {kind}: "
                        f"success {per_seed[seed][kind]['rate']:.2f} of {len(seeds)}")
            shipped = evaluator.load(best)  # read once for the checks below
            if getattr(getattr(shipped, "obs_encoder", None), "keypoint_stem", None) is not None:
                # the goal keypoint's pixel error on the probe stage's new first frames, before any rollout
                per_seed[seed]["keypoint_error"] = keypoint_errors(shipped, task, params.env,
                                                                   spec.cameras(params), params.diagnose.seeds)
                log(f"{name} seed {seed}: goal keypoint {per_seed[seed]['keypoint_error']['median_px']} px (median)")
            if getattr(getattr(shipped, "obs_encoder", None), "goal", None) is not None:
                # the goal estimator's error on the probe stage's new first frames, before any rollout
                per_seed[seed]["goal_estimate_error"] = goal_estimate_errors(
                    shipped, evaluator.encoder, task, params.env, spec.cameras(params), params.diagnose.seeds)
                error = per_seed[seed]["goal_estimate_error"]
                log(f"{name} seed {seed}: goal estimate {error['median_cm']:.1f} cm (median)"
                    + (f", object {error['object']['median_cm']:.1f} cm" if "object" in error else "")
                    + f" on {len(params.diagnose.seeds)} new first frames")
            if cfg.diagnostics and isinstance(shipped, DiffusionPolicy):  # a lookup has no condition
                # where the episode's information goes: open loop on its demos, its condition
                data = WindowDataset(demos, spec.keys(params.method(method)), horizon=p.horizon, n_obs_steps=p.n_obs_steps,
                                     n_action_steps=p.n_action_steps, tokens_path=tokens_path,
                                     cameras=spec.cameras(params))
                per_seed[seed]["diagnostics"] = policy_diagnostics(
                    shipped, spec.keys(params.method(method)), data, demos.episode_ends, probe_frames,
                    params.diagnose.n_train, env_cameras=params.env.cameras, cameras=spec.cameras(params),
                    encoder=evaluator.encoder)
    finally:
        evaluator.close()
    pooled = {kind: rate_summary(sum(s[kind]["successes"] for s in per_seed.values()),
                                 sum(s[kind]["episodes"] for s in per_seed.values()))
              for kind, seeds in other_seeds.items() if seeds}
    first = per_seed[params.train.seeds[0]]
    return {**aggregate_seeds(per_seed), **pooled, "phases": first["phases"],
            "diagnostics": first.get("diagnostics"),
            **{k: first[k] for k in ("keypoint_error", "goal_estimate_error") if k in first},
            "per_seed": {str(k): v for k, v in per_seed.items()},
            "env_steps_per_s": steps / max(wall, 1e-9), "episodes_per_evaluation": cfg.n_episodes,
            "actions_per_call": cfg.n_action_steps or p.n_action_steps,
            "encoder_weights": evaluator.encoder.weights if evaluator.encoder else None,
            "fresh_seeds": cfg.fresh_seeds,
            "seed_ranges": {"protocol": [min(protocol_seeds), max(protocol_seeds)], **{
                kind: [min(seeds), max(seeds)] for kind, seeds in other_seeds.items() if seeds}},
            "rollout_wall_s": wall, "commit": git_commit(Path.cwd())}
