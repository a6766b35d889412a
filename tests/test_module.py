"""How the LightningModule wires the paper's objectives, each expectation computed by hand.

The networks are tiny and initialised so that no output saturates (default init of the final layers instead of the
cold 1e-12 one), so a wire crossed anywhere — the online critic where the target belongs, the positive goal where
the rolled negative belongs, un-augmented inputs where augmented ones belong — changes the numbers. Expectations
are assembled sample by sample from the network pieces (`critic.encoder`, `critic.phi[k]`, `critic.psi[k]`, the
actor's mean) with BCE written out as softplus; no helper of `crl.module` or `crl.losses` computes them.

Randomness is replayed from the same generator in the documented order: the augmentation coin, the crop offsets
(when the coin says crop), the policy-action noise, then the noise of the TD target's next action.
"""

import copy
import math

import lightning as L
import pytest
import torch
import torch.nn.functional as F

from crl.config import load_config, to_container
from crl.module import _TRAIN_STREAM, _VAL_STREAM, StableCRL
from crl.networks import to_float_image

B, A, SIZE = 5, 2, 16  # batch, action dim, image size


def tiny_module(*overrides, seed=0):
    cfg = load_config(["experiment=smoke", "algo.mlp_width=8", "algo.mlp_depth=1", "algo.cnn_channels=[4,4,4]",
                       "algo.critic_final_init=null", "algo.actor_final_init=null", "algo.policy_std=0.3",
                       *overrides])
    torch.manual_seed(seed)
    return StableCRL(to_container(cfg), (SIZE, SIZE, 3), A, [-1.0] * A, [1.0] * A)


def float_batch(seed=0):
    g = torch.Generator().manual_seed(seed)
    image = lambda: torch.rand(B, 3, SIZE, SIZE, generator=g)  # noqa: E731
    return {"observation": image(), "action": torch.rand(B, A, generator=g) * 2 - 1,
            "next_observation": image(), "goal": image()}


def softplus(x):
    return F.softplus(torch.as_tensor(x)).item()


# ------------------------------------------------------------------------ the critic value, piece by piece
def f(critic, s, a, g):
    """[f_k(s, a, g) for each head k] = phi_k(CNN(s) || a) . psi_k(CNN(g)), one sample at a time."""
    obs_features = critic.encoder(s[None])
    goal_features = critic.encoder(g[None])
    return [float(critic.phi[k](torch.cat([obs_features, a[None]], -1))[0]
                  @ critic.psi[k](goal_features)[0]) for k in range(len(critic.phi))]


def policy_mean(actor, s, g):
    return actor(s[None], g[None])[0]


def gaussian_log_prob(mean, action, std):
    return float(sum(-((action - mean) ** 2) / (2 * std**2) - math.log(std) - 0.5 * math.log(2 * math.pi)))


def replay_draws(seed, prob, pad):
    """The generator's draws in the module's order: coin, crop offsets if cropping, actor noise, next-action noise."""
    g = torch.Generator().manual_seed(seed)
    coin = torch.rand((), generator=g).item()
    offsets = torch.randint(0, 2 * pad + 1, (B, 2), generator=g) if prob > 0 and coin < prob else None
    return offsets, torch.randn(B, A, generator=g), torch.randn(B, A, generator=g)


def crop_by_hand(image, pad, dy, dx):
    """Replicate-pad one (C, H, W) image and cut the (H, W) window whose top-left corner is (dy, dx)."""
    padded = F.pad(image[None], (pad, pad, pad, pad), mode="replicate")[0]
    return padded[:, dy:dy + SIZE, dx:dx + SIZE]


@torch.no_grad()
def expected_td_critic_loss(m, batch, next_noise):
    s, a, s1 = batch["observation"], batch["action"], batch["next_observation"]
    gamma, std, heads = m.algo.discount, m.algo.policy_std, len(m.critic.phi)
    total, weights = 0.0, []
    for i in range(B):
        j = (i + 1) % B  # the negative goal of row i: the next sample's next observation
        next_action = policy_mean(m.actor, s1[i], s1[j]) + std * next_noise[i]  # a'_i ~ pi(. | s'_i, s'_{i+1})
        w = min(math.exp(min(f(m.target_critic, s1[i], next_action, s1[j]))), m.algo.max_importance_weight)
        weights.append(w)
        positive, negative = f(m.critic, s[i], a[i], s1[i]), f(m.critic, s[i], a[i], s1[j])
        for k in range(heads):
            total += ((1 - gamma) * softplus(-positive[k]) + gamma * w * softplus(-negative[k])
                      + softplus(negative[k]))
    return total / (B * heads), weights


