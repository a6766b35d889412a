"""Benchmarks.

    python -m crl.bench [overrides]                      one training configuration: the full loop's ms/step
    python -m crl.bench suite=speed [bench.*=...]        the speed table of docs/performance.md
    python -m crl.bench suite=pieces [overrides]         each piece of the fast path alone, at one configuration
    python -m crl.bench suite=precision [overrides]      fp32 against bf16 critic gradients on one batch
    python -m crl.bench suite=profile [overrides]        where one configuration's step spends its time
    python -m crl.bench latency=<file.ckpt|.pt|.onnx>    batch-1 select_action latency
    python -m crl.bench suite=<experiment suite> seeds=3 preset=<cpu|state|paper|smoke> out=<dir> [overrides]
        a grid of training runs, resumable, aggregated into results.csv, results.md and figures:
        comparison (the paper's Fig. 3), ablation (Fig. 2), batch_size, repr_dim, init_range, dataset_size,
        policy_components (the policy as a mixture of K Gaussians) and bc_coef (the actor's BC weight lambda),
        neither of them the paper's;
        `tasks=drawer,reach` and `cells=stable_crl,gcbc` restrict a suite to some of its tasks and cells (quote
        a cell named with parentheses for the shell: 'cells=stable_crl,mlp(256,2)'); an out=
        holding the suite's results of another preset or other overrides is refused unless overwrite=true;
        `jobs=2` runs two at a time, sharing the cores (perf.threads, eval.workers) unless those are given;
        `seeds=n` runs seeds 0 to n-1 and `seeds=first:stop` seeds first to stop-1 (to split the seeds over
        machines, whose run folders then go into one out=);
        `report=true` only rewrites the table and figures from the runs finished in out= (suite= and out= alone
        are read; preset and grid come from the folder), starting nothing; with `merge=<results.csv>` an earlier
        table's rows join them (runs whose folders are gone: another machine's, a lost disk's)

`overrides` are `crl.train`'s (`experiment=`, `perf=fast`, `algo.mlp_width=1024`, ...). Keys of the benchmark itself:
`bench.steps` (timed steps, default 20), `bench.warmup` (default 5), `bench.action_dim` (default 5),
`bench.repeats` (latency calls, default 500), `bench.out` (write the results as JSON there), and for
`suite=speed` `bench.grid` (`full`, the default; `cpu`: without the paper's networks at batch 2048 and 128 px,
which need more than 24 GiB; `small`: batch 256 and 48 px only).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

TIMING_SUITES = ("step", "speed", "pieces", "precision", "profile")


def _bench_args() -> dict:
    """The benchmark's own keys, typed and ranged like every tool's (crl.cli); the rest are crl.train overrides."""
    from crl.bench.suites import PRESETS, SUITES
    from crl.cli import Arg

    return {"suite": Arg(str, "step", choices=(*TIMING_SUITES, *SUITES)), "latency": Arg(Path, None),
            "seeds": Arg(str, "3"), "preset": Arg(str, "cpu", choices=tuple(PRESETS)),
            "out": Arg(Path, Path("bench-out")), "tasks": Arg(str, None), "cells": Arg(str, None),
            "overwrite": Arg(bool, False), "jobs": Arg(int, 1, min=1), "report": Arg(bool, False),
            "merge": Arg(Path, None),
            "bench.steps": Arg(int, None, min=1), "bench.warmup": Arg(int, 5, min=0),
            "bench.action_dim": Arg(int, 5, min=1), "bench.repeats": Arg(int, 500, min=1),
            "bench.out": Arg(Path, None), "bench.grid": Arg(str, "full")}


def _split(argv: list[str]) -> tuple[dict, list[str]]:
    """(the benchmark's own keys with their defaults, crl.train's overrides)."""
    from crl.cli import UsageError

    spec, given, rest = _bench_args(), {}, []
    for arg in argv:
        key, sep, value = arg.partition("=")
        if key not in spec:
            rest.append(arg)
        elif not sep or not value:
            raise UsageError(f"{key}: expected {key}=<value>")
        else:
            given[key] = spec[key].convert(key, value)
    return {k: given.get(k, a.default) for k, a in spec.items()}, rest


def machine_speed(size: int = 1024, seconds: float = 0.25) -> dict[str, float]:
    """This machine's dense matmul throughput right now (`size`^2, fp32 and bf16, GFLOP/s): printed beside every
    timing, since shared machines change speed over hours (measured here: bf16 2.1 TFLOP/s one day, 0.7 another).
    Each precision repeats for about `seconds` after one warm-up product: a CPU without fast bf16 runs a 2048^2 bf16
    product at about 1 GFLOP/s, 17 s for one, hence 1024^2 by default."""
    import time

    import torch

    out = {"size": size}
    for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        a, b = torch.randn(size, size, dtype=dtype), torch.randn(size, size, dtype=dtype)
        start = time.perf_counter()
        a @ b
        warm = time.perf_counter() - start
        repeats = max(1, min(10, int(seconds / max(warm, 1e-6))))
        start = time.perf_counter()
        for _ in range(repeats):
            a @ b
        out[f"matmul_{name}_gflops"] = 2 * size**3 * repeats / (time.perf_counter() - start) / 1e9
    return out


def run_step(cfg, steps: int, warmup: int, action_dim: int) -> dict:
    """The full loop and the bare reference for one configuration. The bare reference is the paper's stable CRL
    step (one Gaussian), so a baseline (`algo.method` other than stable_crl) or a mixture policy
    (`algo.actor_components` > 1) has none: `reference_ms` is None."""
    from crl.bench.step import temporary_synthetic_dataset, time_batch_assembly, time_full_loop, time_reference_step

    with temporary_synthetic_dataset(cfg.task.image_size, action_dim) as path:
        full = time_full_loop(cfg, path, steps, warmup)
        data = time_batch_assembly(cfg, path, steps)
    reference_ms = None
    if _method(cfg) == "stable_crl" and cfg.algo.actor_components == 1:
        obs_shape = (cfg.task.image_size,) * 2 + (3,) if cfg.task.obs.value == "image" else (12,)
        reference_ms = time_reference_step(cfg, obs_shape, action_dim, steps, warmup, full["device"])["ms"]
    return {"full_ms": full["ms"], "reference_ms": reference_ms, "outside_share": full["outside_share"],
            "data_ms": data["ms"], "batch_megabytes": data["megabytes"], "device": full["device"]}


def _method(cfg) -> str:
    from crl.config import Method

    return Method(cfg.algo.method).value  # the name algo.method validates against, whether cfg holds the enum or str


def require_stable_crl(cfg, suite: str) -> None:
    """The speed, pieces and precision suites measure stable CRL's step (against its bare reference, or its critic
    gradients): a baseline's configuration is refused rather than timed as something it is not."""
    from crl.config import ConfigError

    if _method(cfg) != "stable_crl":
        raise ConfigError(f"algo.method: suite={suite} measures stable CRL's step, got {_method(cfg)!r}; time a "
                          f"baseline's training loop with python -m crl.bench algo={_method(cfg)} (no suite=)")
    if cfg.algo.actor_components != 1:
        raise ConfigError(f"algo.actor_components: suite={suite} measures the paper's one-Gaussian policy, got "
                          f"{cfg.algo.actor_components}; time a mixture policy's training loop with python -m "
                          f"crl.bench algo.actor_components={cfg.algo.actor_components} (no suite=)")


