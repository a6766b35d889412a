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
from typing import Any

from omegaconf import DictConfig

from crl.config import ConfigError, help_text, load_config, to_yaml

RUN_DIR_ENV = "CRL_RUN_DIR"  # set by process 0 for the processes Lightning starts for the other devices
RESUME_ENV = "CRL_RESUME_CKPT"  # likewise, the checkpoint process 0 resumes from


def _is_launched_rank() -> bool:
    """Whether this process was started by Lightning's launcher for device > 0 of a multi-device run."""
    return int(os.environ.get("LOCAL_RANK", "0")) > 0 or int(os.environ.get("NODE_RANK", "0")) > 0


def _now_stamp() -> str:
    """The time in file names (run folders, resumed attempts' records): sorts as it reads."""
    return _dt.datetime.now().strftime("%Y%m%d-%H%M%S")


def resolve_run_dir(cfg: DictConfig) -> Path:
    if _is_launched_rank() and os.environ.get(RUN_DIR_ENV):
        return Path(os.environ[RUN_DIR_ENV])
    if cfg.run_dir:
        return Path(cfg.run_dir).expanduser()
    return Path("runs") / f"{cfg.experiment}-{cfg.task.name}-{cfg.algo.name}-{_now_stamp()}"


def holds_a_run(run_dir: Path) -> bool:
    """Whether a folder holds a run's results (a checkpoint or an evaluation), which a new run must not mix with."""
    return (run_dir / "eval.json").exists() or any((run_dir / "checkpoints").glob("*.ckpt"))


def check_checkpoint_file(path: Path) -> None:
    """A checkpoint to resume from must be whole: torch writes a zip archive, whose CRCs show truncation or corruption
    (a kill during a write, a full disk) without unpickling anything. The error names the file and offers the
    folder's other checkpoints, newest first."""
    import zipfile

    if not path.is_file():
        raise ConfigError(f"ckpt_path: {path} is not a file")
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
        problem = f"member {bad} fails its CRC check" if bad else None
    except (zipfile.BadZipFile, OSError) as exc:
        problem = str(exc)
    if problem:
        others = sorted((p for p in path.parent.glob("*.ckpt") if p != path), key=lambda p: -p.stat().st_mtime)
        offer = f"; other checkpoints there, newest first: {', '.join(p.name for p in others)}" if others else ""
        raise ConfigError(f"ckpt_path: {path} is truncated or corrupt ({problem}){offer}")


def newest_checkpoint(ckpt_dir: Path) -> Path | None:
    """The checkpoint a run continues from: the newer of `interrupted.ckpt` (Ctrl-C, SIGTERM) and `last.ckpt`
    (written at every validation and at the end). Checkpoints are written atomically (crl.checkpoint_io), so the
    newest is whole unless something outside the project damaged it; then the error names it."""
    found = [p for p in (ckpt_dir / "interrupted.ckpt", ckpt_dir / "last.ckpt") if p.is_file()]
    return max(found, key=lambda p: p.stat().st_mtime_ns) if found else None


def recorded_config(run_dir: Path) -> Path | None:
    """The settings a run folder's newest leg ran with: `config.yaml`, or the newest `config.resume-*.yaml`."""
    legs = sorted(run_dir.glob("config.resume-*.yaml"))
    return legs[-1] if legs else (run_dir / "config.yaml" if (run_dir / "config.yaml").is_file() else None)


def _settings(config_yaml: str) -> dict[str, Any]:
    """The flattened dotted keys of a config, without those that name where a run lives or resumes from."""
    from omegaconf import OmegaConf

    flat: dict[str, Any] = {}

    def walk(node: Any, prefix: str) -> None:
        if isinstance(node, dict) and node:
            for key, value in node.items():
                walk(value, f"{prefix}{key}.")
        else:
            flat[prefix[:-1]] = node

    walk(OmegaConf.to_container(OmegaConf.create(config_yaml), resolve=True), "")
    return {k: v for k, v in flat.items() if k not in ("run_dir", "ckpt_path")}