@torch.no_grad()
def expected_mc_critic_loss(m, batch):
    """Eq. 2 by hand: each sample i against its own relabelled goal g_i (positive) and the other samples' goals
    (negatives, weighted 1/(B-1)), averaged over the B^2 pairs and the heads as the authors' code does."""
    s, a, g = batch["observation"], batch["action"], batch["goal"]
    with torch.no_grad():
        logits = [[f(m.critic, s[i], a[i], g[j]) for j in range(B)] for i in range(B)]  # [i][j][k]
    heads = len(m.critic.phi)
    total = 0.0
    for i in range(B):
        for k in range(heads):
            total += softplus(-logits[i][i][k])
            total += sum(softplus(logits[i][j][k]) for j in range(B) if j != i) / (B - 1)
    return total / (B * B * heads), logits


def expected_actor_loss(m, batch, offsets, actor_noise):
    s, a, g = batch["observation"], batch["action"], batch["goal"]
    lam, std, pad = m.algo.bc_coef, m.algo.policy_std, m.algo.augment_pad
    bc, q = 0.0, 0.0
    for i in range(B):
        if offsets is None:
            s_bc, g_bc = s[i], g[i]
        else:  # one offset per sample, shared by its observation and goal
            dy, dx = offsets[i].tolist()
            s_bc, g_bc = crop_by_hand(s[i], pad, dy, dx), crop_by_hand(g[i], pad, dy, dx)
        bc += -gaussian_log_prob(policy_mean(m.actor, s_bc, g_bc), a[i], std)
        sampled = policy_mean(m.actor, s[i], g[i]) + std * actor_noise[i]  # the Q term sees the original inputs
        q += min(f(m.critic, s[i], sampled, g[i]))
    return lam * bc / B - (1 - lam) * q / B


def perturb_(network, scale=0.15, seed=1):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in network.parameters():
            p.add_(scale * torch.randn(p.shape, generator=g))


# ------------------------------------------------------------------------------------------------ critic
def test_td_critic_loss_by_hand_with_target_weights_at_the_rolled_negative():
    m = tiny_module()
    perturb_(m.target_critic)  # the target now differs from the online critic
    batch = float_batch()
    _, actor_noise, next_noise = replay_draws(7, m.algo.augment_prob, m.algo.augment_pad)
    _, loss, metrics = m.compute_losses(batch, torch.Generator().manual_seed(7))
    expected, weights = expected_td_critic_loss(m, batch, next_noise)
    # the test has power only if the weights are unclamped and differ between samples
    assert all(0.05 < w < m.algo.max_importance_weight for w in weights)
    assert max(weights) - min(weights) > 0.1
    assert loss.item() == pytest.approx(expected, rel=1e-5)
    assert metrics["critic/importance_weight"].item() == pytest.approx(sum(weights) / B, rel=1e-5)


def test_importance_weight_is_clamped_at_the_configured_maximum():
    batch = float_batch()
    _, _, next_noise = replay_draws(3, 0.5, 4)
    unclamped = sorted(expected_td_critic_loss(tiny_module(), batch, next_noise)[1])
    cap = (unclamped[1] + unclamped[2]) / 2  # between the second and third smallest: three of five clamped
    m = tiny_module(f"algo.max_importance_weight={cap}")
    _, loss, metrics = m.compute_losses(batch, torch.Generator().manual_seed(3))
    expected, weights = expected_td_critic_loss(m, batch, next_noise)
    assert weights.count(cap) == 3
    assert loss.item() == pytest.approx(expected, rel=1e-5)
    assert metrics["critic/importance_weight"].item() == pytest.approx(sum(weights) / B, rel=1e-5)


def test_td_discount_reaches_the_loss():
    for gamma in (0.5, 0.9):
        m = tiny_module(f"algo.discount={gamma}")
        batch = float_batch()
        _, _, next_noise = replay_draws(0, m.algo.augment_prob, m.algo.augment_pad)
        _, loss, _ = m.compute_losses(batch, torch.Generator().manual_seed(0))
        assert loss.item() == pytest.approx(expected_td_critic_loss(m, batch, next_noise)[0], rel=1e-5)


@pytest.mark.parametrize("twins", [True, False])
def test_mc_critic_contrasts_each_sample_with_its_relabelled_goal(twins):
    m = tiny_module("algo.critic_objective=mc", f"algo.twin_critics={str(twins).lower()}")
    assert not hasattr(m, "target_critic")
    assert len(m.critic.phi) == (2 if twins else 1)
    batch = float_batch()
    _, loss, metrics = m.compute_losses(batch, torch.Generator().manual_seed(0))
    expected, logits = expected_mc_critic_loss(m, batch)
    assert loss.item() == pytest.approx(expected, rel=1e-5)
    diagonal = [min(logits[i][i]) for i in range(B)]
    assert metrics["critic/logits_pos"].item() == pytest.approx(sum(diagonal) / B, rel=1e-5)