def main(argv: list[str] | None = None) -> int:
    from crl.cli import UsageError
    from crl.config import ConfigError, load_config

    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__.strip())
        return 0
    try:
        own, rest = _split(argv)
        if own["latency"]:
            if not own["latency"].is_file():
                raise ConfigError(f"latency: {own['latency']} is not a file (expected a .ckpt, .pt or .onnx policy)")
            from crl.bench.step import latency

            result = latency(str(own["latency"]), own["bench.repeats"])
            print(f"{own['latency']}: batch-1 select_action median {result['median_ms']:.3f} ms, p90 "
                  f"{result['p90_ms']:.3f} ms (mean {result['mean_ms']:.3f} ms, {result['repeats']} calls, "
                  f"{result['threads']} torch threads)")
            return 0
        suite, warmup, action_dim = own["suite"], own["bench.warmup"], own["bench.action_dim"]
        if own["report"] and suite in TIMING_SUITES:
            raise UsageError(f"report: report=true redraws an experiment suite's table; suite={suite} is a timing "
                             "benchmark (give suite=comparison, ablation, ...)")
        if own["merge"] and not own["report"]:
            raise UsageError("merge: merge= adds an earlier results.csv's rows to the table that report=true "
                             "rewrites; give report=true with it")
        if suite not in TIMING_SUITES:
            outputs = f"results: {own['out'] / suite}/results.md, results.csv, {suite}.png, {suite}-curves.png"
            if own["report"]:
                from crl.bench.report import report_suite

                result = report_suite(suite, own["out"], own["merge"])
                print(f"{len(result['rows'])} finished runs" + (f" ({result['merged']} of them from "
                      f"{own['merge']})" if own["merge"] else "") + f"; {outputs}")
                return 0
            from crl.bench.runner import run_suite
            from crl.bench.suites import seed_range, split_names

            tasks, cells = (split_names(own[k]) if own[k] else None for k in ("tasks", "cells"))
            try:
                run_suite(suite, own["preset"], seed_range(own["seeds"]), own["out"], rest, tasks, cells,
                          own["overwrite"], jobs=own["jobs"])
            except KeyboardInterrupt:  # the runs have checkpointed (or finished their evaluation) and stopped
                print(f"stopped; the same command continues the suite from {own['out'] / suite}", file=sys.stderr)
                return 130
            print(outputs)
            return 0
        steps = own["bench.steps"] or 20
        if suite == "speed":
            from crl.bench.speed import run_speed_suite

            result = run_speed_suite(rest, steps, warmup, action_dim, own["bench.grid"])
        elif suite == "pieces":
            from crl.bench.speed import run_pieces_suite

            result = run_pieces_suite(rest, steps, warmup, action_dim)
        elif suite == "profile":
            from crl.bench.profile import run_profile_suite

            result = run_profile_suite(rest, steps, warmup, action_dim)
        else:
            cfg = load_config(rest)
            if suite == "precision":
                from crl.bench.precision import run

                require_stable_crl(cfg, suite)
                result = run(cfg, steps=own["bench.steps"] or 50)
            else:
                result = run_step(cfg, steps, warmup, action_dim)
                a, d = cfg.algo, cfg.data
                reference = ("no bare eager reference (it is the paper's stable CRL step)"
                             if result["reference_ms"] is None
                             else f"bare eager reference {result['reference_ms']:.1f} ms/step")
                print(f"device={result['device']} method={_method(cfg)} precision={cfg.trainer.precision} "
                      f"batch={d.batch_size} obs={cfg.task.obs.value} image={cfg.task.image_size} "
                      f"mlp=({a.mlp_width},{a.mlp_depth}) objective={a.critic_objective.value}: full loop "
                      f"{result['full_ms']:.1f} ms/step ({d.batch_size / result['full_ms'] * 1000:.0f} transitions/s, "
                      f"{100 * result['outside_share']:.1f}% outside the step); {reference}; a batch "
                      f"({result['batch_megabytes']:.1f} MB) assembled in {result['data_ms']:.1f} ms in one process")
    except (ConfigError, UsageError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    speed = machine_speed()
    print(f"machine: matmul {speed['size']}^2 fp32 {speed['matmul_fp32_gflops']:.0f} GFLOP/s, bf16 "
          f"{speed['matmul_bf16_gflops']:.0f} GFLOP/s")
    if own["bench.out"]:
        own["bench.out"].write_text(json.dumps({"result": result, "machine": speed}, indent=1, default=str))
    return 0
