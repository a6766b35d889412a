"""Architecture facts of the paper (App. D) and the cold initialisation (D4)."""

import math

import numpy as np
import pytest
import torch
from torch import nn

from crl.config import ConfigError, load_config, to_container
from crl.networks import ConvEncoder, GaussianActor, RlkitLayerNorm, StateEncoder, build_networks


def test_cnn_output_is_64x6x6_at_48_pixels():
    enc = ConvEncoder(3, 48)
    assert enc.out_dim == 2304
    assert enc(torch.rand(2, 3, 48, 48)).shape == (2, 2304)


def test_cnn_layernorm_is_optional():
    assert any(isinstance(m, nn.LayerNorm) for m in ConvEncoder(3, 48, layernorm=True).modules())
    assert not any(isinstance(m, nn.LayerNorm) for m in ConvEncoder(3, 48, layernorm=False).modules())


def assert_symmetric_uniform(weight: torch.Tensor, bound: float, name: str):
    """Drawn from the whole of Unif[-bound, bound]: both signs, extremes near the bound, never beyond it."""
    assert weight.abs().max().item() <= bound, name
    assert weight.max().item() > 0.8 * bound and weight.min().item() < -0.8 * bound, name
    assert abs(weight.mean().item()) < 0.2 * bound, name


@pytest.mark.parametrize("critic_r, actor_r", [(1e-12, 1e-3), (1e-4, 1e-2)])
def test_cold_init_ranges_of_critic_and_actor_are_configured_separately(critic_r, actor_r):
    cfg = load_config([f"algo.critic_final_init={critic_r}", f"algo.actor_final_init={actor_r}",
                       "algo.mlp_width=32", "algo.mlp_depth=2"])
    actor, critic = build_networks(cfg.algo, (48, 48, 3), 2)
    for k, head in enumerate([*critic.phi, *critic.psi]):
        final = head[-1]
        assert_symmetric_uniform(final.weight, critic_r, f"critic head {k}")
        assert torch.all(final.bias == 0)
        assert head[0].weight.abs().max().item() > 1e-2  # only the final layer is cold
    assert_symmetric_uniform(actor.mean_head[-1].weight, actor_r, "actor mean head")


def test_critic_mlps_follow_the_authors_layout_by_default():
    cfg = load_config(["algo.mlp_width=32", "algo.mlp_depth=3"])
    _, critic = build_networks(cfg.algo, (48, 48, 3), 2)
    head = critic.phi[0]
    linears = [m for m in head if isinstance(m, nn.Linear)]
    assert [layer.out_features for layer in linears] == [32, 32, 32, 16]
    # rlkit's LayerNorm after every hidden layer but the last, before its ReLU; no torch LayerNorm
    kinds = [type(m).__name__ for m in head]
    assert kinds == ["Linear", "RlkitLayerNorm", "ReLU", "Linear", "RlkitLayerNorm", "ReLU", "Linear", "ReLU",
                     "Fp32Linear"]
    for layer in linears[:-1]:  # xavier-uniform with ReLU gain: bound sqrt(6 / (fan_in + fan_out)) * sqrt(2)
        bound = math.sqrt(2) * math.sqrt(6 / (layer.in_features + layer.out_features))
        assert_symmetric_uniform(layer.weight, bound, "critic hidden")
        assert torch.all(layer.bias == 0)


def test_the_actor_mlp_takes_the_critics_size_unless_given_its_own():
    def widths(*overrides):
        actor, critic = build_networks(load_config(["algo.mlp_width=32", "algo.mlp_depth=2", *overrides]).algo,
                                       (48, 48, 3), 2)
        return ([m.out_features for m in actor.mean_head if isinstance(m, nn.Linear)],
                [m.out_features for m in critic.phi[0] if isinstance(m, nn.Linear)])

    assert widths() == ([32, 32, 2], [32, 32, 16])
    assert widths("algo.actor_mlp_width=64", "algo.actor_mlp_depth=3") == ([64, 64, 64, 2], [32, 32, 16])
    with pytest.raises(ConfigError, match="algo.actor_mlp_width/actor_mlp_depth"):
        load_config(["algo.actor_mlp_width=0"])


