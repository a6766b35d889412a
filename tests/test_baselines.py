"""The baselines as specifications: each loss on tiny tensors against values worked out by hand, the modules'
wiring against per-sample recomputation, and one CLI run of each."""

from __future__ import annotations

import json
import math

import pytest
import torch

from crl.algorithms import module_class
from crl.baselines.losses import (
    awr_weights,
    baw_percentile,
    chi2_value_loss,
    discriminator_loss,
    dual_residual,
    effective_sample_share,
    expectile_loss,
    gofar_weights,
    iql_losses,
    reached_goal_reward,
    weighted_bc_loss,
    wgcsl_weights,
)
from crl.baselines.weighted import replace_goals_by_next
from crl.config import load_config, to_container

B, A, SIZE = 5, 2, 16
BASELINES = ("gcbc", "gciql", "wgcsl", "gofar")


def t(*values):
    return torch.tensor(values, dtype=torch.float32)


# ------------------------------------------------------------------------------------------------------ losses
def test_the_reward_is_one_exactly_when_the_goal_is_the_next_observation():
    assert reached_goal_reward(torch.tensor([1, 2, 1, 40])).tolist() == [1.0, 0.0, 1.0, 0.0]


def test_weighted_bc_weights_each_log_likelihood_and_sends_no_gradient_into_the_weights():
    log_prob = t(-1.0, -3.0).requires_grad_()
    weights = t(2.0, 0.5).requires_grad_()
    loss, metrics = weighted_bc_loss(log_prob, weights)
    assert loss.item() == pytest.approx((2 * 1 + 0.5 * 3) / 2)
    assert metrics["actor/bc_loss"].item() == pytest.approx(2.0)  # the unweighted NLL, for comparison with GCBC
    loss.backward()
    assert weights.grad is None and log_prob.grad.tolist() == pytest.approx([-1.0, -0.25])
    plain, _ = weighted_bc_loss(t(-1.0, -3.0))
    assert plain.item() == pytest.approx(2.0)


def test_effective_sample_share_is_one_for_equal_weights_and_one_over_b_for_a_single_weighted_sample():
    assert effective_sample_share(t(0.3, 0.3, 0.3, 0.3)).item() == pytest.approx(1.0)
    assert effective_sample_share(t(0.0, 5.0, 0.0, 0.0)).item() == pytest.approx(1 / 4)
    # (1 + 1 + 0.05 + 0.05)^2 / (4 (1 + 1 + 0.0025 + 0.0025)): two samples of four carry the batch
    assert effective_sample_share(t(1.0, 1.0, 0.05, 0.05)).item() == pytest.approx(2.1**2 / (4 * 2.005))
    assert effective_sample_share(t(0.0, 0.0)).item() == 0.0


def test_expectile_loss_weights_positive_residuals_by_tau_and_negative_by_one_minus_tau():
    assert expectile_loss(t(2.0, -1.0), 0.9).item() == pytest.approx((0.9 * 4 + 0.1 * 1) / 2)
    assert expectile_loss(t(2.0, -1.0), 0.5).item() == pytest.approx((0.5 * 4 + 0.5 * 1) / 2)


def test_iql_losses_by_hand():
    q, q_target = t([1.0, 2.0], [0.0, 0.0]), t([0.5, 0.2], [1.0, 3.0])
    v, next_v, reward = t(0.1, 0.5), t(0.4, 0.8), t(1.0, 0.0)
    loss, metrics = iql_losses(q, q_target, v, next_v, reward, discount=0.9, expectile=0.9)
    # V: u = min_k Q_target - V = (0.2 - 0.1, 1.0 - 0.5), both above V, so weighted by tau
    value = 0.9 * (0.1**2 + 0.5**2) / 2
    # Q: targets r + gamma (1 - r) V(s') = (1, 0.72): the first transition reached its goal and ends
    q_loss = ((1 - 1) ** 2 + (2 - 1) ** 2 + 2 * 0.72**2) / 4
    assert metrics["critic/value_loss"].item() == pytest.approx(value)
    assert metrics["critic/q_loss"].item() == pytest.approx(q_loss)
    assert loss.item() == pytest.approx(value + q_loss)


