"""Weighted goal-conditioned supervised learning (Yang et al., 2022): GCBC on relabelled goals, each sample
weighted by the discounted relabelling weight, a clipped exponential advantage and the best-advantage weight, with
the advantage from a goal-conditioned value V(s, g) learned by TD against a Polyak target."""

from __future__ import annotations

import copy

import torch

from crl.baselines.losses import baw_percentile, one_step_target, reached_goal_reward, td_value_loss, wgcsl_weights
from crl.baselines.weighted import ValueWeightedBC
from crl.networks import build_goal_value


class WGCSL(ValueWeightedBC):
    def create_networks(self, obs_shape: tuple[int, ...], action_dim: int, state_stats: dict | None) -> None:
        super().create_networks(obs_shape, action_dim, state_stats)
        self.values["v"] = build_goal_value(self.algo, obs_shape, 0, 1, state_stats)
        self.targets["v"] = copy.deepcopy(self.values["v"]).requires_grad_(False)

    def value_objective(self, batch: dict[str, torch.Tensor]
                        ) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
        algo, goal = self.algo, batch["goal"]
        v = self.values["v"](batch["observation"], goal)[:, 0]
        with torch.no_grad():
            next_v = self.targets["v"](batch["next_observation"], goal)[:, 0]
        reward = reached_goal_reward(batch["goal_offset"])
        loss, metrics = td_value_loss(v, next_v, reward, algo.discount)
        advantage = one_step_target(reward, next_v, algo.discount) - v.detach()  # A = r + gamma V(s') - V(s)
        percentile = baw_percentile(self.global_step, algo.wgcsl_baw_delta, algo.wgcsl_baw_max)
        threshold = torch.quantile(advantage, percentile / 100.0)
        weights = wgcsl_weights(advantage, batch["goal_offset"], algo.discount, algo.wgcsl_adv_clip, threshold,
                                algo.wgcsl_baw_floor)
        return loss, weights, metrics | {"critic/advantage": advantage.mean(), "critic/baw_threshold": threshold}