def test_torch_layernorm_option_and_layernorm_off():
    cfg = load_config(["algo.mlp_width=32", "algo.mlp_depth=3", "algo.critic_layernorm=torch"])
    _, critic = build_networks(cfg.algo, (48, 48, 3), 2)
    assert sum(isinstance(m, nn.LayerNorm) for m in critic.phi[0]) == 3
    cfg = load_config(["algo.mlp_width=32", "algo.mlp_depth=3", "algo.layernorm=false"])
    actor, critic = build_networks(cfg.algo, (48, 48, 3), 2)
    for net in (critic, actor):
        assert not any(isinstance(m, (nn.LayerNorm, RlkitLayerNorm)) for m in net.modules())


def test_rlkit_layernorm_by_hand():
    norm = RlkitLayerNorm(3)
    with torch.no_grad():
        norm.bias.copy_(torch.tensor([0.5, 0.0, -0.5]))
    x = torch.tensor([[1.0, 2.0, 6.0]])
    mean, std = 3.0, math.sqrt(((1 - 3) ** 2 + (2 - 3) ** 2 + (6 - 3) ** 2) / 2)  # unbiased: divide by n - 1
    expected = [(1 - mean) / (std + 1e-6) + 0.5, (2 - mean) / (std + 1e-6), (6 - mean) / (std + 1e-6) - 0.5]
    assert norm(x)[0].tolist() == pytest.approx(expected, rel=1e-5)
    assert [name for name, _ in norm.named_parameters()] == ["bias"]  # no gain
    wide = torch.randn(64, 300, generator=torch.Generator().manual_seed(0)) * 3 + 1
    exact = (wide - wide.mean(-1, keepdim=True)) / (wide.std(-1, keepdim=True) + 1e-6)
    torch.testing.assert_close(RlkitLayerNorm(300)(wide), exact, rtol=1e-5, atol=1e-5)
    constant = RlkitLayerNorm(4)(torch.full((1, 4), 2.0))
    assert torch.equal(constant, torch.zeros(1, 4))  # std 0: (x - mean) = 0, no division by zero


def test_actor_fully_connected_layers_follow_the_authors_uniform_init():
    torch.manual_seed(0)
    cfg = load_config(["algo.mlp_width=256", "algo.mlp_depth=2"])
    actor, _ = build_networks(cfg.algo, (48, 48, 3), 2)
    linears = [m for m in actor.mean_head if isinstance(m, nn.Linear)]
    for layer in linears:  # hidden and final: weights and biases ~ Unif[-1e-3, 1e-3]
        assert_symmetric_uniform(layer.weight, 1e-3, "actor weight")
        if layer.bias.numel() >= 100:
            assert_symmetric_uniform(layer.bias, 1e-3, "actor bias")
        assert layer.bias.abs().max() <= 1e-3 and (layer.bias != 0).all()
    assert sum(isinstance(m, nn.LayerNorm) for m in actor.mean_head) == 2  # torch LayerNorm after every hidden
    cfg = load_config(["algo.mlp_width=256", "algo.mlp_depth=2", "algo.actor_hidden_init=null"])
    actor, _ = build_networks(cfg.algo, (48, 48, 3), 2)
    hidden = actor.mean_head[0]
    assert hidden.weight.abs().max().item() > 1e-2  # PyTorch's default (kaiming-uniform, a=sqrt(5))


def test_twin_heads_are_independent_and_share_one_cnn():
    cfg = load_config(["algo.mlp_width=32", "algo.mlp_depth=1", "algo.critic_final_init=0.1"])
    actor, critic = build_networks(cfg.algo, (48, 48, 3), 2)
    assert len(critic.phi) == len(critic.psi) == 2
    assert not torch.equal(critic.phi[0][-1].weight, critic.phi[1][-1].weight)
    assert actor.encoder is not critic.encoder
    assert actor.encoder.net[0].in_channels == 6  # observation and goal stacked on channels
    values = critic(torch.rand(4, 3, 48, 48), torch.rand(4, 2), torch.rand(4, 3, 48, 48))
    assert values.shape == (4, 2)


def test_gaussian_log_prob_and_fixed_std():
    actor = GaussianActor(ConvEncoder(6, 48), 1, 8, 1, True, 1e-3, std=0.5)
    lp = actor.log_prob(torch.zeros(1, 1), torch.full((1, 1), 0.5))
    assert lp.item() == pytest.approx(-0.5 - math.log(0.5) - 0.5 * math.log(2 * math.pi))
    g = torch.Generator().manual_seed(0)
    samples = actor.sample(torch.zeros(20000, 1), g)
    assert samples.std().item() == pytest.approx(0.5, rel=0.03)