def test_critic_loss_sends_no_gradient_to_the_actor_or_the_target():
    m = tiny_module()
    _, loss, _ = m.compute_losses(float_batch(), torch.Generator().manual_seed(0))
    loss.backward()
    assert all(p.grad is None for p in m.actor.parameters())
    assert all(p.grad is None for p in m.target_critic.parameters())
    assert all(p.grad is not None for p in m.critic.parameters())


# ------------------------------------------------------------------------------------------------- actor
@pytest.mark.parametrize("seed", range(4))
def test_actor_loss_by_hand_bc_on_cropped_inputs_q_on_original_inputs(seed):
    m = tiny_module("algo.augment_prob=1.0", "algo.augment_pad=2", "algo.bc_coef=0.3")
    batch = float_batch(seed)
    offsets, actor_noise, _ = replay_draws(seed, 1.0, 2)
    assert offsets is not None and (offsets != 2).any()  # some crop moves the image
    loss, _, metrics = m.compute_losses(batch, torch.Generator().manual_seed(seed))
    assert loss.item() == pytest.approx(expected_actor_loss(m, batch, offsets, actor_noise), rel=1e-5, abs=1e-6)
    assert metrics["actor/loss"].item() == pytest.approx(loss.item())


def test_augmentation_probability_decides_the_coin():
    m = tiny_module("algo.augment_prob=0.3", "algo.augment_pad=3")
    batch = float_batch()
    coins = {}
    for seed in range(40):
        coins[seed] = torch.rand((), generator=torch.Generator().manual_seed(seed)).item()
        offsets, actor_noise, _ = replay_draws(seed, 0.3, 3)
        loss, _, _ = m.compute_losses(batch, torch.Generator().manual_seed(seed))
        assert loss.item() == pytest.approx(expected_actor_loss(m, batch, offsets, actor_noise), rel=1e-5, abs=1e-6)
    # every branch was exercised: crop (< 0.3), no crop although 0.5 would crop, no crop
    assert any(c < 0.3 for c in coins.values()) and any(0.3 <= c < 0.5 for c in coins.values())
    assert any(c >= 0.5 for c in coins.values())


def test_actor_loss_sends_no_gradient_into_the_critic():
    m = tiny_module("algo.augment_prob=1.0")
    loss, _, _ = m.compute_losses(float_batch(), torch.Generator().manual_seed(0))
    loss.backward()
    assert all(p.grad is None or not p.grad.any() for p in m.critic.parameters())
    assert all(p.requires_grad for p in m.critic.parameters())  # frozen only while the actor's loss is built
    assert all(p.grad is not None for p in m.actor.parameters())


def test_actor_q_term_pulls_the_policy_toward_higher_critic_values():
    m = tiny_module("algo.bc_coef=0.0", "algo.augment_prob=0.0")
    batch = float_batch()
    s, g = batch["observation"], batch["goal"]
    opt = torch.optim.SGD(m.actor.parameters(), lr=0.05)
    before = m.critic(s, m.actor(s, g), g).min(-1).values.mean().item()
    for step in range(20):
        opt.zero_grad()
        loss, _, _ = m.compute_losses(batch, torch.Generator().manual_seed(step))
        loss.backward()
        opt.step()
    after = m.critic(s, m.actor(s, g), g).min(-1).values.mean().item()
    assert after > before


# ----------------------------------------------------------------------------------------- one whole step
class _OneBatch(torch.utils.data.IterableDataset):
    def __init__(self, batch):
        self.batch = batch

    def __iter__(self):
        while True:
            yield self.batch


def uint8_batch(seed=0):
    g = torch.Generator().manual_seed(seed)
    image = lambda: torch.randint(0, 256, (B, SIZE, SIZE, 3), generator=g, dtype=torch.uint8)  # noqa: E731
    return {"observation": image(), "action": torch.rand(B, A, generator=g) * 2 - 1,
            "next_observation": image(), "goal": image()}


def fit(module, batch, steps, logger=False):
    trainer = L.Trainer(max_steps=steps, accelerator="cpu", devices=1, logger=logger, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0,
                        log_every_n_steps=1)
    loader = torch.utils.data.DataLoader(_OneBatch(batch), batch_size=None)
    trainer.fit(module, train_dataloaders=loader)
    return trainer


def sgd_pair(module, actor_lr=0.05, critic_lr=0.02):
    # plain SGD so that the size of every gradient shows in the parameters (Adam's first steps are ~sign(grad))
    return (torch.optim.SGD(module.actor.parameters(), lr=actor_lr),
            torch.optim.SGD(module.critic.parameters(), lr=critic_lr))


