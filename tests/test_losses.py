"""Losses on tiny tensors with hand-computed expectations (BCE(x, 1) = softplus(-x), BCE(x, 0) = softplus(x))."""

import math

import pytest
import torch

from crl.losses import actor_loss, contrastive_metrics, mc_critic_loss, td_critic_loss, td_importance_weight


def softplus(x: float) -> float:
    return math.log1p(math.exp(x))


def test_td_loss_matches_hand_computation():
    gamma = 0.5
    logits_pos = torch.tensor([[0.0], [1.0]])
    logits_neg = torch.tensor([[0.0], [-1.0]])
    weight = torch.tensor([1.0, 2.0])
    row0 = (1 - gamma) * softplus(-0.0) + gamma * 1.0 * softplus(-0.0) + softplus(0.0)
    row1 = (1 - gamma) * softplus(-1.0) + gamma * 2.0 * softplus(1.0) + softplus(-1.0)
    loss, metrics = td_critic_loss(logits_pos, logits_neg, weight, gamma)
    assert loss.item() == pytest.approx((row0 + row1) / 2, rel=1e-6)
    assert metrics["critic/importance_weight"].item() == pytest.approx(1.5)


def test_td_loss_averages_twin_heads():
    gamma = 0.9
    pos = torch.tensor([[0.5, -0.5]])
    neg = torch.tensor([[1.0, 2.0]])
    w = torch.tensor([3.0])
    heads = ((0.5, 1.0), (-0.5, 2.0))  # (positive, negative) logit of each twin
    per_head = [(1 - gamma) * softplus(-p) + gamma * 3.0 * softplus(-n) + softplus(n) for p, n in heads]
    loss, _ = td_critic_loss(pos, neg, w, gamma)
    assert loss.item() == pytest.approx(sum(per_head) / 2, rel=1e-6)


def test_importance_weight_is_min_over_twins_exp_clamped_and_constant():
    target_logits = torch.tensor([[0.0, 1.0], [5.0, 4.0], [-2.0, 3.0]], requires_grad=True)
    w = td_importance_weight(target_logits, max_weight=20.0)
    # sigma(x) / (1 - sigma(x)) = e^x: e^0 = 1, e^4 = 54.6 -> clamped to 20, e^-2
    assert w.tolist() == pytest.approx([1.0, 20.0, math.exp(-2.0)], rel=1e-6)
    assert not w.requires_grad


def test_no_gradient_flows_through_the_td_weight():
    logits = torch.zeros(2, 1, requires_grad=True)
    weight = torch.ones(2, requires_grad=True)
    loss, _ = td_critic_loss(logits, logits, weight, 0.99)
    loss.backward()
    assert weight.grad is None
    assert logits.grad is not None


def test_mc_loss_identity_labels_and_negative_weighting():
    logits = torch.tensor([[1.0, -1.0, 0.5], [0.0, 2.0, -2.0], [3.0, 1.0, -0.5]]).unsqueeze(-1)
    b = 3
    rows = []
    for i in range(b):
        neg = sum(softplus(logits[i, j, 0].item()) for j in range(b) if j != i)
        rows.append(softplus(-logits[i, i, 0].item()) + neg / (b - 1))
    loss, _ = mc_critic_loss(logits)  # the authors' reduction: the weighted matrix averaged over its B^2 entries
    assert loss.item() == pytest.approx(sum(rows) / b**2, rel=1e-6)
    loss, _ = mc_critic_loss(logits, reduction="row_sum")
    assert loss.item() == pytest.approx(sum(rows) / b, rel=1e-6)
    with pytest.raises(ValueError, match="reduction"):
        mc_critic_loss(logits, reduction="sum")