def mixture_actor(components=3, std=0.5):
    return GaussianActor(StateEncoder(3, [8], False, stack=2), 2, 8, 1, False, 1e-3, std=std, components=components)


# means (0, 0), (1, 1), (-1, -1) with weights 0.2, 0.5, 0.3: the head's output is the means, then the weight logits
MIXTURE = torch.tensor([[0.0, 0.0, 1.0, 1.0, -1.0, -1.0, math.log(0.2), math.log(0.5), math.log(0.3)]])


def test_a_mixture_policy_log_prob_is_the_log_of_the_weighted_gaussian_densities():
    actor = mixture_actor()
    assert actor(torch.zeros(4, 3), torch.zeros(4, 3)).shape == (4, 3 * 2 + 3) and actor.noise_dim == 3
    a = torch.tensor([[0.5, 0.2]])
    density = lambda m: math.exp(-((0.5 - m) ** 2 + (0.2 - m) ** 2) / (2 * 0.25)) / (2 * math.pi * 0.25)  # noqa: E731
    expected = math.log(0.2 * density(0.0) + 0.5 * density(1.0) + 0.3 * density(-1.0))
    assert actor.log_prob(MIXTURE, a).item() == pytest.approx(expected, rel=1e-6)
    joint = actor.component_log_joint(MIXTURE, a)[0].tolist()  # each term of the sum, log w_k N(a; mu_k)
    assert joint == pytest.approx([math.log(w * density(m)) for w, m in ((0.2, 0.0), (0.5, 1.0), (0.3, -1.0))],
                                  rel=1e-6)


def test_a_mixture_picks_its_component_from_the_last_noise_column_and_zero_noise_is_the_likeliest_mean():
    actor = mixture_actor()
    assert actor.mode(MIXTURE).tolist() == [[1.0, 1.0]]
    # u = erf(|z| / sqrt 2) walks the components in decreasing weight: [0, 0.5) -> w 0.5, [0.5, 0.8) -> w 0.3, rest
    for z, mean in ((0.3, 1.0), (-0.3, 1.0), (0.7, -1.0), (1.5, 0.0)):
        noise = torch.tensor([[0.1, -0.2, z]])
        assert actor.act(MIXTURE, noise)[0].tolist() == pytest.approx([mean + 0.05, mean - 0.1])
    g = torch.Generator().manual_seed(0)
    samples = mixture_actor(std=0.05).sample(MIXTURE.expand(30000, -1), g)
    nearest = torch.cdist(samples, torch.tensor([[0.0, 0.0], [1.0, 1.0], [-1.0, -1.0]])).argmin(-1)
    shares = torch.bincount(nearest, minlength=3) / len(nearest)
    assert shares.tolist() == pytest.approx([0.2, 0.5, 0.3], abs=0.01)  # 14 std apart: each sample is nearest its own


def test_a_temperature_softens_the_weights_a_mixture_draws_from_and_keeps_the_likeliest_mean():
    actor = mixture_actor()
    # T = 2: w^(1/2) renormalised, (0.447, 0.707, 0.548) / 1.702 = (0.263, 0.415, 0.322)
    assert actor.components_of(MIXTURE, 2.0)[1].exp()[0].tolist() == pytest.approx([0.2628, 0.4155, 0.3218], abs=1e-4)
    assert actor.components_of(MIXTURE, math.inf)[1].exp()[0].tolist() == pytest.approx([1 / 3] * 3)
    # in the learnt order (0.5, 0.3, 0.2): T = 1 cuts u at 0.5 and 0.8, T = 2 at 0.415 and 0.737, T = inf at 1/3, 2/3;
    # z = 0.6 gives u = 0.452, z = 1.2 gives u = 0.770
    for z, means in ((0.6, (1.0, -1.0, -1.0)), (1.2, (-1.0, 0.0, 0.0))):
        noise = torch.tensor([[0.0, 0.0, z]])
        picked = [actor.act(MIXTURE, noise, t)[0, 0].item() for t in (1.0, 2.0, math.inf)]
        assert picked == pytest.approx(list(means))
    for t in (0.5, 2.0, math.inf):  # zero noise: the learnt likeliest mean, (1, 1), whatever the temperature
        assert actor.act(MIXTURE, torch.zeros(1, 3), t).tolist() == [[1.0, 1.0]]


