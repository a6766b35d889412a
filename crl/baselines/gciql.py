"""Goal-conditioned IQL (Kostrikov et al., 2022, with goals as in the paper's GC-IQL baseline): an expectile value
V(s, g), twin Q(s, a, g) with a Polyak target, and advantage-weighted regression for the policy."""

from __future__ import annotations

import copy

import torch

from crl.baselines.losses import awr_weights, iql_losses, reached_goal_reward
from crl.baselines.weighted import ValueWeightedBC
from crl.networks import build_goal_value


class GCIQL(ValueWeightedBC):
    def create_networks(self, obs_shape: tuple[int, ...], action_dim: int, state_stats: dict | None) -> None:
        super().create_networks(obs_shape, action_dim, state_stats)
        heads = 2 if self.algo.twin_critics else 1
        self.values["q"] = build_goal_value(self.algo, obs_shape, action_dim, heads, state_stats)
        self.values["v"] = build_goal_value(self.algo, obs_shape, 0, 1, state_stats)
        self.targets["q"] = copy.deepcopy(self.values["q"]).requires_grad_(False)

    def value_objective(self, batch: dict[str, torch.Tensor]
                        ) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
        obs, goal, action = batch["observation"], batch["goal"], batch["action"]
        q, v = self.values["q"](obs, goal, action), self.values["v"](obs, goal)[:, 0]
        with torch.no_grad():
            q_target = self.targets["q"](obs, goal, action)
            next_v = self.values["v"](batch["next_observation"], goal)[:, 0]
        algo = self.algo
        loss, metrics = iql_losses(q, q_target, v, next_v, reached_goal_reward(batch["goal_offset"]), algo.discount,
                                   algo.iql_expectile)
        advantage = q_target.min(dim=-1).values - v.detach()
        weights = awr_weights(advantage, algo.iql_temperature, algo.iql_max_weight)
        # the share of the batch at the clip: where it is large, the weights single out those samples by the clip
        # alone, not by their advantage's size
        at_clip = (weights >= algo.iql_max_weight).float().mean()
        return loss, weights, metrics | {"critic/advantage": advantage.mean(), "actor/weight_at_clip": at_clip}
