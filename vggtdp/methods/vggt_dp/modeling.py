"""VGGT-DP's observation encoder: the trainable projector over the frozen VGGT aggregator's cached tokens,
with random patch-token pruning and the proprioception-reconstruction loss."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from vggtdp.methods.vggt_dp.configuration import VGGTDPConfig
from vggtdp.policies.encoders import ObservationEncoder, mlp, state_vector, window
from vggtdp.policies.normalizer import MinMaxNormalizer


def pool_patches(tokens: Tensor, factor: int) -> Tensor:
    """[..., 1 + N_p, D] -> [..., 1 + N_p / factor^2, D]: the camera token, then the patch grid (row-major,
    sqrt(N_p) a side) average-pooled over factor x factor blocks; identity for factor 1."""
    if factor == 1:
        return tokens
    *lead, n_slots, dim = tokens.shape
    side = math.isqrt(n_slots - 1)
    grid = tokens[..., 1:, :].reshape(*lead, side // factor, factor, side // factor, factor, dim)
    return torch.cat([tokens[..., :1, :], grid.mean(dim=(-4, -2)).flatten(-3, -2)], dim=-2)


def slot_coordinates(n_patches: int) -> Tensor:
    """[1 + n_patches, 3]: per token slot of a view, its patch's centre (u, v in [-1, 1], row-major square grid)
    and 1; the camera token (slot 0) is (0, 0, 0)."""
    side = math.isqrt(n_patches)
    if side * side != n_patches:
        raise ValueError(f"methods.vggt_dp.pool_coordinates needs a square patch grid, got {n_patches} patches")
    centre = (torch.arange(side, dtype=torch.float32) + 0.5) / side * 2 - 1
    v, u = torch.meshgrid(centre, centre, indexing="ij")
    patches = torch.stack([u.flatten(), v.flatten(), torch.ones(n_patches)], dim=-1)
    return torch.cat([torch.zeros(1, 3), patches])


def _take(table: Tensor, rows: Tensor, slots: Tensor) -> Tensor:
    """table [M, T, D], rows [R], slots [R, n] -> [R, n, D]: out[r, j] = table[rows[r], slots[r, j]]. One
    index_select of whole D-vectors (a row copy), several times faster than advanced indexing."""
    n_slots, dim = table.shape[-2:]
    flat = (rows[:, None] * n_slots + slots).flatten()
    return table.reshape(-1, dim).index_select(0, flat).view(*slots.shape, dim)


def soft_argmax(maps: Tensor) -> Tensor:
    """[M, K, h, w] scores -> [M, K, 2]: each map's softmax-weighted mean (u, v) of its cells' centres, in [-1, 1]
    across the map (vggtdp.data.labels.normalized_pixels' frame for any map covering the image)."""
    m, k, h, w = maps.shape
    weights = maps.float().flatten(2).softmax(-1).view(m, k, h, w)
    xs = (torch.arange(w, device=maps.device, dtype=torch.float32) + 0.5) / w * 2 - 1
    ys = (torch.arange(h, device=maps.device, dtype=torch.float32) + 0.5) / h * 2 - 1
    return torch.stack([(weights.sum(2) * xs).sum(-1), (weights.sum(3) * ys).sum(-1)], dim=-1)


class KeypointStem(nn.Module):
    """A view's pixels -> `keypoints` image points: [M, H, W, 3] uint8 -> [M, keypoints, 2] (u, v in [-1, 1]).
    Three convolutions (the first at stride 2: a map at half the image's resolution, the last dilated for a
    wider view of each pixel's surroundings) and a 1 x 1 one to a score map per keypoint, soft-argmaxed."""

    def __init__(self, keypoints: int, channels: int):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3, channels, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(channels, channels, 3, padding=1), nn.ReLU(),
            nn.Conv2d(channels, channels, 3, padding=2, dilation=2), nn.ReLU(),
            nn.Conv2d(channels, keypoints, 1))

    def forward(self, rgb: Tensor) -> Tensor:
        images = rgb.permute(0, 3, 1, 2).to(self.net[0].weight.dtype) / 255.0
        return soft_argmax(self.net(images))


