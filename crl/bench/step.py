"""Timing one configuration: the project's full training loop, and the bare eager reference step.

The full loop is what `crl.train` runs — a dataset on disk, the sampler and DataLoader, the Lightning module with
its `perf` settings — on a synthetic dataset of random frames in the project's format. The reference is the
same networks and losses written plainly in eager PyTorch the way the authors' trainer runs them (every forward
pass of its own, the batch already in memory, no Lightning, no data loader), so the ratio of the two says what
the project's loop costs or saves.
"""

from __future__ import annotations

import math
import tempfile
import time
from contextlib import contextmanager, nullcontext
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F


def synthetic_dataset(path: Path, image_size: int, action_dim: int, state_dim: int = 12, episodes: int = 40,
                      length: int = 50) -> Path:
    from crl.data.format import DatasetWriter

    rng = np.random.default_rng(0)
    with DatasetWriter(path, task="synthetic", image_size=image_size, state_dim=state_dim,
                       action_low=-np.ones(action_dim), action_high=np.ones(action_dim)) as writer:
        for _ in range(episodes):
            writer.add_episode(image=rng.integers(0, 256, (length, image_size, image_size, 3), dtype=np.uint8),
                               state=rng.normal(size=(length, state_dim)),
                               action=rng.uniform(-1, 1, (length, action_dim)))
    return path


@contextmanager
def temporary_synthetic_dataset(image_size: int, action_dim: int):
    """`synthetic_dataset` in a temporary folder that is removed on exit: what a timed configuration learns from."""
    with tempfile.TemporaryDirectory() as tmp:
        yield synthetic_dataset(Path(tmp) / "data", image_size, action_dim)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()  # a CPU-GPU sync point, only here in the benchmark


def time_full_loop(cfg, data_path: Path, steps: int, warmup: int, callbacks: list | None = None) -> dict[str, float]:
    """ms per training step of `crl.train`'s loop for `cfg.algo.method` (stable CRL or a baseline), and the share of
    each step spent outside the module's `training_step` (fetching the batch from the DataLoader, Lightning's
    bookkeeping). `callbacks` join the trainer's (`suite=profile` profiles the timed steps with one)."""
    import lightning as L

    from crl.algorithms import module_class
    from crl.data.datamodule import GoalDataModule
    from crl.loggers import quiet_lightning
    from crl.perf import apply_thread_settings, build_at_effective_precision

    quiet_lightning()

    class Timer(L.Callback):
        def __init__(self):
            self.starts: list[float] = []
            self.ends: list[float] = []

        def on_train_batch_start(self, trainer, *args):
            _sync(trainer.strategy.root_device)
            self.starts.append(time.perf_counter())

        def on_train_batch_end(self, trainer, *args):
            _sync(trainer.strategy.root_device)
            self.ends.append(time.perf_counter())

    apply_thread_settings(cfg.perf)
    dm = GoalDataModule.from_config(data_path, cfg, val_fraction=0.0, val_batches=0)
    module = module_class(cfg.algo.method).for_data(cfg, dm)
    timer = Timer()

    def construct():
        return L.Trainer(max_steps=warmup + steps + 1, accelerator=cfg.trainer.accelerator, devices=1,
                         precision=cfg.trainer.precision, logger=False, callbacks=[timer, *(callbacks or [])],
                         enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                         limit_val_batches=0)

    # time what `crl.train` would run here; the reference step then runs at the precision this one ran at
    trainer = build_at_effective_precision(cfg, construct)
    trainer.fit(module, datamodule=dm)
    starts, ends = np.array(timer.starts), np.array(timer.ends)
    per_step = np.diff(starts)[warmup:warmup + steps]  # start to next start: everything a step costs
    compute = (ends - starts)[warmup:warmup + steps]
    # the median: robust to the odd slow step (garbage collection, a checkpoint of the OS)
    return {"ms": 1000 * float(np.median(per_step)), "ms_mean": 1000 * float(per_step.mean()),
            "outside_share": float(1 - compute.sum() / per_step.sum()), "device": str(trainer.strategy.root_device)}


def time_batch_assembly(cfg, data_path: Path, batches: int, warmup: int = 2) -> dict[str, float]:
    """ms to assemble one training batch (sampled transitions, relabelled goals, uint8 frames) in one process, as
    the DataLoader does with `data.num_workers=0`, between two training steps. On a device whose step is shorter,
    `data.num_workers` worker processes hide it."""
    from crl.data.datamodule import GoalDataModule

    dm = GoalDataModule.from_config(data_path, cfg, val_fraction=0.0, val_batches=0)
    dm.setup("fit")
    stream = dm._stream(dm.train_episodes, 0, 0, None)
    for step in range(warmup):
        stream.batch(10**6 + step)
    start = time.perf_counter()
    for step in range(batches):
        batch = stream.batch(step)
    ms = 1000 * (time.perf_counter() - start) / batches
    return {"ms": ms, "megabytes": sum(v.numel() * v.element_size() for v in batch.values()) / 1e6}