def test_a_training_step_steps_actor_then_critic_on_losses_computed_before_either_step_then_the_target():
    m = tiny_module("algo.augment_prob=0.5", "algo.target_tau=0.1")
    perturb_(m.target_critic)
    reference = copy.deepcopy(m)
    m.configure_optimizers = lambda: sgd_pair(m)
    batch = uint8_batch()
    trainer = fit(m, batch, steps=3)
    assert trainer.global_step == 3

    actor_opt, critic_opt = sgd_pair(reference)
    for step in range(3):  # each step's randomness comes from the generator of (seed, stream, rank, step)
        loss_actor, loss_critic, _ = reference.compute_losses(reference.prepare_batch(batch),
                                                              reference._generator(_TRAIN_STREAM, step))
        actor_opt.zero_grad()
        critic_opt.zero_grad()
        loss_actor.backward()
        loss_critic.backward()
        actor_opt.step()
        critic_opt.step()
        with torch.no_grad():
            for t, p in zip(reference.target_critic.parameters(), reference.critic.parameters(), strict=True):
                t.mul_(0.9).add_(0.1 * p)
    for name, value in reference.state_dict().items():
        torch.testing.assert_close(m.state_dict()[name], value, rtol=1e-5, atol=1e-6, msg=name)


def test_a_fixed_critic_gets_no_gradient_and_leaves_the_actors_adam_updates_as_they_are():
    # algo.critic_lr=0 (an actor against another run's critic): the critic is frozen, not stepped at rate 0
    m = tiny_module("algo.critic_lr=0", "algo.target_tau=0.1")
    perturb_(m.target_critic)
    reference, initial = copy.deepcopy(m), copy.deepcopy(m)
    batch = uint8_batch()
    fit(m, batch, steps=3)
    assert all(not p.requires_grad and p.grad is None for p in m.critic.parameters())

    actor_opt, _ = reference.configure_optimizers()
    for step in range(3):
        loss_actor, _, _ = reference.compute_losses(reference.prepare_batch(batch),
                                                    reference._generator(_TRAIN_STREAM, step))
        actor_opt.zero_grad()
        loss_actor.backward()
        actor_opt.step()
        reference.update_target()  # the target still follows the (fixed) critic, as in a learning run
    for name, value in reference.state_dict().items():
        torch.testing.assert_close(m.state_dict()[name], value, rtol=1e-5, atol=1e-6, msg=name)
    assert any((a != b).any() for a, b in zip(m.actor.parameters(), initial.actor.parameters(), strict=True))