def test_awr_weights_are_exp_advantage_over_temperature_clipped():
    assert awr_weights(t(0.0, 0.1, 1.0), temperature=0.1, max_weight=100.0).tolist() == pytest.approx(
        [1.0, math.e, 100.0])


def test_wgcsl_weight_multiplies_discounted_relabelling_clipped_exp_advantage_and_best_advantage():
    weights = wgcsl_weights(t(0.0, 1.0, 5.0), torch.tensor([1, 2, 3]), discount=0.5, adv_clip=10.0, threshold=0.5,
                            floor=0.05)
    # gamma^k with k = offset - 1: (1, 0.5, 0.25); exp(A) clipped at 10: (1, e, 10); below the threshold: 0.05
    assert weights.tolist() == pytest.approx([1 * 1 * 0.05, 0.5 * math.e * 1, 0.25 * 10 * 1])


def test_the_best_advantage_percentile_rises_by_delta_per_step_to_its_maximum():
    assert [baw_percentile(s, 0.01, 80.0) for s in (0, 100, 8000, 10**6)] == pytest.approx([0.0, 1.0, 80.0, 80.0])


def test_discriminator_loss_separates_reached_goals_from_data_states():
    loss, _ = discriminator_loss(t(0.0), t(0.0))
    assert loss.item() == pytest.approx(2 * math.log(2))  # undecided: log 2 on each side
    confident, _ = discriminator_loss(t(20.0), t(-20.0))
    assert confident.item() < 1e-6


def test_gofar_chi2_dual_and_weights_by_hand():
    v, next_v, reward = t(1.0, 2.0).requires_grad_(), t(0.5, 1.0), t(0.0, 1.0)
    residual = dual_residual(v, next_v, reward, discount=0.5)
    assert residual.tolist() == pytest.approx([0 + 0.25 - 1, 1 + 0.5 - 2])
    loss, _ = chi2_value_loss(t(3.0, 5.0), residual, discount=0.5)
    assert loss.item() == pytest.approx(0.5 * 4 + (0.25**2 + 0.5**2) / 2)
    assert gofar_weights(residual).tolist() == pytest.approx([0.25, 0.5])
    assert gofar_weights(t(-3.0)).tolist() == [0.0]  # the ratio is never negative


# ----------------------------------------------------------------------------------------------------- modules
def tiny(algo, *overrides):
    cfg = load_config(["experiment=smoke", f"algo={algo}", "algo.mlp_width=8", "algo.mlp_depth=1",
                       "algo.cnn_channels=[4,4,4]", *overrides])
    torch.manual_seed(0)
    return module_class(cfg.algo.method)(to_container(cfg), (SIZE, SIZE, 3), A, [-1.0] * A, [1.0] * A)


def float_batch(seed=0):
    g = torch.Generator().manual_seed(seed)
    image = lambda: torch.rand(B, 3, SIZE, SIZE, generator=g)  # noqa: E731
    return {"observation": image(), "action": torch.rand(B, A, generator=g) * 2 - 1, "next_observation": image(),
            "goal": image(), "initial_observation": image(), "goal_offset": torch.tensor([1, 2, 3, 1, 7])}


def uint8_batch(seed=0):
    g = torch.Generator().manual_seed(seed)
    image = lambda: torch.randint(0, 256, (B, SIZE, SIZE, 3), generator=g, dtype=torch.uint8)  # noqa: E731
    return {"observation": image(), "action": torch.rand(B, A, generator=g) * 2 - 1, "next_observation": image(),
            "goal": image(), "initial_observation": image(), "goal_offset": torch.tensor([1, 2, 3, 1, 7])}


def test_gcbc_builds_no_critic_and_its_loss_is_the_negative_log_likelihood_of_the_data():
    m = tiny("gcbc", "algo.augment_prob=0.0")
    assert {name.split(".")[0] for name, _ in m.named_parameters()} == {"actor"}
    batch = float_batch()
    loss, _ = m.compute_loss(batch, torch.Generator().manual_seed(0))
    std = m.algo.policy_std
    with torch.no_grad():
        mean = torch.stack([m.actor(batch["observation"][i:i + 1], batch["goal"][i:i + 1])[0] for i in range(B)])
    nll = (((batch["action"] - mean) ** 2) / (2 * std**2) + math.log(std) + 0.5 * math.log(2 * math.pi)).sum(-1)
    assert loss.item() == pytest.approx(nll.mean().item(), rel=1e-5)


