"""Goal-conditioned f-advantage regression (Ma et al., 2022) with the chi^2 divergence: a discriminator reward
r(s; g), a value V(s, g) from the f-divergence dual, and GCBC weighted by the optimal state-action ratio."""

from __future__ import annotations

import copy

import torch

from crl.baselines.losses import chi2_value_loss, discriminator_loss, discriminator_reward, dual_residual, gofar_weights
from crl.baselines.weighted import ValueWeightedBC
from crl.networks import build_goal_value


class GoFAR(ValueWeightedBC):
    """The discriminator D(s, g) separates (g, g) (the goal reached) from (s, g) (the data's state); its logit is the
    reward, so GoFAR needs no reward from the environment. The dual needs each episode's first observation s_0."""

    batch_fields = ("initial_observation",)
    positive_goals = False  # its reward comes from the discriminator

    def create_networks(self, obs_shape: tuple[int, ...], action_dim: int, state_stats: dict | None) -> None:
        super().create_networks(obs_shape, action_dim, state_stats)
        self.values["v"] = build_goal_value(self.algo, obs_shape, 0, 1, state_stats)
        self.values["discriminator"] = build_goal_value(self.algo, obs_shape, 0, 1, state_stats)
        self.targets["v"] = copy.deepcopy(self.values["v"]).requires_grad_(False)

    def value_objective(self, batch: dict[str, torch.Tensor]
                        ) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
        obs, goal, v_net, disc = batch["observation"], batch["goal"], self.values["v"], self.values["discriminator"]
        logits_data = disc(obs, goal)[:, 0]
        d_loss, d_metrics = discriminator_loss(disc(goal, goal)[:, 0], logits_data)
        with torch.no_grad():
            next_v = self.targets["v"](batch["next_observation"], goal)[:, 0]
        v = v_net(obs, goal)[:, 0]
        residual = dual_residual(v, next_v, discriminator_reward(logits_data), self.algo.discount)
        v_loss, metrics = chi2_value_loss(v_net(batch["initial_observation"], goal)[:, 0], residual,
                                          self.algo.discount)
        return d_loss + v_loss, gofar_weights(residual), metrics | d_metrics | {"critic/v": v.detach().mean()}