def test_a_mixture_sample_moves_only_the_chosen_components_mean():
    actor = mixture_actor()
    params = MIXTURE.clone().requires_grad_(True)
    actor.act(params, torch.tensor([[0.0, 0.0, 0.7]])).sum().backward()  # the weight-0.3 component, (-1, -1)
    assert params.grad.tolist() == [[0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0]]


def test_one_component_is_the_papers_gaussian_and_a_mixture_needs_at_least_one():
    actor = mixture_actor(components=1)
    assert actor(torch.zeros(2, 3), torch.zeros(2, 3)).shape == (2, 2) and actor.noise_dim == 2
    assert actor.mode(torch.tensor([[0.3, -0.4]]))[0].tolist() == pytest.approx([0.3, -0.4])
    with pytest.raises(ValueError, match="components"):
        mixture_actor(components=0)


def test_resnet_encoder_is_selectable_for_128px_bridge_images():
    from crl.config import load_config
    from crl.networks import ResNetEncoder, build_networks

    cfg = load_config(["experiment=bridge", "algo.encoder=resnet18"])
    actor, critic = build_networks(cfg.algo, (128, 128, 3), 7)
    assert isinstance(actor.encoder, ResNetEncoder) and isinstance(critic.encoder, ResNetEncoder)
    obs = torch.rand(2, 3, 128, 128)
    assert actor(obs, obs).shape == (2, 7)
    assert critic(obs, torch.zeros(2, 7), obs).shape == (2, 2)  # (B, twin heads)


def test_cnn_defaults_to_layernorm_and_xavier_relu_convolutions():
    enc = ConvEncoder(3, 48)
    assert sum(isinstance(m, nn.LayerNorm) for m in enc.modules()) == 3
    for conv in (m for m in enc.modules() if isinstance(m, nn.Conv2d)):
        k = conv.kernel_size[0] * conv.kernel_size[1]
        bound = math.sqrt(2) * math.sqrt(6 / (conv.in_channels * k + conv.out_channels * k))
        assert_symmetric_uniform(conv.weight, bound, "conv")
        assert torch.all(conv.bias == 0)


def test_cnn_sizes_down_to_one_pixel_and_says_when_an_image_is_too_small():
    enc = ConvEncoder(3, 8)  # 8 -> 2 -> 1 -> 1 pixels: still valid
    assert enc.out_dim == 64 and enc(torch.rand(1, 3, 8, 8)).shape == (1, 64)
    with pytest.raises(ValueError, match="image_size=4 is too small for kernel 4, stride 2"):
        ConvEncoder(3, 4)
    with pytest.raises(ValueError):  # mismatched layer lists are an error, not silently truncated
        ConvEncoder(3, 48, channels=(32, 64), kernels=(8, 4, 3))


def test_resnet_stem_takes_stacked_channels_with_torchvisions_geometry():
    from crl.networks import ResNetEncoder

    conv = ResNetEncoder(6).net.conv1
    assert conv.weight.shape == (64, 6, 7, 7) and conv.stride == (2, 2) and conv.padding == (3, 3)
    assert conv.bias is None


def test_networks_refuse_non_square_images():
    cfg = load_config([])
    with pytest.raises(ValueError, match="images must be square, got 48x32"):
        build_networks(cfg.algo, (48, 32, 3), 2)


def test_under_bf16_autocast_the_critic_heads_and_logits_stay_fp32():
    cfg = load_config(["algo.mlp_width=32", "algo.mlp_depth=2"])
    actor, critic = build_networks(cfg.algo, (48, 48, 3), 2)
    obs = torch.rand(3, 3, 48, 48)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        phi = critic.phi_from_features(critic.encode(obs), torch.zeros(3, 2))
        psi = critic.psi_from_features(critic.encode(obs))
        hidden = critic.phi[0][0](torch.rand(3, critic.encoder.out_dim + 2))
        logits = critic.pairwise_logits(phi, psi)
    assert hidden.dtype == torch.bfloat16  # the wide layers do run in bf16
    assert phi.dtype == psi.dtype == logits.dtype == torch.float32


