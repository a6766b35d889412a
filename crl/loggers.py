"""Loggers of a run folder: metrics.csv (always), TensorBoard or wandb."""

from __future__ import annotations

import csv
import os
from pathlib import Path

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
