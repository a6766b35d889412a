"""The fast path: settings that change how fast a step runs, never what it computes (bf16 aside).

Each is a `perf.*` config value (the `perf=` group sets them together: `perf=fp32` is the authors' setting, `perf=fast`
every piece that measured faster; docs/performance.md has the table):

- `trainer.precision=bf16-mixed`: autocast (AMX on recent x86 CPUs, tensor cores on GPUs), fp32 master weights;
  the losses, logits and TD weights are computed in fp32 (`crl.losses`).
- `perf.share_encodings`: the critic encodes the observation once for both losses (the actor's Q term takes it
  as a constant).
- `perf.bf16_images`: under bf16 autocast the uint8 images are scaled straight to bf16, the values autocast would
  give the first convolution, so stacking and random-cropping them move half the bytes (exact).
- `perf.channels_last`: NHWC convolutions (the uint8 NHWC batches become channels-last tensors without a copy).
- `perf.compile`: `torch.compile` of each network piece (encoders and MLP heads), in place, so checkpoints keep
  their parameter names.
- `perf.adam`: `default`, `foreach` (one kernel per group of tensors) or `fused` Adam.
- `perf.threads`: torch's intra-op threads (null: torch's default, one per core).
- `perf.bf16_fallback`: a bf16 precision becomes fp32 on a device without a fast bf16 path
  (`effective_precision`). There bf16 is emulated: on a 2-core AVX2 CPU the default experiment's step ran 16x
  slower in bf16 than in fp32 (docs/performance.md), so `perf=fast` would have been the slow path.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

_DEFAULT_THREADS = torch.get_num_threads()


def apply_thread_settings(perf: Any) -> None:
    """torch's intra-op threads: `perf.threads`, or torch's own default (set again, since an earlier call in
    this process may have changed it)."""
    torch.set_num_threads(int(perf.threads) if perf.threads else _DEFAULT_THREADS)


def native_bf16(device: torch.device) -> bool:
    """Whether `device` has a fast bf16 path for matmuls and convolutions. On a CPU, PyTorch sends them to oneDNN
    only where the CPU has AVX512 (bf16 in hardware with AVX512-BF16 or AMX); on an AVX2 CPU they fall back to a
    generic kernel many times slower than fp32. On CUDA: tensor-core bf16, from Ampere (compute capability 8.0) on.
    Where it cannot tell, it answers True, so that what was asked runs."""
    try:
        if device.type == "cpu":
            return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())
        if device.type == "cuda":
            return torch.cuda.get_device_capability(device) >= (8, 0)
    except (AttributeError, RuntimeError):
        pass
    return True


def effective_precision(precision: str, device: torch.device, fallback: bool) -> tuple[str, str | None]:
    """The Lightning precision a run uses on `device`, and why it differs from `precision` (None if it does not):
    with `perf.bf16_fallback`, a bf16 precision on a device without a fast bf16 path becomes 32-true."""
    if fallback and str(precision).startswith("bf16") and not native_bf16(device):
        return "32-true", (f"trainer.precision={precision} falls back to 32-true: the {device.type} device has no "
                           f"fast bf16 path, so bf16 would be emulated, many times slower than fp32 "
                           f"(perf.bf16_fallback=false forces bf16)")
    return precision, None


def build_at_effective_precision(cfg: Any, construct):
    """`construct()` (a Lightning Trainer built from `cfg.trainer.precision`), rebuilt at 32-true when
    `effective_precision` says so for the device Lightning chose; `cfg` then records the precision that runs. The
    device is Lightning's choice (accelerator=auto), known only once a Trainer exists."""
    trainer = construct()
    precision, why = effective_precision(cfg.trainer.precision, trainer.strategy.root_device, cfg.perf.bf16_fallback)
    if why:
        print(why, flush=True)
        cfg.trainer.precision = precision
        trainer = construct()
    return trainer


def adam_kwargs(perf: Any) -> dict[str, bool]:
    impl = getattr(perf.adam, "value", perf.adam)
    if impl == "fused":
        return {"fused": True}
    if impl == "foreach":
        return {"foreach": True}
    return {}


def _pieces(module: nn.Module) -> list[nn.Module]:
    """The networks' compute pieces: every encoder and MLP head of the actor, critic and target critic, and of a
    baseline's value networks and their targets."""
    nets = [getattr(module, name, None) for name in ("actor", "critic", "target_critic")]
    for group in ("values", "targets"):
        nets.extend(getattr(module, group, {}).values())
    pieces = []
    for net in (n for n in nets if n is not None):
        pieces.append(net.encoder)
        if hasattr(net, "mean_head"):
            pieces.append(net.mean_head)
        for group in ("phi", "psi", "heads"):
            pieces.extend(getattr(net, group, []))
    return pieces


def optimise_networks(module: nn.Module, perf: Any) -> None:
    """Apply `perf.channels_last` and `perf.compile` to a module's networks (once; later calls do nothing)."""
    if getattr(module, "_perf_applied", False):
        return
    module._perf_applied = True
    if perf.channels_last:
        for piece in _pieces(module):
            if any(isinstance(m, nn.Conv2d) for m in piece.modules()):
                piece.to(memory_format=torch.channels_last)
    if perf.compile:
        for piece in _pieces(module):
            piece.compile(dynamic=False)
