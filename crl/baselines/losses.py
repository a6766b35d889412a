"""Losses and weights of the baselines as pure functions returning `(loss, metrics)` or a weight tensor.

Shapes: B samples, K value heads. Rewards are the goal-reaching indicator of relabelled data: r = 1 exactly when
the goal is the next observation (`goal_offset` 1), and such a transition ends the episode (no bootstrap).
"""

from __future__ import annotations

import torch

Metrics = dict[str, torch.Tensor]


def reached_goal_reward(goal_offset: torch.Tensor) -> torch.Tensor:
    """r(s, a, s', g) = 1[g = s'], (B,) floats: `goal_offset` counts frames from s to g, so g = s' at offset 1."""
    return (goal_offset == 1).float()


def weighted_bc_loss(log_prob_data: torch.Tensor, weights: torch.Tensor | None = None) -> tuple[torch.Tensor, Metrics]:
    """Weighted goal-conditioned behaviour cloning, minimised:  -1/B sum_i w_i log pi(a_i | s_i, g_i).

    `weights` None is plain GCBC (every w_i = 1); otherwise the weights are constants of the actor update (advantage-
    weighted regression, WGCSL, GoFAR), and no gradient flows through them.
    """
    bc_loss = -log_prob_data.mean()
    if weights is None:
        return bc_loss, {"actor/bc_loss": bc_loss.detach()}
    weights = weights.detach().float()
    loss = -(weights * log_prob_data).mean()
    return loss, {"actor/bc_loss": bc_loss.detach(), "actor/weight": weights.mean(),
                  "actor/weight_ess": effective_sample_share(weights)}


def effective_sample_share(weights: torch.Tensor) -> torch.Tensor:
    """Kish's effective sample size of a weighted batch as a share of its size, (sum_i w_i)^2 / (B sum_i w_i^2), in
    (0, 1]: 1 when every sample weighs the same, 1/B when one sample holds all the weight. How much of the batch a
    weighted behaviour cloning learns from; 0 for a batch of zero weights."""
    weights = weights.detach().float()
    square_sum = (weights**2).sum()
    return torch.where(square_sum > 0, weights.sum() ** 2 / (weights.numel() * square_sum.clamp_min(1e-30)),
                       torch.zeros_like(square_sum))


def expectile_loss(diff: torch.Tensor, expectile: float) -> torch.Tensor:
    """IQL's asymmetric squared loss (Kostrikov et al., 2022, Eq. 5), L_2^tau(u) = |tau - 1(u < 0)| u^2, averaged;
    with u = Q - V and tau > 0.5 it fits V to an upper expectile of Q over the data's actions."""
    weight = torch.where(diff < 0, 1.0 - expectile, expectile)
    return (weight * diff.float() ** 2).mean()


def one_step_target(reward: torch.Tensor, next_value: torch.Tensor, discount: float) -> torch.Tensor:
    """r + gamma (1 - r) V(s', g): a transition that reaches its goal ends there. (B,), no gradient."""
    return (reward + discount * (1.0 - reward) * next_value).detach()


def iql_losses(q: torch.Tensor, q_target: torch.Tensor, v: torch.Tensor, next_v: torch.Tensor, reward: torch.Tensor,
               discount: float, expectile: float) -> tuple[torch.Tensor, Metrics]:
    """Goal-conditioned IQL's value and Q losses (Kostrikov et al., 2022, Eqs. 5-6), summed, minimised:

        L_V = E[ L_2^tau( min_k Q_target,k(s, a, g) - V(s, g) ) ]
        L_Q = E[ mean_k ( Q_k(s, a, g) - (r + gamma (1 - r) V(s', g)) )^2 ]

    q, q_target: (B, K); v, next_v: (B,). The target Q and V(s') are constants."""
    q_min = q_target.detach().min(dim=-1).values
    value_loss = expectile_loss(q_min - v, expectile)
    target = one_step_target(reward, next_v.detach(), discount)
    q_loss = ((q.float() - target.unsqueeze(-1)) ** 2).mean()
    return value_loss + q_loss, {"critic/value_loss": value_loss.detach(), "critic/q_loss": q_loss.detach(),
                                 "critic/v": v.detach().mean()}