def checkpoint_of_the_same_run(cfg: DictConfig, run_dir: Path) -> Path:
    """Running a command again continues its run: a folder holding the checkpoints of a run with these very settings
    (a run killed by `kill -9`, a power cut or a queue's time limit) resumes from its newest checkpoint, and since
    resume is exact the result equals an uninterrupted run's. A finished run, or one with other settings, is
    refused: its results are never mixed with another run's."""
    if (run_dir / "eval.json").exists():
        raise ConfigError(f"run_dir: {run_dir} holds a finished run (eval.json); choose a new run_dir")
    newest = newest_checkpoint(run_dir / "checkpoints")
    recorded = recorded_config(run_dir)
    if newest is None or recorded is None:
        raise ConfigError(f"run_dir: {run_dir} holds checkpoints, but not the config.yaml and last.ckpt (or "
                          "interrupted.ckpt) of a run; choose a new run_dir, or resume one of them with ckpt_path=")
    there, here = _settings(recorded.read_text()), _settings(to_yaml(cfg))
    differ = sorted(k for k in there.keys() | here.keys() if there.get(k) != here.get(k))
    if differ:
        shown = "; ".join(f"{k}: {there.get(k)!r} there, {here.get(k)!r} here" for k in differ[:4])
        more = f" (and {len(differ) - 4} more)" if len(differ) > 4 else ""
        raise ConfigError(f"run_dir: {run_dir} holds a run with other settings ({shown}{more}); choose a new "
                          f"run_dir, or continue that run with these settings by ckpt_path={newest}")
    return newest


def prepare_run_dir(cfg: DictConfig, run_dir: Path | None = None) -> Path:
    """The run folder. One that holds a run is only reused to resume from a checkpoint (given by ckpt_path=, or the
    newest of the same run: `checkpoint_of_the_same_run`); one that holds no checkpoint (a run stopped before its
    first, a folder of notes) is reused, its files kept. Process 0 prepares it; the other processes of a
    multi-device run join it."""
    run_dir = run_dir or resolve_run_dir(cfg)
    if _is_launched_rank():
        cfg.ckpt_path = cfg.ckpt_path or os.environ.get(RESUME_ENV) or None
        return run_dir
    if holds_a_run(run_dir) and not cfg.ckpt_path:
        from crl.checkpoint_io import TMP_PREFIX

        cfg.ckpt_path = str(checkpoint_of_the_same_run(cfg, run_dir))
        for partial in (run_dir / "checkpoints").glob(f"{TMP_PREFIX}*"):  # writes a kill cut short
            partial.unlink()
        print(f"resuming the run in {run_dir} from {cfg.ckpt_path}", flush=True)
    if cfg.ckpt_path:
        check_checkpoint_file(Path(cfg.ckpt_path).expanduser())
        os.environ[RESUME_ENV] = str(cfg.ckpt_path)
    else:  # not one inherited from an earlier run of this process
        os.environ.pop(RESUME_ENV, None)
    run_dir.mkdir(parents=True, exist_ok=True)
    config_file = run_dir / "config.yaml"
    if config_file.exists():  # resuming: keep the original, record what this leg ran with beside it
        config_file = run_dir / f"config.resume-{_now_stamp()}.yaml"
    config_file.write_text(to_yaml(cfg))
    os.environ[RUN_DIR_ENV] = str(run_dir)
    return run_dir


