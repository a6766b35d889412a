"""`python -m crl.bench suite=profile [overrides]`: where one configuration's training step spends its time.

The project's full training loop (the one `python -m crl.bench` times) runs under `torch.profiler` for
`bench.steps` steps after `bench.warmup`, and each operator's own time (self time: an operator's children are
counted in their own rows) is summed into the kinds of work a step does, so that a speed-up can be aimed at what
costs most: a step whose convolutions take half its time cannot get more than twice as fast from anything else. On
a CUDA device the kinds add up device time (the kernels), on a CPU the operators' CPU time.
"""

from __future__ import annotations

import re
from collections import defaultdict
from pathlib import Path

# (kind, operator-name pattern), the first match wins; what matches none is "other".
KINDS: tuple[tuple[str, str], ...] = (
    ("convolution backward", r"conv.*backward|backward.*conv"),
    ("convolution forward", r"convolution|conv\d|conv_"),
    ("matrix products (MLPs, logits)", r"::(mm|addmm|bmm|baddbmm|addbmm|matmul|linear|einsum|_addmm_activation)\b"),
    ("copies and dtype casts", r"::(copy_|_to_copy|to|clone|contiguous|_copy_from\w*)\b"),
    ("concatenate, pad, gather (stacking, random crop)", r"::(cat|stack|index\w*|gather|\w*pad\w*|roll|narrow_copy)\b"),
    ("normalisation", r"norm"),
    ("optimiser and Polyak update", r"optim|adam|_foreach|lerp"),
    ("data loading", r"dataloader|enumerate\("),
    ("activations and other elementwise", r"::(relu\w*|threshold\w*|clamp\w*|add\w*|sub\w*|mul\w*|div\w*|sigmoid\w*|"
                                          r"exp\w*|log\w*|neg|where|fill_|zero_|sum|mean|min|max|softplus\w*|sqrt\w*|rsqrt\w*|pow\w*)\b"),
)


def kind_of(name: str) -> str:
    """The kind of work an operator (a profiler event name such as "aten::convolution_backward") is."""
    lowered = name.lower()
    for kind, pattern in KINDS:
        if re.search(pattern, lowered):
            return kind
    return "other"


def breakdown(events, steps: int, device: bool = False) -> dict:
    """ms per step of each kind, and the ten costliest operators, from `torch.profiler`'s `key_averages()`.

    `device`: sum device (CUDA) self time rather than CPU self time."""
    def own_us(event) -> float:
        if device:
            return float(getattr(event, "self_device_time_total", getattr(event, "self_cuda_time_total", 0.0)))
        return float(event.self_cpu_time_total)

    by_kind: dict[str, float] = defaultdict(float)
    ops = []
    for event in events:
        us = own_us(event)
        by_kind[kind_of(event.key)] += us
        ops.append((event.key, us, event.count))
    total = sum(by_kind.values())
    kinds = [{"kind": k, "ms": us / 1000 / steps, "share": us / total if total else 0.0}
             for k, us in sorted(by_kind.items(), key=lambda kv: -kv[1])]
    top = [{"op": name, "kind": kind_of(name), "ms": us / 1000 / steps, "calls": count / steps}
           for name, us, count in sorted(ops, key=lambda o: -o[1])[:10]]
    return {"ms": total / 1000 / steps, "kinds": kinds, "top": top}


def profile_full_loop(cfg, data_path: Path, steps: int, warmup: int) -> dict:
    """The breakdown of `steps` training steps of `crl.train`'s loop for `cfg`, after `warmup` steps."""
    import lightning as L
    import torch

    from crl.bench.step import time_full_loop

    class Profile(L.Callback):
        def __init__(self):
            self.profiler: torch.profiler.profile | None = None
            self.batches = 0
            self.on_cuda = False

        # from the end of the last warm-up step to the end of the last profiled one: `steps` batch fetches and steps
        def start(self, trainer) -> None:
            self.on_cuda = trainer.strategy.root_device.type == "cuda"
            activities = [torch.profiler.ProfilerActivity.CPU]
            if self.on_cuda:
                torch.cuda.synchronize()
                activities.append(torch.profiler.ProfilerActivity.CUDA)
            self.profiler = torch.profiler.profile(activities=activities)
            self.profiler.__enter__()

        def on_train_start(self, trainer, *args):
            if warmup == 0:
                self.start(trainer)

        def on_train_batch_end(self, trainer, *args):
            self.batches += 1
            if self.batches == warmup:
                self.start(trainer)
            elif self.batches == warmup + steps:
                if self.on_cuda:
                    torch.cuda.synchronize()
                self.profiler.__exit__(None, None, None)

    profile = Profile()
    timing = time_full_loop(cfg, data_path, steps, warmup, callbacks=[profile])
    result = breakdown(profile.profiler.key_averages(), steps, profile.on_cuda)
    return result | {"step_ms": timing["ms_mean"], "device": timing["device"]}  # the mean, as the sums are


def run_profile_suite(overrides: list[str], steps: int, warmup: int, action_dim: int) -> dict:
    from crl.bench.step import temporary_synthetic_dataset
    from crl.config import load_config

    cfg = load_config(list(overrides))
    with temporary_synthetic_dataset(cfg.task.image_size, action_dim) as path:
        result = profile_full_loop(cfg, path, steps, warmup)
    a = cfg.algo
    print(f"device={result['device']} precision={cfg.trainer.precision} batch={cfg.data.batch_size} "
          f"obs={cfg.task.obs.value} image={cfg.task.image_size} mlp=({a.mlp_width},{a.mlp_depth}): "
          f"{result['step_ms']:.1f} ms/step under the profiler (mean), {result['ms']:.1f} ms/step in operators "
          f"({'device' if result['device'].startswith('cuda') else 'CPU'} self time), {steps} steps")
    print("\n| kind of work | ms/step | share |\n| --- | --- | --- |")
    for row in result["kinds"]:
        print(f"| {row['kind']} | {row['ms']:.1f} | {100 * row['share']:.0f}% |")
    print("\n| operator | kind | ms/step | calls/step |\n| --- | --- | --- | --- |")
    for row in result["top"]:
        print(f"| `{row['op']}` | {row['kind']} | {row['ms']:.1f} | {row['calls']:.1f} |")
    return result
