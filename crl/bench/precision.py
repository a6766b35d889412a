"""Does bf16 autocast compute the critic's gradient that fp32 computes? One fixed batch, identical weights.

    python -m crl.bench suite=precision [experiment=... task=... algo.*=...] [bench.steps=50] [bench.out=file.json]

On one batch of the run's dataset (collected into the cache if missing) it computes the critic loss's gradient in
fp32 and under bf16 autocast, on the GPU where the run would train on one (`trainer.accelerator`) and else on the
CPU, at initialisation and again after `bench.steps` fp32 training steps, and prints per parameter tensor the
gradient norm and the cosine between the two, and for each intermediate activation of the critic (encoder features,
every hidden layer, phi and psi):

- `act_diff`: the share of the activation's energy that differs between samples, 1 - B |mean_b x_b|^2 / sum_b
  |x_b|^2. bf16 keeps about 3 significant digits (relative error 2^-9), so a share much below 1e-5 means the
  per-sample differences are below bf16's resolution of the common part, and rounding erases them;
- `grad_common`: the share of the gradient w.r.t. that activation that is common to all samples, B |mean_b g_b|^2
  / sum_b |g_b|^2; the rest is what tells samples apart;
- `cos_diff`: the cosine between fp32's and bf16's gradient once the common part is removed.
"""

from __future__ import annotations

import json
from contextlib import nullcontext
from pathlib import Path

import torch
from torch import nn

from crl.module import _TRAIN_STREAM


def _capture(critic: nn.Module) -> tuple[list, list]:
    """Forward hooks recording (name, output) of the critic's encoder, hidden layers and heads."""
    records: list[tuple[str, torch.Tensor]] = []
    handles = []
    watched = {"encoder": critic.encoder}
    for group in ("phi", "psi"):
        for k, head in enumerate(getattr(critic, group)):
            watched[f"{group}[{k}]"] = head
            for i, layer in enumerate(head):
                if not isinstance(layer, nn.Linear):
                    watched[f"{group}[{k}].{i}:{type(layer).__name__}"] = layer

    def hook(name):
        def record(_module, _inputs, output):
            if output.requires_grad:
                output.retain_grad()
                records.append((name, output))
        return record

    for name, module in watched.items():
        handles.append(module.register_forward_hook(hook(name)))
    return records, handles


def _share_common(x: torch.Tensor) -> float:
    x = x.detach().double().flatten(1)  # (B, features)
    mean = x.mean(0)
    return float(len(x) * mean.pow(2).sum() / x.pow(2).sum().clamp_min(1e-300))


def _cos(a: torch.Tensor, b: torch.Tensor) -> float:
    # float64: cold-init gradients (~1e-24) would underflow when squared in fp32
    a, b = a.detach().double().flatten(), b.detach().double().flatten()
    return float(a @ b / (a.norm() * b.norm()).clamp_min(1e-300))


def critic_gradients(module, batch: dict, bf16: bool, seed: int = 0) -> dict:
    """The critic loss's parameter gradients and captured activations/gradients for one batch."""
    module.zero_grad(set_to_none=True)
    records, handles = _capture(module.critic)
    try:
        device = batch["observation"].device
        context = torch.autocast(device.type, dtype=torch.bfloat16) if bf16 else nullcontext()
        with context:
            _, loss_critic, metrics = module.compute_losses(batch, torch.Generator(device).manual_seed(seed))
        loss_critic.backward()
    finally:
        for handle in handles:
            handle.remove()
    grads = {name: p.grad.detach().clone() for name, p in module.critic.named_parameters() if p.grad is not None}
    seen: dict[str, int] = {}
    activations = {}
    for name, out in records:
        if out.grad is None:
            continue
        seen[name] = seen.get(name, 0) + 1
        activations[f"{name}#{seen[name]}"] = (out.detach().double(), out.grad.detach().double())
    module.zero_grad(set_to_none=True)
    return {"loss": float(loss_critic.detach()), "grads": grads, "activations": activations,
            "logits_gap": float(metrics["critic/logits_pos"] - metrics["critic/logits_neg"])}