def test_rlkit_layernorm_on_two_features_leading_dimensions_and_near_constant_inputs():
    # n = 2: the unbiased std is |x1 - x2| / sqrt(2) = 2 sqrt(2) and x - mean = -+2, so the outputs are -+1/sqrt(2)
    out = RlkitLayerNorm(2)(torch.tensor([[0.0, 4.0]]))[0].tolist()
    assert out == pytest.approx([-1 / math.sqrt(2), 1 / math.sqrt(2)], rel=1e-5)
    x = torch.randn(3, 2, 5, generator=torch.Generator().manual_seed(1))  # (B, K, D): normalised over D only
    torch.testing.assert_close(RlkitLayerNorm(5)(x), (x - x.mean(-1, keepdim=True)) / (x.std(-1, keepdim=True) + 1e-6))
    # std = 1e-5, ten times eps: rlkit's (x - mean) / (std + eps) gives +-0.643; the fused form documented in the
    # class, (x - mean) / sqrt(var_biased + eps^2) * sqrt((n - 1) / n), gives +-0.7001, within its 1e-6 / std bound
    d = math.sqrt(2) * 1e-5
    tiny = RlkitLayerNorm(2)(torch.tensor([[0.0, d]], dtype=torch.float64))[0].tolist()
    fused = (d / 2) / math.sqrt((d / 2) ** 2 + 1e-12) * math.sqrt(1 / 2)
    assert tiny == pytest.approx([-fused, fused], rel=1e-9)
    assert fused == pytest.approx((d / 2) / (1e-5 + 1e-6), rel=0.1)


def test_state_encoder_standardises_each_feature_by_its_own_statistics_then_applies_its_mlp():
    mean, std = np.array([1.0, -2.0, 0.5, 3.0]), np.array([1.0, 2.0, 4.0, 8.0])  # float64, as numpy gives them
    encoder = StateEncoder(4, [8, 6], layernorm=True, mean=mean, std=std)
    z = torch.tensor([[1.0, -1.0, 2.0, 0.5]])
    x = torch.as_tensor(mean + std * z.numpy(), dtype=torch.float32)
    torch.testing.assert_close(encoder(x), encoder.net(z))
    assert encoder.mean.dtype == encoder.std.dtype == torch.float32
    plain = StateEncoder(4, [8], layernorm=False)  # without statistics states pass unscaled
    torch.testing.assert_close(plain(z), plain.net(z))
    stacked = StateEncoder(4, [8], layernorm=False, stack=2, mean=mean, std=std)  # observation || goal
    assert stacked.net[0].in_features == 8 and stacked.std.tolist() == std.tolist() * 2


def test_state_encoder_layers_use_the_critics_xavier_relu_init_with_zero_bias():
    torch.manual_seed(0)
    layer = StateEncoder(64, [256], layernorm=False).net[0]
    bound = nn.init.calculate_gain("relu") * math.sqrt(6 / (64 + 256))
    assert layer.weight.abs().max() <= bound and layer.weight.abs().max() > 0.95 * bound
    assert torch.equal(layer.bias, torch.zeros(256))


def test_a_sampled_action_keeps_the_means_dtype_and_device():
    actor = mixture_actor(components=1)
    mean = torch.zeros(4, 2, dtype=torch.bfloat16)
    sample = actor.sample(mean, torch.Generator().manual_seed(0))
    assert sample.dtype == torch.bfloat16 and sample.device == mean.device


def test_hidden_init_schemes_torch_default_and_an_unknown_one():
    from crl.networks import hidden_init_

    torch.manual_seed(0)
    layer = hidden_init_(nn.Linear(64, 32), "torch")  # PyTorch's default: kaiming-uniform weights, bias nonzero
    assert layer.weight.abs().max() <= 1 / math.sqrt(64) and layer.bias.abs().max() > 0
    with pytest.raises(ValueError, match=r"^hidden layer init: expected 'xavier_relu', 'torch' or a number, "
                                         r"got 'bogus'$"):
        hidden_init_(nn.Linear(4, 4), "bogus")