def keypoint_loss(keypoints: Tensor, goal_pixels: Tensor) -> Tensor:
    """Mean squared distance (in the [-1, 1] frame) from each view's first keypoint to the goal's pixel over the
    views where the goal is seen: keypoints [..., K, 2], goal_pixels [..., 3] (u, v, visible); 0 when none is."""
    seen = goal_pixels[..., 2] > 0
    error = ((keypoints[..., 0, :] - goal_pixels[..., :2].to(keypoints.dtype)) ** 2).sum(-1)
    return (error * seen).sum() / seen.sum().clamp(min=1)


HAND = slice(7, 10)  # the end effector's world position in the paper's proprioception [q_t (7), x_t (3)]


def project_to_pixels(points: Tensor, intrinsics: Tensor, extrinsics: Tensor, size: int) -> Tensor:
    """World points [..., 3] -> each view's pixel [..., V, 2] in the [-1, 1] frame of an image `size` wide
    (vggtdp.data.labels.normalized_pixels'), through intrinsics [V, 3, 3] and camera-to-world extrinsics [V, 4, 4]:
    vggtdp.envs.pointcloud.project in torch. A point behind a camera is held at 1 mm in front of it."""
    world_to_camera = torch.linalg.inv(extrinsics.double()).to(points.dtype)
    camera = torch.einsum("vij,...j->...vi", world_to_camera[:, :3, :3], points) + world_to_camera[:, :3, 3]
    focal = torch.diagonal(intrinsics, dim1=-2, dim2=-1)[:, :2].to(points.dtype)
    uv = camera[..., :2] / camera[..., 2:3].clamp_min(1e-3) * focal + intrinsics[:, :2, 2].to(points.dtype)
    return (uv + 0.5) / size * 2 - 1


GOAL_GRID = 2  # the goal estimator pools each view's patches to 2 x 2 (the episode probes' best token grid)
RIDGE_LAMBDAS = tuple(10.0 ** k for k in range(-4, 6))  # per feature, the estimator's choices (5-fold validated)


def goal_features(tokens: Tensor) -> Tensor:
    """tokens [..., V, 1 + N_p, D] -> [..., V * (1 + GOAL_GRID^2) * D] float32: per view its camera token and its
    patch grid average-pooled to GOAL_GRID x GOAL_GRID."""
    lead, (views, slots, dim) = tokens.shape[:-3], tokens.shape[-3:]
    side = math.isqrt(slots - 1)
    flat = tokens.reshape(-1, views, slots, dim).float()
    patches = flat[:, :, 1:].reshape(-1, side, side, dim).permute(0, 3, 1, 2)
    pooled = F.adaptive_avg_pool2d(patches, GOAL_GRID).flatten(2).transpose(1, 2).reshape(len(flat), views, -1, dim)
    return torch.cat([flat[:, :, :1], pooled], dim=2).reshape(*lead, -1)


