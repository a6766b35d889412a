"""Lightning callbacks of the project's own: periodic and final evaluation in the task's environment, the step
count a run shows (a progress bar in a terminal, a line per validation in a log), and a warning when training ends
with the critic at chance."""

from __future__ import annotations

import datetime
import time
from pathlib import Path

import lightning as L
from lightning.pytorch.callbacks import RichProgressBar
from omegaconf import DictConfig

from crl.evaluate import evaluate, make_eval_envs, video_path, write_report
from crl.loggers import log_videos
from crl.policy import Policy


class GoalEvaluation(L.Callback):
    """Every `eval.every` steps (if > 0) and at the end of training: success rate on the evaluation goals,
    logged as `eval/success_rate`; the final evaluation also writes eval.json and rollout videos. Only the
    first process of a multi-GPU run evaluates."""

    def __init__(self, cfg: DictConfig, run_dir: Path):
        self.cfg, self.run_dir = cfg, run_dir
        self._envs: list | None = None  # made at the first evaluation, reused until training ends
        self._started: float | None = None  # set when fit starts: eval/minutes counts from there
        self._finished_at: int | None = None  # the step whose final evaluation wrote eval.json

    def on_fit_start(self, trainer, pl_module) -> None:
        self._started = time.time()

    def _evaluate(self, module, random_baseline: bool | None = None) -> dict:
        if self._envs is None:
            self._envs = make_eval_envs(self.cfg.task, self.cfg.eval)
        return evaluate(self._policy(module), self.cfg.task, self.cfg.eval, random_baseline, envs=self._envs)

    def teardown(self, trainer, pl_module, stage: str) -> None:
        for env in self._envs or []:
            env.close()
        self._envs = None

    def on_exception(self, trainer, pl_module, exception) -> None:
        # Ctrl-C or SIGTERM: release the renderers now, while EGL is still initialised; left to the garbage
        # collector at exit they print "Exception ignored ... EGL_NOT_INITIALIZED" tracebacks
        self.teardown(trainer, pl_module, "fit")

    def _policy(self, module) -> Policy:
        return Policy.from_module(module, sample=True, seed=self.cfg.eval.seed)  # evaluate() sets the mode

    def _log(self, trainer: L.Trainer, report: dict) -> None:
        # minutes since training began (evaluations included): success against wall time
        metrics = {"eval/success_rate": report["success_rate"], "eval/minutes": (time.time() - self._started) / 60}
        if "mean" in report and report["actions"] != "mean":
            metrics["eval/success_rate_mean_action"] = report["mean"]["success_rate"]
        if "random_policy" in report:
            metrics["eval/random_policy_success_rate"] = report["random_policy"]["success_rate"]
        # per goal group (drawer: open / close), since a high random floor on one direction can hide the other
        for group, result in report.get(report["actions"], {}).get("by_group", {}).items():
            metrics[f"eval/success_rate/{group}"] = result["success_rate"]
        for logger in trainer.loggers:
            logger.log_metrics(metrics, step=trainer.global_step)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        every, step = self.cfg.eval.every, trainer.global_step
        if trainer.is_global_zero and every and step % every == 0 and step < trainer.max_steps:
            report = self._evaluate(pl_module, random_baseline=False)
            report.pop("_videos")
            self._log(trainer, report)

    def on_train_end(self, trainer, pl_module) -> None:
        if not trainer.is_global_zero:
            return
        report = self._evaluate(pl_module)
        self._log(trainer, report)
        gifs = [video_path(self.run_dir, k) for k in report.get("_videos", {})]
        write_report(report, self.run_dir, step=trainer.global_step)  # writes those GIFs
        log_videos(trainer.loggers, gifs, trainer.global_step)
        self._finished_at = trainer.global_step

    def finish(self, trainer, pl_module) -> None:
        """The final evaluation, if fit did not run it: a run resumed at its last step (stopped during its final
        evaluation) trains nothing, and Lightning then skips on_train_end."""
        if trainer.is_global_zero and self._finished_at != trainer.global_step:
            try:
                self.on_train_end(trainer, pl_module)
            finally:
                self.teardown(trainer, pl_module, "fit")


