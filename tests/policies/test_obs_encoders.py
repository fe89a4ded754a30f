"""VGGT-DP's encoder: random token pruning as the paper defines it, a condition of the documented
size, and a proprioception loss that trains the visual projector and its decoder only."""

import pytest
import torch

from vggtdp import methods
from vggtdp.checks import ConfigError

from vggtdp.methods.state.modeling import LowDimEncoder
from vggtdp.methods.vggt_dp.modeling import VGGTDPEncoder, pool_patches
from vggtdp.policies.encoders import build_obs_encoder

B, TO, V, NP, D = 6, 2, 3, 16, 8


def encoder(**overrides) -> VGGTDPEncoder:
    torch.manual_seed(0)
    kwargs = dict(token_dim=D, n_views=V, n_obs_steps=TO, n_patch_tokens=NP, width=32, layers=1,
                  heads=2, condition_dim=16, proprio_dim=16, prune_ratio=0.5)
    kwargs.update(overrides)
    return VGGTDPEncoder.of(**kwargs)


def labelled_tokens() -> torch.Tensor:
    """Each token says where it came from: channel 0 its index in the view (0 = camera token),
    1 its view, 2 its frame, 3 its sample."""
    tokens = torch.zeros(B, TO, V, NP + 1, D)
    tokens[..., 0] = torch.arange(NP + 1).float()
    tokens[..., 1] = torch.arange(V).float()[:, None]
    tokens[..., 2] = torch.arange(TO).float()[:, None, None]
    tokens[..., 3] = torch.arange(B).float()[:, None, None, None]
    return tokens


def observation(batch=B, generator=None):
    return {"tokens": torch.randn(batch, TO, V, NP + 1, D, generator=generator),
            "proprio": torch.randn(batch, TO, 10, generator=generator),
            "gripper": torch.rand(batch, TO, 1, generator=generator)}


class TestTokenPruning:
    def test_keeps_the_camera_token_and_n_in_minus_one_distinct_original_patches_per_view(self):
        enc = encoder().train()
        tokens = labelled_tokens()
        pruned = enc.prune(tokens)
        n_in = round(0.5 * NP) + 1
        assert enc.n_tokens_per_view == n_in
        assert pruned.shape == (B, TO, V, n_in, D)
        index = pruned[..., 0]
        assert torch.equal(index[..., 0], torch.zeros(B, TO, V))  # camera token first, always kept
        patches = index[..., 1:]
        assert ((patches >= 1) & (patches <= NP)).all()
        assert (patches.sort(dim=-1).values.diff(dim=-1) > 0).all()  # no patch twice
        # every kept token is the original token of its own sample, frame and view, values intact
        assert torch.equal(pruned[..., 1:4], tokens[..., :n_in, 1:4])
        assert torch.equal(pruned[..., 4:], torch.zeros(B, TO, V, n_in, D - 4))

    def test_draws_a_different_subset_per_sample_frame_and_view(self):
        enc = encoder().train()
        chosen = enc.prune(labelled_tokens())[..., 1:, 0].reshape(B * TO * V, -1)
        distinct = {tuple(row.tolist()) for row in chosen}
        # 36 draws of 8 patches out of 16 (12870 subsets): collisions are rare
        assert len(distinct) >= B * TO * V - 2

    def test_is_the_identity_at_ratio_zero_and_in_eval_mode(self):
        tokens = labelled_tokens()
        assert encoder(prune_ratio=0.0).train().prune(tokens) is tokens
        assert encoder().eval().prune(tokens) is tokens

    def test_prunes_in_eval_mode_when_asked_for_speed(self):
        pruned = encoder(prune_at_inference=True).eval().prune(labelled_tokens())
        assert pruned.shape[-2] == NP // 2 + 1

    @pytest.mark.parametrize("ratio, n_patches, kept", [(0.5, 63, 32), (0.9, 64, 6), (0.25, 64, 48), (0.99, 16, 1)])
    def test_kept_patch_count_is_rounded_and_at_least_one(self, ratio, n_patches, kept):
        # int(round((1 - r) * N_p)), Python rounding (half to even: 31.5 -> 32), never below 1
        assert encoder(prune_ratio=ratio, n_patch_tokens=n_patches).n_kept_patches == kept

    def test_refuses_a_ratio_of_one(self):
        with pytest.raises(ValueError, match="prune_ratio"):
            encoder(prune_ratio=1.0)