def test_replacing_goals_by_next_observations_marks_them_reached():
    batch = float_batch()
    every = replace_goals_by_next(batch, 1.0, torch.Generator().manual_seed(0))
    torch.testing.assert_close(every["goal"], batch["next_observation"])
    assert every["goal_offset"].tolist() == [1] * B
    none = replace_goals_by_next(batch, 0.0, torch.Generator().manual_seed(0))
    torch.testing.assert_close(none["goal"], batch["goal"])
    assert none["goal_offset"].tolist() == batch["goal_offset"].tolist()
    n = 20000
    many = {"observation": torch.zeros(n, 1), "next_observation": torch.ones(n, 1), "goal": torch.zeros(n, 1),
            "goal_offset": torch.full((n,), 5)}
    swapped = replace_goals_by_next(many, 0.2, torch.Generator().manual_seed(1))
    share = swapped["goal"].mean().item()
    assert abs(share - 0.2) < 4 * math.sqrt(0.2 * 0.8 / n)  # binomial: within four standard deviations
    assert (swapped["goal_offset"] == 1).float().mean().item() == share


def test_gciql_value_objective_recomputed_sample_by_sample():
    m = tiny("gciql", "algo.positive_goal_prob=0.0", "algo.iql_max_weight=1e9")
    for p in m.parameters():  # leave the initial point, where every value is ~0
        p.data.add_(0.2 * torch.randn_like(p))
    m.targets["q"].load_state_dict(m.values["q"].state_dict())
    with torch.no_grad():
        for p in m.targets["q"].parameters():
            p.mul_(0.5)
    batch = float_batch(1)
    unclipped = m.value_objective(batch)[1].sort(descending=True).values
    m.algo.iql_max_weight = (unclipped[1] + unclipped[2]).item() / 2  # a clip that the two largest weights reach
    loss, weights, metrics = m.value_objective(batch)
    q_net, v_net, target = m.values["q"], m.values["v"], m.targets["q"]
    tau, beta, gamma = m.algo.iql_expectile, m.algo.iql_temperature, m.algo.discount
    total_v = total_q = 0.0
    expected_weights = []
    with torch.no_grad():
        for i in range(B):
            s, a, s1, g = (batch[k][i:i + 1] for k in ("observation", "action", "next_observation", "goal"))
            reward = 1.0 if batch["goal_offset"][i] == 1 else 0.0
            q, qt, v, v1 = q_net(s, g, a)[0], target(s, g, a)[0], v_net(s, g)[0, 0], v_net(s1, g)[0, 0]
            u = qt.min() - v
            total_v += (tau if u >= 0 else 1 - tau) * u**2
            y = reward + gamma * (1 - reward) * v1
            total_q += ((q - y) ** 2).mean()
            expected_weights.append(min(math.exp(u / beta), m.algo.iql_max_weight))
    assert loss.item() == pytest.approx((total_v / B + total_q / B).item(), rel=1e-4)
    assert weights.tolist() == pytest.approx(expected_weights, rel=1e-4)
    assert sum(w == m.algo.iql_max_weight for w in expected_weights) == 2
    assert metrics["actor/weight_at_clip"].item() == pytest.approx(2 / B)


def test_wgcsl_advantage_comes_from_the_target_value_at_the_next_observation():
    m = tiny("wgcsl", "algo.positive_goal_prob=0.0", "algo.wgcsl_baw_delta=0.0")  # threshold: 0th percentile
    for p in m.parameters():
        p.data.add_(0.2 * torch.randn_like(p))
    with torch.no_grad():
        for p in m.targets["v"].parameters():
            p.mul_(0.5)
    batch = float_batch(2)
    loss, weights, _ = m.value_objective(batch)
    gamma = m.algo.discount
    with torch.no_grad():
        v = m.values["v"](batch["observation"], batch["goal"])[:, 0]
        v1 = m.targets["v"](batch["next_observation"], batch["goal"])[:, 0]
    reward = (batch["goal_offset"] == 1).float()
    y = reward + gamma * (1 - reward) * v1
    advantage = y - v
    assert loss.item() == pytest.approx(((v - y) ** 2).mean().item(), rel=1e-5)
    relabel = gamma ** (batch["goal_offset"].float() - 1)
    torch.testing.assert_close(weights, relabel * advantage.exp().clamp(max=m.algo.wgcsl_adv_clip))


