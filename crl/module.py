"""Stable contrastive RL as a LightningModule: manual optimisation of an actor and a contrastive critic.

One training step, as the authors' trainer does it: both losses are computed on the same batch before either
network is stepped — the actor's (Eq. 5) and the critic's (Eq. 4, or Eq. 2 with `critic_objective=mc`) — then the
actor is stepped, then the critic, then the target critic is Polyak-averaged (and, with `algo.actor_ema`, the
actor's moving average updated).

Randomness of a step comes from one generator, drawn in a fixed order: the augmentation coin, the crop offsets
(when the coin says crop), the actor's policy-action noise, then the noise of the TD target's next action a'.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import lightning as L
import numpy as np
import torch
from torch import nn
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from crl.augment import maybe_random_crop
from crl.config import ConfigError, CriticObjective, from_container
from crl.losses import actor_loss, contrastive_metrics, mc_critic_loss, td_critic_loss, td_importance_weight
from crl.networks import (
    ConvEncoder,
    ResNetEncoder,
    build_actor,
    build_networks,
    load_resnet18_weights,
    read_resnet18_weights,
    to_float_image,
)

_TRAIN_STREAM, _VAL_STREAM = 0, 1


@contextmanager
def frozen(module: nn.Module) -> Iterator[None]:
    """Gradients flow *through* the module (to its inputs) but not *into* its parameters."""
    flags = [p.requires_grad for p in module.parameters()]
    module.requires_grad_(False)
    try:
        yield
    finally:
        for p, flag in zip(module.parameters(), flags, strict=True):
            p.requires_grad_(flag)


def _leave_step_uncounted(optimizer: Any) -> None:
    """Lightning counts every manual optimizer.step() as a global step (Lightning-AI/pytorch-lightning#17958),
    so one actor + critic iteration would count as two. The actor's step is left uncounted, keeping
    `trainer.global_step` equal to training iterations; tests/test_train_cli.py holds this line."""
    optimizer._on_before_step = optimizer._on_after_step = lambda: None


class GoalConditionedModule(L.LightningModule):
    """What every algorithm here shares: the hyperparameters a checkpoint rebuilds it from, actions in standardised
    units, per-step random generators, and the conversion of a loader's batch into float inputs.

    `obs_shape` is (H, W, C) for image observations and (S,) for states; `state_stats` ({"mean", "std"} of the
    training data's states) standardise state inputs inside the networks. Subclasses build their networks in
    `create_networks` (by default the actor alone) and name the validation metric their best checkpoint is chosen
    by."""

    checkpoint_monitor = "val/critic/loss"
    batch_fields: tuple[str, ...] = ()  # frames beyond (s, a, s', g) the loader must gather

    def __init__(self, config: dict, obs_shape: tuple[int, ...], action_dim: int,
                 action_low: list[float], action_high: list[float], action_stats: dict | None = None,
                 state_stats: dict | None = None, kind: str = "stable_crl"):
        super().__init__()
        # Named explicitly rather than read from the caller's frame, which wrappers (mutation testing) replace; plain
        # containers only: checkpoints load with weights_only=True.
        self.save_hyperparameters(dict(config=config, obs_shape=obs_shape, action_dim=action_dim,
                                       action_low=action_low, action_high=action_high, action_stats=action_stats,
                                       state_stats=state_stats, kind=kind))
        self.automatic_optimization = False
        self.cfg = from_container(config)
        self.algo, self.perf = self.cfg.algo, self.cfg.perf
        self.images = len(obs_shape) == 3
        # actions are learned in standardised units when the data module computed statistics
        stats = action_stats or {"mean": [0.0] * action_dim, "std": [1.0] * action_dim}
        self.register_buffer("action_mean", torch.tensor(stats["mean"], dtype=torch.float32))
        self.register_buffer("action_std", torch.tensor(stats["std"], dtype=torch.float32))
        self.actor_average: AveragedModel | None = None
        self.create_networks(tuple(obs_shape), action_dim, state_stats)
        self.keep_actor_average()

    def create_networks(self, obs_shape: tuple[int, ...], action_dim: int, state_stats: dict | None) -> None:
        """Build the algorithm's networks, called once by `__init__`: here the policy `self.actor` alone
        (behaviour cloning's); an algorithm with a critic or value networks overrides it."""
        self.actor = build_actor(self.algo, obs_shape, action_dim, state_stats)

    @classmethod
    def for_data(cls, cfg, datamodule) -> GoalConditionedModule:
        """A module sized for `datamodule`'s images and actions, with its action space and statistics."""
        from crl.config import to_container

        space = datamodule.dataset.meta["action_space"]
        module = cls(config=to_container(cfg), obs_shape=datamodule.obs_shape, action_dim=datamodule.action_dim,
                     action_low=space["low"], action_high=space["high"], action_stats=datamodule.action_stats,
                     state_stats=datamodule.state_stats)
        if cfg.algo.encoder_weights:  # a fresh module only: a checkpoint carries the weights, not the file
            try:
                weights = read_resnet18_weights(cfg.algo.encoder_weights)
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
            load_resnet18_weights(module, weights)
        return module

    # ------------------------------------------------------------------------------------------ the policy
    def keep_actor_average(self) -> None:
        """With `algo.actor_ema` = d > 0, an exponential moving average of the actor's weights,
        theta_avg <- d theta_avg + (1 - d) theta after every actor step (the first step copies theta), kept beside
        the actor that trains. The average is what `policy_actor` returns: evaluation, the checkpoint's policy and
        export act with it. Behaviour cloning's closed-loop success swings between checkpoints a few thousand steps
        apart far more than its evaluation noise (docs/dataset-size.md); the average is the usual remedy (Polyak &
        Juditsky 1992). Set up by `__init__` once the networks are built; it holds no gradient, so no optimiser or DDP
        reducer sees it."""
        if self.algo.actor_ema > 0:
            self.actor_average = AveragedModel(self.actor, multi_avg_fn=get_ema_multi_avg_fn(self.algo.actor_ema),
                                               use_buffers=True).requires_grad_(False)

    @property
    def policy_actor(self) -> nn.Module:
        """The actor that acts: the moving average of the actor's weights with `algo.actor_ema`, else the actor."""
        return self.actor if self.actor_average is None else self.actor_average.module

    def update_actor_average(self) -> None:
        if self.actor_average is not None:
            self.actor_average.update_parameters(self.actor)

    def held_out_bc_loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """-log pi(a | s, g) of the policy that acts, on a prepared validation batch: every method's overfitting
        signal for its actor."""
        actor = self.policy_actor
        return -actor.log_prob(actor(batch["observation"], batch["goal"]), batch["action"]).mean()

    # ----------------------------------------------------------------------------------------------- randomness
    def _generator(self, stream: int, index: int) -> torch.Generator:
        """Augmentation and action noise of a step depend only on (seed, stream, rank, step): resumes are exact,
        and each process of a multi-GPU run draws its own."""
        entropy = [self.cfg.seed, stream, self.global_rank, index]
        seed = int(np.random.SeedSequence(entropy).generate_state(1, np.uint64)[0]) >> 1  # torch wants < 2**63
        return torch.Generator(device=self.device).manual_seed(seed)

    # ------------------------------------------------------------------------------------------------- inputs
    def prepare_batch(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """A loader's batch (uint8 images or float states, raw actions) as the float inputs the losses take;
        `goal_offset` (frames from s to g) passes as it is."""
        image_dtype = self.image_dtype()
        convert = (lambda x: to_float_image(x, image_dtype)) if self.images else (lambda x: x.float())
        frames = ("observation", "next_observation", "goal", *self.batch_fields)
        out = {k: convert(batch[k]) for k in frames} | {"action": self._actions(batch)}
        if "goal_offset" in batch:
            out["goal_offset"] = batch["goal_offset"]
        return out

    def image_dtype(self) -> torch.dtype:
        """bf16 under bf16 autocast with `perf.bf16_images`, else fp32. Where every image encoder's first operation
        is a convolution, which autocast feeds bf16 anyway, and stacking and cropping only copy values, the step
        computes the same numbers moving half the bytes; an encoder that standardises its images first (the ResNet
        with ImageNet weights) keeps them fp32."""
        kind = self.device.type
        if (self.perf.bf16_images and torch.is_autocast_enabled(kind)
                and torch.get_autocast_dtype(kind) == torch.bfloat16 and self._encoders_convolve_first):
            return torch.bfloat16
        return torch.float32

    @functools.cached_property
    def _encoders_convolve_first(self) -> bool:
        # fixed once the networks are built: walked once, not at every step
        return all(m.convolves_first for m in self.modules() if isinstance(m, (ConvEncoder, ResNetEncoder)))

    def _actions(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return (batch["action"].float() - self.action_mean) / self.action_std

    def bc_inputs(self, obs: torch.Tensor, goal: torch.Tensor, generator: torch.Generator
                  ) -> tuple[torch.Tensor, torch.Tensor]:
        """D5: the observation and goal the behaviour-cloning term sees, random-crop-augmented (pixels only)."""
        if self.images:
            return maybe_random_crop(obs, goal, self.algo.augment_prob, self.algo.augment_pad, generator)
        return obs, goal  # cropping is for pixels

    # ---------------------------------------------------------------------------------------------------- step
    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        """One iteration of an actor and the networks that judge it (stable CRL's critic, a baseline's values),
        optimised in that order (`configure_optimizers`): both losses computed on the batch before either is
        stepped (`compute_losses`), one backward pass, the actor then the critic stepped, then `update_target`."""
        actor_opt, critic_opt = self.optimizers()
        _leave_step_uncounted(actor_opt)
        loss_actor, loss_critic, metrics = self.compute_losses(self.prepare_batch(batch),
                                                               self._generator(_TRAIN_STREAM, self.global_step))
        actor_opt.zero_grad(set_to_none=True)
        critic_opt.zero_grad(set_to_none=True)
        # One backward pass for both: the actor's loss reaches no critic parameter (the critic runs frozen in it, or
        # its weights are constants) and the critic's none of the actor's (a' is drawn without gradient), so each
        # network receives exactly its own loss's gradient, as with two backward passes; and DDP sees one backward
        # per step.
        self.manual_backward(loss_actor + loss_critic)
        actor_opt.step()
        critic_opt.step()
        self.update_target()
        self.update_actor_average()
        self.log_dict({f"train/{k}": v for k, v in metrics.items()}, on_step=True, on_epoch=False)
        self.log_dict({"loss/critic": loss_critic.detach(), "loss/actor": loss_actor.detach()}, prog_bar=True,
                      on_step=True, on_epoch=False, logger=False)

    def configure_model(self) -> None:
        """The `perf` settings that change how the networks run (not what they compute): channels_last, compile."""
        from crl.perf import optimise_networks

        optimise_networks(self, self.perf)


@torch.no_grad()
def polyak_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """Polyak averaging: theta_target <- (1 - tau) theta_target + tau theta."""
    torch._foreach_lerp_([p for p in target.parameters()], [p.detach() for p in online.parameters()], tau)


class StableCRL(GoalConditionedModule):
    """Stable contrastive RL: the Gaussian actor and the contrastive critic of the paper (App. D)."""

    def create_networks(self, obs_shape: tuple[int, ...], action_dim: int, state_stats: dict | None) -> None:
        self.actor, self.critic = build_networks(self.algo, obs_shape, action_dim, state_stats)
        self.td = CriticObjective(self.algo.critic_objective) is CriticObjective.td
        if self.td:
            self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)

    @classmethod
    def for_data(cls, cfg, datamodule) -> StableCRL:
        module = super().for_data(cfg, datamodule)
        if cfg.algo.critic_weights:  # a resumed run's checkpoint then replaces it with the critic it trained
            module.start_critic_from(cfg.algo.critic_weights)
        return module

    def configure_model(self) -> None:
        if self.algo.critic_lr == 0:
            # A fixed critic (the actor against another run's critic, `algo.critic_weights`): Adam at rate 0 would
            # leave it as it is anyway; frozen, it gets no gradient, so the step skips its backward pass and the
            # actor's updates stay the same. Frozen before compile and before DDP wraps the module, which must not
            # wait for gradients of these parameters.
            self.critic.requires_grad_(False)
        super().configure_model()

    def start_critic_from(self, path: str) -> float:
        """Copy another stable CRL run's critic and target critic into this module's (`algo.critic_weights`). With
        `algo.critic_lr=0` the actor then trains against that fixed critic on this run's data, which tells whether
        a policy's failure comes from its critic or from the data its actor imitates. The critic keeps its run's
        state standardisation (a buffer of its encoder); actions reach it in this run's standardised units, so the
        two runs' action statistics should agree: returns (and prints) their largest difference, in this run's
        standard deviations."""
        from crl.policy import CheckpointError, load_checkpoint, submodule_state

        key = "algo.critic_weights"
        try:
            state = load_checkpoint(path)["state_dict"]
        except CheckpointError as exc:
            raise ConfigError(f"{key}: {exc}") from None
        critic = submodule_state(state, "critic")
        if not critic:
            raise ConfigError(f"{key}: {path} holds no critic (a baseline's run?); expected a stable CRL run's")
        copies = [(self.critic, critic)]
        if self.td:  # an MC run has no target critic: its critic is the target's start, as in a fresh run
            copies.append((self.target_critic, submodule_state(state, "target_critic") or critic))
        for network, weights in copies:
            try:
                network.load_state_dict(weights)
            except RuntimeError as exc:
                reason = " ".join(str(exc).split())[:300]
                raise ConfigError(f"{key}: {path}'s critic does not fit this run's networks ({reason})") from None
        mean, std = state["action_mean"].float(), state["action_std"].float()
        gap = float(torch.cat([(mean - self.action_mean).abs(), (std - self.action_std).abs()]
                              ).div(self.action_std.repeat(2)).max())
        print(f"{key}: the critic of {path}; its run's action standardisation differs from this run's by up to "
              f"{gap:.1%} of a standard deviation", flush=True)
        return gap

    # ---------------------------------------------------------------------------------------------- objectives
    def critic_objective(self, obs: torch.Tensor, action: torch.Tensor, next_obs: torch.Tensor, goal: torch.Tensor,
                         generator: torch.Generator, obs_features: torch.Tensor | None = None,
                         goal_features: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Critic loss (Eq. 4, or Eq. 2) and contrastive diagnostics. `obs_features`/`goal_features` are the
        critic's encodings of `obs`/`goal` when the caller already computed them (`perf.share_encodings`)."""
        critic = self.critic
        obs_features = critic.encode(obs) if obs_features is None else obs_features
        phi = critic.phi_from_features(obs_features, action)  # (B, K, D)
        if not self.td:
            goal_features = critic.encode(goal) if goal_features is None else goal_features
            logits = critic.pairwise_logits(phi, critic.psi_from_features(goal_features))  # (B, B, K)
            loss, metrics = mc_critic_loss(logits, self.algo.mc_reduction.value)
            return loss, metrics | contrastive_metrics(logits)

        next_features = critic.encode(next_obs)
        logits = critic.pairwise_logits(phi, critic.psi_from_features(next_features))  # (B, B, K), diag: g = s'
        batch = torch.arange(obs.shape[0], device=obs.device)
        logits_pos = logits[batch, batch]  # f(s_i, a_i, s'_i)
        logits_neg = logits[batch, (batch + 1) % obs.shape[0]]  # f(s_i, a_i, s'_{i+1}): another sample's s'
        with torch.no_grad():
            neg_goal = next_obs.roll(-1, dims=0)  # g_neg for row i is s'_{i+1}
            next_action = self.actor.sample(self.actor(next_obs, neg_goal), generator)  # a' ~ pi(. | s', g_neg)
            target = self.target_critic
            target_features = target.encode(next_obs)
            target_logits = target.paired_logits(
                target.phi_from_features(target_features, next_action),
                target.psi_from_features(target_features).roll(-1, dims=0),
            )  # (B, K): f_target(s'_i, a'_i, s'_{i+1})
            weight = td_importance_weight(target_logits, self.algo.max_importance_weight)
        loss, metrics = td_critic_loss(logits_pos, logits_neg, weight, self.algo.discount)
        return loss, metrics | contrastive_metrics(logits)

    def actor_objective(self, obs: torch.Tensor, action: torch.Tensor, goal: torch.Tensor,
                        generator: torch.Generator, obs_features: torch.Tensor | None = None,
                        goal_features: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Eq. 5; the BC term sees random-crop-augmented images (D5), the critic term the original ones.

        The critic term needs the gradient with respect to the sampled action only: the critic's encodings
        (`obs_features`/`goal_features` when shared) enter as constants, and the critic's parameters are frozen."""
        algo, critic = self.algo, self.critic
        bc_obs, bc_goal = self.bc_inputs(obs, goal, generator)
        bc_mean = self.actor(bc_obs, bc_goal)
        mean = bc_mean if bc_obs is obs else self.actor(obs, goal)
        policy_action = self.actor.sample(mean, generator)
        with frozen(critic):  # the actor's gradient must not update the critic
            with torch.no_grad():
                obs_features = critic.encode(obs) if obs_features is None else obs_features.detach()
                goal_features = critic.encode(goal) if goal_features is None else goal_features.detach()
                psi = critic.psi_from_features(goal_features)
            q_policy = critic.paired_logits(critic.phi_from_features(obs_features, policy_action), psi)  # (B, K)
        loss, metrics = actor_loss(self.actor.log_prob(bc_mean, action), q_policy, algo.bc_coef)
        return loss, metrics | {"actor/loss": loss.detach()}

    # --------------------------------------------------------------------------------------------------- steps
    def compute_losses(self, batch: dict[str, torch.Tensor], generator: torch.Generator
                       ) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
        """(actor loss, critic loss, metrics) of one batch of float inputs, before any network is stepped.

        `batch` holds "observation", "next_observation", "goal" ((B, C, H, W) images or (B, S) states) and
        standardised "action" (B, A). With `perf.share_encodings` the critic encodes the observation (and, for the
        MC objective, the goal) once for both losses; the result is the same as encoding them twice.
        """
        obs, next_obs, goal, action = (batch[k] for k in ("observation", "next_observation", "goal", "action"))
        obs_features = goal_features = None
        if self.perf.share_encodings:
            obs_features = self.critic.encode(obs)
            goal_features = None if self.td else self.critic.encode(goal)
        loss_actor, actor_metrics = self.actor_objective(obs, action, goal, generator, obs_features, goal_features)
        loss_critic, critic_metrics = self.critic_objective(obs, action, next_obs, goal, generator, obs_features,
                                                            goal_features)
        return loss_actor, loss_critic, actor_metrics | critic_metrics | {"critic/loss": loss_critic.detach()}

    def update_target(self) -> None:
        if self.td:  # the MC objective has no target critic
            polyak_update(self.target_critic, self.critic, self.algo.target_tau)

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        """The paper's overfitting signals on held-out episodes: critic loss, binary accuracy, BC loss."""
        b = self.prepare_batch(batch)
        loss, metrics = self.critic_objective(b["observation"], b["action"], b["next_observation"], b["goal"],
                                              self._generator(_VAL_STREAM, batch_idx))
        metrics = metrics | {"critic/loss": loss, "actor/bc_loss": self.held_out_bc_loss(b)}
        self.log_dict({f"val/{k}": v for k, v in metrics.items()}, on_step=False, on_epoch=True,
                      batch_size=b["action"].shape[0], sync_dist=True)  # averaged over the devices' shares

    def configure_optimizers(self):
        from crl.perf import adam_kwargs

        kwargs = adam_kwargs(self.perf)
        # order matters: training_step unpacks (actor, critic)
        return (torch.optim.Adam(self.actor.parameters(), lr=self.algo.actor_lr, **kwargs),
                torch.optim.Adam(self.critic.parameters(), lr=self.algo.critic_lr, **kwargs))