def test_training_metrics_are_logged_per_step_under_train_and_the_progress_bar_losses_are_not(tmp_path):
    import csv

    from lightning.pytorch.loggers import CSVLogger

    trainer = fit(tiny_module(), uint8_batch(), steps=2, logger=CSVLogger(tmp_path, name="", version=""))
    assert set(trainer.progress_bar_metrics) == {"loss/critic", "loss/actor"}  # what the progress bar shows
    with open(tmp_path / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    columns = set(rows[0]) - {"step", "epoch"}
    assert columns and all(c.startswith("train/") and not c.endswith("_epoch") for c in columns), columns
    assert "train/critic/loss" in columns and "train/actor/loss" in columns
    assert [int(r["step"]) for r in rows] == [0, 1]  # one row per step


def test_adam_optimisers_take_the_configured_learning_rates():
    m = tiny_module("algo.actor_lr=0.0007", "algo.critic_lr=0.002")  # neither is Adam's default of 1e-3
    actor_opt, critic_opt = m.configure_optimizers()
    assert isinstance(actor_opt, torch.optim.Adam) and isinstance(critic_opt, torch.optim.Adam)
    assert actor_opt.param_groups[0]["lr"] == 0.0007 and critic_opt.param_groups[0]["lr"] == 0.002
    assert {id(p) for g in actor_opt.param_groups for p in g["params"]} == {id(p) for p in m.actor.parameters()}
    assert {id(p) for g in critic_opt.param_groups for p in g["params"]} == {id(p) for p in m.critic.parameters()}


@pytest.mark.parametrize("impl, flags", [("fused", (True, None)), ("foreach", (None, True)), ("default", (None, None))])
def test_perf_adam_selects_the_optimiser_implementation(impl, flags):
    for opt in tiny_module(f"perf.adam={impl}").configure_optimizers():
        assert (opt.defaults["fused"], opt.defaults["foreach"]) == flags


def test_step_randomness_depends_on_seed_stream_and_step_only():
    m = tiny_module()
    draw = lambda gen: torch.rand(4, generator=gen)  # noqa: E731
    assert torch.equal(draw(m._generator(_TRAIN_STREAM, 3)), draw(m._generator(_TRAIN_STREAM, 3)))
    assert not torch.equal(draw(m._generator(_TRAIN_STREAM, 3)), draw(m._generator(_TRAIN_STREAM, 4)))
    assert not torch.equal(draw(m._generator(_TRAIN_STREAM, 3)), draw(m._generator(_TRAIN_STREAM + 1, 3)))
    other_seed = tiny_module("seed=1")
    assert not torch.equal(draw(m._generator(_TRAIN_STREAM, 3)), draw(other_seed._generator(_TRAIN_STREAM, 3)))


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


def test_the_module_is_a_manually_optimised_stable_crl_with_a_frozen_target():
    m = tiny_module()
    assert m.hparams.kind == "stable_crl"  # what checkpoint loading checks
    assert m.automatic_optimization is False
    assert not any(p.requires_grad for p in m.target_critic.parameters())
    _, _, metrics = m.compute_losses(float_batch(), torch.Generator().manual_seed(0))
    assert {"critic/loss", "actor/loss", "actor/bc_loss", "actor/q", "critic/importance_weight",
            "critic/binary_accuracy", "critic/categorical_accuracy", "critic/logits_pos", "critic/logits_neg",
            "critic/logits_pos_avg", "critic/logits_neg_avg"} <= set(metrics)


def test_without_statistics_actions_pass_unchanged():
    m = tiny_module()
    batch = uint8_batch()
    torch.testing.assert_close(m.prepare_batch(batch)["action"], batch["action"])


def test_actions_are_standardised_by_the_stored_statistics():
    cfg = load_config(["experiment=smoke"])
    m = StableCRL(to_container(cfg), (SIZE, SIZE, 3), A, [-1.0] * A, [1.0] * A,
                  action_stats={"mean": [0.5, -1.0], "std": [2.0, 0.5]})
    batch = uint8_batch()
    batch["action"] = torch.tensor([[1.5, 0.0]] * B)
    prepared = m.prepare_batch(batch)
    torch.testing.assert_close(prepared["action"], torch.tensor([[0.5, 2.0]] * B))
    torch.testing.assert_close(prepared["observation"], batch["observation"].permute(0, 3, 1, 2).float() / 255)


# ------------------------------------------------------------------------------------------------ fast path
@pytest.mark.parametrize("objective, share, critic_passes", [
    ("td", False, 4),  # critic loss: s, s'; actor's Q term: s, g
    ("td", True, 3),   # s once for both losses
    ("mc", False, 4),  # critic loss: s, g; actor's Q term: s, g
    ("mc", True, 2),   # s and g once for both
])
def test_each_encoder_runs_once_per_input_it_needs(objective, share, critic_passes):
    m = tiny_module(f"algo.critic_objective={objective}", "algo.augment_prob=0.0",
                    f"perf.share_encodings={str(share).lower()}")
    calls = {"critic": 0, "actor": 0}
    m.critic.encoder.register_forward_hook(lambda *_: calls.__setitem__("critic", calls["critic"] + 1))
    m.actor.encoder.register_forward_hook(lambda *_: calls.__setitem__("actor", calls["actor"] + 1))
    m.compute_losses(float_batch(), torch.Generator().manual_seed(0))
    # without cropping the BC term and the sampled action share one actor pass; the TD target's a' is the other
    assert calls == {"critic": critic_passes, "actor": 2 if objective == "td" else 1}


def test_mc_reduction_reaches_the_loss():
    batch, losses = float_batch(), {}
    for reduction in ("mean", "row_sum"):
        m = tiny_module("algo.critic_objective=mc", f"algo.mc_reduction={reduction}")
        losses[reduction] = m.compute_losses(batch, torch.Generator().manual_seed(0))[1].item()
    assert losses["row_sum"] == pytest.approx(B * losses["mean"], rel=1e-6)


@pytest.mark.parametrize("objective", ["td", "mc"])
def test_shared_encodings_give_the_same_losses_and_gradients_as_separate_passes(objective):
    batch = float_batch()
    results = []
    for share in (False, True):
        m = tiny_module(f"algo.critic_objective={objective}", "algo.augment_prob=1.0",
                        f"perf.share_encodings={str(share).lower()}")
        loss_actor, loss_critic, metrics = m.compute_losses(batch, torch.Generator().manual_seed(2))
        (loss_actor + loss_critic).backward()
        grads = {n: p.grad.clone() for n, p in m.named_parameters() if p.grad is not None}
        results.append((loss_actor.item(), loss_critic.item(), metrics, grads))
    (a0, c0, m0, g0), (a1, c1, m1, g1) = results
    assert a1 == pytest.approx(a0, rel=1e-6) and c1 == pytest.approx(c0, rel=1e-6)
    assert g0.keys() == g1.keys()
    for name in g0:
        torch.testing.assert_close(g1[name], g0[name], rtol=1e-5, atol=1e-7, msg=name)
    for key in m0:
        torch.testing.assert_close(m1[key], m0[key], rtol=1e-5, atol=1e-7, msg=key)


def test_uint8_images_scaled_in_bf16_are_autocasts_rounding_of_the_fp32_ones():
    every_value = torch.arange(256, dtype=torch.uint8).view(1, 16, 16, 1).expand(2, 16, 16, 3)
    fp32 = to_float_image(every_value)
    bf16 = to_float_image(every_value, torch.bfloat16)
    assert bf16.dtype == torch.bfloat16 and bf16.stride() == fp32.stride()
    assert torch.equal(bf16, fp32.to(torch.bfloat16))


def _bf16_step(module, batch):
    module.zero_grad(set_to_none=True)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        prepared = module.prepare_batch(batch)
        loss_actor, loss_critic, metrics = module.compute_losses(prepared, torch.Generator().manual_seed(3))
    (loss_actor + loss_critic).backward()
    grads = {n: p.grad.clone() for n, p in module.named_parameters() if p.grad is not None}
    return prepared["observation"].dtype, (loss_actor, loss_critic), metrics, grads


@pytest.mark.parametrize("overrides", [
    ("algo.critic_objective=td",), ("algo.critic_objective=mc",),
    ("algo.encoder=resnet18",),
    ("algo.encoder=resnet18", "algo.encoder_weights=imagenet.pt"),  # standardises its inputs: they stay fp32
])
def test_bf16_images_change_the_bytes_moved_not_a_single_number(overrides):
    """`perf.bf16_images` under bf16 autocast: with cropping on, the losses, metrics and every gradient are
    bitwise those of fp32 images, which autocast casts to bf16 at the first convolution."""
    # 32 px for the ResNet: at 16 px its last stage is 1x1, where oneDNN's bf16 weight gradient of the padded 3x3
    # convolution is not even repeatable (garbage in the taps that see only padding; not so from 32 px on)
    size = 32 if "algo.encoder=resnet18" in overrides else SIZE
    g = torch.Generator().manual_seed(0)
    batch = {k: torch.randint(0, 256, (B, size, size, 3), generator=g, dtype=torch.uint8)
             for k in ("observation", "next_observation", "goal")} | {"action": torch.rand(B, A, generator=g) * 2 - 1}
    runs = {}
    for on in (False, True):
        cfg = load_config(["experiment=smoke", "algo.mlp_width=8", "algo.mlp_depth=1", "algo.cnn_channels=[4,4,4]",
                           "algo.augment_prob=1.0", f"perf.bf16_images={str(on).lower()}", *overrides])
        torch.manual_seed(0)
        runs[on] = _bf16_step(StableCRL(to_container(cfg), (size, size, 3), A, [-1.0] * A, [1.0] * A), batch)
    standardised = "algo.encoder_weights=imagenet.pt" in overrides
    assert runs[False][0] == torch.float32 and runs[True][0] == (torch.float32 if standardised else torch.bfloat16)
    for off_value, on_value in zip(runs[False][1], runs[True][1], strict=True):
        assert torch.equal(off_value, on_value)
    assert runs[False][2].keys() == runs[True][2].keys() and runs[False][3].keys() == runs[True][3].keys()
    for key in runs[False][2]:
        assert torch.equal(runs[False][2][key], runs[True][2][key]), key
    for name in runs[False][3]:
        assert torch.equal(runs[False][3][name], runs[True][3][name]), name


def test_bf16_images_only_under_bf16_autocast():
    m, batch = tiny_module("perf.bf16_images=true"), uint8_batch()
    assert m.prepare_batch(batch)["observation"].dtype == torch.float32  # fp32 training: no autocast
    with torch.autocast("cpu", dtype=torch.float16):
        assert m.prepare_batch(batch)["observation"].dtype == torch.float32
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert m.prepare_batch(batch)["observation"].dtype == torch.bfloat16
        assert m.prepare_batch(batch)["action"].dtype == torch.float32


def _losses_and_gradients(m, batch, bf16: bool):
    m.zero_grad(set_to_none=True)
    with torch.autocast(batch["observation"].device.type, dtype=torch.bfloat16, enabled=bf16):
        loss_actor, loss_critic, _ = m.compute_losses(batch, m._generator(_TRAIN_STREAM, 0))
    (loss_actor + loss_critic).backward()
    grads = {n: p.grad.double().flatten() for n, p in m.named_parameters() if p.grad is not None}
    m.zero_grad(set_to_none=True)
    return loss_actor.item(), loss_critic.item(), grads


def _cosine(a, b):
    return float(a @ b / (a.norm() * b.norm()))


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(
    not torch.cuda.is_available(), reason="no CUDA device"))])
