"""Stable contrastive RL as a LightningModule: manual optimisation of an actor and a contrastive critic.

One training step = one actor update (Eq. 5), one critic update (Eq. 4, or Eq. 2 with `critic_objective=mc`),
then the Polyak update of the target critic, in that order (the authors' order).
"""

from __future__ import annotations

import copy
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import lightning as L
import numpy as np
import torch
from torch import nn

from crl.augment import maybe_random_crop
from crl.config import CriticObjective, from_container
from crl.losses import actor_loss, contrastive_metrics, mc_critic_loss, td_critic_loss, td_importance_weight
from crl.networks import build_networks, to_float_image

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


class StableCRL(L.LightningModule):
    def __init__(self, config: dict, image_shape: tuple[int, int, int], action_dim: int,
                 action_low: list[float], action_high: list[float], action_stats: dict | None = None,
                 kind: str = "stable_crl"):
        super().__init__()
        self.save_hyperparameters()  # plain containers only: checkpoints load with weights_only=True
        self.automatic_optimization = False
        self.cfg = from_container(config)
        self.algo = self.cfg.algo
        self.actor, self.critic = build_networks(self.algo, tuple(image_shape), action_dim)
        # actions are learned in standardised units when the data module computed statistics
        stats = action_stats or {"mean": [0.0] * action_dim, "std": [1.0] * action_dim}
        self.register_buffer("action_mean", torch.tensor(stats["mean"], dtype=torch.float32))
        self.register_buffer("action_std", torch.tensor(stats["std"], dtype=torch.float32))
        self.td = CriticObjective(self.algo.critic_objective) is CriticObjective.td
        if self.td:
            self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)

    @classmethod
    def for_data(cls, cfg, datamodule) -> StableCRL:
        """A module sized for `datamodule`'s images and actions, with its action space and statistics."""
        from crl.config import to_container

        space = datamodule.dataset.meta["action_space"]
        return cls(config=to_container(cfg), image_shape=datamodule.image_shape, action_dim=datamodule.action_dim,
                   action_low=space["low"], action_high=space["high"], action_stats=datamodule.action_stats)

    # ----------------------------------------------------------------------------------------------- randomness
    def _generator(self, stream: int, index: int) -> torch.Generator:
        """Augmentation and action noise of a step depend only on (seed, stream, rank, step): resumes are exact,
        and each process of a multi-GPU run draws its own."""
        entropy = [self.cfg.seed, stream, self.global_rank, index]
        seed = int(np.random.SeedSequence(entropy).generate_state(1, np.uint64)[0]) >> 1  # torch wants < 2**63
        return torch.Generator(device=self.device).manual_seed(seed)

    # ---------------------------------------------------------------------------------------------- objectives
    def critic_objective(self, obs: torch.Tensor, action: torch.Tensor, next_obs: torch.Tensor, goal: torch.Tensor,
                         generator: torch.Generator) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Critic loss and contrastive diagnostics for float images (B, C, H, W)."""
        critic = self.critic
        phi = critic.phi_from_features(critic.encode(obs), action)  # (B, K, D)
        if not self.td:
            logits = critic.pairwise_logits(phi, critic.psi_from_features(critic.encode(goal)))  # (B, B, K)
            loss, metrics = mc_critic_loss(logits)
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
                        generator: torch.Generator) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Eq. 5; the BC term sees random-crop-augmented inputs (D5), the critic term the original ones."""
        algo = self.algo
        bc_obs, bc_goal = maybe_random_crop(obs, goal, algo.augment_prob, algo.augment_pad, generator)
        bc_mean = self.actor(bc_obs, bc_goal)
        mean = bc_mean if bc_obs is obs else self.actor(obs, goal)
        policy_action = self.actor.sample(mean, generator)
        with frozen(self.critic):  # the actor's gradient must not update the critic
            q_policy = self.critic(obs, policy_action, goal)  # (B, K)
        loss, metrics = actor_loss(self.actor.log_prob(bc_mean, action), q_policy, algo.bc_coef)
        return loss, metrics | {"actor/loss": loss.detach()}

    # --------------------------------------------------------------------------------------------------- steps
    @staticmethod
    def _images(batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        return tuple(to_float_image(batch[k]) for k in ("observation", "next_observation", "goal"))

    def _actions(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return (batch["action"].float() - self.action_mean) / self.action_std

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        obs, next_obs, goal = self._images(batch)
        action = self._actions(batch)
        generator = self._generator(_TRAIN_STREAM, self.global_step)
        actor_opt, critic_opt = self.optimizers()
        _leave_step_uncounted(actor_opt)

        loss_actor, actor_metrics = self.actor_objective(obs, action, goal, generator)
        actor_opt.zero_grad(set_to_none=True)
        self.manual_backward(loss_actor)
        actor_opt.step()

        loss_critic, critic_metrics = self.critic_objective(obs, action, next_obs, goal, generator)
        critic_opt.zero_grad(set_to_none=True)
        self.manual_backward(loss_critic)
        critic_opt.step()

        if self.td:
            self.update_target()
        metrics = actor_metrics | critic_metrics | {"critic/loss": loss_critic.detach()}
        self.log_dict({f"train/{k}": v for k, v in metrics.items()}, on_step=True, on_epoch=False)
        self.log_dict({"loss/critic": loss_critic.detach(), "loss/actor": loss_actor.detach()}, prog_bar=True,
                      on_step=True, on_epoch=False, logger=False)

    @torch.no_grad()
    def update_target(self) -> None:
        """Polyak averaging: theta_target <- (1 - tau) theta_target + tau theta."""
        target = [p for p in self.target_critic.parameters()]
        online = [p.detach() for p in self.critic.parameters()]
        torch._foreach_lerp_(target, online, self.algo.target_tau)

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        """The paper's overfitting signals on held-out episodes: critic loss, binary accuracy, BC loss."""
        obs, next_obs, goal = self._images(batch)
        action = self._actions(batch)
        loss, metrics = self.critic_objective(obs, action, next_obs, goal, self._generator(_VAL_STREAM, batch_idx))
        bc_loss = -self.actor.log_prob(self.actor(obs, goal), action).mean()
        metrics = metrics | {"critic/loss": loss, "actor/bc_loss": bc_loss}
        self.log_dict({f"val/{k}": v for k, v in metrics.items()}, on_step=False, on_epoch=True,
                      batch_size=obs.shape[0])

    def configure_optimizers(self):
        # order matters: training_step unpacks (actor, critic)
        return (torch.optim.Adam(self.actor.parameters(), lr=self.algo.actor_lr),
                torch.optim.Adam(self.critic.parameters(), lr=self.algo.critic_lr))