class TestPatchPooling:
    """patch_pool k: each view's patch grid (row-major, 4 x 4 here) average-pooled over k x k blocks."""

    def test_averages_each_block_of_the_grid_and_keeps_the_camera_token(self):
        tokens = labelled_tokens()  # channel 0: the token's index in its view, patches 1..16 row by row
        pooled = pool_patches(tokens, 2)
        assert pooled.shape == (B, TO, V, 1 + NP // 4, D)
        assert torch.equal(pooled[..., 0, :], tokens[..., 0, :])  # the camera token, untouched
        # blocks, row-major: patches {1, 2, 5, 6}, {3, 4, 7, 8}, {9, 10, 13, 14}, {11, 12, 15, 16}
        assert pooled[0, 0, 0, 1:, 0].tolist() == [3.5, 5.5, 11.5, 13.5]
        assert torch.equal(pooled[..., 1:, 1:4], tokens[..., 1:5, 1:4])  # view, frame, sample: each row's own
        assert pool_patches(tokens, 1) is tokens

    def test_pools_the_centred_tokens_and_prunes_among_the_pooled_patches(self):
        enc = encoder(patch_pool=2, token_norm="center")
        with torch.no_grad():
            enc.token_mean.normal_()
            enc.token_scale.fill_(2.0)
        tokens = observation()["tokens"].half()
        centred_then_pooled = pool_patches((tokens.float() - enc.token_mean) / enc.token_scale, 2)
        torch.testing.assert_close(enc.eval().projector_input(tokens), centred_then_pooled)
        enc.train()
        assert enc.n_tokens_per_view == 1 + 2  # half of the 4 pooled patches, and the camera token
        assert enc.projector_input(tokens).shape == (B, TO, V, 3, D)
        cond, _ = enc.encode(observation())
        assert cond.shape == (B, enc.output_dim)

    def test_refuses_a_block_that_does_not_divide_the_grid(self):
        with pytest.raises(ValueError, match="patch_pool 3"):
            encoder(patch_pool=3)


class TestVGGTDPEncoder:
    def test_condition_is_visual_plus_proprio_feature_per_frame(self):
        enc = encoder()
        assert enc.output_dim == TO * (16 + 16)
        cond, aux = enc.encode(observation())
        assert cond.shape == (B, enc.output_dim)
        assert set(aux) == {"proprio"} and aux["proprio"].ndim == 0
        assert enc(observation()).shape == (B, enc.output_dim)

    def test_eval_mode_is_deterministic_and_training_mode_is_stochastic(self):
        enc, obs = encoder(), observation()
        enc.eval()
        torch.testing.assert_close(enc(obs), enc(obs))
        enc.train()
        assert not torch.allclose(enc(obs), enc(obs))

    def test_proprio_loss_trains_the_projector_and_decoder_but_not_from_the_state_input(self):
        enc = encoder().train()
        obs = observation()
        obs["proprio"].requires_grad_(True)
        _, aux = enc.encode(obs)
        aux["proprio"].backward()
        for name, param in enc.named_parameters():
            on_visual_path = not name.startswith("proprio_mlp")
            has_grad = param.grad is not None and param.grad.abs().sum() > 0
            assert has_grad == on_visual_path, name
        # the decoder reads C_t only: it cannot reconstruct p_t by copying the state input
        assert obs["proprio"].grad is None

    def test_attention_pooling_is_the_mean_until_it_learns_to_prefer_tokens(self):
        enc = encoder(pool="attention")
        x = torch.randn(3, 40, 32)
        with torch.no_grad():
            enc.pool_query.zero_()  # every token scores alike: the paper's mean
            torch.testing.assert_close(enc.attention_pool(x), x.mean(1))
            enc.pool_key.weight.zero_()
            enc.pool_key.bias.fill_(0.0)
            marked = x.clone()
            marked[:, :, 0] = 0.0
            marked[:, 7, 0] = 1.0  # one token of forty carries a marker the keys see
            enc.pool_key.weight[:, 0] = 1.0
            enc.pool_query.fill_(20.0)
            torch.testing.assert_close(enc.attention_pool(marked), marked[:, 7], atol=1e-3, rtol=0)
        cond, _ = enc.encode(observation())
        assert cond.shape == (B, enc.output_dim)

    def test_without_a_position_embedding_a_view_is_a_set_and_with_it_a_token_s_slot_counts(self):
        obs = observation()
        shuffled = dict(obs, tokens=obs["tokens"][..., torch.cat([torch.zeros(1, dtype=torch.long),
                                                                   1 + torch.randperm(NP)]), :])
        for position_embed, invariant in ((False, True), (True, False)):
            enc = encoder(token_norm="none", position_embed=position_embed).eval()
            assert torch.allclose(enc(obs), enc(shuffled), atol=1e-5) == invariant, position_embed

    def test_each_kept_token_gets_its_own_view_and_slot_embedding(self):
        enc = encoder(position_embed=True).train()
        with torch.no_grad():  # only the slot embedding reaches the output, and it says which slot and view
            for param in (enc.input_proj.weight, enc.input_proj.bias, enc.view_embed, enc.type_embed):
                param.zero_()
            enc.slot_embed.zero_()
            enc.slot_embed[..., 0] = torch.arange(NP + 1).float()
            enc.slot_embed[..., 1] = torch.arange(V).float()[:, None]
            kept, slots = enc._projector_input(labelled_tokens())
            x = enc.embed(kept, slots)
        assert slots is not None and kept.shape[-2] < NP + 1
        torch.testing.assert_close(x[..., :2], kept[..., :2].flatten(2, 3).flatten(0, 1))
        assert torch.equal(enc.eval().embed(*enc._projector_input(labelled_tokens()))[..., :2],
                           labelled_tokens()[..., :2].flatten(2, 3).flatten(0, 1))

    def test_holds_no_vggt_weights(self):
        enc = encoder(token_dim=768, width=128, layers=2, heads=4, n_patch_tokens=64,
                      condition_dim=64, proprio_dim=64)
        assert not any("aggregator" in name or "vggt" in name for name, _ in enc.named_parameters())
        assert sum(p.numel() for p in enc.parameters()) < 1_000_000  # VGGT-1B's aggregator is 909M

    def test_its_attention_computes_what_pytorchs_transformer_layer_does(self):
        enc = encoder().eval()
        layer = enc.transformer.layers[0]
        reference = torch.nn.TransformerEncoderLayer(32, 2, dim_feedforward=128, dropout=0.0, activation="gelu",
                                                     batch_first=True, norm_first=True).eval()
        reference.load_state_dict(layer.state_dict())  # the same parameters under the same names
        x = torch.randn(4, 10, 32)
        torch.testing.assert_close(layer(x), reference(x), atol=1e-5, rtol=1e-5)
        with torch.autocast("cpu", dtype=torch.bfloat16):  # bf16 matmuls, float32 softmax: close, not equal
            torch.testing.assert_close(layer(x).float(), reference(x), atol=0.05, rtol=0.05)

    def test_refuses_tokens_of_the_wrong_layout(self):
        obs = observation()
        obs["tokens"] = obs["tokens"][..., 1:, :]  # camera token missing
        with pytest.raises(ValueError, match=r"1 \+ N_p"):
            encoder().encode(obs)

    def test_refuses_a_window_of_another_length(self):
        obs = {k: v[:, :1] for k, v in observation().items()}
        with pytest.raises(ValueError, match="n_obs_steps"):
            encoder().encode(obs)


class TestRegistry:
    def test_methods_are_found_by_name_and_rebuilt_from_hparams(self):
        assert methods.get("vggt_dp").encoder_class() is VGGTDPEncoder
        assert methods.get("state").encoder_class() is LowDimEncoder
        enc = encoder()
        rebuilt = build_obs_encoder(enc.name, enc.hparams)
        assert isinstance(rebuilt, VGGTDPEncoder) and rebuilt.hparams == enc.hparams
        assert rebuilt.hparams["config"]["width"] == 32  # the config object, saved whole

    def test_a_policy_file_of_the_flat_format_still_loads(self):
        enc = encoder()
        flat = {**enc.hparams["config"], **{k: v for k, v in enc.hparams.items() if k != "config"}}
        assert build_obs_encoder("vggt_dp", flat).hparams == enc.hparams

    def test_unknown_names_are_refused_with_the_known_ones(self):
        with pytest.raises(ConfigError, match=r"unknown method.*'dp'.*'state'.*'vggt_dp'.*vggtdp/methods/<name>/"):
            build_obs_encoder("resnet", {})

    def test_a_name_cannot_be_declared_twice(self):
        with pytest.raises(ValueError, match="method 'state' is declared twice"):
            methods.register("state", obs_keys=("state",), cameras=None)(type("C", (), {}))

    def test_low_dim_encoder_encodes_the_state_of_each_frame(self):
        enc = LowDimEncoder.of(n_obs_steps=TO, feature_dim=8)
        cond, aux = enc.encode(observation())
        assert cond.shape == (B, TO * 8) and aux == {}
        assert enc.normalized_keys == ("proprio", "gripper")


def reference_encode(enc: VGGTDPEncoder, obs: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """VGGT-DP's encoder written out plainly, with PyTorch's own transformer layers: every token centred,
    then pruned with the encoder's random draw (the same torch.rand call, so the same seed gives the same
    patches), projected, embedded, transformed, mean-pooled -> (condition, proprio loss)."""
    tokens, batch = obs["tokens"], obs["tokens"].shape[0]
    x = (tokens.float() - enc.token_mean) / enc.token_scale
    if enc.training:
        rows = batch * TO * V
        keep = torch.rand(rows, NP).argsort(dim=1)[:, :enc.n_kept_patches].sort(dim=1).values + 1
        slots = torch.cat([torch.zeros(rows, 1, dtype=torch.long), keep], dim=1)
        x = x.reshape(rows, NP + 1, D)[torch.arange(rows)[:, None], slots].reshape(batch, TO, V, -1, D)
    x = enc.input_proj(x)
    x = x + enc.view_embed[:, None, :] + enc.type_embed[[0] + [1] * (x.shape[-2] - 1)]
    x = x.reshape(batch * TO, -1, x.shape[-1])
    for layer in enc.transformer.layers:
        width = layer.linear1.in_features
        plain = torch.nn.TransformerEncoderLayer(width, layer.self_attn.num_heads, dim_feedforward=4 * width,
                                                 dropout=0.0, activation="gelu", batch_first=True, norm_first=True)
        plain.train(enc.training)
        x = torch.func.functional_call(plain, dict(layer.named_parameters()), (x,))  # the encoder's parameters
    visual = enc.condition_mlp(enc.transformer.norm(x).mean(dim=1)).reshape(batch, TO, -1)
    state = torch.cat([obs["proprio"], obs["gripper"]], dim=-1)
    cond = torch.cat([visual, enc.proprio_mlp(state)], dim=-1).flatten(1)
    return cond, torch.nn.functional.mse_loss(enc.proprio_decoder(visual), state)


class TestCheaperStepComputesTheSame:
    """The step's cheaper order (prune, then centre the kept tokens; one embedding add; fused attention in
    float32) changes no forward value and no gradient beyond float rounding, and no state_dict key."""

    @pytest.mark.parametrize("mode", ["train", "eval"])
    def test_forward_and_backward_equal_the_plain_computation(self, mode):
        enc = encoder(layers=2, token_norm="center")
        generator = torch.Generator().manual_seed(1)
        with torch.no_grad():  # a fitted centring: every slot's own mean, a scale other than 1
            enc.token_mean.normal_(generator=generator)
            enc.token_scale.fill_(1.7)
        getattr(enc, mode)()
        obs = observation(generator=generator)
        obs["tokens"] = (3 * obs["tokens"] + 2).half()  # fp16, as the token store holds them
        cotangent = torch.randn(B, enc.output_dim, generator=generator)
        results = []
        for reference in (False, True):
            enc.zero_grad(set_to_none=True)
            torch.manual_seed(7)  # the same pruning draw for both
            if reference:
                cond, proprio_loss = reference_encode(enc, obs)
            else:
                cond, aux = enc.encode(obs)
                proprio_loss = aux["proprio"]
            ((cond * cotangent).sum() + proprio_loss).backward()
            results.append((cond, proprio_loss, {n: p.grad.clone() for n, p in enc.named_parameters()}))
        (cond, loss, grads), (ref_cond, ref_loss, ref_grads) = results
        torch.testing.assert_close(cond, ref_cond, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(loss, ref_loss, rtol=1e-5, atol=1e-7)
        assert grads.keys() == ref_grads.keys()
        for name, grad in grads.items():  # each gradient against its own scale (sums of many terms)
            torch.testing.assert_close(grad, ref_grads[name], rtol=1e-5, atol=1e-5 * float(ref_grads[name].abs().max()),
                                       msg=name)

    def test_the_pruned_tokens_are_the_centred_tokens_pruned_bit_for_bit(self):
        enc = encoder(token_norm="center").train()
        with torch.no_grad():
            enc.token_mean.normal_()
            enc.token_scale.fill_(0.3)
        tokens = torch.randn(B, TO, V, NP + 1, D).half()
        torch.manual_seed(3)
        cheap = enc.projector_input(tokens)
        torch.manual_seed(3)
        assert torch.equal(cheap, enc.prune((tokens.float() - enc.token_mean) / enc.token_scale))
        assert torch.equal(enc.eval().projector_input(tokens), (tokens.float() - enc.token_mean) / enc.token_scale)

    def test_the_state_dict_keys_are_the_ones_saved_policies_hold(self):
        enc = encoder(layers=2, token_norm="center")
        layer_keys = ["self_attn.in_proj_weight", "self_attn.in_proj_bias", "self_attn.out_proj.weight",
                      "self_attn.out_proj.bias", "linear1.weight", "linear1.bias", "linear2.weight", "linear2.bias",
                      "norm1.weight", "norm1.bias", "norm2.weight", "norm2.bias"]
        expected = (["token_mean", "token_scale", "view_embed", "type_embed", "input_proj.weight", "input_proj.bias"]
                    + [f"transformer.layers.{i}.{k}" for i in range(2) for k in layer_keys]
                    + ["transformer.norm.weight", "transformer.norm.bias"]
                    + [f"{m}.{i}.{p}" for m in ("condition_mlp", "proprio_mlp", "proprio_decoder")
                       for i in (0, 2) for p in ("weight", "bias")])
        assert sorted(enc.state_dict()) == sorted(expected)


class TestCoordinatePooling:
    def test_off_the_encoder_is_the_one_without_the_lever(self):
        default, off = encoder(pool="attention"), encoder(pool="attention", pool_coordinates=False)
        assert default.state_dict().keys() == off.state_dict().keys()
        for name, value in default.state_dict().items():
            torch.testing.assert_close(off.state_dict()[name], value)
        obs = observation(generator=torch.Generator().manual_seed(1))
        torch.testing.assert_close(off.eval()(obs), default.eval()(obs))

    def test_each_head_pools_the_patch_centres_it_weights(self):
        enc = encoder(pool="attention", pool_coordinates=True)
        x = torch.randn(3, V * (NP + 1), 32)
        coordinates = enc.token_coordinates(None, 3)
        assert coordinates.shape == (3, V * (NP + 1), 3)
        with torch.no_grad():
            enc.pool_key.weight.zero_()
            enc.pool_key.bias.fill_(0.0)
            marked = x.clone()
            marked[:, :, 0] = 0.0
            token = NP + 1 + 6  # the second view's sixth patch: row 1, column 1 of its 4 x 4 grid
            marked[:, token, 0] = 1.0
            enc.pool_key.weight[:, 0] = 1.0
            enc.pool_query.fill_(20.0)
            where = enc.attention_pool(marked, coordinates)[:, 32:].view(3, 2, 3)  # [B, heads, (u, v, patch)]
        torch.testing.assert_close(where, torch.tensor([-0.25, -0.25, 1.0]).expand(3, 2, 3), atol=1e-3, rtol=0)

    def test_pruned_tokens_keep_their_slots_coordinates(self):
        enc = encoder(pool="attention", pool_coordinates=True).train()
        slots = enc.kept_slots(B * TO * V, NP, torch.device("cpu"))
        coordinates = enc.token_coordinates(slots, B * TO).view(B * TO * V, -1, 3)
        torch.testing.assert_close(coordinates, enc.slot_coordinates[slots])
        assert (coordinates[:, 0] == 0).all() and (coordinates[:, 1:, 2] == 1).all()  # camera token first
        cond, _ = enc.encode(observation())
        assert cond.shape == (B, enc.output_dim) and torch.isfinite(cond).all()

    def test_it_needs_attention_pooling(self):
        with pytest.raises(ConfigError, match="methods.vggt_dp.pool_coordinates"):
            encoder(pool="mean", pool_coordinates=True)