@pytest.mark.parametrize("objective", ["td", "mc"])
def test_under_bf16_autocast_the_losses_are_fp32s_and_the_gradients_point_where_fp32s_do(objective, device):
    """The fast path's bf16 against fp32 on one batch, identical weights, at the cold initialisation (D4), where
    bf16 once failed: every logit is ~1e-24, and the TD gradient on a negative is 0.99 * (-0.5) + 0.5, a difference
    bf16 kept one bit of (weight cosines 0.02-0.17). Losses, logits and the critic's final layers now run in fp32.
    The final layers' biases are left out: their gradient is the batch sum of dL/dphi, zero up to rounding in
    either precision (docs/performance.md)."""
    cfg = load_config(["experiment=default", f"algo.critic_objective={objective}", "algo.mlp_width=64",
                       "perf.share_encodings=true"])
    torch.manual_seed(0)
    m = StableCRL(to_container(cfg), (48, 48, 3), A, [-1.0] * A, [1.0] * A).to(device)
    g = torch.Generator().manual_seed(0)
    batch = {k: torch.rand(16, 3, 48, 48, generator=g).to(device) for k in ("observation", "next_observation", "goal")}
    batch["action"] = (torch.rand(16, A, generator=g) * 2 - 1).to(device)
    actor32, critic32, grads32 = _losses_and_gradients(m, batch, bf16=False)
    actor16, critic16, grads16 = _losses_and_gradients(m, batch, bf16=True)
    assert actor16 == pytest.approx(actor32, rel=1e-4) and critic16 == pytest.approx(critic32, rel=1e-4)
    for net in ("actor.", "critic."):
        names = [n for n in grads32 if n.startswith(net)]
        whole = _cosine(torch.cat([grads32[n] for n in names]), torch.cat([grads16[n] for n in names]))
        assert whole > 0.99, (net, whole)
    final_layers = {f"critic.{head}.{k}.{len(m.critic.phi[0]) - 1}" for head in ("phi", "psi")
                    for k in range(len(m.critic.phi))}
    for name, grad in grads32.items():
        if not (name.endswith(".bias") and name.removesuffix(".bias") in final_layers):
            assert _cosine(grad, grads16[name]) > 0.95, name