@pytest.mark.parametrize("obs_shape", [(16, 16, 3), (4,)])
def test_algo_layernorm_reaches_the_encoders_of_critic_and_actor(obs_shape):
    for flag, expected in (("true", True), ("false", False)):
        cfg = load_config(["algo.mlp_width=8", "algo.mlp_depth=1", "algo.cnn_channels=[4,4,4]",
                           "algo.state_encoder=[8]", f"algo.layernorm={flag}"])
        actor, critic = build_networks(cfg.algo, obs_shape, 2)
        for encoder in (critic.encoder, actor.encoder):
            assert any(isinstance(m, nn.LayerNorm) for m in encoder.modules()) is expected, (obs_shape, flag)


def test_state_statistics_reach_both_encoders_mean_and_std_alike():
    cfg = load_config(["algo.mlp_width=8", "algo.mlp_depth=1", "algo.state_encoder=[8]"])
    stats = {"mean": [1.0, -2.0], "std": [0.5, 4.0]}
    actor, critic = build_networks(cfg.algo, (2,), 2, stats)
    torch.testing.assert_close(critic.encoder.mean, torch.tensor([1.0, -2.0]))
    torch.testing.assert_close(critic.encoder.std, torch.tensor([0.5, 4.0]))
    # the actor's encoder sees observation and goal side by side: the statistics repeat
    torch.testing.assert_close(actor.encoder.std, torch.tensor([0.5, 4.0, 0.5, 4.0]))
    torch.testing.assert_close(actor.encoder.mean, torch.tensor([1.0, -2.0, 1.0, -2.0]))


def _resnet18_file(path, seed=3):
    """A file laid out as torchvision's ImageNet ResNet-18 weights (its classifier included); random numbers stand in
    for ImageNet's, which are not downloaded."""
    from torchvision.models import resnet18

    torch.manual_seed(seed)
    reference = resnet18(weights=None)
    torch.save(reference.state_dict(), path)
    reference.fc = nn.Identity()
    return reference.eval()


def test_imagenet_weights_from_a_file_start_every_resnet_encoder_on_standardised_inputs(tmp_path):
    from crl.module import StableCRL
    from crl.networks import IMAGENET_MEAN, IMAGENET_STD, load_resnet18_weights, read_resnet18_weights

    reference = _resnet18_file(tmp_path / "resnet18-f37072fd.pth")
    cfg = load_config(["experiment=smoke", "algo.encoder=resnet18",
                       f"algo.encoder_weights={tmp_path / 'resnet18-f37072fd.pth'}"])
    m = StableCRL(to_container(cfg), (48, 48, 3), 2, [-1.0] * 2, [1.0] * 2).eval()
    assert load_resnet18_weights(m, read_resnet18_weights(cfg.algo.encoder_weights)) == 3  # actor, critic, target
    x = torch.rand(2, 3, 48, 48, generator=torch.Generator().manual_seed(0))
    standardised = (x - torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)) / torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    with torch.no_grad():
        expected = reference(standardised)
        torch.testing.assert_close(m.critic.encoder(x), expected)
        torch.testing.assert_close(m.target_critic.encoder(x), expected)
        # the actor's stem sees observation and goal stacked: half of each RGB filter on each, so (x, x) gives x's
        torch.testing.assert_close(m.actor.encoder(torch.cat([x, x], 1)), expected, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(m.actor.encoder.net.conv1.weight[:, 3:], reference.conv1.weight / 2)


def test_a_file_that_is_not_resnet18_weights_is_named_with_what_is_wrong(tmp_path):
    from crl.networks import read_resnet18_weights

    with pytest.raises(ValueError, match=r"algo.encoder_weights: .*none.pth is not a file"):
        read_resnet18_weights(tmp_path / "none.pth")
    torch.save(ConvEncoder(3, 48).state_dict(), tmp_path / "cnn.pth")
    with pytest.raises(ValueError, match=r"cnn.pth is not a ResNet-18 state_dict \(missing: conv1.weight, bn1.weight"):
        read_resnet18_weights(tmp_path / "cnn.pth")
    (tmp_path / "text.pth").write_text("not torch")
    with pytest.raises(ValueError, match=r"text.pth is not a readable torch file"):
        read_resnet18_weights(tmp_path / "text.pth")
    with pytest.raises(ConfigError, match=r"algo.encoder_weights: expected null unless algo.encoder=resnet18"):
        load_config([f"algo.encoder_weights={tmp_path / 'cnn.pth'}"])
