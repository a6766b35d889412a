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
    min_logit = target_logits.float().min(dim=-1).values
    return torch.exp(min_logit).clamp(0.0, max_weight).detach()


def td_critic_loss(logits_pos: torch.Tensor, logits_neg: torch.Tensor, weight: torch.Tensor,
                   discount: float) -> tuple[torch.Tensor, Metrics]:
    """C-learning TD critic loss (paper App. B, Eq. 4), minimised:

        (1 - gamma) * BCE(f(s, a, s'), 1)  +  gamma * w * BCE(f(s, a, g), 1)  +  BCE(f(s, a, g), 0)

    with the positive goal s' the next observation and the negative goal g another sample's next observation.
    logits_pos, logits_neg: (B, K); weight: (B,) from `td_importance_weight`. Mean over samples and heads.
    """
    logits_pos, logits_neg = logits_pos.float(), logits_neg.float()  # losses in fp32 under bf16 autocast
    w = weight.detach().float().unsqueeze(-1)  # (B, 1), broadcast over heads
    loss_pos = (1 - discount) * F.binary_cross_entropy_with_logits(logits_pos, torch.ones_like(logits_pos),
                                                                   reduction="none")
    loss_neg_as_pos = discount * w * F.binary_cross_entropy_with_logits(logits_neg, torch.ones_like(logits_neg),
                                                                        reduction="none")
    loss_neg = F.binary_cross_entropy_with_logits(logits_neg, torch.zeros_like(logits_neg), reduction="none")
    loss = (loss_pos + loss_neg_as_pos + loss_neg).mean()
    return loss, {"critic/importance_weight": weight.mean().detach()}


def mc_critic_loss(logits: torch.Tensor, reduction: str = "mean") -> tuple[torch.Tensor, Metrics]:
    """Monte-Carlo NCE-binary critic loss (paper Eq. 2), minimised.

    logits: (B, B, K), logits[i, j] = f(s_i, a_i, g_j); (B, B): one positive on the diagonal (the relabelled future
    goal of sample i), B-1 negatives per row (other samples' goals). The positive term counts once and each of the
    B-1 negative terms is weighted 1/(B-1), so positives and negatives balance; heads are averaged:

        mean:     loss = 1/B^2 sum_i [ BCE(l_ii, 1) + 1/(B-1) sum_{j != i} BCE(l_ij, 0) ]   (the authors' code)
        row_sum:  loss = 1/B   sum_i [ ... ]                                               (B times larger)

    Computed in fp32 whatever the logits' dtype: 1/(B-1) and the B^2 sum lose their low bits in bf16.
    """
    if reduction not in ("mean", "row_sum"):
        raise ValueError(f"mc_critic_loss: reduction must be 'mean' or 'row_sum', got {reduction!r}")
    logits = logits.float()
    batch = logits.shape[0]
    eye = torch.eye(batch, device=logits.device).unsqueeze(-1).expand_as(logits)
    bce = F.binary_cross_entropy_with_logits(logits, eye, reduction="none")
    weighted = (eye + (1 - eye) / (batch - 1)) * bce
    loss = weighted.mean() if reduction == "mean" else weighted.sum(dim=1).mean()
    return loss, {}


def contrastive_metrics(logits: torch.Tensor, prefix: str = "critic") -> Metrics:
    """The diagnostics the paper's authors logged, from (B, B, K) logits whose diagonal holds the positives.

    binary_accuracy: fraction of the B*B pairs classified correctly by sign (positive iff diagonal) — the
    paper's "binary accuracy of future prediction"; categorical_accuracy: fraction of rows whose largest logit is
    the diagonal one (chance: 1/B). These and logits_pos/neg take the min over heads, as the critic value is used;
    logits_pos_avg/neg_avg average over heads, as the authors' logs do.
    """
    logits = logits.detach().float()
    batch = logits.shape[0]
    rows = torch.arange(batch, device=logits.device)
    used = logits.min(dim=-1).values  # (B, B)
    averaged = logits.mean(dim=-1)
    # sums and traces instead of boolean masks: masked indexing costs a device sync and B^2 index work per step
    pos, pos_avg = used.diagonal(), averaged.diagonal()
    negatives = batch * (batch - 1)
    # correct = negatives <= 0 plus positives > 0 = (B^2 - B) - #(logit > 0) + 2 #(positive > 0)
    correct = negatives - (used > 0).sum() + 2 * (pos > 0).sum()
    return {
        f"{prefix}/binary_accuracy": correct.float() / batch**2,
        f"{prefix}/categorical_accuracy": (used.argmax(dim=1) == rows).float().mean(),
        f"{prefix}/logits_pos": pos.mean(),
        f"{prefix}/logits_neg": (used.sum() - pos.sum()) / negatives,
        f"{prefix}/logits_pos_avg": pos_avg.mean(),
        f"{prefix}/logits_neg_avg": (averaged.sum() - pos_avg.sum()) / negatives,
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
