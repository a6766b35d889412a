"""The shared shape of the value-weighted baselines (GC-IQL, WGCSL, GoFAR): goal-conditioned value networks
learned from the goal-reaching reward, and an actor trained by weighted behaviour cloning with weights from them.

One step, as stable CRL's: both losses on the same batch before either is stepped, one backward pass (the weights
are constants, so the actor's loss reaches no value parameter and the value loss no actor parameter), the actor
stepped, then the value networks, then their targets Polyak-averaged. The step's randomness, in order: the coin per
sample that replaces its goal by s' (`algo.positive_goal_prob`), then the random-crop coin and offsets.
"""

from __future__ import annotations

import torch
from torch import nn

from crl.baselines.losses import weighted_bc_loss
from crl.module import _VAL_STREAM, GoalConditionedModule, polyak_update


def replace_goals_by_next(batch: dict[str, torch.Tensor], prob: float, generator: torch.Generator
                          ) -> dict[str, torch.Tensor]:
    """Each sample's goal becomes its next observation with probability `prob` (its goal offset becomes 1): the
    positives of the reward 1[g = s'], which future-goal relabelling alone makes rare (P(k = 0) = 1 - gamma)."""
    obs = batch["observation"]
    swap = torch.rand(obs.shape[0], generator=generator, device=obs.device) < prob
    frames = swap.view(-1, *([1] * (obs.dim() - 1)))
    return batch | {"goal": torch.where(frames, batch["next_observation"], batch["goal"]),
                    "goal_offset": torch.where(swap, torch.ones_like(batch["goal_offset"]), batch["goal_offset"])}


class ValueWeightedBC(GoalConditionedModule):
    """Subclasses fill, in `create_networks` after this class's, `self.values` (an nn.ModuleDict of what the value
    optimiser trains) and `self.targets` (Polyak-averaged copies of some of them, or none), and define
    `value_objective(batch)`: (value loss, actor weights (B,), metrics) of a batch whose goals already include the
    positives."""

    positive_goals = True  # learns from the reward 1[g = s']: replace a share of goals by s' (`replace_goals_by_next`)

    def create_networks(self, obs_shape: tuple[int, ...], action_dim: int, state_stats: dict | None) -> None:
        super().create_networks(obs_shape, action_dim, state_stats)
        self.values: nn.ModuleDict = nn.ModuleDict()
        self.targets: nn.ModuleDict = nn.ModuleDict()

    def compute_losses(self, batch: dict[str, torch.Tensor], generator: torch.Generator
                       ) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
        """(actor loss, value loss, metrics) of one batch of float inputs, before any network is stepped."""
        if self.positive_goals:
            batch = replace_goals_by_next(batch, self.algo.positive_goal_prob, generator)
        loss_value, weights, metrics = self.value_objective(batch)
        obs, goal = self.bc_inputs(batch["observation"], batch["goal"], generator)
        loss_actor, actor_metrics = weighted_bc_loss(self.actor.log_prob(self.actor(obs, goal), batch["action"]),
                                                     weights)
        return loss_actor, loss_value, metrics | actor_metrics | {"critic/loss": loss_value.detach(),
                                                                  "actor/loss": loss_actor.detach()}

    def update_target(self) -> None:
        for name, target in self.targets.items():
            polyak_update(target, self.values[name], self.algo.target_tau)

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        """Held-out value loss (on the same share of reached goals as training) and the actor's unweighted BC loss
        on the relabelled goals."""
        b = self.prepare_batch(batch)
        bc_loss = self.held_out_bc_loss(b)  # on the relabelled goals, before positives replace some
        if self.positive_goals:
            b = replace_goals_by_next(b, self.algo.positive_goal_prob, self._generator(_VAL_STREAM, batch_idx))
        loss, _, metrics = self.value_objective(b)
        metrics = metrics | {"critic/loss": loss, "actor/bc_loss": bc_loss}
        self.log_dict({f"val/{k}": v for k, v in metrics.items()}, on_step=False, on_epoch=True,
                      batch_size=b["action"].shape[0], sync_dist=True)

    def configure_optimizers(self):
        from crl.perf import adam_kwargs

        kwargs = adam_kwargs(self.perf)
        # order matters: training_step unpacks (actor, values)
        return (torch.optim.Adam(self.actor.parameters(), lr=self.algo.actor_lr, **kwargs),
                torch.optim.Adam(self.values.parameters(), lr=self.algo.critic_lr, **kwargs))