def test_gofar_discriminator_reward_and_initial_observation_reach_the_value():
    m = tiny("gofar")
    assert m.batch_fields == ("initial_observation",) and not m.positive_goals
    for p in m.parameters():
        p.data.add_(0.2 * torch.randn_like(p))
    batch = float_batch(3)
    loss, weights, _ = m.value_objective(batch)
    gamma, disc, v_net = m.algo.discount, m.values["discriminator"], m.values["v"]
    with torch.no_grad():
        d_data, d_goal = disc(batch["observation"], batch["goal"])[:, 0], disc(batch["goal"], batch["goal"])[:, 0]
        v = v_net(batch["observation"], batch["goal"])[:, 0]
        v0 = v_net(batch["initial_observation"], batch["goal"])[:, 0]
        v1 = m.targets["v"](batch["next_observation"], batch["goal"])[:, 0]
    e = d_data + gamma * v1 - v
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    expected = (bce(d_goal, torch.ones(B)) + bce(d_data, torch.zeros(B))
                + (1 - gamma) * v0.mean() + ((e + 1) ** 2).mean())
    assert loss.item() == pytest.approx(expected.item(), rel=1e-5)
    torch.testing.assert_close(weights, torch.relu(e + 1))


@pytest.mark.parametrize("algo", BASELINES[1:])
def test_each_loss_reaches_only_its_own_networks(algo):
    m = tiny(algo)
    loss_actor, loss_value, _ = m.compute_losses(float_batch(), torch.Generator().manual_seed(0))
    loss_actor.backward(retain_graph=True)
    assert all(p.grad is None for p in m.values.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in m.actor.parameters())
    m.zero_grad(set_to_none=True)
    loss_value.backward()
    assert all(p.grad is None for p in m.actor.parameters())
    assert all(p.grad is not None for p in m.values.parameters())
    assert all(not p.requires_grad for p in m.targets.parameters())


def fit_on_one_batch(module, steps, callbacks=()):
    """Lightning's loop over `steps` steps, every one on the same uint8 batch, without validation."""
    import lightning as L

    class OneBatch(torch.utils.data.IterableDataset):
        def __iter__(self):
            while True:
                yield uint8_batch()

    trainer = L.Trainer(max_steps=steps, accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0,
                        callbacks=list(callbacks))
    trainer.fit(module, train_dataloaders=torch.utils.data.DataLoader(OneBatch(), batch_size=None))
    return trainer


def test_a_training_step_steps_the_values_and_moves_the_target_by_polyak_averaging():
    m = tiny("wgcsl", "algo.target_tau=0.5")
    target_before = [p.clone() for p in m.targets["v"].parameters()]
    trainer = fit_on_one_batch(m, steps=1)
    assert trainer.global_step == 1  # one actor + one value update count as one step
    for before, target, online in zip(target_before, m.targets["v"].parameters(), m.values["v"].parameters(),
                                      strict=True):
        torch.testing.assert_close(target, 0.5 * before + 0.5 * online)


@pytest.mark.parametrize("algo", ["stable_crl", "gcbc", "wgcsl"])
def test_the_actors_moving_average_is_updated_after_every_step_and_is_the_policy_that_acts(algo):
    import lightning as L

    from crl.policy import Policy

    m = tiny(algo, "algo.actor_ema=0.75")
    steps = []  # the training actor's weights after each step

    class Record(L.Callback):
        def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx):
            steps.append([p.detach().clone() for p in module.actor.parameters()])

    fit_on_one_batch(m, steps=3, callbacks=[Record()])
    expected = steps[0]  # the first update copies the weights
    for weights in steps[1:]:
        expected = [0.75 * e + 0.25 * w for e, w in zip(expected, weights, strict=True)]
    average = list(m.actor_average.module.parameters())
    for e, a in zip(expected, average, strict=True):
        torch.testing.assert_close(a, e)
    assert any(not torch.allclose(a, last) for a, last in zip(average, steps[-1], strict=True))
    assert not any(p.requires_grad for p in m.actor_average.parameters())  # no optimiser or DDP reducer sees it
    assert m.policy_actor is m.actor_average.module
    assert Policy.from_module(m, sample=False, seed=0).head.actor is m.actor_average.module
    plain = tiny(algo)
    assert plain.policy_actor is plain.actor and plain.actor_average is None