class GoalEstimator(nn.Module):
    """A ridge from goal_features to the goal's position (metres), and with `n_outputs` 6 the object's after it,
    fitted once (`fit`) and then fixed: its output is the estimate standardised by the fitted labels' spread, a
    condition input no gradient reaches (`goal_mean`, `goal_scale`: the labels' mean and spread)."""

    def __init__(self, n_features: int, n_outputs: int = 3):
        super().__init__()
        self.n_outputs = n_outputs
        for name, shape in (("feature_mean", (n_features,)), ("feature_scale", (n_features,)),
                            ("weight", (n_features, n_outputs)), ("goal_mean", (n_outputs,)),
                            ("goal_scale", (n_outputs,))):
            self.register_buffer(name, torch.zeros(shape) if name != "feature_scale" else torch.ones(shape))
        self.register_buffer("validation_error_m", torch.full((), float("nan")))  # the goal's 5-fold RMS, a record
        if n_outputs > 3:
            self.register_buffer("object_validation_error_m", torch.full((), float("nan")))

    @torch.no_grad()
    def fit(self, tokens: Tensor, goals: Tensor, folds: int = 5, batch: int = 256) -> None:
        """tokens [N, V, 1 + N_p, D], goals [N, n_outputs] (the goal, then the object). The ridge's lambda is chosen
        by `folds`-fold validation over contiguous blocks of frames (an episode's frames share a goal: blocks keep
        most of one in one fold)."""
        X = torch.cat([goal_features(tokens[i:i + batch]) for i in range(0, len(tokens), batch)]).double()
        Y = goals.double()
        mean, scale = X.mean(0), X.std(0) + 1e-6
        X = (X - mean) / scale
        goal_mean, goal_scale = Y.mean(0), Y.std(0).clamp_min(1e-3)  # a fixed coordinate: 0 after scaling
        Y = (Y - goal_mean) / goal_scale
        fold = torch.arange(len(X)) * folds // len(X)

        def solve(rows: Tensor, lam: float) -> Tensor:  # dual form: fewer frames than features
            Xr = X[rows]
            gram = Xr @ Xr.T + lam * X.shape[1] / 1000.0 * torch.eye(len(Xr), dtype=X.dtype)
            return Xr.T @ torch.linalg.solve(gram, Y[rows])

        def error(lam: float) -> Tensor:  # per output, the mean squared error over the frames (metres^2)
            return sum((((X[fold == f] @ solve(fold != f, lam)) - Y[fold == f]) * goal_scale).pow(2).sum(0)
                       for f in range(folds)) / len(X)

        errors = {lam: error(lam) for lam in RIDGE_LAMBDAS}
        best = min(errors, key=lambda lam: float(errors[lam].sum()))
        self.weight.copy_(solve(torch.ones(len(X), dtype=torch.bool), best).float())
        self.feature_mean.copy_(mean.float())
        self.feature_scale.copy_(scale.float())
        self.goal_mean.copy_(goal_mean.float())
        self.goal_scale.copy_(goal_scale.float())
        self.validation_error_m.fill_(math.sqrt(float(errors[best][:3].sum()) / 3))
        if self.n_outputs > 3:
            self.object_validation_error_m.fill_(math.sqrt(float(errors[best][3:].sum()) / 3))

    def forward(self, tokens: Tensor) -> Tensor:
        """tokens [..., V, 1 + N_p, D] -> the standardised estimate [..., n_outputs]."""
        with torch.autocast(tokens.device.type, enabled=False):
            return ((goal_features(tokens) - self.feature_mean) / self.feature_scale) @ self.weight

    def metres(self, estimate: Tensor) -> Tensor:
        return estimate * self.goal_scale + self.goal_mean


class _TransformerLayer(nn.TransformerEncoderLayer):
    """nn.TransformerEncoderLayer with its self-attention written out, so that under bf16 autocast the
    projections and both attention products run on the CPU's bf16 units while the softmax stays in
    float32. PyTorch's fused CPU attention is slower there: nn.MultiheadAttention kept the projections out
    of bf16, and the fused bf16 backward is several times slower than the float32 one (docs/diagnostics.md,
    "Cheaper steps"). In float32 the fused attention (scaled_dot_product_attention) is the faster one.
    Same parameters and, in float32, the same outputs."""

    def _sa_block(self, x, attn_mask, key_padding_mask, is_causal=False):
        if attn_mask is not None or key_padding_mask is not None:  # the projector never masks
            raise ValueError("_TransformerLayer does not support attention masks")
        attention, (batch, length, width) = self.self_attn, x.shape
        qkv = F.linear(x, attention.in_proj_weight, attention.in_proj_bias)
        q, k, v = qkv.view(batch, length, 3, attention.num_heads, -1).permute(2, 0, 3, 1, 4)
        if torch.is_autocast_enabled(x.device.type):
            scores = (q * q.shape[-1] ** -0.5) @ k.transpose(-2, -1)
            mixed = scores.float().softmax(dim=-1).to(v.dtype) @ v  # [B, heads, L, head_dim]
        else:  # the same values (1e-7) without materialising the [L, L] scores and their softmax
            mixed = F.scaled_dot_product_attention(q, k, v)
        return self.dropout1(attention.out_proj(mixed.transpose(1, 2).reshape(batch, length, width)))