def test_state_observations_use_mlp_encoders_standardised_by_the_data():
    cfg = load_config(["experiment=smoke", "task.obs=state", "algo.state_encoder=[16,8]"])
    m = StableCRL(to_container(cfg), (4,), A, [-1.0] * A, [1.0] * A,
                  state_stats={"mean": [1.0, 2.0, 3.0, 4.0], "std": [2.0, 2.0, 2.0, 2.0]})
    assert not m.images and m.critic.encoder.out_dim == 8
    torch.testing.assert_close(m.actor.encoder.mean, torch.tensor([1.0, 2.0, 3.0, 4.0] * 2))  # obs and goal stacked
    g = torch.Generator().manual_seed(0)
    batch = {k: torch.randn(B, 4, generator=g) for k in ("observation", "next_observation", "goal")}
    batch["action"] = torch.rand(B, A, generator=g)
    prepared = m.prepare_batch(batch)
    torch.testing.assert_close(prepared["observation"], batch["observation"])  # states pass as they are
    loss_actor, loss_critic, _ = m.compute_losses(prepared, torch.Generator().manual_seed(0))
    assert torch.isfinite(loss_actor) and torch.isfinite(loss_critic)
    # standardisation happens inside the encoder, with the statistics it was built with
    x = torch.tensor([[3.0, 4.0, 5.0, 6.0]])
    torch.testing.assert_close(m.critic.encoder(x), m.critic.encoder.net(torch.tensor([[1.0, 1.0, 1.0, 1.0]])))


def test_validation_logs_the_critic_loss_from_the_validation_stream_and_the_bc_loss_of_the_unaugmented_mean():
    m = tiny_module("algo.augment_prob=1.0")  # augmentation must not reach the validation metrics
    perturb_(m.target_critic)
    batch = uint8_batch(seed=3)
    trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_progress_bar=False,
                        enable_model_summary=False)
    logged = trainer.validate(m, dataloaders=torch.utils.data.DataLoader([batch], batch_size=None), verbose=False)[0]

    prepared = m.prepare_batch(batch)
    next_noise = torch.randn(B, A, generator=m._generator(_VAL_STREAM, 0))  # the TD target's a' is the only draw
    critic_loss, _ = expected_td_critic_loss(m, prepared, next_noise)
    with torch.no_grad():
        bc = -sum(gaussian_log_prob(policy_mean(m.actor, prepared["observation"][i], prepared["goal"][i]),
                                    prepared["action"][i], m.algo.policy_std) for i in range(B)) / B
    assert logged["val/critic/loss"] == pytest.approx(critic_loss, rel=1e-5)
    assert logged["val/actor/bc_loss"] == pytest.approx(bc, rel=1e-5)
    assert {"val/critic/binary_accuracy", "val/critic/categorical_accuracy"} <= set(logged)


