"""Networks of stable contrastive RL (paper Sec. 3.2, App. C; architecture in App. D, Fig. 9).

Plain `nn.Module`s: the LightningModule in `crl.module` wires them together. Images enter as float tensors in
[0, 1], shape (B, C, H, W); scaling from uint8 happens on the device (`to_float_image`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
from torch import nn


def to_float_image(images: torch.Tensor) -> torch.Tensor:
    """uint8 (B, H, W, C) -> float (B, C, H, W) in [0, 1]. Done on the device so batches travel as uint8."""
    return images.permute(0, 3, 1, 2).float().div_(255.0)


def uniform_init_(layer: nn.Linear, limit: float | None) -> nn.Linear:
    """D4 cold initialisation: weights ~ Unif[-limit, limit], bias 0. `None` keeps PyTorch's default."""
    if limit is not None:
        nn.init.uniform_(layer.weight, -limit, limit)
        nn.init.zeros_(layer.bias)
    return layer


class ConvEncoder(nn.Module):
    """D1: the shallow 3-layer CNN; D3: LayerNorm over (C, H, W) after each conv, before the ReLU."""

    def __init__(
        self,
        in_channels: int,
        image_size: int,
        channels: Sequence[int] = (32, 64, 64),
        kernels: Sequence[int] = (8, 4, 3),
        strides: Sequence[int] = (4, 2, 1),
        paddings: Sequence[int] = (2, 1, 1),
        layernorm: bool = True,
    ):
        super().__init__()
        layers: list[nn.Module] = []
        size, c_in = image_size, in_channels
        for c_out, k, s, p in zip(channels, kernels, strides, paddings, strict=True):
            size = (size + 2 * p - k) // s + 1
            if size < 1:
                raise ValueError(f"ConvEncoder: image_size={image_size} is too small for kernel {k}, stride {s}")
            conv = nn.Conv2d(c_in, c_out, k, s, p)
            nn.init.xavier_uniform_(conv.weight, gain=nn.init.calculate_gain("relu"))
            nn.init.zeros_(conv.bias)
            layers.append(conv)
            if layernorm:
                layers.append(nn.LayerNorm([c_out, size, size]))
            layers.append(nn.ReLU())
            c_in = c_out
        layers.append(nn.Flatten())
        self.net = nn.Sequential(*layers)
        self.out_dim = c_in * size * size  # 64 * 6 * 6 = 2304 at 48x48

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.net(images)


class ResNetEncoder(nn.Module):
    """torchvision's ResNet-18 trunk (random init: nothing is downloaded), global-average-pooled to 512 features;
    the first conv takes `in_channels` (6 for the actor's stacked observation and goal). The paper's ablation
    (App. F) finds it overfits where the shallow CNN does not; the real-robot JAX version uses a ResNet."""

    def __init__(self, in_channels: int):
        super().__init__()
        from torchvision.models import resnet18

        net = resnet18(weights=None)
        net.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
        net.fc = nn.Identity()
        self.net = net
        self.out_dim = 512

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.net(images)


def mlp(in_dim: int, width: int, depth: int, out_dim: int, layernorm: bool, final_init: float | None) -> nn.Sequential:
    """D1/D3: `depth` hidden layers of `width` units, Linear -> [LayerNorm] -> ReLU, then a linear head."""
    layers: list[nn.Module] = []
    d = in_dim
    for _ in range(depth):
        layers.append(nn.Linear(d, width))
        if layernorm:
            layers.append(nn.LayerNorm(width))
        layers.append(nn.ReLU())
        d = width
    layers.append(uniform_init_(nn.Linear(d, out_dim), final_init))
    return nn.Sequential(*layers)