class ResumableInterrupt:
    """On Ctrl-C or SIGTERM: finish the training step under way, save `checkpoints/interrupted.ckpt` and print the
    command that resumes from it; the run then exits with 128 + the signal's number. A second Ctrl-C stops at once:
    a one-process run mid-step, still saving `interrupted.ckpt`; a multi-process run by ending every rank where it
    stands, without a checkpoint (it resumes from `last.ckpt`), since ranks caught in different collectives cannot
    agree on one.

    A signal is only noted when it arrives; the run acts on it at the next step's end (or validation's end), where
    the processes of a multi-process run (DDP) first agree whether any of them was signalled. So every rank stops at
    the same step, however far apart the signal reached them: ranks that stopped on their own, a step apart, would
    wait in different collectives for ever. Then Lightning's own SIGTERM path stops the run. Ctrl-C's
    KeyboardInterrupt would instead cut a step short, between the actor's and the critic's optimizer steps perhaps,
    and Lightning counts a step cut short as begun, so the resumed run would validate a step early."""

    @staticmethod
    def make(ckpt_dir: Path, run_dir: Path, argv: list[str]):
        import signal
        import threading

        import torch
        from lightning.pytorch.callbacks import OnExceptionCheckpoint
        from lightning.pytorch.utilities.exceptions import SIGTERMException

        class _Callback(OnExceptionCheckpoint):
            stopped_by = signal.SIGTERM
            _noted = 0  # the signal this process received and the run has not yet acted on
            _lightnings = None  # Lightning's SIGTERM handler, which ours replaces while training runs
            _announce = True
            _one_process = True
            _launcher = None  # what started the ranks, if anything did (rank 0's kills the others)

            def __init__(self, *args, **kwargs):
                super().__init__(*args, **kwargs)
                self._replaced = {}  # signal -> the handler ours replaced

            def on_train_start(self, trainer, pl_module):
                # Off the main thread no handler can be set; Lightning then keeps its own.
                self._lightnings = signal.getsignal(signal.SIGTERM)
                if threading.current_thread() is not threading.main_thread() or not callable(self._lightnings):
                    self._lightnings = None
                    return
                self._announce, self._replaced = trainer.is_global_zero, {}
                self._one_process, self._launcher = trainer.world_size == 1, trainer.strategy.launcher
                self._replaced[signal.SIGTERM] = signal.signal(signal.SIGTERM, self._note)
                # With SIGINT ignored (a background job of a shell without job control) there is nothing to defer.
                if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
                    self._replaced[signal.SIGINT] = signal.signal(signal.SIGINT, self._note)

            def _note(self, signum, frame):
                if signum == signal.SIGINT:
                    if self._one_process:
                        self._restore(signal.SIGINT)  # the next Ctrl-C is a KeyboardInterrupt: stop at once
                    else:
                        signal.signal(signal.SIGINT, self._end_every_rank)  # put back by _restore at the end
                    if self._announce:
                        again = ("stop at once" if self._one_process else
                                 "end every process at once, without a checkpoint (resume from last.ckpt)")
                        print("\nCtrl-C: stopping at the end of this step (its validation and goal evaluation "
                              f"included, if due); Ctrl-C again to {again}", file=sys.stderr, flush=True)
                self._noted = max(self._noted, signum)

            def _end_every_rank(self, signum, frame):
                """A second Ctrl-C in a multi-process run. A KeyboardInterrupt would have each rank save a
                checkpoint, whose barrier a rank caught in another collective never reaches: the run hung. A
                process ended by the signal itself ends wherever it is, even blocked in a collective."""
                if self._launcher is not None:  # none where a cluster's launcher started the ranks
                    self._launcher.kill(signal.SIGKILL)  # the ranks this process started; no-op on the others
                signal.signal(signal.SIGINT, signal.SIG_DFL)
                signal.raise_signal(signal.SIGINT)

            def _agreed_signal(self, trainer, pl_module) -> int:
                """The signal any process received (SIGTERM over SIGINT), 0 if none; the same answer on every rank."""
                if trainer.world_size == 1:
                    return self._noted
                noted = torch.tensor(self._noted, device=pl_module.device)
                return int(trainer.strategy.reduce(noted, reduce_op="max"))

            def _stop_if_signalled(self, trainer, pl_module):
                if self._lightnings is None or trainer.received_sigterm:
                    return
                signum = self._agreed_signal(trainer, pl_module)
                if signum:
                    self.stopped_by = signal.Signals(signum)
                    self._lightnings(signal.SIGTERM, None)  # Lightning then stops at this step's end

            def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
                self._stop_if_signalled(trainer, pl_module)

            def on_validation_end(self, trainer, pl_module):
                self._stop_if_signalled(trainer, pl_module)  # a signal during validation or a goal evaluation

            def _restore(self, *signums):
                for signum in signums or list(self._replaced):
                    if signum in self._replaced:
                        signal.signal(signum, self._replaced.pop(signum))

            def on_exception(self, trainer, pl_module, exception):
                try:  # a second Ctrl-C during the save is still handled as one
                    trainer.save_checkpoint(self.ckpt_path, weights_only=False)  # stated: Lightning warns otherwise
                finally:
                    self._restore()
                if isinstance(exception, SIGTERMException):
                    exception.code = 128 + self.stopped_by  # main's exit status: 130 after Ctrl-C, 143 after SIGTERM
                if trainer.is_global_zero:
                    kept = [a for a in argv if not a.startswith(("ckpt_path=", "run_dir="))]
                    command = " ".join(["python -m crl.train", *kept, f"run_dir={run_dir}",
                                        f"ckpt_path={ckpt_dir / 'interrupted.ckpt'}"])
                    print(f"\ninterrupted at step {trainer.global_step}; checkpoint saved. Resume with:\n  {command}",
                          file=sys.stderr, flush=True)

            def on_train_end(self, trainer, pl_module):
                self._restore()  # before Lightning's teardown puts back the handlers it found, not after

        return _Callback(dirpath=ckpt_dir, filename="interrupted")


