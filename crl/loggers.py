"""Loggers of a run folder: metrics.csv (always), TensorBoard or wandb."""

from __future__ import annotations

import csv
import os
from pathlib import Path

from lightning.pytorch.callbacks import Callback
from lightning.pytorch.loggers import CSVLogger
from lightning.pytorch.loggers.csv_logs import ExperimentWriter
from omegaconf import DictConfig


class _AppendingWriter(ExperimentWriter):
    """Lightning's CSV writer deletes an existing metrics.csv when it starts. A resumed run must keep the
    earlier rows, so this writer adopts the existing header and appends (Lightning rewrites the file, rows
    kept, when new columns appear)."""

    def _check_log_dir_exists(self) -> None:
        if os.path.isfile(self.metrics_file_path):
            with open(self.metrics_file_path, newline="") as f:
                self.metrics_keys = next(csv.reader(f), [])


class RunCSVLogger(CSVLogger):
    """metrics.csv directly in the run folder, appended to on resume."""

    def __init__(self, run_dir: Path):
        super().__init__(run_dir, name="", version="")

    @property
    def experiment(self) -> ExperimentWriter:
        if self._experiment is None:
            self._fs.makedirs(self.root_dir, exist_ok=True)
            self._experiment = _AppendingWriter(log_dir=self.log_dir)
        return self._experiment


class FlushMetricsAtCheckpoints(Callback):
    """Before each checkpoint, write the buffered metrics rows and record in the checkpoint how many rows metrics.csv
    then holds; a run resumed from it keeps those rows (`roll_back_metrics`)."""

    def on_save_checkpoint(self, trainer, pl_module, checkpoint) -> None:
        for logger in trainer.loggers:
            if isinstance(logger, RunCSVLogger):
                logger.save()
                checkpoint[METRICS_ROWS_KEY] = _count_rows(Path(logger.experiment.metrics_file_path))

    def on_load_checkpoint(self, trainer, pl_module, checkpoint) -> None:
        if METRICS_ROWS_KEY in checkpoint and trainer.is_global_zero:
            for logger in trainer.loggers:
                if isinstance(logger, RunCSVLogger):
                    roll_back_metrics(Path(logger.experiment.metrics_file_path), checkpoint[METRICS_ROWS_KEY])


METRICS_ROWS_KEY = "metrics_csv_rows"


def _count_rows(metrics_csv: Path) -> int:
    if not metrics_csv.is_file():
        return 0
    with open(metrics_csv, newline="") as f:
        return max(sum(1 for _ in csv.reader(f)) - 1, 0)


def roll_back_metrics(metrics_csv: Path, rows_kept: int) -> Path | None:
    """A run resumed from a checkpoint logs every later step again. The rows written after that checkpoint (by a run
    killed later) move to `metrics.rolled-back-<time>.csv`, kept, not deleted, so that metrics.csv reads as an
    uninterrupted run's: the checkpoint recorded how many rows came before it. Returns that file, or None."""
    import datetime

    if not metrics_csv.is_file():
        return None
    with open(metrics_csv, newline="") as f:
        reader = csv.DictReader(f)
        header, rows = reader.fieldnames or [], list(reader)
    if len(rows) <= rows_kept:
        return None
    moved = metrics_csv.with_name(f"metrics.rolled-back-{datetime.datetime.now():%Y%m%d-%H%M%S}.csv")
    for path, kept in ((moved, rows[rows_kept:]), (metrics_csv, rows[:rows_kept])):
        tmp = path.with_name(f".tmp-{path.name}")
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=header)
            writer.writeheader()
            writer.writerows(kept)
        os.replace(tmp, path)
    return moved


def quiet_lightning() -> None:
    """Lightning's console noise that says nothing true about our runs, silenced (crl.train and crl.bench)."""
    import logging
    import warnings

    # RunCSVLogger appends to an existing metrics.csv on resume; Lightning's warning says it would delete it
    warnings.filterwarnings("ignore", message=r"Experiment logs directory .* exists and is not empty")
    warnings.filterwarnings("ignore", message=r"Checkpoint directory .* exists and is not empty")
    warnings.filterwarnings("ignore", message=r".*isinstance\(treespec, LeafSpec\).*")
    # ResumableInterrupt is an OnExceptionCheckpoint, with which Lightning reads ckpt_path=None as "last" and then
    # warns twice that there is none: a fresh run is exactly what ckpt_path=None asks for
    warnings.filterwarnings("ignore", message=r"`\.fit\(ckpt_path=None\)` was called without a model")
    warnings.filterwarnings("ignore", message=r"\.fit\(ckpt_path=\"last\"\) is set, but there is no last checkpoint")
    # the accelerator banners and a product advert: the run prints its own device line
    logging.getLogger("lightning.pytorch.utilities.rank_zero").setLevel(logging.WARNING)
    # "Received SIGTERM: 15", after a Ctrl-C too (ResumableInterrupt takes SIGTERM's path): the run's own lines say
    # which signal stopped it and where
    logging.getLogger("lightning.pytorch.trainer.connectors.signal_connector").setLevel(logging.WARNING)


def make_loggers(cfg: DictConfig, run_dir: Path) -> list:
    from lightning.pytorch.loggers import TensorBoardLogger, WandbLogger

    from crl.config import to_container

    loggers = [RunCSVLogger(run_dir)]
    if cfg.logger == "tensorboard":
        loggers.append(TensorBoardLogger(run_dir, name="tensorboard", version="", default_hp_metric=False))
    elif cfg.logger == "wandb":
        offline = os.environ.get("WANDB_MODE", "offline") == "offline"
        loggers.append(WandbLogger(project=cfg.wandb_project, save_dir=str(run_dir), offline=offline,
                                   config=to_container(cfg)))
    return loggers


def log_videos(loggers: list, gifs: list[Path], step: int) -> None:
    """The evaluation's rollout GIFs (observation | goal) as videos in TensorBoard and wandb.

    TensorBoard shows an animated GIF as an image summary; torch's `add_video` would re-encode the frames with
    moviepy, which the project does not need, so the GIF files already written are sent as they are."""
    from lightning.pytorch.loggers import TensorBoardLogger, WandbLogger

    for logger in loggers:
        if isinstance(logger, TensorBoardLogger):
            from PIL import Image
            from tensorboard.compat.proto.summary_pb2 import Summary

            for gif in gifs:
                with Image.open(gif) as im:
                    width, height = im.size
                image = Summary.Image(height=height, width=width, colorspace=3, encoded_image_string=gif.read_bytes())
                summary = Summary(value=[Summary.Value(tag=f"eval/video/{gif.stem}", image=image)])
                logger.experiment.file_writer.add_summary(summary, step)
            logger.experiment.flush()
        elif isinstance(logger, WandbLogger):
            import wandb

            logger.experiment.log({f"eval/video/{gif.stem}": wandb.Video(str(gif), format="gif") for gif in gifs},
                                  step=step)