class ContrastiveCritic(nn.Module):
    """f(s, a, g) = phi(s, a) . psi(g), with `num_heads` independent (phi, psi) twins on one shared CNN.

    Shapes: phi and psi are (B, K, D) for K heads and representation dim D; `logits` is (B, B, K) with
    logits[i, j, k] = phi_k(s_i, a_i) . psi_k(g_j), so the diagonal holds the positive pairs.
    """

    def __init__(self, encoder: nn.Module, action_dim: int, repr_dim: int, width: int, depth: int,
                 layernorm: bool, final_init: float | None, num_heads: int):
        super().__init__()
        self.encoder = encoder  # shared by observation and goal, and by both twins
        self.phi = nn.ModuleList(
            mlp(encoder.out_dim + action_dim, width, depth, repr_dim, layernorm, final_init) for _ in range(num_heads)
        )
        self.psi = nn.ModuleList(
            mlp(encoder.out_dim, width, depth, repr_dim, layernorm, final_init) for _ in range(num_heads)
        )

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        return self.encoder(images)

    def phi_from_features(self, obs_features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs_features, actions], dim=-1)
        return torch.stack([head(x) for head in self.phi], dim=1)  # (B, K, D)

    def psi_from_features(self, goal_features: torch.Tensor) -> torch.Tensor:
        return torch.stack([head(goal_features) for head in self.psi], dim=1)  # (B, K, D)

    @staticmethod
    def pairwise_logits(phi: torch.Tensor, psi: torch.Tensor) -> torch.Tensor:
        return torch.einsum("ikd,jkd->ijk", phi, psi)  # (B, B, K), diagonal = positives

    @staticmethod
    def paired_logits(phi: torch.Tensor, psi: torch.Tensor) -> torch.Tensor:
        return (phi * psi).sum(-1)  # (B, K): f(s_i, a_i, g_i)

    def forward(self, obs: torch.Tensor, actions: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
        """Paired critic values f(s_i, a_i, g_i) for every head, (B, K)."""
        phi = self.phi_from_features(self.encode(obs), actions)
        return self.paired_logits(phi, self.psi_from_features(self.encode(goals)))


class GaussianActor(nn.Module):
    """pi(a | s, g) = N(mu(s, g), std^2 I) with a fixed std; its own CNN over s and g stacked on channels."""

    def __init__(self, encoder: nn.Module, action_dim: int, width: int, depth: int, layernorm: bool,
                 final_init: float | None, std: float):
        super().__init__()
        self.encoder = encoder
        self.mean_head = mlp(encoder.out_dim, width, depth, action_dim, layernorm, final_init)
        self.std = std

    def forward(self, obs: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
        """The policy mean, (B, A): no output activation, the environment clips to its bounds."""
        return self.mean_head(self.encoder(torch.cat([obs, goals], dim=1)))

    def log_prob(self, mean: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """log N(actions; mean, std^2 I), summed over action dimensions, (B,)."""
        mean = mean.float()  # under bf16 autocast the head's output is bf16; the likelihood is computed in fp32
        var = self.std**2
        return (-((actions - mean) ** 2) / (2 * var) - math.log(self.std) - 0.5 * math.log(2 * math.pi)).sum(-1)

    def sample(self, mean: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Reparameterised sample mean + std * eps, so gradients flow into the mean."""
        eps = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
        return mean + self.std * eps


def build_networks(algo: Any, image_shape: tuple[int, int, int], action_dim: int) -> tuple[GaussianActor,
                                                                                         ContrastiveCritic]:
    """The actor and critic of the paper's architecture (App. D) from an `AlgoConfig`."""
    h, w, c = image_shape
    if h != w:
        raise ValueError(f"images must be square, got {h}x{w}")

    def cnn(in_channels: int) -> nn.Module:
        if str(getattr(algo.encoder, "value", algo.encoder)) == "resnet18":
            return ResNetEncoder(in_channels)
        return ConvEncoder(in_channels, h, algo.cnn_channels, algo.cnn_kernels, algo.cnn_strides,
                           algo.cnn_paddings, algo.layernorm)

    critic = ContrastiveCritic(cnn(c), action_dim, algo.repr_dim, algo.mlp_width, algo.mlp_depth, algo.layernorm,
                               algo.critic_final_init, num_heads=2 if algo.twin_critics else 1)
    # the actor has its own CNN over observation and goal stacked on channels: no encoder sharing
    actor = GaussianActor(cnn(2 * c), action_dim, algo.mlp_width, algo.mlp_depth, algo.layernorm,
                          algo.actor_final_init, algo.policy_std)
    return actor, critic
