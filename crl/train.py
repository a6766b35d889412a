"""Train stable contrastive RL:  python -m crl.train [group=option ...] [dotted.key=value ...]

With no arguments it runs the default experiment: collects the task's dataset into the cache if missing,
trains, evaluates and prints where the results are. `--help` lists the groups, options and keys.
"""

from __future__ import annotations

import datetime as _dt
import os
import sys
import time
from pathlib import Path

from omegaconf import DictConfig

from crl.config import ConfigError, help_text, load_config, to_yaml

CHECKPOINT_MONITOR = "val/critic/loss"


RUN_DIR_ENV = "CRL_RUN_DIR"  # set by process 0 for the processes Lightning starts for the other devices


def _is_launched_rank() -> bool:
    """Whether this process was started by Lightning's launcher for device > 0 of a multi-device run."""
    return int(os.environ.get("LOCAL_RANK", "0")) > 0 or int(os.environ.get("NODE_RANK", "0")) > 0


def resolve_run_dir(cfg: DictConfig) -> Path:
    if _is_launched_rank() and os.environ.get(RUN_DIR_ENV):
        return Path(os.environ[RUN_DIR_ENV])
    if cfg.run_dir:
        return Path(cfg.run_dir).expanduser()
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{cfg.experiment}-{cfg.task.name}-{cfg.algo.name}-{stamp}"


def prepare_run_dir(cfg: DictConfig) -> Path:
    """The run folder; an existing non-empty one is only reused to resume from a checkpoint. Process 0 prepares
    it; the other processes of a multi-device run join it."""
    run_dir = resolve_run_dir(cfg)
    if _is_launched_rank():
        return run_dir
    if run_dir.exists() and any(run_dir.iterdir()) and not cfg.ckpt_path:
        raise ConfigError(f"run_dir: {run_dir} already holds a run; choose a new run_dir or resume with ckpt_path=")
    if cfg.ckpt_path and not Path(cfg.ckpt_path).expanduser().is_file():
        raise ConfigError(f"ckpt_path: {cfg.ckpt_path} is not a file")
    run_dir.mkdir(parents=True, exist_ok=True)
    config_file = run_dir / "config.yaml"
    if config_file.exists():  # resuming: keep the original, record what this leg ran with beside it
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        config_file = run_dir / f"config.resume-{stamp}.yaml"
    config_file.write_text(to_yaml(cfg))
    os.environ[RUN_DIR_ENV] = str(run_dir)
    return run_dir


def _quiet_lightning() -> None:
    import warnings

    # RunCSVLogger appends to an existing metrics.csv on resume; Lightning's warning says it would delete it
    warnings.filterwarnings("ignore", message=r"Experiment logs directory .* exists and is not empty")
    warnings.filterwarnings("ignore", message=r"Checkpoint directory .* exists and is not empty")
    warnings.filterwarnings("ignore", message=r".*isinstance\(treespec, LeafSpec\).*")


def train(cfg: DictConfig) -> Path:
    """Run one training job described by a validated config; returns the run folder."""
    import lightning as L
    from lightning.pytorch.callbacks import ModelCheckpoint

    from crl.callbacks import GoalEvaluation, StepProgressBar
    from crl.data.datamodule import GoalDataModule
    from crl.loggers import make_loggers
    from crl.module import StableCRL
    from crl.perf import apply_thread_settings
    from crl.plots import learning_curve
    from crl.tasks import check_observation, ensure_dataset

    _quiet_lightning()
    start = time.time()
    check_observation(cfg.task)
    apply_thread_settings(cfg.perf)
    data_path = ensure_dataset(cfg)
    datamodule = GoalDataModule.from_config(data_path, cfg)
    run_dir = prepare_run_dir(cfg)  # after the dataset is known good: a bad dataset writes nothing
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    module = StableCRL.for_data(cfg, datamodule)
    ckpt_dir = run_dir / "checkpoints"
    callbacks = [
        ModelCheckpoint(dirpath=ckpt_dir, filename="best-step{step}", monitor=CHECKPOINT_MONITOR, mode="min",
                        save_top_k=1, save_last=True, auto_insert_metric_name=False),
        GoalEvaluation(cfg, run_dir),
    ]
    if cfg.trainer.progress_bar:
        callbacks.append(StepProgressBar())
    t = cfg.trainer
    trainer = L.Trainer(
        max_steps=t.max_steps, accelerator=t.accelerator, devices=t.devices, strategy=t.strategy,
        precision=t.precision,
        logger=make_loggers(cfg, run_dir), callbacks=callbacks, default_root_dir=run_dir,
        val_check_interval=t.val_every, check_val_every_n_epoch=None, limit_val_batches=cfg.data.val_batches,
        log_every_n_steps=t.log_every, num_sanity_val_steps=0, enable_progress_bar=t.progress_bar,
        enable_model_summary=False,
    )
    trainer.fit(module, datamodule=datamodule, ckpt_path=cfg.ckpt_path)
    # the last step need not fall on a validation step: make last.ckpt the final state
    trainer.save_checkpoint(ckpt_dir / "last.ckpt", weights_only=False)
    if not trainer.is_global_zero:
        return run_dir
    learning_curve(run_dir / "metrics.csv", run_dir / "learning_curve.png",
                   title=f"{cfg.experiment}: {cfg.algo.name} on {cfg.task.name}, seed {cfg.seed}")
    _print_summary(run_dir, time.time() - start)
    return run_dir


def summary_line(report: dict) -> str:
    """One line of an eval.json: sampled and mean-action success, random's, and success per goal label."""
    def rate(entry: dict) -> str:
        groups = entry.get("by_group", {})
        per = ", ".join(f"{name} {g['success_rate']:.2f}" for name, g in groups.items())
        return f"{entry['success_rate']:.2f}" + (f" ({per})" if per else "")

    parts = [f"{mode} actions {rate(report[mode])}" for mode in ("sampled", "mean") if mode in report]
    if not parts:
        parts = [f"success rate {report['success_rate']:.2f}"]
    line = "; ".join(parts) + f" on {report['num_goals']} goals"
    if "random_policy" in report:
        line += f"; random policy {rate(report['random_policy'])}"
    return line


def _print_summary(run_dir: Path, seconds: float) -> None:
    import json

    report = json.loads((run_dir / "eval.json").read_text())
    entries = [p for p in sorted(run_dir.iterdir()) if p.name != "hparams.yaml"]
    listed = ", ".join(p.name + ("/" if p.is_dir() else "") for p in entries)
    print(f"\nsuccess: {summary_line(report)}; {seconds / 60:.1f} min\nresults in {run_dir}/ : {listed}")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print(help_text())
        return 0
    from crl.data.format import DatasetError
    from crl.policy import CheckpointError

    try:
        train(load_config(argv))
    except (ConfigError, DatasetError, CheckpointError, FileNotFoundError, FileExistsError) as exc:
        print(f"error: {exc}", file=sys.stderr)  # one line naming the key or file, exit 2
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