def test_validation_under_the_mc_objective_contrasts_with_the_relabelled_goals():
    m = tiny_module("algo.critic_objective=mc", "algo.augment_prob=1.0")
    batch = uint8_batch(seed=4)
    trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_progress_bar=False,
                        enable_model_summary=False)
    logged = trainer.validate(m, dataloaders=torch.utils.data.DataLoader([batch], batch_size=None), verbose=False)[0]
    expected, _ = expected_mc_critic_loss(m, m.prepare_batch(batch))
    assert logged["val/critic/loss"] == pytest.approx(expected, rel=1e-5)


def test_a_module_for_data_takes_its_shapes_bounds_and_statistics_from_the_datamodule():
    from types import SimpleNamespace

    cfg = load_config(["experiment=smoke", "task.obs=state", "algo.state_encoder=[16]"])
    data = SimpleNamespace(obs_shape=(4,), action_dim=A,
                           dataset=SimpleNamespace(meta={"action_space": {"low": [-2.0, -3.0], "high": [2.0, 3.0]}}),
                           action_stats={"mean": [0.5, -0.5], "std": [2.0, 4.0]},
                           state_stats={"mean": [1.0, 2.0, 3.0, 4.0], "std": [1.0, 1.0, 1.0, 1.0]})
    m = StableCRL.for_data(cfg, data)
    assert (m.hparams.obs_shape, m.hparams.action_dim) == ((4,), A)
    assert (m.hparams.action_low, m.hparams.action_high) == ([-2.0, -3.0], [2.0, 3.0])
    torch.testing.assert_close(m.prepare_batch({"observation": torch.zeros(1, 4), "next_observation": torch.zeros(1, 4),
                                                "goal": torch.zeros(1, 4), "action": torch.tensor([[2.5, 3.5]])}
                                               )["action"], torch.tensor([[1.0, 1.0]]))
    torch.testing.assert_close(m.critic.encoder.mean, torch.tensor([1.0, 2.0, 3.0, 4.0]))
    # the statistics travel in the hyperparameters, so a module rebuilt from a checkpoint standardises alike
    assert (m.hparams.action_stats, m.hparams.state_stats) == (data.action_stats, data.state_stats)
    torch.testing.assert_close(StableCRL(**m.hparams).action_std, m.action_std)


def test_hparams_rebuild_the_same_module():
    """What checkpoint loading does: StableCRL(**hparams) with the values the module was built from."""
    m = tiny_module()
    rebuilt = StableCRL(**m.hparams)
    assert dict(rebuilt.hparams) == dict(m.hparams)
    assert (m.hparams.obs_shape, m.hparams.action_dim) == ((SIZE, SIZE, 3), A)
    assert (m.hparams.action_low, m.hparams.action_high, m.hparams.kind) == ([-1.0] * A, [1.0] * A, "stable_crl")
    assert m.hparams.config == to_container(load_config(["experiment=smoke"])) | {"algo": m.hparams.config["algo"]}
    assert m.hparams.action_stats is None and m.hparams.state_stats is None
    assert rebuilt.state_dict().keys() == m.state_dict().keys()


@pytest.mark.parametrize("precision, fast, fallback, expected", [
    ("bf16-mixed", False, True, "32-true"),  # emulated bf16: fp32 instead
    ("bf16-true", False, True, "32-true"),
    ("bf16-mixed", True, True, "bf16-mixed"),  # a fast bf16 path: what was asked
    ("bf16-mixed", False, False, "bf16-mixed"),  # perf.bf16_fallback=false forces bf16
    ("32-true", False, True, "32-true"),
    ("16-mixed", False, True, "16-mixed"),  # only bf16 falls back
])
def test_effective_precision_falls_back_only_from_bf16_without_a_fast_path(monkeypatch, precision, fast, fallback,
                                                                            expected):
    import crl.perf

    monkeypatch.setattr(crl.perf, "native_bf16", lambda device: fast)
    ran, why = crl.perf.effective_precision(precision, torch.device("cpu"), fallback)
    assert ran == expected and (why is None) == (ran == precision)


def test_native_bf16_reads_the_device():
    import crl.perf

    assert crl.perf.native_bf16(torch.device("cpu")) == torch.ops.mkldnn._is_mkldnn_bf16_supported()
    assert crl.perf.native_bf16(torch.device("meta"))  # cannot tell: what was asked runs