class VGGTDPEncoder(ObservationEncoder):
    """VGGT-DP's trainable visual projector over precomputed frozen VGGT tokens, plus proprioception.

    obs["tokens"] [B, To, V, 1 + N_p, token_dim]: per view the camera token, then N_p patch tokens.
    obs["proprio"] [B, To, 10] and obs["gripper"] [B, To, 1], normalised by the policy.

    Per frame: the patch grid average-pooled (patch_pool > 1) -> random token pruning (training) -> Linear to
    `width` -> + view and token-type embeddings (position_embed: and each token's slot's) -> TransformerEncoder
    over the V * N_in tokens -> mean over tokens -> MLP -> C_t [condition_dim]. The state goes through its own MLP
    to [proprio_dim]; the condition is [C_t, state feature] for every frame, flattened:
    output_dim = To * (condition_dim + proprio_dim).
    Auxiliary "proprio" loss: a decoder D predicts the (normalised) proprio + gripper from C_t alone,
    never from the state input (that would let it copy instead of shaping the visual feature).
    """

    name = "vggt_dp"
    config_class = VGGTDPConfig

    normalized_keys = ("proprio", "gripper")
    fit_keys_reason = ("token_norm 'center' fits each token slot's mean on the training tokens [N, V, T, D] (or set "
                       "methods.vggt_dp.token_norm: none); goal_estimator frames fits on the goal frames "
                       "(--goal-frames), demos on the tokens and the goal label; keypoint_frame hand fits the proprio's range and reads "
                       "the cameras' calibration (camera_intrinsics, camera_extrinsics)")

    def __init__(self, config: VGGTDPConfig, *, token_dim: int, n_views: int, n_obs_steps: int, n_patch_tokens: int,
                 proprio_input_dim: int = 11, image_size: int | None = None):
        super().__init__()
        side = math.isqrt(n_patch_tokens)  # the one rule that needs the tokens' shape; the config checked the rest
        if config.patch_pool > 1 and (side * side != n_patch_tokens or side % config.patch_pool):
            raise ValueError(f"methods.vggt_dp.patch_pool {config.patch_pool} must divide the side of the "
                             f"{n_patch_tokens} patch tokens' square grid")
        if config.keypoints and image_size is None:
            raise ValueError("methods.vggt_dp.keypoints needs the views' image_size (the dataset's rgb)")
        shapes = {"image_size": image_size} if config.keypoints else {}  # the paper's policies keep their hparams
        self.hparams = self._config_hparams(config, token_dim=token_dim, n_views=n_views, n_obs_steps=n_obs_steps,
                                            n_patch_tokens=n_patch_tokens, proprio_input_dim=proprio_input_dim,
                                            **shapes)
        self.aux_loss_weights = {"proprio": config.proprio_loss_weight, "keypoint": config.keypoint_loss_weight}
        width, heads, layers = config.width, config.heads, config.layers
        condition_dim, proprio_dim, prune_ratio = config.condition_dim, config.proprio_dim, config.prune_ratio
        patch_pool, token_norm, pool, position_embed = (config.patch_pool, config.token_norm, config.pool,
                                                         config.position_embed)
        self.token_dim, self.n_views, self.n_obs_steps = token_dim, n_views, n_obs_steps
        self.n_patch_tokens, self.prune_ratio = n_patch_tokens, prune_ratio
        self.prune_at_inference = config.prune_at_inference
        self.proprio_input_dim = proprio_input_dim
        self.keypoints = config.keypoints
        self.keypoint_stem = KeypointStem(config.keypoints, config.keypoint_channels) if config.keypoints else None
        self.keypoint_frame, self.image_size = config.keypoint_frame, image_size
        if config.keypoint_frame == "hand":  # the fixed calibration and the proprioception's range, fitted (`fit`)
            self.register_buffer("camera_intrinsics", torch.zeros(n_views, 3, 3))
            self.register_buffer("camera_extrinsics", torch.eye(4).repeat(n_views, 1, 1))
            self.hand_normalizer = MinMaxNormalizer()  # the policy's min-max of x_t, to undo it
        self.goal_estimator = config.goal_estimator
        self.estimate_object = config.estimate_object
        self.goal = (GoalEstimator(n_views * (1 + GOAL_GRID ** 2) * token_dim, 6 if config.estimate_object else 3)
                     if config.goal_estimator != "none" else None)
        self.output_dim = n_obs_steps * (condition_dim * config.token_condition + proprio_dim
                                         + n_views * config.keypoints * 2 + (self.goal.n_outputs if self.goal is not None else 0))
        self.patch_pool = patch_pool
        n_pooled = n_patch_tokens // patch_pool ** 2  # the patches pruning draws from
        # N_in = (1 - r) N_p + 1 (paper); rounded with Python's round (half to even), at least 1 patch.
        self.n_kept_patches = max(1, int(round((1.0 - prune_ratio) * n_pooled)))

        self.token_norm = token_norm if config.token_condition else "none"  # centring feeds the projector alone
        if self.token_norm == "center":  # fitted on the training tokens (fit), saved with the policy
            self.register_buffer("token_mean", torch.zeros(n_views, n_patch_tokens + 1, token_dim))
            self.register_buffer("token_scale", torch.ones(()))
        self.token_condition = config.token_condition
        if self.token_condition:  # the projector, tokens -> C_t (off: only the goal estimate and keypoints see views)
            self.input_proj = nn.Linear(token_dim, width) if width != token_dim else nn.Identity()
            # The transformer has no other way to know a token's view, or which token is the camera token.
            self.view_embed = nn.Parameter(torch.randn(n_views, width) * 0.02)
            self.type_embed = nn.Parameter(torch.randn(2, width) * 0.02)  # 0: camera token, 1: patch
            # Centring subtracts each slot's static part, which is where the aggregator's tokens carry their
            # position; without this the transformer sees each view's tokens as a set and the mean pools away where
            # in the view a change (the goal marker) sits. One embedding per view and slot (camera token, patches).
            self.slot_embed = (nn.Parameter(torch.randn(n_views, n_pooled + 1, width) * 0.02) if position_embed
                               else None)
            layer = _TransformerLayer(width, heads, dim_feedforward=4 * width, dropout=0.0,
                                      activation="gelu", batch_first=True, norm_first=True)
            # Pre-norm layers leave the residual stream unnormalised: the final LayerNorm closes it.
            self.transformer = nn.TransformerEncoder(layer, layers, norm=nn.LayerNorm(width),
                                                     enable_nested_tensor=False)
            self.pool = pool
            if pool == "attention":  # one learned query per head scores every token; its softmax weights pool them
                self.pool_key = nn.Linear(width, width)
                self.pool_query = nn.Parameter(torch.randn(heads, width // heads) * 0.02)
            self.pool_coordinates = config.pool_coordinates
            if self.pool_coordinates:  # each kept slot's patch centre in its view's grid, and a patch flag (0: camera)
                self.register_buffer("slot_coordinates", slot_coordinates(n_pooled), persistent=False)
            pooled_dim = width + (heads * self.slot_coordinates.shape[-1] if self.pool_coordinates else 0)
            self.condition_mlp = mlp(pooled_dim, width, condition_dim)
        self.proprio_mlp = mlp(proprio_input_dim, proprio_dim, proprio_dim)
        if self.token_condition:
            self.proprio_decoder = mlp(condition_dim, proprio_dim, proprio_input_dim)

    @classmethod
    def from_config(cls, config, n_obs_steps, data):
        tokens = data.arrays["tokens"]  # [N, V, 1 + N_p, 2C]
        shapes = {"image_size": data.arrays["rgb"].shape[2]} if config.keypoints else {}  # rgb [N, V, H, W, 3]
        return cls(config, token_dim=tokens.shape[-1], n_views=tokens.shape[1], n_obs_steps=n_obs_steps,
                   n_patch_tokens=tokens.shape[2] - 1, **shapes)

    GOAL_INPUTS = {"frames": ("goal_frame_tokens", "goal_frame_goals", "goal_frame_objects"),
                   "demos": ("tokens", "goal", "object")}  # the estimator's tokens, then its labels

    @property
    def goal_inputs(self) -> tuple[str, ...]:
        inputs = self.GOAL_INPUTS.get(self.goal_estimator, ())
        return inputs if self.estimate_object else inputs[:2]

    @property
    def fit_keys(self) -> tuple[str, ...]:
        keys = ("tokens",) if self.token_norm == "center" else ()
        keys += ("proprio", "camera_intrinsics", "camera_extrinsics") if self.keypoint_frame == "hand" else ()
        return keys + tuple(k for k in self.goal_inputs if k not in keys)

    @torch.no_grad()
    def fit(self, arrays):
        """The goal estimator (goal_estimator frames or demos), the hand's calibration (keypoint_frame hand), then
        the token centring."""
        if self.keypoint_frame == "hand":
            self.camera_intrinsics.copy_(torch.as_tensor(arrays["camera_intrinsics"]))
            self.camera_extrinsics.copy_(torch.as_tensor(arrays["camera_extrinsics"]))
            self.hand_normalizer.fit(torch.as_tensor(arrays["proprio"])[..., HAND])
        if self.goal is not None:
            tokens, *labels = (arrays[k] for k in self.goal_inputs)
            self.goal.fit(tokens, torch.cat([torch.as_tensor(label) for label in labels], dim=-1))
        self.fit_token_mean(arrays)

    @torch.no_grad()
    def fit_token_mean(self, arrays):
        """token_norm "center": each token slot's (view, position) mean over the training frames, and one
        global scale. The episodes differ in a few tokens by ~1 % of the tokens' magnitude, under a large
        static part shared by every frame; subtracting it lets those differences reach the transformer."""
        if self.token_norm != "center":
            return
        tokens = arrays["tokens"]  # [N, V, T, D], fp16
        total = torch.zeros(self.token_mean.shape, dtype=torch.float64)
        for start in range(0, len(tokens), 256):
            total += tokens[start:start + 256].double().sum(0)
        mean = total / len(tokens)
        square = sum(((tokens[i:i + 256].double() - mean) ** 2).sum() for i in range(0, len(tokens), 256))
        self.token_mean.copy_(mean.float())
        self.token_scale.fill_(float((square / tokens.numel()).sqrt()))

    @property
    def n_tokens_per_view(self) -> int:
        """N_in: tokens per view that reach the transformer in training (camera token included)."""
        return self.n_kept_patches + 1

    def kept_slots(self, n_rows: int, n_patches: int, device: torch.device) -> Tensor | None:
        """[n_rows, 1 + N_kept] token slots each row (sample, frame, view) keeps: the camera token (slot 0), then
        a random subset of the n_patches patches, in their original order. None when pruning is off
        (prune_ratio 0, or eval mode without prune_at_inference)."""
        if not (self.prune_ratio > 0 and (self.training or self.prune_at_inference)):
            return None
        # A random permutation per row: argsort of uniform noise; keep the first n, in original order.
        noise = torch.rand(n_rows, n_patches, device=device)
        patches = noise.argsort(dim=1)[:, :self.n_kept_patches].sort(dim=1).values + 1
        return torch.cat([patches.new_zeros(n_rows, 1), patches], dim=1)

    def prune(self, tokens: Tensor) -> Tensor:
        """[..., 1 + N_p, D] -> [..., 1 + N_kept, D]: keep the camera token and a random subset of
        patches, drawn independently for every leading index (sample, frame, view). Identity when
        pruning is off (prune_ratio 0, or eval mode without prune_at_inference)."""
        return self._pruned(tokens)[0]

    def _pruned(self, tokens: Tensor) -> tuple[Tensor, Tensor | None]:
        """`prune`'s tokens and the slots it kept ([rows, 1 + N_kept], None when pruning is off)."""
        lead, (n_slots, dim) = tokens.shape[:-2], tokens.shape[-2:]
        slots = self.kept_slots(lead.numel(), n_slots - 1, tokens.device)
        if slots is None:
            return tokens, None
        rows = torch.arange(len(slots), device=tokens.device)
        return _take(tokens.reshape(-1, n_slots, dim), rows, slots).view(*lead, -1, dim), slots

    def projector_input(self, tokens: Tensor) -> Tensor:
        """tokens [B, To, V, 1 + N_p, D] (fp16, as stored) -> the input projection's input [B, To, V, N_in, D]:
        patch-pooled (patch_pool > 1), pruned (training), then centred (token_norm center, in float32). Without
        pooling, bit for bit the values of centring every token and then pruning, at a fraction of the cost: only
        the kept tokens are converted from fp16 and centred. Pooling converts every token, and each step: the
        reason the pooled variant runs at 0.42x the state method, not the 0.72x of tokens pooled in the store."""
        return self._projector_input(tokens)[0]

    def _projector_input(self, tokens: Tensor) -> tuple[Tensor, Tensor | None]:
        """`projector_input`'s tokens and the slots pruning kept ([rows, N_in], None when pruning is off)."""
        center = self.token_norm == "center"
        with torch.autocast(tokens.device.type, enabled=False):  # gathers and centring: nothing to autocast
            slot_mean = self.token_mean if center else None
            if self.patch_pool > 1:  # pooling and centring commute: pool the tokens and the slot means alike
                tokens = pool_patches(tokens.float(), self.patch_pool)
                slot_mean = pool_patches(slot_mean, self.patch_pool) if center else None
            kept, slots = self._pruned(tokens)
            if not center:
                return kept, slots
            if slots is None:
                mean = slot_mean
            else:  # each kept token against its own slot's mean: row r is view r % V (V is the last leading dim)
                rows = torch.arange(len(slots), device=tokens.device)
                mean = _take(slot_mean, rows % self.n_views, slots).view(kept.shape)
            # copy=True: a new float32 tensor even from float32 tokens, so centring in place never writes the caller's
            return kept.to(torch.float32, copy=True).sub_(mean).div_(self.token_scale), slots

    def embed(self, tokens: Tensor, slots: Tensor | None = None) -> Tensor:
        """projector_input's [B, To, V, N_in, D] -> the transformer's input [B * To, V * N_in, width]:
        the input projection plus the view and token-type embeddings, and (position_embed) each token's slot
        embedding: `slots` [B * To * V, N_in] are the slots pruning kept, None when every slot is there."""
        # one cast, to what the projection computes in (bf16 under autocast)
        device = tokens.device.type
        dtype = torch.get_autocast_dtype(device) if torch.is_autocast_enabled(device) else self.view_embed.dtype
        x = self.input_proj(tokens.to(dtype))  # [B, To, V, N_in, W]
        # the embeddings summed first ([V, N, W]): one pass over x, and one reduction of its gradient
        n_types = x.shape[-2] if self.slot_embed is None else self.slot_embed.shape[1]
        token_type = torch.ones(n_types, dtype=torch.long, device=x.device)
        token_type[0] = 0  # the camera token: the first kept token, and slot 0
        if self.slot_embed is None:
            x = x + (self.view_embed[:, None, :] + self.type_embed[token_type])
        else:  # every slot's sum, before pruning's kept slots pick theirs
            table = self.slot_embed + self.view_embed[:, None, :] + self.type_embed[token_type]  # [V, slots, W]
            if slots is not None:  # row r of slots is view r % V (V is the last leading dim), as in projector_input
                rows = torch.arange(len(slots), device=slots.device)
                table = _take(table, rows % self.n_views, slots).view(x.shape)
            x = x + table
        return x.flatten(2, 3).flatten(0, 1)  # one sequence of V * N_in tokens per frame

    def visual_condition(self, tokens: Tensor) -> Tensor:
        """tokens [B, To, V, 1 + N_p, D] -> C [B, To, condition_dim]."""
        expected = (self.n_obs_steps, self.n_views, self.n_patch_tokens + 1, self.token_dim)
        if tokens.ndim != 5 or tuple(tokens.shape[1:]) != expected:
            raise ValueError(f"obs['tokens'] must be [B, {', '.join(map(str, expected))}] "
                             f"(B, To, V, 1 + N_p, D), got {tuple(tokens.shape)}")
        kept, slots = self._projector_input(tokens)
        x = self.transformer(self.embed(kept, slots))
        coordinates = self.token_coordinates(slots, x.shape[0]) if self.pool_coordinates else None
        pooled = x.mean(dim=1) if self.pool == "mean" else self.attention_pool(x, coordinates)  # mean: the paper's
        return self.condition_mlp(pooled).reshape(tokens.shape[0], self.n_obs_steps, -1)

    def token_coordinates(self, slots: Tensor | None, n_frames: int) -> Tensor:
        """The transformer's tokens' coordinates [B * To, V * N_in, 3]: each one's slot's patch centre and patch
        flag, for the slots pruning kept (`slots` [B * To * V, N_in]; None: every slot)."""
        table = self.slot_coordinates  # [slots, 3]
        per_view = table.expand(n_frames * self.n_views, *table.shape) if slots is None else table[slots]
        return per_view.reshape(n_frames, -1, table.shape[-1])

    def attention_pool(self, x: Tensor, coordinates: Tensor | None = None) -> Tensor:
        """[B, N, W] -> [B, W]: per head, a softmax over the N tokens of their keys' match with the head's query
        weights the head's slice of the tokens. A mean gives each of ~200 tokens 1/200; this can give a few
        tokens (a goal marker of a few pixels sits in one patch) most of the weight. With `coordinates`
        [B, N, c] (pool_coordinates), each head's weighted mean of them is appended: [B, W + H * c]."""
        heads, head_dim = self.pool_query.shape
        keys = self.pool_key(x).unflatten(-1, (heads, head_dim))  # [B, N, H, d]
        scores = (keys * self.pool_query.to(keys.dtype)).sum(-1).float() / head_dim ** 0.5  # [B, N, H]
        weights = scores.softmax(dim=1).to(x.dtype)
        pooled = (weights.unsqueeze(-1) * x.unflatten(-1, (heads, head_dim))).sum(1).flatten(1)
        if coordinates is None:
            return pooled
        where = torch.einsum("bnh,bnc->bhc", weights.float(), coordinates.float()).flatten(1).to(pooled.dtype)
        return torch.cat([pooled, where], dim=-1)

    def image_keypoints(self, rgb: Tensor) -> Tensor:
        """obs["rgb"] [B, To, V, H, W, 3] uint8 -> the stem's keypoints [B, To, V, K, 2]."""
        expected = (self.n_obs_steps, self.n_views)
        if rgb.ndim != 6 or tuple(rgb.shape[1:3]) != expected:
            raise ValueError(f"obs['rgb'] must be [B, {expected[0]}, {expected[1]}, H, W, 3] (B, To, V, ...) for "
                             f"methods.vggt_dp.keypoints, got {tuple(rgb.shape)}")
        return self.keypoint_stem(rgb.flatten(0, 2)).view(*rgb.shape[:3], self.keypoints, 2)

    def hand_pixels(self, obs) -> Tensor:
        """The end effector's pixel in each view [B, To, V, 2] ([-1, 1] frame), from the normalised proprioception
        through the fitted calibration: where the hand is in the picture, known without looking."""
        hand = self.hand_normalizer.unnormalize(window(obs, "proprio", self.n_obs_steps)[..., HAND].float())
        return project_to_pixels(hand, self.camera_intrinsics, self.camera_extrinsics, self.image_size)

    def encode(self, obs, with_aux=True):
        """Per frame the condition [C_t, keypoint features, goal estimate, state feature] (the parts configured),
        flattened over the frames, and the auxiliary losses."""
        tokens = window(obs, "tokens", self.n_obs_steps)
        state = state_vector(obs, self.normalized_keys, self.n_obs_steps, self.proprio_input_dim)
        state_feature = self.proprio_mlp(state)
        visual = self.visual_condition(tokens) if self.token_condition else None
        parts, aux = [] if visual is None else [visual], {}
        if self.keypoint_stem is not None:
            points = self.image_keypoints(window(obs, "rgb", self.n_obs_steps))
            feature = points if self.keypoint_frame == "image" else points - self.hand_pixels(obs)[..., None, :]
            parts.append(feature.flatten(2).to(state_feature.dtype))
            if with_aux and "goal_pixels" in obs:  # a training label: closed loop never has it
                aux["keypoint"] = keypoint_loss(points, window(obs, "goal_pixels", self.n_obs_steps))
        if self.goal is not None:  # fixed after fitting: nothing the policy's loss can move
            parts.append(self.goal(tokens).detach().to(state_feature.dtype))
        cond = torch.cat(parts + [state_feature], dim=-1).flatten(1)
        # The state is only a target here: detached, so this loss trains the projector and D alone.
        if with_aux and visual is not None:
            aux["proprio"] = F.mse_loss(self.proprio_decoder(visual), state.detach())
        return cond, aux