def build_trainer(cfg: DictConfig, run_dir: Path, argv: list[str]):
    """The Lightning Trainer of a run. Built before anything is written, so that a bad accelerator, device count,
    precision or strategy ends in one ConfigError and an untouched run folder. With `perf.bf16_fallback`, a bf16
    precision on a device without fast bf16 becomes 32-true, in `cfg` too (`crl.perf.effective_precision`)."""
    import lightning as L
    from lightning.fabric.utilities.exceptions import MisconfigurationException
    from lightning.pytorch.callbacks import ModelCheckpoint

    from crl.algorithms import module_class
    from crl.callbacks import CriticAtChance, GoalEvaluation, ProgressLog, StepProgressBar
    from crl.checkpoint_io import AtomicCheckpointIO
    from crl.loggers import FlushMetricsAtCheckpoints, make_loggers
    from crl.perf import build_at_effective_precision

    ckpt_dir = run_dir / "checkpoints"
    monitor = module_class(cfg.algo.method).checkpoint_monitor
    callbacks = [
        ModelCheckpoint(dirpath=ckpt_dir, filename="best-step{step}", mode="min", save_top_k=1,
                        monitor=monitor, auto_insert_metric_name=False),
        # last.ckpt at every validation, what a killed run resumes from. (ModelCheckpoint's own save_last writes it
        # only when the monitored metric improved, so a kill could lose all training since the best step.)
        ModelCheckpoint(dirpath=ckpt_dir, filename="last", save_top_k=1, monitor=None, enable_version_counter=False),
        GoalEvaluation(cfg, run_dir),
        ResumableInterrupt.make(ckpt_dir, run_dir, argv),
        FlushMetricsAtCheckpoints(),
        CriticAtChance(cfg.data.batch_size),
    ]
    callbacks.append(StepProgressBar() if cfg.trainer.progress_bar else ProgressLog(monitor))
    t = cfg.trainer

    def construct():
        try:
            return L.Trainer(
                max_steps=t.max_steps, max_time=t.max_time, accelerator=t.accelerator, devices=t.devices,
                strategy=t.strategy, precision=t.precision, logger=make_loggers(cfg, run_dir), callbacks=callbacks,
                default_root_dir=run_dir, val_check_interval=t.val_every, check_val_every_n_epoch=None,
                limit_val_batches=cfg.data.val_batches, log_every_n_steps=t.log_every, num_sanity_val_steps=0,
                enable_progress_bar=t.progress_bar, enable_model_summary=False, plugins=[AtomicCheckpointIO()],
            )
        except (MisconfigurationException, ValueError, TypeError, RuntimeError) as exc:
            first = " ".join(str(exc).split())[:300]
            raise ConfigError(f"trainer (accelerator={t.accelerator}, devices={t.devices}, strategy={t.strategy}, "
                              f"precision={t.precision}): {first}") from exc

    return build_at_effective_precision(cfg, construct)  # config.yaml and the checkpoint record what ran


RUN_RECORD = "run.json"  # the first attempt's record, kept as written; each resume writes its own beside it
RESUME_RECORD = "run.resume-{}.json"  # formatted with the resume's time, so that names sort in the order they ran


def record_provenance(run_dir: Path, argv: list[str], dataset=None) -> None:
    """run.json beside config.yaml: the command line, the git commit (and whether the tree was dirty), the
    versions of the packages a result depends on, the dataset trained on (its folder and content digest, so that
    runs on two machines can be checked to have had the same data), and when it started."""
    import importlib.metadata
    import json
    import subprocess

    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", *args], cwd=Path(__file__).resolve().parent, capture_output=True,
                                 text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    versions = {}
    for package in ("stable-crl", "torch", "lightning", "mujoco", "numpy", "omegaconf", "gymnasium"):
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            versions[package] = None
    status = git("status", "--porcelain")
    record = {"command": " ".join(["python -m crl.train", *argv]), "argv": argv,
              "git": {"commit": git("rev-parse", "HEAD"), "dirty": bool(status) if status is not None else None},
              "versions": versions, "started": _dt.datetime.now().isoformat(timespec="seconds")}
    if dataset is not None:  # datasets written before digests were recorded have none: `verify_dataset` gives it
        record["dataset"] = {"path": str(dataset.path), "content_sha256": dataset.meta.get("content_sha256")}
    first = run_dir / RUN_RECORD
    path = first if not first.exists() else run_dir / RESUME_RECORD.format(_now_stamp())
    path.write_text(json.dumps(record, indent=1))