def compare(module, batch: dict) -> dict:
    fp32, bf16 = critic_gradients(module, batch, False), critic_gradients(module, batch, True)
    params = [{"tensor": name, "grad_norm": float(g.double().norm()), "cos": _cos(g, bf16["grads"][name])}
              for name, g in fp32["grads"].items()]
    acts = []
    for name, (x, g) in fp32["activations"].items():
        if name not in bf16["activations"]:
            continue
        xb, gb = bf16["activations"][name]
        flat = lambda t: t.flatten(1)  # noqa: E731
        diff32, diff16 = flat(g) - flat(g).mean(0), flat(gb) - flat(gb).mean(0)
        acts.append({"activation": name, "act_diff": 1 - _share_common(flat(x)),
                     "act_diff_bf16": 1 - _share_common(flat(xb)), "grad_common": _share_common(flat(g)),
                     "cos": _cos(g, gb), "cos_diff": _cos(diff32, diff16)})
    return {"loss_fp32": fp32["loss"], "loss_bf16": bf16["loss"], "logits_gap_fp32": fp32["logits_gap"],
            "logits_gap_bf16": bf16["logits_gap"], "params": params, "activations": acts}


def _print(title: str, report: dict) -> None:
    print(f"\n== {title}: critic loss fp32 {report['loss_fp32']:.6f}, bf16 {report['loss_bf16']:.6f}; "
          f"logit gap (pos - neg) fp32 {report['logits_gap_fp32']:.3g}, bf16 {report['logits_gap_bf16']:.3g}")
    print(f"{'parameter':48s} {'|grad| fp32':>12s} {'cos(fp32, bf16)':>16s}")
    for row in report["params"]:
        print(f"{row['tensor']:48s} {row['grad_norm']:12.3e} {row['cos']:16.4f}")
    print(f"\n{'activation':34s} {'act_diff':>10s} {'(bf16)':>10s} {'grad_common':>12s} {'cos':>8s} {'cos_diff':>9s}")
    for row in report["activations"]:
        print(f"{row['activation']:34s} {row['act_diff']:10.2e} {row['act_diff_bf16']:10.2e} "
              f"{row['grad_common']:12.4f} {row['cos']:8.4f} {row['cos_diff']:9.4f}")


def run(cfg, steps: int = 50, out: str | None = None) -> dict:
    import lightning as L

    from crl.data.datamodule import GoalDataModule
    from crl.module import StableCRL
    from crl.tasks import ensure_dataset

    L.seed_everything(cfg.seed, verbose=False)
    dm = GoalDataModule.from_config(ensure_dataset(cfg), cfg, val_fraction=0.0, val_batches=0)
    # a GPU where the run would use one (its bf16 is tensor-core bf16, not the CPU's), else the CPU
    device = torch.device("cuda" if cfg.trainer.accelerator in ("auto", "gpu", "cuda") and torch.cuda.is_available()
                          else "cpu")
    module = StableCRL.for_data(cfg, dm).to(device)
    stream = dm._stream(dm.train_episodes, 0, 0, None)

    def batch_at(step: int) -> dict:
        return module.prepare_batch({k: v.to(device) for k, v in stream.batch(step).items()})

    batch = batch_at(10**6)  # a batch the training steps below never see
    results = {"config": {"batch_size": cfg.data.batch_size, "mlp": [cfg.algo.mlp_width, cfg.algo.mlp_depth],
                          "objective": cfg.algo.critic_objective.value, "task": cfg.task.name, "device": str(device)}}
    print(f"device: {device}")
    results["init"] = compare(module, batch)
    _print("at initialisation", results["init"])
    actor_opt, critic_opt = module.configure_optimizers()
    for step in range(steps):
        loss_actor, loss_critic, _ = module.compute_losses(batch_at(step), module._generator(_TRAIN_STREAM, step))
        for opt in (actor_opt, critic_opt):
            opt.zero_grad(set_to_none=True)
        (loss_actor + loss_critic).backward()
        actor_opt.step()
        critic_opt.step()
        if module.td:
            module.update_target()
    results[f"after_{steps}_fp32_steps"] = compare(module, batch)
    _print(f"after {steps} fp32 steps", results[f"after_{steps}_fp32_steps"])
    if out:
        Path(out).write_text(json.dumps(results, indent=1))
    return results
