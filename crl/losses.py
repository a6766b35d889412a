"""Losses of stable contrastive RL as pure functions returning `(loss, metrics)`.

Critic logits are f(s, a, g) = phi(s, a) . psi(g). Tensor shapes: B samples, K critic heads (twins).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

Metrics = dict[str, torch.Tensor]


def td_importance_weight(target_logits: torch.Tensor, max_weight: float) -> torch.Tensor:
    """w(s', a', g) = sigma(f) / (1 - sigma(f)), clamped to [0, max_weight] (paper App. B, Eq. 4).

    `target_logits` are the target critic's (B, K) logits f_target(s'_i, a'_i, g_i); the min over twins is taken
    before the ratio. sigma(x) / (1 - sigma(x)) = exp(x) exactly, and exp is stable where sigma saturates.
    Crucial: the weight is a constant of the critic update (no gradient flows through it).
    """
    min_logit = target_logits.min(dim=-1).values
    return torch.exp(min_logit).clamp(0.0, max_weight).detach()


def td_critic_loss(logits_pos: torch.Tensor, logits_neg: torch.Tensor, weight: torch.Tensor,
                   discount: float) -> tuple[torch.Tensor, Metrics]:
    """C-learning TD critic loss (paper App. B, Eq. 4), minimised:

        (1 - gamma) * BCE(f(s, a, s'), 1)  +  gamma * w * BCE(f(s, a, g), 1)  +  BCE(f(s, a, g), 0)

    with the positive goal s' the next observation and the negative goal g another sample's next observation.
    logits_pos, logits_neg: (B, K); weight: (B,) from `td_importance_weight`. Mean over samples and heads.
    """
    w = weight.detach().unsqueeze(-1)  # (B, 1), broadcast over heads
    loss_pos = (1 - discount) * F.binary_cross_entropy_with_logits(logits_pos, torch.ones_like(logits_pos),
                                                                   reduction="none")
    loss_neg_as_pos = discount * w * F.binary_cross_entropy_with_logits(logits_neg, torch.ones_like(logits_neg),
                                                                        reduction="none")
    loss_neg = F.binary_cross_entropy_with_logits(logits_neg, torch.zeros_like(logits_neg), reduction="none")
    loss = (loss_pos + loss_neg_as_pos + loss_neg).mean()
    return loss, {"critic/importance_weight": weight.mean().detach()}


def mc_critic_loss(logits: torch.Tensor) -> tuple[torch.Tensor, Metrics]:
    """Monte-Carlo NCE-binary critic loss (paper Eq. 2), minimised.

    logits: (B, B, K), logits[i, j] = f(s_i, a_i, g_j); (B, B): one positive on the diagonal (the relabelled future
    goal of sample i), B-1 negatives per row (other samples' goals). Per row, the positive term counts once and the
    B-1 negative terms are weighted 1/(B-1), so positives and negatives balance:

        loss = mean_i [ BCE(l_ii, 1) + 1/(B-1) * sum_{j != i} BCE(l_ij, 0) ]    (averaged over heads)
    """
    batch = logits.shape[0]
    eye = torch.eye(batch, device=logits.device, dtype=logits.dtype).unsqueeze(-1).expand_as(logits)
    bce = F.binary_cross_entropy_with_logits(logits, eye, reduction="none")
    weights = eye + (1 - eye) / (batch - 1)
    loss = (weights * bce).sum(dim=1).mean()
    return loss, {}


def contrastive_metrics(logits: torch.Tensor, prefix: str = "critic") -> Metrics:
    """The diagnostics the paper's authors logged, from (B, B, K) logits whose diagonal holds the positives.

    binary_accuracy: fraction of the B*B pairs classified correctly by sign (positive iff diagonal) — the
    paper's "binary accuracy of future prediction"; categorical_accuracy: fraction of rows whose largest logit is
    the diagonal one. Min over heads, as the critic value is used.
    """
    logits = logits.detach().min(dim=-1).values  # (B, B)
    batch = logits.shape[0]
    eye = torch.eye(batch, device=logits.device, dtype=torch.bool)
    correct = (logits > 0) == eye
    return {
        f"{prefix}/binary_accuracy": correct.float().mean(),
        f"{prefix}/categorical_accuracy": (logits.argmax(dim=1) == torch.arange(batch, device=logits.device))
        .float()
        .mean(),
        f"{prefix}/logits_pos": logits[eye].mean(),
        f"{prefix}/logits_neg": logits[~eye].mean(),
    }


def actor_loss(log_prob_data: torch.Tensor, q_policy: torch.Tensor, bc_coef: float) -> tuple[torch.Tensor, Metrics]:
    """BC-regularised actor loss (paper App. B, Eq. 5), minimised:

        lambda * (-log pi(a_data | s, g))  +  (1 - lambda) * (-min_k f_k(s, a_pi, g)),   a_pi ~ pi(. | s, g)

    log_prob_data: (B,) log-likelihood of the dataset actions (on augmented inputs, D5);
    q_policy: (B, K) critic logits of reparameterised policy actions; min over twins.
    """
    bc_loss = -log_prob_data.mean()
    q_term = q_policy.min(dim=-1).values.mean()
    loss = bc_coef * bc_loss - (1 - bc_coef) * q_term
    return loss, {"actor/bc_loss": bc_loss.detach(), "actor/q": q_term.detach()}