# --------------------------------------------------------------------------------------------------------- CLI
@pytest.mark.parametrize("algo", BASELINES)
def test_each_baseline_trains_and_evaluates_through_the_cli(algo, smoke_args, tmp_path):
    from crl.policy import Policy
    from crl.train import main

    assert main([*smoke_args, f"algo={algo}", "trainer.max_steps=6", "trainer.val_every=3", "logger=none",
                 "eval.num_goals=2"]) == 0
    run = tmp_path / "run"
    report = json.loads((run / "eval.json").read_text())
    assert report["num_goals"] == 2 and 0.0 <= report["success_rate"] <= 1.0
    assert list((run / "checkpoints").glob("best-step*.ckpt")), "best checkpoint by the module's own monitor"
    ckpt = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)
    assert ckpt["global_step"] == 6 and ckpt["hyper_parameters"]["config"]["algo"]["method"] == algo
    policy = Policy.from_checkpoint(run / "checkpoints" / "last.ckpt", sample=False)
    obs = torch.zeros(1, *policy.obs_shape, dtype=torch.uint8).numpy()
    assert policy.select_action(obs, obs).shape == (1, ckpt["hyper_parameters"]["action_dim"])


@pytest.mark.parametrize("algo", ("stable_crl", *BASELINES))
def test_perf_channels_last_reaches_every_convolution_of_every_method(algo):
    m = tiny(algo, "perf.channels_last=true")
    m.configure_model()  # what Lightning calls before fit
    convs = [mod for mod in m.modules() if isinstance(mod, torch.nn.Conv2d)]
    assert convs and all(c.weight.is_contiguous(memory_format=torch.channels_last) for c in convs)


def test_prior_crl_is_the_papers_description_small_mlps_no_layernorm_standard_init_no_augmentation():
    algo = load_config(["algo=prior_crl"]).algo
    assert (algo.method.value, algo.mlp_width, algo.mlp_depth, algo.layernorm, algo.augment_prob) == (
        "stable_crl", 256, 2, False, 0.0)
    assert (algo.critic_hidden_init.value, algo.critic_final_init, algo.actor_hidden_init,
            algo.actor_final_init) == ("torch", None, None, None)  # PyTorch's default init in every layer


def test_each_loss_reports_its_documented_metrics():
    x = t(0.5, -0.5)
    assert set(weighted_bc_loss(x)[1]) == {"actor/bc_loss"}
    assert set(weighted_bc_loss(x, t(1.0, 2.0))[1]) == {"actor/bc_loss", "actor/weight", "actor/weight_ess"}
    assert weighted_bc_loss(x, t(1.0, 2.0))[1]["actor/weight"].item() == pytest.approx(1.5)
    assert weighted_bc_loss(x, t(1.0, 2.0))[1]["actor/weight_ess"].item() == pytest.approx(9 / 10)
    q = t([1.0, 2.0], [0.0, 1.0])
    _, iql = iql_losses(q, q, t(0.1, 0.3), x, t(1.0, 0.0), discount=0.9, expectile=0.9)
    assert set(iql) == {"critic/value_loss", "critic/q_loss", "critic/v"}
    assert iql["critic/v"].item() == pytest.approx(0.2)
    from crl.baselines.losses import td_value_loss

    _, td = td_value_loss(t(0.1, 0.3), x, t(1.0, 0.0), 0.9)
    assert set(td) == {"critic/v"} and td["critic/v"].item() == pytest.approx(0.2)
    loss, d = discriminator_loss(t(0.0), t(0.0))
    assert set(d) == {"critic/discriminator_loss"} and d["critic/discriminator_loss"].item() == loss.item()
    _, chi2 = chi2_value_loss(t(1.0), t(0.25, -0.75), 0.5)
    assert set(chi2) == {"critic/residual"} and chi2["critic/residual"].item() == pytest.approx(-0.25)
