"""Networks of stable contrastive RL (paper Sec. 3.2, App. C; architecture in App. D, Fig. 9).

Plain `nn.Module`s: the LightningModule in `crl.module` wires them together. Images enter as float tensors in
[0, 1], shape (B, C, H, W); scaling from uint8 happens on the device (`to_float_image`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn


def to_float_image(images: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """uint8 (B, H, W, C) -> float (B, C, H, W) in [0, 1]. Done on the device so batches travel as uint8.

    In bf16 each of the 256 values is the fp32 value rounded to bf16 (the bf16 division runs in fp32 and rounds
    once; tests/test_module.py checks all 256), which is what autocast would cast the fp32 image to."""
    return images.permute(0, 3, 1, 2).to(dtype).div_(255.0)


def uniform_init_(layer: nn.Linear, limit: float | None, bias: bool = False) -> nn.Linear:
    """D4 cold initialisation: weights ~ Unif[-limit, limit]; the bias 0, or with `bias` from the same range (the
    authors' actor). `None` keeps PyTorch's default."""
    if limit is not None:
        nn.init.uniform_(layer.weight, -limit, limit)
        if bias:
            nn.init.uniform_(layer.bias, -limit, limit)
        else:
            nn.init.zeros_(layer.bias)
    return layer


def hidden_init_(layer: nn.Linear, scheme: str | float | None) -> nn.Linear:
    """Initialise a hidden layer: "xavier_relu" (xavier-uniform with ReLU gain, bias 0: the authors' critic),
    a number r (weights and biases ~ Unif[-r, r]: the authors' actor), or "torch"/None (PyTorch's default)."""
    if scheme == "xavier_relu":
        nn.init.xavier_uniform_(layer.weight, gain=nn.init.calculate_gain("relu"))
        nn.init.zeros_(layer.bias)
    elif isinstance(scheme, (int, float)) and not isinstance(scheme, bool):
        uniform_init_(layer, float(scheme), bias=True)
    elif scheme not in (None, "torch"):
        raise ValueError(f"hidden layer init: expected 'xavier_relu', 'torch' or a number, got {scheme!r}")
    return layer


class RlkitLayerNorm(nn.Module):
    """The LayerNorm of the authors' critic MLPs (rlkit): (x - mean) / (std + eps) + bias, with the unbiased std,
    a learned bias and no learned gain. torch's nn.LayerNorm divides by sqrt(var + eps) and learns a gain.

    Computed with torch's fused layer_norm: (x - mean) / sqrt(var_biased + eps^2) * sqrt((n - 1) / n) equals the
    formula above up to a relative 1e-6 / std (exactly where std = 0), in one kernel instead of five."""

    def __init__(self, features: int, eps: float = 1e-6):
        super().__init__()
        self.eps = eps
        self.bias = nn.Parameter(torch.zeros(features))
        self.unbias = math.sqrt((features - 1) / features) if features > 1 else 1.0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        normalised = nn.functional.layer_norm(x, (x.shape[-1],), eps=self.eps**2)
        return normalised * self.unbias + self.bias


class ConvEncoder(nn.Module):
    """D1: the shallow 3-layer CNN; D3: LayerNorm over (C, H, W) after each conv, before the ReLU."""

    convolves_first = True  # images meet a convolution first, which autocast feeds bf16 (`perf.bf16_images`)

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


IMAGENET_MEAN, IMAGENET_STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)  # torchvision's ImageNet transforms


class ResNetEncoder(nn.Module):
    """torchvision's ResNet-18 trunk (random init: nothing is downloaded), global-average-pooled to 512 features;
    the first conv takes `in_channels` (6 for the actor's stacked observation and goal). The paper's ablation
    (App. F) finds it overfits where the shallow CNN does not; the real-robot JAX version uses a ResNet.
    `imagenet_inputs`: standardise each RGB channel as ImageNet's weights were trained to see it
    (`load_resnet18_weights` puts those weights in)."""

    def __init__(self, in_channels: int, imagenet_inputs: bool = False):
        super().__init__()
        from torchvision.models import resnet18

        net = resnet18(weights=None)
        net.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
        net.fc = nn.Identity()
        self.net = net
        self.out_dim = 512
        self.standardise = imagenet_inputs
        # standardising fp32 images and then rounding to bf16 differs from standardising bf16 ones
        self.convolves_first = not imagenet_inputs
        if imagenet_inputs:
            stack = in_channels // 3
            self.register_buffer("mean", torch.tensor(IMAGENET_MEAN * stack).view(1, -1, 1, 1))
            self.register_buffer("std", torch.tensor(IMAGENET_STD * stack).view(1, -1, 1, 1))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.net((images - self.mean) / self.std if self.standardise else images)


def read_resnet18_weights(path: str | Path) -> dict[str, torch.Tensor]:
    """torchvision's ImageNet ResNet-18 state_dict from a local file (`ResNet18_Weights.IMAGENET1K_V1`, as
    torchvision saves it), less the classifier; one ValueError naming the file and what is wrong with it."""
    from torchvision.models import resnet18

    path = Path(path).expanduser()
    if not path.is_file():
        raise ValueError(f"algo.encoder_weights: {path} is not a file (expected torchvision's ResNet-18 ImageNet "
                         "weights, e.g. resnet18-f37072fd.pth)")
    try:
        given = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is one error naming it
        raise ValueError(f"algo.encoder_weights: {path} is not a readable torch file ({exc})") from None
    given = given.get("state_dict", given) if isinstance(given, dict) else given
    if not isinstance(given, dict):
        raise ValueError(f"algo.encoder_weights: {path} holds a {type(given).__name__}, not a state_dict")
    expected = {k: v for k, v in resnet18(weights=None).state_dict().items() if not k.startswith("fc.")}
    given = {k: v for k, v in given.items() if not k.startswith("fc.")}
    # files saved before BatchNorm counted its batches have no num_batches_tracked: it starts at 0 either way
    missing = [k for k in expected if k not in given and not k.endswith("num_batches_tracked")]
    unexpected = [k for k in given if k not in expected]
    wrong = [k for k in expected if k in given and tuple(given[k].shape) != tuple(expected[k].shape)]
    if missing or unexpected or wrong:
        problems = [f"{what}: {', '.join(keys[:3])}{' ...' if len(keys) > 3 else ''}"
                    for what, keys in (("missing", missing), ("unexpected", unexpected), ("other shape", wrong))
                    if keys]
        raise ValueError(f"algo.encoder_weights: {path} is not a ResNet-18 state_dict ({'; '.join(problems)})")
    return {k: given.get(k, v) for k, v in expected.items()}


def load_resnet18_weights(module: nn.Module, weights: dict[str, torch.Tensor]) -> int:
    """Put ImageNet weights into every ResNet-18 encoder of `module`, target copies included (so targets still
    equal their online networks); returns how many. An encoder of k stacked images (the actor sees observation
    and goal) gets the RGB filters of the first conv tiled k times and divided by k, so that k copies of one image
    give ImageNet's features of it."""
    encoders = [m for m in module.modules() if isinstance(m, ResNetEncoder)]
    for encoder in encoders:
        stack = encoder.net.conv1.in_channels // 3
        own = dict(weights, **{"conv1.weight": weights["conv1.weight"].repeat(1, stack, 1, 1) / stack})
        with torch.no_grad():
            for name, tensor in encoder.net.state_dict(keep_vars=True).items():
                tensor.copy_(own[name])
    return len(encoders)


class Fp32Linear(nn.Linear):
    """A linear layer that runs in fp32 even under bf16 autocast. The critic's final phi/psi layers are cold-
    initialised (D4: weights ~1e-12), so their outputs and the logits built from them are ~1e-12 and ~1e-24 at first,
    and the differences between samples that the critic must learn from sit in their low bits; bf16 keeps 8 of them
    (measured: gradient cosine 0.6-0.8 with fp32 at initialisation without this, docs/performance.md). They are
    (width x 16): fp32 costs nothing measurable."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with torch.autocast(x.device.type, enabled=False):
            return super().forward(x.float())


def mlp(in_dim: int, width: int, depth: int, out_dim: int, layernorm: bool | str, final_init: float | None,
        hidden_init: str | float | None = None, final_bias: bool = False, fp32_head: bool = False) -> nn.Sequential:
    """D1/D3: `depth` hidden layers of `width` units, Linear -> [LayerNorm] -> ReLU, then a linear head.

    `layernorm`: False (none), True or "torch" (nn.LayerNorm after every hidden layer: the authors' actor), or
    "rlkit" (`RlkitLayerNorm` after every hidden layer but the last: the authors' critic MLPs).
    """
    if layernorm not in (False, True, "torch", "rlkit"):
        raise ValueError(f"layernorm: expected false, true, 'torch' or 'rlkit', got {layernorm!r}")
    layers: list[nn.Module] = []
    d = in_dim
    for i in range(depth):
        layers.append(hidden_init_(nn.Linear(d, width), hidden_init))
        if layernorm in (True, "torch"):
            layers.append(nn.LayerNorm(width))
        elif layernorm == "rlkit" and i < depth - 1:
            layers.append(RlkitLayerNorm(width))
        layers.append(nn.ReLU())
        d = width
    layers.append(uniform_init_((Fp32Linear if fp32_head else nn.Linear)(d, out_dim), final_init, bias=final_bias))
    return nn.Sequential(*layers)


class StateEncoder(nn.Module):
    """The image encoder's place for low-dimensional states: standardise by the training data's statistics, then a
    small MLP (Linear -> [LayerNorm] -> ReLU per layer). `stack` states concatenated on the feature axis share the
    statistics (the actor's observation and goal)."""

    def __init__(self, state_dim: int, widths: Sequence[int], layernorm: bool, stack: int = 1,
                 mean: Sequence[float] | None = None, std: Sequence[float] | None = None):
        super().__init__()
        mean = torch.zeros(state_dim) if mean is None else torch.as_tensor(mean, dtype=torch.float32)
        std = torch.ones(state_dim) if std is None else torch.as_tensor(std, dtype=torch.float32)
        self.register_buffer("mean", mean.repeat(stack))
        self.register_buffer("std", std.repeat(stack))
        layers: list[nn.Module] = []
        d = state_dim * stack
        for w in widths:
            layers.append(hidden_init_(nn.Linear(d, w), "xavier_relu"))
            if layernorm:
                layers.append(nn.LayerNorm(w))
            layers.append(nn.ReLU())
            d = w
        self.net = nn.Sequential(*layers)
        self.out_dim = d

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        return self.net((states.float() - self.mean) / self.std)


class ContrastiveCritic(nn.Module):
    """f(s, a, g) = phi(s, a) . psi(g), with `num_heads` independent (phi, psi) twins on one shared CNN.

    Shapes: phi and psi are (B, K, D) for K heads and representation dim D; `logits` is (B, B, K) with
    logits[i, j, k] = phi_k(s_i, a_i) . psi_k(g_j), so the diagonal holds the positive pairs.
    """

    def __init__(self, encoder: nn.Module, action_dim: int, repr_dim: int, width: int, depth: int,
                 layernorm: bool | str, final_init: float | None, num_heads: int, hidden_init: str | None = None):
        super().__init__()
        self.encoder = encoder  # shared by observation and goal, and by both twins
        head = lambda in_dim: mlp(in_dim, width, depth, repr_dim, layernorm, final_init, hidden_init,  # noqa: E731
                                  fp32_head=True)
        self.phi = nn.ModuleList(head(encoder.out_dim + action_dim) for _ in range(num_heads))
        self.psi = nn.ModuleList(head(encoder.out_dim) for _ in range(num_heads))

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        return self.encoder(images)

    def phi_from_features(self, obs_features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs_features, actions], dim=-1)
        return torch.stack([head(x) for head in self.phi], dim=1)  # (B, K, D)

    def psi_from_features(self, goal_features: torch.Tensor) -> torch.Tensor:
        return torch.stack([head(goal_features) for head in self.psi], dim=1)  # (B, K, D)

    @staticmethod
    def pairwise_logits(phi: torch.Tensor, psi: torch.Tensor) -> torch.Tensor:
        with torch.autocast(phi.device.type, enabled=False):  # fp32, like the heads that produce phi and psi
            return torch.einsum("ikd,jkd->ijk", phi.float(), psi.float())  # (B, B, K), diagonal = positives

    @staticmethod
    def paired_logits(phi: torch.Tensor, psi: torch.Tensor) -> torch.Tensor:
        return (phi.float() * psi.float()).sum(-1)  # (B, K): f(s_i, a_i, g_i)

    def forward(self, obs: torch.Tensor, actions: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
        """Paired critic values f(s_i, a_i, g_i) for every head, (B, K)."""
        phi = self.phi_from_features(self.encode(obs), actions)
        return self.paired_logits(phi, self.psi_from_features(self.encode(goals)))


class GaussianActor(nn.Module):
    """pi(a | s, g) = N(mu(s, g), std^2 I) with a fixed std; its own CNN over s and g stacked on channels.

    With `components` = K > 1 the policy is a mixture sum_k w_k(s, g) N(mu_k(s, g), std^2 I) of K Gaussians of
    the same fixed std with learned weights: a multimodal head that can keep the data's distinct behaviours apart
    where one Gaussian's maximum-likelihood fit sits between them. K = 1 is the paper's policy.

    `forward` returns the policy's parameters, `log_prob`, `sample` and `act` read them: for K = 1 they are the
    mean action (B, A); for K > 1 the K means and then K weight logits, (B, K * A + K).
    """

    def __init__(self, encoder: nn.Module, action_dim: int, width: int, depth: int, layernorm: bool,
                 final_init: float | None, std: float, hidden_init: str | float | None = None, components: int = 1):
        super().__init__()
        if components < 1:
            raise ValueError(f"components: expected a positive number of Gaussians, got {components}")
        self.encoder = encoder
        self.action_dim, self.components = action_dim, components
        out_dim = action_dim if components == 1 else components * (action_dim + 1)
        self.mean_head = mlp(encoder.out_dim, width, depth, out_dim, layernorm, final_init, hidden_init,
                             final_bias=True)
        self.std = std

    @property
    def noise_dim(self) -> int:
        """Standard-normal inputs `act` takes per row: A for the action, and one more that picks a mixture's
        component."""
        return self.action_dim + (self.components > 1)

    def forward(self, obs: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
        """The policy's parameters (the mean action for K = 1): no output activation, the environment clips to its
        bounds. Observation and goal are stacked on channels (images) or features (states)."""
        return self.mean_head(self.encoder(torch.cat([obs, goals], dim=1)))

    def components_of(self, params: torch.Tensor, temperature: float | torch.Tensor = 1.0
                      ) -> tuple[torch.Tensor, torch.Tensor]:
        """The mixture's means (B, K, A) and log-weights (B, K), in fp32. A `temperature` T other than 1 softens the
        weights to w^(1/T), renormalised (the logits divided by T: T > 1 flatter, T = inf uniform, T < 1 sharper),
        the means unchanged; training's likelihood uses the learnt weights, T = 1."""
        params = params.float()  # under bf16 autocast the head's output is bf16; the likelihood is computed in fp32
        k, a = self.components, self.action_dim
        if k == 1:
            return params[:, None, :], params.new_zeros(params.shape[0], 1)
        return params[:, : k * a].reshape(-1, k, a), torch.log_softmax(self.weight_logits(params) / temperature, dim=-1)

    def weight_logits(self, params: torch.Tensor) -> torch.Tensor:
        """A mixture's K weight logits (B, K), after its K means in the head's output."""
        return params[:, self.components * self.action_dim:].float()

    def log_prob(self, params: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """log pi(actions | s, g), summed over action dimensions, (B,): log N(actions; mean, std^2 I) for K = 1,
        log sum_k w_k N(actions; mu_k, std^2 I) for K > 1."""
        joint = self.component_log_joint(params, actions)
        return joint[:, 0] if self.components == 1 else torch.logsumexp(joint, dim=-1)

    def component_log_joint(self, params: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """(B, K): log w_k + log N(actions; mu_k, std^2 I) per component, the terms `log_prob` sums; their argmax
        is the component most responsible for each action."""
        means, log_weights = self.components_of(params)
        var = self.std**2
        per_component = (-((actions[:, None, :] - means) ** 2) / (2 * var) - math.log(self.std)
                         - 0.5 * math.log(2 * math.pi)).sum(-1)
        return log_weights + per_component

    def act(self, params: torch.Tensor, noise: torch.Tensor,
            temperature: float | torch.Tensor = 1.0) -> torch.Tensor:
        """The action for standard-normal `noise` (B, noise_dim), reparameterised so gradients flow into the mean:
        mean + std * noise[:, :A]. A mixture first picks component k by inverse CDF over its weights sorted in
        decreasing order, at u = erf(|z| / sqrt 2) for the last column z (uniform on [0, 1) when z ~ N(0, 1)), so
        zero noise gives the mean of the most probable component: the "mean action" of evaluation and export.
        `temperature` softens the weights the component is drawn from (`components_of`); it leaves the most probable
        component, and so the mean action, as it is."""
        if self.components == 1:
            return params + self.std * noise
        means, log_weights = self.components_of(params, temperature)
        # ranked by the learnt logits, whose order a temperature keeps (T = inf, whose weights all tie, included)
        order = torch.argsort(self.weight_logits(params), dim=-1, descending=True)
        below = torch.cumsum(torch.gather(log_weights.exp(), -1, order), dim=-1)[:, :-1]
        u = torch.erf(noise[:, -1:].float().abs() / math.sqrt(2.0))
        rank = (below <= u).sum(-1, keepdim=True)  # the first component whose cumulative weight exceeds u
        chosen = torch.gather(order, -1, rank)
        mean = torch.gather(means, 1, chosen[:, :, None].expand(-1, 1, self.action_dim))[:, 0]
        return mean + self.std * noise[:, : self.action_dim]

    def mode(self, params: torch.Tensor) -> torch.Tensor:
        """The deterministic action: the mean, or the most probable component's mean."""
        return self.act(params, params.new_zeros(params.shape[0], self.noise_dim))

    def sample(self, params: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """A reparameterised sample: mean + std * eps (into a mixture's sampled component; its weights get no
        gradient through the sample, only through `log_prob`)."""
        eps = torch.randn((params.shape[0], self.noise_dim), generator=generator, device=params.device,
                          dtype=params.dtype)
        return self.act(params, eps)


def build_encoder(algo: Any, obs_shape: tuple[int, ...], stack: int, state_stats: dict | None = None) -> nn.Module:
    """The encoder of `stack` observations stacked on channels (images: the D1 CNN or a ResNet-18) or on features
    (states: a `StateEncoder` standardised by `state_stats`, {"mean", "std"} of the training data)."""
    if len(obs_shape) == 1:
        stats = state_stats or {}
        return StateEncoder(obs_shape[0], algo.state_encoder, algo.layernorm, stack, stats.get("mean"),
                            stats.get("std"))
    h, w, c = obs_shape
    if h != w:
        raise ValueError(f"images must be square, got {h}x{w}")
    if _value(algo.encoder) == "resnet18":
        return ResNetEncoder(stack * c, imagenet_inputs=algo.encoder_weights is not None)
    return ConvEncoder(stack * c, h, algo.cnn_channels, algo.cnn_kernels, algo.cnn_strides, algo.cnn_paddings,
                       algo.layernorm)


def _actor_on(encoder: nn.Module, algo: Any, action_dim: int) -> GaussianActor:
    width = algo.mlp_width if algo.actor_mlp_width is None else algo.actor_mlp_width
    depth = algo.mlp_depth if algo.actor_mlp_depth is None else algo.actor_mlp_depth
    return GaussianActor(encoder, action_dim, width, depth, algo.layernorm, algo.actor_final_init, algo.policy_std,
                         hidden_init=algo.actor_hidden_init, components=algo.actor_components)


def build_actor(algo: Any, obs_shape: tuple[int, ...], action_dim: int,
                state_stats: dict | None = None) -> GaussianActor:
    """The Gaussian policy alone (App. D): its own encoder over observation and goal stacked, the actor MLP."""
    return _actor_on(build_encoder(algo, obs_shape, 2, state_stats), algo, action_dim)


def build_networks(algo: Any, obs_shape: tuple[int, ...], action_dim: int,
                   state_stats: dict | None = None) -> tuple[GaussianActor, ContrastiveCritic]:
    """The actor and critic of the paper's architecture (App. D) from an `AlgoConfig`.

    `obs_shape` (H, W, C) means image observations; (S,) means states, encoded by `StateEncoder`s standardised
    by `state_stats` ({"mean", "std"} of the training data) in place of the CNN."""
    critic_layernorm = _value(algo.critic_layernorm) if algo.layernorm else False
    # the actor has its own encoder over observation and goal stacked: no encoder sharing
    critic_encoder, actor_encoder = (build_encoder(algo, obs_shape, stack, state_stats) for stack in (1, 2))
    critic = ContrastiveCritic(critic_encoder, action_dim, algo.repr_dim, algo.mlp_width, algo.mlp_depth,
                               critic_layernorm, algo.critic_final_init, num_heads=2 if algo.twin_critics else 1,
                               hidden_init=_value(algo.critic_hidden_init))
    return _actor_on(actor_encoder, algo, action_dim), critic


class GoalValue(nn.Module):
    """A goal-conditioned value with K heads, V_k(s, g) or Q_k(s, a, g) (`action_dim` > 0), for the baselines: its
    own encoder over observation and goal stacked (as the actor's), then an MLP of the critic's width and depth."""

    def __init__(self, encoder: nn.Module, action_dim: int, width: int, depth: int, layernorm: bool | str,
                 num_heads: int = 1, hidden_init: str | None = None):
        super().__init__()
        self.encoder, self.action_dim = encoder, action_dim
        self.heads = nn.ModuleList(mlp(encoder.out_dim + action_dim, width, depth, 1, layernorm, None, hidden_init,
                                       final_bias=True, fp32_head=True) for _ in range(num_heads))

    def forward(self, obs: torch.Tensor, goals: torch.Tensor, actions: torch.Tensor | None = None) -> torch.Tensor:
        """(B, K) values of each head."""
        x = self.encoder(torch.cat([obs, goals], dim=1))
        if self.action_dim:
            x = torch.cat([x, actions.to(x.dtype)], dim=-1)
        return torch.cat([head(x) for head in self.heads], dim=-1).float()


def build_goal_value(algo: Any, obs_shape: tuple[int, ...], action_dim: int = 0, num_heads: int = 1,
                     state_stats: dict | None = None) -> GoalValue:
    """V(s, g) (`action_dim` 0) or Q(s, a, g) for the baselines, sized like the critic (D1, D3)."""
    layernorm = _value(algo.critic_layernorm) if algo.layernorm else False
    return GoalValue(build_encoder(algo, obs_shape, 2, state_stats), action_dim, algo.mlp_width, algo.mlp_depth,
                     layernorm, num_heads, hidden_init=_value(algo.critic_hidden_init))


def _value(x: Any) -> Any:
    """An enum's value (configs hold enums), anything else as it is."""
    return getattr(x, "value", x)