def run_records(run_dir: Path) -> tuple[Path | None, list[Path]]:
    """A run's attempt records: the first attempt's (None if it never started) and its resumes', in time order."""
    first = run_dir / RUN_RECORD
    return (first if first.is_file() else None), sorted(run_dir.glob(RESUME_RECORD.format("*")))


def check_batch_size(cfg: DictConfig, datamodule) -> None:
    """A batch larger than the training transitions only repeats them, and its B x B logits can exhaust memory."""
    from crl.data.sampling import TransitionSampler

    available = len(TransitionSampler(datamodule.dataset.episode_bounds, datamodule.train_episodes, "uniform", 0.9))
    if cfg.data.batch_size > available:
        raise ConfigError(f"data.batch_size: {cfg.data.batch_size} is larger than the {available} training "
                          f"transitions of {datamodule.path}; choose at most {available}")


def train(cfg: DictConfig, argv: list[str] | None = None) -> Path:
    """Run one training job described by a validated config; returns the run folder."""
    import lightning as L

    from crl.algorithms import module_class
    from crl.callbacks import GoalEvaluation
    from crl.data.datamodule import GoalDataModule
    from crl.loggers import quiet_lightning
    from crl.perf import apply_thread_settings
    from crl.plots import learning_curve
    from crl.tasks import check_task, ensure_dataset

    argv = list(argv or [])
    quiet_lightning()
    start = time.time()
    check_task(cfg.task)
    apply_thread_settings(cfg.perf)
    data_path = ensure_dataset(cfg)
    datamodule = GoalDataModule.from_config(data_path, cfg)
    check_batch_size(cfg, datamodule)
    run_dir = resolve_run_dir(cfg)
    trainer = build_trainer(cfg, run_dir, argv)  # a bad trainer setting fails here, before anything is written
    # built after the trainer (its config records the precision that runs) and before the folder is written: a bad
    # `algo.encoder_weights` file is a ConfigError that writes nothing
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    module = module_class(cfg.algo.method).for_data(cfg, datamodule)
    run_dir = prepare_run_dir(cfg, run_dir)  # after the dataset and trainer are known good: bad input writes nothing
    device = type(trainer.accelerator).__name__.removesuffix("Accelerator").lower()
    print(f"run folder: {run_dir}\ndevice: {device} x {trainer.num_devices}, precision {trainer.precision}", flush=True)
    if trainer.is_global_zero:
        record_provenance(run_dir, argv, datamodule.dataset)
    trainer.fit(module, datamodule=datamodule, ckpt_path=cfg.ckpt_path)
    next(cb for cb in trainer.callbacks if isinstance(cb, GoalEvaluation)).finish(trainer, module)
    # the last step need not fall on a validation step: make last.ckpt the final state
    ckpt_dir = run_dir / "checkpoints"
    trainer.save_checkpoint(ckpt_dir / "last.ckpt", weights_only=False)
    if not trainer.is_global_zero:
        return run_dir
    learning_curve(run_dir / "metrics.csv", run_dir / "learning_curve.png",
                   title=f"{cfg.experiment}: {cfg.algo.name} on {cfg.task.name}, seed {cfg.seed}",
                   batch_size=cfg.data.batch_size // trainer.world_size)  # the critic contrasts within a rank's batch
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
    flags = [a for a in argv if a in ("-h", "--help", "--cfg")]
    if flags:
        rest = [a for a in argv if a not in flags]
        try:
            print(help_text(rest) if flags[0] in ("-h", "--help") else to_yaml(load_config(rest)), end="\n")
        except ConfigError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        return 0
    from lightning.pytorch.utilities.exceptions import SIGTERMException

    from crl.data.format import DatasetError
    from crl.policy import CheckpointError

    try:
        train(load_config(argv), argv)
    except SIGTERMException as stop:
        return stop.code or 143  # ResumableInterrupt wrote the checkpoint and the resume command, and set the code
    except (ConfigError, DatasetError, CheckpointError, FileNotFoundError, FileExistsError) as exc:
        print(f"error: {exc}", file=sys.stderr)  # one line naming the key or file, exit 2
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
