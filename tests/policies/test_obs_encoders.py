"""VGGT-DP's encoder: random token pruning as the paper defines it, a condition of the documented
size, and a proprioception loss that trains the visual projector and its decoder only."""

import pytest
import torch

from vggtdp.policies.obs_encoders import LowDimEncoder, VGGTDPEncoder, build_obs_encoder

B, TO, V, NP, D = 6, 2, 3, 16, 8


def encoder(**overrides) -> VGGTDPEncoder:
    torch.manual_seed(0)
    kwargs = dict(token_dim=D, n_views=V, n_obs_steps=TO, n_patch_tokens=NP, width=32, layers=1,
                  heads=2, condition_dim=16, proprio_dim=16, prune_ratio=0.5)
    kwargs.update(overrides)
    return VGGTDPEncoder(**kwargs)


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
    def test_methods_are_registered_by_name_and_rebuilt_from_hparams(self):
        from vggtdp.methods import METHODS

        assert METHODS["vggt_dp"].encoder_class() is VGGTDPEncoder and METHODS["state"].encoder_class() is LowDimEncoder
        assert VGGTDPEncoder.name == "vggt_dp" and LowDimEncoder.name == "state"
        enc = encoder()
        rebuilt = build_obs_encoder(enc.name, **enc.hparams)
        assert isinstance(rebuilt, VGGTDPEncoder) and rebuilt.hparams == enc.hparams

    def test_unknown_names_are_refused_with_the_known_ones(self):
        with pytest.raises(ValueError, match=r"unknown observation encoder 'resnet'.*state.*vggt_dp"):
            build_obs_encoder("resnet")

    def test_a_name_cannot_be_declared_twice(self):
        from vggtdp.methods import register

        with pytest.raises(ValueError, match="method 'state' is declared twice"):
            register("state", obs_keys=("state",), build_encoder=None, encoder_class=None, cameras=None)(type("C", (), {}))

    def test_low_dim_encoder_encodes_the_state_of_each_frame(self):
        enc = LowDimEncoder(n_obs_steps=TO, feature_dim=8)
        cond, aux = enc.encode(observation())
        assert cond.shape == (B, TO * 8) and aux == {}
        assert enc.normalized_keys == ("proprio", "gripper")
