"""Architecture facts of the paper (App. D) and the cold initialisation (D4)."""

import math

import pytest
import torch
from torch import nn

from crl.config import load_config
from crl.networks import ConvEncoder, GaussianActor, build_networks


def test_cnn_output_is_64x6x6_at_48_pixels():
    enc = ConvEncoder(3, 48)
    assert enc.out_dim == 2304
    assert enc(torch.rand(2, 3, 48, 48)).shape == (2, 2304)


def test_cnn_layernorm_is_optional():
    assert any(isinstance(m, nn.LayerNorm) for m in ConvEncoder(3, 48, layernorm=True).modules())
    assert not any(isinstance(m, nn.LayerNorm) for m in ConvEncoder(3, 48, layernorm=False).modules())


@pytest.mark.parametrize("r", [1e-12, 1e-4])
def test_cold_init_ranges(r):
    cfg = load_config([f"algo.critic_final_init={r}", "algo.mlp_width=32", "algo.mlp_depth=2"])
    actor, critic = build_networks(cfg.algo, (48, 48, 3), 2)
    for head in [*critic.phi, *critic.psi]:
        final = head[-1]
        assert final.weight.abs().max().item() <= r
        assert final.weight.abs().max().item() > r / 10  # drawn from the whole range, not zeroed
        assert torch.all(final.bias == 0)
        hidden = head[0]
        assert hidden.weight.abs().max().item() > 1e-3  # only the final layer is cold
    assert actor.mean_head[-1].weight.abs().max().item() <= 1e-3


def test_mlp_width_depth_and_layernorm_follow_config():
    cfg = load_config(["algo.mlp_width=32", "algo.mlp_depth=3", "algo.layernorm=true"])
    _, critic = build_networks(cfg.algo, (48, 48, 3), 2)
    linears = [m for m in critic.phi[0] if isinstance(m, nn.Linear)]
    assert [layer.out_features for layer in linears] == [32, 32, 32, 16]
    assert sum(isinstance(m, nn.LayerNorm) for m in critic.phi[0]) == 3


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


def test_resnet_encoder_is_selectable_for_128px_bridge_images():
    from crl.config import load_config
    from crl.networks import ResNetEncoder, build_networks

    cfg = load_config(["experiment=bridge", "algo.encoder=resnet18"])
    actor, critic = build_networks(cfg.algo, (128, 128, 3), 7)
    assert isinstance(actor.encoder, ResNetEncoder) and isinstance(critic.encoder, ResNetEncoder)
    obs = torch.rand(2, 3, 128, 128)
    assert actor(obs, obs).shape == (2, 7)
    assert critic(obs, torch.zeros(2, 7), obs).shape == (2, 2)  # (B, twin heads)