class StepProgressBar(RichProgressBar):
    """Lightning sizes the bar by epoch length, which an endless batch stream does not have: size it by
    `max_steps` instead, so the bar shows steps done, the losses and an ETA."""

    @property
    def total_train_batches(self) -> int:
        return self.trainer.max_steps

    def _get_train_description(self, current_epoch: int) -> str:
        return f"{'Training':{len(self.validation_description)}}"


class ProgressLog(L.Callback):
    """A line per validation for runs without a progress bar (`trainer.progress_bar=false`: background runs, the
    bench's runs), whose logs would otherwise stay silent for hours: the step, the time per step since the last
    line, the training time left at that pace, and the monitored validation loss."""

    def __init__(self, monitor: str):
        self.monitor = monitor
        self.mark: tuple[float, int] | None = None

    def on_train_start(self, trainer, pl_module) -> None:
        self.mark = (time.monotonic(), trainer.global_step)  # a resumed run counts from its checkpoint's step

    def on_validation_end(self, trainer, pl_module) -> None:
        if trainer.sanity_checking or self.mark is None or not trainer.is_global_zero:
            return
        (then, then_step), now, step = self.mark, time.monotonic(), trainer.global_step
        if step <= then_step:
            return
        per_step = (now - then) / (step - then_step)
        left = datetime.timedelta(seconds=round(per_step * max(trainer.max_steps - step, 0)))
        value = trainer.callback_metrics.get(self.monitor)
        loss = f", {self.monitor} {float(value):.4f}" if value is not None else ""
        print(f"step {step}/{trainer.max_steps}: {per_step:.3f} s/step since step {then_step}, training left "
              f"{left}{loss}", flush=True)
        self.mark = (now, step)


class CriticAtChance(L.Callback):
    """A warning at the end of training when the critic's last held-out categorical accuracy (the share of rows
    whose positive goal has the row's largest logit) is under twice chance, 1/B for B the batch each process
    contrasts. Such a critic ranks no goal above another, so the actor's Q term is flat and the policy it trained is
    behaviour cloning. Binary accuracy hides it: a critic that calls every pair negative scores 1 - 1/B, the
    highest of any. Methods that log no categorical accuracy (GCBC and the value-weighted baselines) get no line.

    The line is for runs that reach `trainer.max_steps` (not interrupted ones), since early in training a critic
    that goes on to learn can sit there too. Measured from images on `drawer` at `preset=cpu` (docs/results.md):
    at step 500, the (256, 2) critics score 3.5-11/B and the (1024, 4) ones that learn 1.6-2.6/B (one of them
    1.9/B at step 1000); at step 9000, 15-29/B and 10-13/B; the (1024, 4) critic that never left chance scored
    0.6-1.3/B throughout."""

    KEY = "val/critic/categorical_accuracy"

    def __init__(self, batch_size: int):
        self.batch_size = batch_size

    def on_train_end(self, trainer, pl_module) -> None:
        value = trainer.callback_metrics.get(self.KEY)
        if value is None or not trainer.is_global_zero or trainer.global_step < trainer.max_steps:
            return
        chance = 1 / (self.batch_size // trainer.world_size)  # each process contrasts within its share of the batch
        if float(value) < 2 * chance:
            print(f"warning: training ended (step {trainer.global_step}) with the critic at chance: its last held-out "
                  f"categorical accuracy is {float(value):.4f}, against 1/B = {chance:.4f}. It ranks no goal above "
                  "another, so the policy is behaviour cloning; tools/critic_collapse_probe.py tells whether it is "
                  "still near its cold init or maps every input to one representation", flush=True)