def reference_step_fn(cfg, obs_shape: tuple[int, ...], action_dim: int, device: torch.device):
    """The bare eager reference: a closure running one step on an in-memory batch, and its networks.

    Written as the authors' trainer does it (their `train_from_torch`): critic logits, TD target with a fresh
    policy sample, actor loss on augmented and original inputs, each through its own forward pass; then the actor
    step, the critic step and the Polyak update. bf16 (`trainer.precision=bf16-mixed`) wraps the forward passes
    in autocast, nothing else.
    """
    import copy

    from crl.augment import maybe_random_crop
    from crl.networks import build_networks

    a = cfg.algo
    actor, critic = build_networks(a, obs_shape, action_dim)
    actor, critic = actor.to(device), critic.to(device)
    target = copy.deepcopy(critic).requires_grad_(False)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=a.actor_lr)
    critic_opt = torch.optim.Adam(critic.parameters(), lr=a.critic_lr)
    bf16 = "bf16" in cfg.trainer.precision
    td = a.critic_objective.value == "td"
    images = len(obs_shape) == 3

    def q_values(net, obs, action, goal):  # (B, B, K): every observation-action against every goal
        phi = torch.stack([h(torch.cat([net.encoder(obs), action], -1)) for h in net.phi], 1)
        psi = torch.stack([h(net.encoder(goal)) for h in net.psi], 1)
        return torch.einsum("ikd,jkd->ijk", phi, psi)

    def step(batch: dict[str, torch.Tensor], generator: torch.Generator) -> None:
        obs, action, next_obs, goal = (batch[k] for k in ("observation", "action", "next_observation", "goal"))
        b = obs.shape[0]
        eye = torch.eye(b, device=device)
        context = torch.autocast(device.type, dtype=torch.bfloat16) if bf16 else nullcontext()
        with context:
            # critic
            logits = q_values(critic, obs, action, next_obs if td else goal).float()
            if td:
                rolled = torch.roll(torch.arange(b, device=device), -1)
                rand_goal = next_obs[rolled]
                mean = actor(next_obs, rand_goal)
                next_action = mean + a.policy_std * torch.randn(mean.shape, generator=generator, device=device)
                next_q = torch.sigmoid(q_values(target, next_obs, next_action, rand_goal).float())
                next_v = torch.diag(next_q.min(-1).values).detach()
                w = (next_v / (1 - next_v)).clamp(0, a.max_importance_weight)
                pos = torch.diagonal(logits).permute(1, 0)
                neg = logits[torch.arange(b), rolled]
                critic_loss = ((1 - a.discount) * F.binary_cross_entropy_with_logits(pos, torch.ones_like(pos),
                                                                                      reduction="none")
                               + a.discount * w[:, None] * F.binary_cross_entropy_with_logits(
                                   neg, torch.ones_like(neg), reduction="none")
                               + F.binary_cross_entropy_with_logits(neg, torch.zeros_like(neg), reduction="none"))
                critic_loss = critic_loss.mean()
            else:
                labels = eye[..., None].expand_as(logits)
                weights = (eye + (1 - eye) / (b - 1))[..., None]
                critic_loss = (weights * F.binary_cross_entropy_with_logits(logits, labels, reduction="none")).mean()
            # actor
            aug_obs, aug_goal = (maybe_random_crop(obs, goal, a.augment_prob, a.augment_pad, generator) if images
                                 else (obs, goal))
            mean, aug_mean = actor(obs, goal).float(), actor(aug_obs, aug_goal).float()
            sampled = mean + a.policy_std * torch.randn(mean.shape, generator=generator, device=device)
            q_action = torch.diag(q_values(critic, obs, sampled, goal).float().min(-1).values)
            log_prob = (-((action - aug_mean) ** 2) / (2 * a.policy_std**2) - math.log(a.policy_std)
                        - 0.5 * math.log(2 * math.pi)).sum(-1)
            actor_loss = (a.bc_coef * -log_prob + (1 - a.bc_coef) * -q_action).mean()
        actor_opt.zero_grad()
        actor_loss.backward()
        actor_opt.step()
        critic_opt.zero_grad()
        critic_loss.backward()
        critic_opt.step()
        with torch.no_grad():
            for t, p in zip(target.parameters(), critic.parameters(), strict=True):
                t.lerp_(p, a.target_tau)

    return step


def time_reference_step(cfg, obs_shape: tuple[int, ...], action_dim: int, steps: int, warmup: int,
                        device: str | torch.device = "cpu") -> dict[str, float]:
    """ms per bare eager step on one batch already on the device (fp32, or bf16 autocast)."""
    from crl.perf import apply_thread_settings

    apply_thread_settings(cfg.perf)
    device = torch.device(device)
    step = reference_step_fn(cfg, obs_shape, action_dim, device)
    g = torch.Generator(device=device).manual_seed(0)
    b = cfg.data.batch_size
    if len(obs_shape) == 3:
        h, w, c = obs_shape
        make = lambda: torch.rand(b, c, h, w, generator=g, device=device)  # noqa: E731
    else:
        make = lambda: torch.randn(b, obs_shape[0], generator=g, device=device)  # noqa: E731
    batch = {"observation": make(), "next_observation": make(), "goal": make(),
             "action": torch.rand(b, action_dim, generator=g, device=device) * 2 - 1}
    times = []
    for i in range(warmup + steps):
        _sync(device)
        t = time.perf_counter()
        step(batch, g)
        _sync(device)
        if i >= warmup:
            times.append(time.perf_counter() - t)
    return {"ms": 1000 * float(np.median(times)), "ms_mean": 1000 * float(np.mean(times))}


def latency(path: str, repeats: int = 500, warmup: int = 20) -> dict[str, float]:
    """Batch-1 `select_action` latency of a checkpoint or exported policy, in milliseconds."""
    from crl.policy import load_policy

    policy = load_policy(path)
    rng = np.random.default_rng(0)
    obs, goal = (policy.example_input(rng) for _ in range(2))
    times = []
    for i in range(warmup + repeats):
        t = time.perf_counter()
        policy.select_action(obs, goal)
        if i >= warmup:
            times.append(1000 * (time.perf_counter() - t))
    ms = np.array(times)
    return {"median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)), "mean_ms": float(ms.mean()),
            "threads": torch.get_num_threads(), "repeats": repeats}
