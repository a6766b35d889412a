"""The LightningModule's wiring of the paper's objectives, checked against hand-assembled pieces."""

import copy

import pytest
import torch

from crl.config import load_config, to_container
from crl.losses import td_critic_loss, td_importance_weight
from crl.module import StableCRL


def tiny_module(*overrides):
    cfg = load_config(["experiment=smoke", "algo.critic_final_init=0.5", "algo.actor_final_init=0.5", *overrides])
    torch.manual_seed(0)
    return StableCRL(to_container(cfg), (48, 48, 3), 2, [-1.0, -1.0], [1.0, 1.0])


def batch(b=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(b, 3, 48, 48, generator=g), torch.rand(b, 2, generator=g) * 2 - 1,
            torch.rand(b, 3, 48, 48, generator=g), torch.rand(b, 3, 48, 48, generator=g))


def test_td_critic_uses_diagonal_positives_rolled_negatives_and_target_weights():
    m = tiny_module()
    with torch.no_grad():  # make the target differ from the online critic
        for p in m.target_critic.parameters():
            p.add_(0.01 * torch.randn_like(p))
    obs, action, next_obs, goal = batch()
    loss, metrics = m.critic_objective(obs, action, next_obs, goal, torch.Generator().manual_seed(5))

    c, t = m.critic, m.target_critic
    pos = torch.stack([c(obs[i:i + 1], action[i:i + 1], next_obs[i:i + 1])[0] for i in range(4)])
    neg = torch.stack([c(obs[i:i + 1], action[i:i + 1], next_obs[(i + 1) % 4:(i + 1) % 4 + 1])[0] for i in range(4)])
    g = torch.Generator().manual_seed(5)
    neg_goal = next_obs.roll(-1, 0)
    next_action = m.actor.sample(m.actor(next_obs, neg_goal), g)
    weight = td_importance_weight(t(next_obs, next_action, neg_goal), 20.0)
    expected, _ = td_critic_loss(pos, neg, weight, 0.99)
    torch.testing.assert_close(loss, expected, rtol=1e-5, atol=1e-6)
    assert metrics["critic/importance_weight"].item() == pytest.approx(weight.mean().item(), rel=1e-5)


def test_critic_loss_sends_no_gradient_to_actor_or_target():
    m = tiny_module()
    loss, _ = m.critic_objective(*batch(), torch.Generator().manual_seed(0))
    loss.backward()
    assert all(p.grad is None for p in m.actor.parameters())
    assert all(p.grad is None for p in m.target_critic.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in m.critic.parameters())


def test_actor_loss_moves_the_actor_but_not_the_critic():
    m = tiny_module()
    obs, action, _, goal = batch()
    loss, metrics = m.actor_objective(obs, action, goal, torch.Generator().manual_seed(0))
    loss.backward()
    assert all(p.grad is None for p in m.critic.parameters())
    assert all(p.requires_grad for p in m.critic.parameters())  # frozen only for the actor's step
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in m.actor.parameters())
    expected = 0.05 * metrics["actor/bc_loss"] - 0.95 * metrics["actor/q"]
    torch.testing.assert_close(loss.detach(), expected)


def test_actor_q_term_pulls_the_policy_toward_higher_critic_values():
    m = tiny_module("algo.bc_coef=0.0", "algo.augment_prob=0.0")
    obs, action, _, goal = batch()
    opt = torch.optim.SGD(m.actor.parameters(), lr=0.05)
    before = m.critic(obs, m.actor(obs, goal), goal).min(-1).values.mean().item()
    for step in range(20):
        opt.zero_grad()
        loss, _ = m.actor_objective(obs, action, goal, torch.Generator().manual_seed(step))
        loss.backward()
        opt.step()
    after = m.critic(obs, m.actor(obs, goal), goal).min(-1).values.mean().item()
    assert after > before


def test_polyak_update():
    m = tiny_module("algo.target_tau=0.25")
    old = copy.deepcopy(m.target_critic.state_dict())
    with torch.no_grad():
        for p in m.critic.parameters():
            p.add_(1.0)
    m.update_target()
    online = m.critic.state_dict()
    for key, value in m.target_critic.state_dict().items():
        torch.testing.assert_close(value, 0.75 * old[key] + 0.25 * online[key])


def test_mc_variant_has_no_target_critic_and_single_head_option():
    m = tiny_module("algo.critic_objective=mc", "algo.twin_critics=false")
    assert not hasattr(m, "target_critic")
    assert len(m.critic.phi) == 1
    loss, metrics = m.critic_objective(*batch(), torch.Generator().manual_seed(0))
    assert loss.ndim == 0 and "critic/binary_accuracy" in metrics
