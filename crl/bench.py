"""Benchmarks: training-step throughput, and batch-1 policy latency.

    python -m crl.bench [experiment=...] [algo.*=...] [data.batch_size=...] [trainer.precision=bf16-mixed]
                        [bench.steps=30] [bench.warmup=5]
    python -m crl.bench latency=<file.ckpt|file.pt|file.onnx> [bench.repeats=500]

The first writes a synthetic dataset of random frames in the project's format to a temporary folder, trains on it
through the real pipeline (dataset on disk -> sampler -> Lightning step) and prints milliseconds per step (actor +
critic + target update) after warm-up. The second times `select_action` on one observation/goal pair, numpy in and
out, as a robot loop would call it.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def synthetic_dataset(path: Path, image_size: int, action_dim: int, episodes: int = 40, length: int = 50) -> Path:
    from crl.data.format import DatasetWriter

    rng = np.random.default_rng(0)
    with DatasetWriter(path, task="synthetic", image_size=image_size, state_dim=4, action_low=-np.ones(action_dim),
                       action_high=np.ones(action_dim)) as writer:
        for _ in range(episodes):
            writer.add_episode(image=rng.integers(0, 256, (length, image_size, image_size, 3), dtype=np.uint8),
                               state=rng.normal(size=(length, 4)), action=rng.uniform(-1, 1, (length, action_dim)))
    return path


def latency(path: str, repeats: int = 500, warmup: int = 20) -> dict[str, float]:
    """Batch-1 `select_action` latency of a checkpoint or exported policy, in milliseconds."""
    import torch

    from crl.policy import load_policy

    policy = load_policy(path)
    h, w = policy.image_size
    rng = np.random.default_rng(0)
    obs, goal = (rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(2))
    times = []
    for i in range(warmup + repeats):
        t = time.perf_counter()
        policy.select_action(obs, goal)
        if i >= warmup:
            times.append(1000 * (time.perf_counter() - t))
    ms = np.array(times)
    return {"median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)), "mean_ms": float(ms.mean()),
            "threads": torch.get_num_threads(), "repeats": repeats}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    steps, warmup, action_dim, repeats, artifact = 30, 5, 2, 500, None
    rest = []
    for arg in argv:
        key, _, value = arg.partition("=")
        if key == "latency":
            artifact = value
        elif key == "bench.repeats":
            repeats = int(value)
        elif key == "bench.steps":
            steps = int(value)
        elif key == "bench.warmup":
            warmup = int(value)
        elif key == "bench.action_dim":
            action_dim = int(value)
        else:
            rest.append(arg)
    if artifact is not None:
        result = latency(artifact, repeats)
        print(f"{artifact}: batch-1 select_action median {result['median_ms']:.3f} ms, p90 {result['p90_ms']:.3f} ms "
              f"(mean {result['mean_ms']:.3f} ms, {result['repeats']} calls, {result['threads']} torch threads)")
        return 0
    import lightning as L
    import torch

    from crl.config import ConfigError, load_config
    from crl.data.datamodule import GoalDataModule
    from crl.module import StableCRL

    try:
        cfg = load_config(rest)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    class Timer(L.Callback):
        def __init__(self):
            self.times: list[float] = []

        def on_train_batch_start(self, *args):
            if torch.cuda.is_available():
                torch.cuda.synchronize()
            self.t = time.perf_counter()

        def on_train_batch_end(self, *args):
            if torch.cuda.is_available():
                torch.cuda.synchronize()  # a CPU-GPU sync point, only here in the benchmark
            self.times.append(time.perf_counter() - self.t)

    with tempfile.TemporaryDirectory() as tmp:
        path = synthetic_dataset(Path(tmp) / "data", cfg.task.image_size, action_dim)
        d = cfg.data
        dm = GoalDataModule.from_config(path, d, cfg.seed, val_fraction=0.0, val_batches=0)
        module = StableCRL.for_data(cfg, dm)
        timer = Timer()
        trainer = L.Trainer(max_steps=warmup + steps, accelerator=cfg.trainer.accelerator, devices=1,
                            precision=cfg.trainer.precision, logger=False, callbacks=[timer],
                            enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                            limit_val_batches=0)
        trainer.fit(module, datamodule=dm)
    ms = 1000 * np.array(timer.times[warmup:])
    a = cfg.algo
    print(f"device={trainer.strategy.root_device} threads={torch.get_num_threads()} precision={cfg.trainer.precision} "
          f"batch={d.batch_size} image={cfg.task.image_size} mlp=({a.mlp_width},{a.mlp_depth}) "
          f"objective={a.critic_objective.value} twin={a.twin_critics}: "
          f"{ms.mean():.1f} ms/step (median {np.median(ms):.1f}, n={len(ms)}), "
          f"{d.batch_size / ms.mean() * 1000:.0f} transitions/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