def awr_weights(advantage: torch.Tensor, temperature: float, max_weight: float) -> torch.Tensor:
    """Advantage-weighted regression's weights (Peng et al., 2019; IQL's policy extraction, Eq. 7):
    w = min(exp(A / beta), max_weight), constants of the actor update."""
    return torch.exp(advantage.detach().float() / temperature).clamp(max=max_weight)


def td_value_loss(v: torch.Tensor, next_v_target: torch.Tensor, reward: torch.Tensor,
                  discount: float) -> tuple[torch.Tensor, Metrics]:
    """WGCSL's goal-conditioned value, minimised: E[(V(s, g) - (r + gamma (1 - r) V_target(s', g)))^2]."""
    target = one_step_target(reward, next_v_target, discount)
    loss = ((v.float() - target) ** 2).mean()
    return loss, {"critic/v": v.detach().mean()}


def wgcsl_weights(advantage: torch.Tensor, goal_offset: torch.Tensor, discount: float, adv_clip: float,
                  threshold: torch.Tensor | float, floor: float) -> torch.Tensor:
    """WGCSL's compound weight (Yang et al., 2022, Eq. 9): the discounted relabelling weight gamma^k for a goal k
    frames after s' (k = goal_offset - 1), the goal-conditioned exponential advantage weight min(exp(A), clip), and
    the best-advantage weight, 1 where A reaches `threshold` and `floor` below it. Constants of the actor update."""
    advantage = advantage.detach().float()
    relabel = discount ** (goal_offset.float() - 1.0)
    exp_adv = torch.exp(advantage).clamp(max=adv_clip)
    best = torch.where(advantage >= threshold, 1.0, floor)
    return relabel * exp_adv * best


def baw_percentile(step: int, delta: float, maximum: float) -> float:
    """WGCSL's best-advantage threshold rises from the 0th percentile by `delta` points per step up to `maximum`."""
    return min(step * delta, maximum)


def discriminator_loss(logits_reached: torch.Tensor, logits_data: torch.Tensor) -> tuple[torch.Tensor, Metrics]:
    """GoFAR's goal discriminator (Ma et al., 2022, Sec. 4.2), minimised: BCE(D(g, g), 1) + BCE(D(s, g), 0), the
    goal-reaching state (g itself) against the data's states for that goal."""
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    reached, data = logits_reached.float(), logits_data.float()
    loss = bce(reached, torch.ones_like(reached)) + bce(data, torch.zeros_like(data))
    return loss, {"critic/discriminator_loss": loss.detach()}


def discriminator_reward(logits: torch.Tensor) -> torch.Tensor:
    """GoFAR's reward r(s; g) = log(D / (1 - D)): the discriminator's logit, a constant of the value update."""
    return logits.detach().float()


def dual_residual(v: torch.Tensor, next_v_target: torch.Tensor, reward: torch.Tensor, discount: float) -> torch.Tensor:
    """GoFAR's e(s, g) = r(s; g) + gamma V_target(s', g) - V(s, g), (B,); the gradient reaches V(s, g) only."""
    return reward.detach() + discount * next_v_target.detach() - v.float()


def chi2_value_loss(v_initial: torch.Tensor, residual: torch.Tensor, discount: float) -> tuple[torch.Tensor, Metrics]:
    """GoFAR's dual value objective with the chi^2 divergence, as the authors' code has it (Ma et al., 2022, Eq. 6),
    minimised:  (1 - gamma) E[V(s_0, g)] + E[(e + 1)^2],  e = `dual_residual`, s_0 the first observation of the
    sample's episode."""
    loss = (1 - discount) * v_initial.float().mean() + ((residual + 1) ** 2).mean()
    return loss, {"critic/residual": residual.detach().mean()}


def gofar_weights(residual: torch.Tensor) -> torch.Tensor:
    """GoFAR's optimal-ratio weights for the chi^2 divergence, w = max(0, e + 1) (Ma et al., 2022, Eq. 8)."""
    return torch.relu(residual.detach().float() + 1.0)