def test_mc_loss_averages_twin_heads_and_is_computed_in_fp32():
    logits = torch.tensor([[[0.5, -1.0], [1.0, 2.0]], [[-0.5, 0.0], [0.25, 1.5]]])  # (B=2, B=2, K=2)
    per_head = []
    for k in range(2):
        total = 0.0
        for i in range(2):
            total += softplus(-logits[i, i, k].item()) + softplus(logits[i, 1 - i, k].item())  # 1/(B-1) = 1
        per_head.append(total / 4)
    loss, _ = mc_critic_loss(logits)
    assert loss.item() == pytest.approx(sum(per_head) / 2, rel=1e-6)
    big = torch.randn(300, 300, 2, generator=torch.Generator().manual_seed(0))
    loss_bf16, _ = mc_critic_loss(big.bfloat16())
    loss_fp32, _ = mc_critic_loss(big.bfloat16().float())  # same inputs, computed in fp32 either way
    assert loss_bf16.dtype == torch.float32 and loss_bf16.item() == pytest.approx(loss_fp32.item(), rel=1e-6)


def test_actor_loss_combines_bc_and_min_twin_q():
    log_prob = torch.tensor([-1.0, -3.0])
    q = torch.tensor([[1.0, 2.0], [0.0, 3.0], [4.0, -1.0]])  # min over twins: [1, 0, -1], mean 0
    log_prob = torch.tensor([-1.0, -3.0, -2.0])
    loss, metrics = actor_loss(log_prob, q, bc_coef=0.25)
    assert loss.item() == pytest.approx(0.25 * 2.0 - 0.75 * 0.0)
    assert metrics["actor/bc_loss"].item() == pytest.approx(2.0)
    assert metrics["actor/q"].item() == pytest.approx(0.0)
    q = torch.tensor([[1.0, 2.0], [3.0, 5.0], [4.0, 6.0]])  # min over twins [1, 3, 4]; a min over samples: [1, 2]
    loss, metrics = actor_loss(log_prob, q, bc_coef=0.25)
    assert metrics["actor/q"].item() == pytest.approx(8 / 3)


def test_contrastive_metrics_on_a_two_by_two_case():
    logits = torch.tensor([[1.0, -1.0], [2.0, 3.0]]).unsqueeze(-1)
    m = contrastive_metrics(logits)
    assert m["critic/binary_accuracy"].item() == pytest.approx(0.75)  # (2, 0) is a negative with logit > 0
    twins = contrastive_metrics(torch.tensor([[[1.0, 3.0], [-1.0, 0.0]], [[2.0, 0.0], [3.0, 5.0]]]))
    assert twins["critic/logits_pos"].item() == pytest.approx((1.0 + 3.0) / 2)  # min over heads
    assert twins["critic/logits_pos_avg"].item() == pytest.approx((2.0 + 4.0) / 2)  # mean over heads
    assert twins["critic/logits_neg"].item() == pytest.approx((-1.0 + 0.0) / 2)
    assert twins["critic/logits_neg_avg"].item() == pytest.approx((-0.5 + 1.0) / 2)
    zero = contrastive_metrics(torch.tensor([[0.0, -1.0], [-1.0, 1.0]]).unsqueeze(-1))
    assert zero["critic/binary_accuracy"].item() == pytest.approx(0.75)  # a zero logit counts as "negative"
    assert m["critic/categorical_accuracy"].item() == pytest.approx(1.0)
    assert m["critic/logits_pos"].item() == pytest.approx(2.0)
    assert m["critic/logits_neg"].item() == pytest.approx(0.5)


def test_contrastive_metrics_on_a_three_by_three_case():
    # B = 3 separates B(B-1) = 6 negatives from any formula that agrees with it at B = 2
    logits = torch.tensor([[2.0, -1.0, 0.5],
                           [1.0, 1.5, -2.0],
                           [-1.0, 5.0, 4.0]]).unsqueeze(-1)
    m = contrastive_metrics(logits)
    assert m["critic/binary_accuracy"].item() == pytest.approx(6 / 9)  # 3 positives > 0, 3 of 6 negatives <= 0
    assert m["critic/categorical_accuracy"].item() == pytest.approx(2 / 3)  # row 2's largest is column 1
    assert m["critic/logits_pos"].item() == pytest.approx((2.0 + 1.5 + 4.0) / 3)
    assert m["critic/logits_neg"].item() == pytest.approx((-1.0 + 0.5 + 1.0 - 2.0 - 1.0 + 5.0) / 6)
    assert m["critic/logits_neg_avg"].item() == pytest.approx((-1.0 + 0.5 + 1.0 - 2.0 - 1.0 + 5.0) / 6)
