"""Running a suite's plan: each run a `crl.train` (or `crl.evaluate`) subprocess, `jobs=N` at a time, trainings in
seed-major order and each evaluation as soon as it can start.

A run whose folder holds `eval.json` is finished and skipped; one with a checkpoint resumes from its newest
(`interrupted.ckpt` or `last.ckpt`), so the same command continues a suite that was stopped. The table
(`crl.bench.report`) is rewritten after every run.

Runs that would train the same weights are trained once: the five tabletop tasks learn from one mixed dataset, so
(cell, seed) gives the same network whichever task it is evaluated on. The first such run of the plan trains; the
others evaluate its final checkpoint on their own task's goals (`crl.evaluate`) and say so in `trained-in.json`.
Each training records its key in `training.json`, so a suite run into the `out=` of another finds the trainings
that suite finished (`finished_trainings`) and evaluates them in the same way.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from crl.bench.report import aggregate, read_run, record_grid, reported_runs
from crl.bench.suites import (
    PRESETS,
    RANDOM,
    SUITES,
    TRAINED_IN,
    TRAINING,
    WALL_TIME,
    Cell,
    Run,
    Suite,
    cell_named,
    plan,
    suite_named,
    suite_of,
    whose,
)
from crl.config import ConfigError, load_config, to_container


def run_overrides(run: Run, preset: str, extra: list[str]) -> list[str]:
    """What a run is: the preset, the task, the cell, the seed and the user's extra overrides."""
    return [*PRESETS[preset], f"task={run.task}", *run.cell.overrides, f"seed={run.seed}", *extra]


def command(run: Run, preset: str, extra: list[str]) -> list[str]:
    """The `crl.train` arguments of a run: the preset, the task, the cell, the seed, the user's extra overrides, and
    the checkpoint to resume from when the folder holds one."""
    args = [*run_overrides(run, preset, extra), f"run_dir={run.folder}", "trainer.progress_bar=false"]
    from crl.train import newest_checkpoint

    ckpt = newest_checkpoint(run.folder / "checkpoints")
    return [*args, f"ckpt_path={ckpt}"] if ckpt else args


# What a task's evaluation reads and its training does not (crl.train uses task.name only to find the dataset, and
# the dataset's own key is part of `training_key`)
EVAL_ONLY_TASK_KEYS = ("name", "horizon", "num_eval_goals")
# perf settings that change how a step runs and not a single number it computes (tests/test_module.py compares them
# bitwise): left out of the key, so trainings recorded before such a setting existed still match
BITWISE_EXACT_PERF_KEYS = ("bf16_images",)
# algo settings added after trainings were recorded, at whose null a run trains as before they existed: left out of
# the key when null, so that those trainings still match
LATER_ALGO_KEYS = ("critic_weights", "actor_mlp_width", "actor_mlp_depth")


def training_key(run: Run, preset: str, extra: list[str]) -> str:
    """Everything a run's weights depend on: its composed config less the task's evaluation-only keys, and the
    dataset it trains on. Two runs with the same key train the same network (seeded the same, on the same data);
    the evaluation during training reads the environment's own random streams, not the training's."""
    from crl.tasks import dataset_path

    cfg = load_config(run_overrides(run, preset, extra))
    held = to_container(cfg)
    for key in EVAL_ONLY_TASK_KEYS:
        held["task"].pop(key)
    for key in BITWISE_EXACT_PERF_KEYS:
        held["perf"].pop(key)
    for key in LATER_ALGO_KEYS:
        if held["algo"][key] is None:
            held["algo"].pop(key)
    return json.dumps({"config": held, "dataset": str(dataset_path(cfg))}, sort_keys=True)


def shared_trainings(runs: list[Run], preset: str, extra: list[str],
                     elsewhere: dict[str, Run] | None = None) -> tuple[dict[Run, Run], dict[Run, str]]:
    """For each run whose weights are already trained, the run that trains them: an earlier run of the plan, or a
    finished training of another suite (`elsewhere`, by training key: `finished_trainings`). Also the training key
    of each run that does train."""
    first: dict[str, Run] = dict(elsewhere or {})
    source, keys = {}, {}
    for run in runs:
        key = training_key(run, preset, extra)
        trainer = first.setdefault(key, run)
        if trainer is run:
            keys[run] = key
        else:
            source[run] = trainer
    return source, keys


def finished_trainings(out: Path, suite: Suite) -> dict[str, Run]:
    """The finished trainings of the other suites under `out`, by their training key (recorded in their folders'
    `training.json`): the ablation's reference cell, and each sweep's default value, are the comparison's stable CRL
    run, so a suite run into the same `out=` evaluates those weights instead of training them again."""
    found: dict[str, Run] = {}
    for other in SUITES:
        if other == suite.name:
            continue
        for record in sorted((out / other).glob(f"*/*/seed*/{TRAINING}")):
            folder = record.parent
            if (folder / "eval.json").is_file() and not (folder / TRAINED_IN).is_file() and folder.name[4:].isdigit():
                found.setdefault(record.read_text(), Run(folder.parents[1].name, Cell(cell_named(other, folder)),
                                                         int(folder.name[4:]), folder))
    return found


def trainer_label(run: Run, trainer: Run, suite: Suite) -> str:
    """Whose weights `run` evaluates, as its progress line says: another task of this suite (the cell named where
    it differs from the run's), or another suite's run."""
    task, cell, other = whose(suite, run.cell.name, trainer.folder)
    if other:
        return f"{other} {trainer.label}"
    return task if cell is None else f"{task} {cell}"


def evaluation_command(run: Run, trainer: Run, preset: str, extra: list[str]) -> list[str]:
    """The `crl.evaluate` arguments that evaluate `trainer`'s final weights on `run`'s task into `run`'s folder
    (with the suite's `eval.` settings: the checkpoint's may predate them)."""
    task = to_container(load_config(run_overrides(run, preset, extra)))["task"]
    return [f"ckpt={trainer.folder / 'checkpoints' / 'last.ckpt'}", f"out={run.folder}",
            *[f"task.{key}={task[key]}" for key in EVAL_ONLY_TASK_KEYS], *[a for a in extra if a.startswith("eval.")]]


def claim_folder(folder: Path, settings: dict, overwrite: bool, log=print) -> None:
    """A suite folder belongs to one setting (suite, preset, overrides), recorded in its `suite.json`: the same
    setting continues it; another is refused, or with `overwrite` the old folder is set aside (renamed, not
    deleted) and a new one started."""
    record = folder / "suite.json"
    if record.is_file():
        held = {k: v for k, v in json.loads(record.read_text()).items() if k in settings}  # less `grids`
        if held == settings:
            return
        if not overwrite:
            differ = ", ".join(f"{k}: {held.get(k)!r} there, {v!r} now" for k, v in settings.items()
                               if held.get(k) != v)
            raise ConfigError(f"out: {folder} holds results of another setting ({differ}); run with that setting "
                              "to continue it, another out=, or overwrite=true to set it aside")
        aside = folder.with_name(f"{folder.name}.replaced-{time.strftime('%Y%m%d-%H%M%S')}")
        folder.rename(aside)
        log(f"set the old results aside in {aside}")
    elif folder.is_dir() and any(folder.iterdir()) and not overwrite:
        raise ConfigError(f"out: {folder} holds files but no suite.json, so not a suite's results; choose another "
                          "out= or overwrite=true to set it aside")
    elif folder.is_dir() and any(folder.iterdir()):
        aside = folder.with_name(f"{folder.name}.replaced-{time.strftime('%Y%m%d-%H%M%S')}")
        folder.rename(aside)
        log(f"set the old folder aside in {aside}")
    folder.mkdir(parents=True, exist_ok=True)
    record.write_text(json.dumps(settings, indent=1))


def resources_per_job(jobs: int, extra: list[str], cores: int | None = None) -> list[str]:
    """Overrides that share the machine's cores among `jobs` runs at once (torch threads and evaluation processes),
    unless the user set them: small networks use a second core poorly (a state step takes 20 ms on 2 threads and 26
    on 1 here), so two single-threaded runs side by side finish sooner than two in turn."""
    if jobs == 1:
        return []
    share = str(max(1, (cores or os.cpu_count() or 1) // jobs))
    given = {arg.split("=", 1)[0] for arg in extra}
    return [f"{key}={share}" for key in ("perf.threads", "eval.workers") if key not in given]


def random_runs(runs: list[Run], extra: list[str]) -> list[Run]:
    """One random-policy evaluation per task of the plan, unless the user chose `eval.random_baseline` (then each
    run does as told). The random policy's success depends on the task and the evaluation settings alone, so
    measuring it beside every run repeated the same rollouts: a third of a suite's evaluation time."""
    if any(arg.split("=", 1)[0] == "eval.random_baseline" for arg in extra):
        return []

    def measured_beside(run: Run) -> bool:  # a run finished with its own random evaluation
        path = run.folder / "eval.json"
        return path.is_file() and "random_policy" in json.loads(path.read_text())

    return [Run(task, RANDOM, 0, runs_of_task[0].folder.parents[1] / "random")
            for task, runs_of_task in _by_task(runs).items() if not all(map(measured_beside, runs_of_task))]


def collect_missing_datasets(trainings: dict[Run, str], preset: str, extra: list[str], log=print) -> None:
    """Collect each dataset that the trainings (each run with its `training_key`, which names its dataset) learn from
    and the cache lacks, once and before any run starts. Runs started side by side on an empty cache would each
    collect the same dataset (one copy is kept, the others thrown away), each on its share of the cores and each
    counting the collection in its wall time. A `data.path` that does not exist is `ensure_dataset`'s ConfigError,
    raised here once rather than by every run."""
    from crl.tasks import ensure_dataset

    missing: dict[Path, Run] = {}
    for run, key in trainings.items():
        if not (path := Path(json.loads(key)["dataset"])).exists():
            missing.setdefault(path, run)
    for run in missing.values():
        start = time.time()
        ensure_dataset(load_config(run_overrides(run, preset, extra)), log)
        log(f"collected in {(time.time() - start) / 60:.1f} min, before the runs (in no run's wall time)")


def _by_task(runs: list[Run]) -> dict[str, list[Run]]:
    grouped: dict[str, list[Run]] = {}
    for run in runs:
        grouped.setdefault(run.task, []).append(run)
    return grouped


def run_suite(name: str, preset: str, seeds: int | range, out: Path, extra: list[str],
              tasks: tuple[str, ...] | None = None, cells: tuple[str, ...] | None = None, overwrite: bool = False,
              log=print, jobs: int = 1) -> dict:
    """Run (or continue) a suite, `jobs` runs at a time, then aggregate it; returns the aggregate. A run whose
    weights an earlier run trains waits for it and evaluates its final checkpoint; the random policy is evaluated
    once per task, first."""
    suite = suite_named(name)
    if preset not in PRESETS:
        raise ConfigError(f"preset: expected one of {', '.join(PRESETS)}, got {preset!r}")
    runs = plan(suite, preset, seeds, out, tasks, cells)
    claim_folder(out / suite.name, {"suite": name, "preset": preset, "overrides": list(extra)}, overwrite, log)
    record_grid(out / suite.name, runs)
    reported = reported_runs(suite, preset, out, runs)
    randoms = random_runs(runs, extra)
    shared = [*resources_per_job(jobs, extra), *(["eval.random_baseline=false"] if randoms else [])]
    source, keys = shared_trainings(runs, preset, [*extra, *shared], finished_trainings(out, suite))
    _record_training_keys(keys)
    todo = [r for r in [*randoms, *runs] if not (r.folder / "eval.json").is_file()]
    finished = sum((r.folder / "eval.json").is_file() for r in runs)
    outside = sum(suite_of(trainer.folder) != suite.name for trainer in source.values())
    log(f"{suite.name}: {len(runs)} runs ({finished} finished), {len(runs) - len(source)} of them trained"
        + (f" ({outside} evaluate weights another suite trained in {out})" if outside else "")
        + f", preset {preset}, into {out / suite.name}" + (f", {jobs} at a time" if jobs > 1 else ""))
    waiting, running, failed = list(todo), {}, set()
    durations: dict[Job, list[float]] = {}
    kind = {r: "random" if r.cell is RANDOM else "evaluate" if r in source else "train" for r in todo}
    collect_missing_datasets({r: keys[r] for r in todo if kind[r] == "train"}, preset, [*extra, *shared], log)
    table = None
    previous = _stop_on_sigterm()

    checked: dict[Run, bool] = {}

    def stale(trainer: Run | None) -> bool:  # a finished run's checkpoint does not change: look once
        if trainer is not None and trainer not in checked:
            checked[trainer] = run_is_stale(trainer)
        return checked.get(trainer, False)

    def ready(run: Run) -> bool:  # a run evaluating another's weights starts once that run has finished
        trainer = source.get(run)
        return trainer is None or ((trainer.folder / "eval.json").is_file()
                                   and trainer not in {r for r, *_ in running.values()})

    def arguments(run: Run) -> list[str]:
        if kind[run] == "random":
            return ["crl.evaluate", "policy=random", *PRESETS[preset], f"task={run.task}", *extra,
                    *resources_per_job(jobs, extra), f"out={run.folder}"]
        if kind[run] == "evaluate":
            run.folder.mkdir(parents=True, exist_ok=True)
            (run.folder / TRAINED_IN).write_text(json.dumps({"folder": str(source[run].folder)}))
            return ["crl.evaluate", *evaluation_command(run, source[run], preset, [*extra, *shared])]
        return ["crl.train", *command(run, preset, [*extra, *shared])]

    try:
        while waiting or running:
            for run in [r for r in waiting if source.get(r) in failed or ready(r) and stale(source.get(r))]:
                waiting.remove(run)
                failed.add(run)
                why = ("failed" if source[run] in failed else
                       "ended before its final checkpoint: remove its eval.json and run the suite again")
                log(f"{run.label}: not evaluated, its training ({source[run].label}) {why}")
            while len(running) < jobs and (run := next_to_start(waiting, ready, kind)):
                waiting.remove(run)
                logfile = run.folder.parent / f"{run.folder.name}.log"
                logfile.parent.mkdir(parents=True, exist_ok=True)
                stream = logfile.open("a")
                process = subprocess.Popen([sys.executable, "-m", *arguments(run)], stdout=stream,
                                           stderr=subprocess.STDOUT)
                running[process] = (run, logfile, stream, time.time())
            done = next((p for p in running if p.poll() is not None), None)
            if done is None:
                time.sleep(0.5)
                continue
            run, logfile, stream, start = running.pop(done)
            stream.close()
            took = time.time() - start
            durations.setdefault(_job(run, kind), []).append(took)
            _add_wall_time(run.folder, took, jobs)
            label, success, how = _outcome(run, kind[run], source.get(run), suite)
            if success is None:
                failed.add(run)
            status = (f"success {success:.2f}" if success is not None
                      else f"FAILED (exit {done.returncode}; log {logfile})")
            count = sum(len(ds) for ds in durations.values())
            log(f"[{count}/{len(todo)}] {label}: {status}, {how} in {took / 60:.1f} min; "
                + eta([_job(r, kind) for r in waiting], durations, jobs,
                      running=[(_job(r, kind), time.time() - began) for r, _, _, began in running.values()]))
            table = aggregate(suite, reported, out / suite.name)  # after every run: a stopped suite keeps its table
    finally:  # Ctrl-C reaches the runs too; a suite stopped otherwise stops its runs, which then checkpoint
        for process in running:
            process.terminate()  # a run checkpoints and stops; one already evaluating finishes its evaluation
        for process, (run, _, stream, start) in running.items():
            process.wait()
            stream.close()
            _add_wall_time(run.folder, time.time() - start, jobs)
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return table if table is not None else aggregate(suite, reported, out / suite.name)


def _record_training_keys(keys: dict[Run, str]) -> None:
    """Write each training's key into its folder (`training.json`), once: so that another suite run into the same
    out= can find it, under the key it started with (a later command's jobs= can change the threads in it)."""
    for run, key in keys.items():
        record = run.folder / TRAINING
        if not record.is_file():
            run.folder.mkdir(parents=True, exist_ok=True)
            record.write_text(key)


def _outcome(run: Run, kind: str, trainer: Run | None, suite: Suite) -> tuple[str, float | None, str]:
    """What a finished job's progress line says of it: its label, its success (None: it failed) and how it got
    there (trained, or evaluated: the random policy, or whose weights)."""
    if kind == "random":
        report = run.folder / "eval.json"
        success = json.loads(report.read_text())["success_rate"] if report.is_file() else None
        return f"{run.task} random policy", success, "evaluated"
    finished = read_run(run)
    how = f"evaluated ({trainer_label(run, trainer, suite)}'s weights)" if trainer else "trained"
    return run.label, finished["success"] if finished else None, how


def next_to_start(waiting: list[Run], can_start, kind: dict[Run, str]) -> Run | None:
    """The run to start next among those that can start: an evaluation (the random policy's, or of weights another
    run has trained) before any training, since it takes minutes and completes a trained network's results on
    every task, so that a stopped suite has a row for each network it trained; otherwise the first in the plan's
    seed-major order."""
    evaluation = next((r for r in waiting if kind[r] != "train" and can_start(r)), None)
    return evaluation or next((r for r in waiting if can_start(r)), None)


_KIND_NAMES = {"random": "random-policy evaluation", "train": "training", "evaluate": "borrowed-weights evaluation"}


Job = tuple[str, str | None]  # what the ETA times a job as: its kind, and a training's cell


def _job(run: Run, kind: dict[Run, str]) -> Job:
    """A training is timed by its cell (the ablation's cells differ tenfold in cost), any other job by its kind."""
    return kind[run], run.cell.name if kind[run] == "train" else None


def _mean(values: list[float]) -> float:
    return sum(values) / len(values)


def eta(pending: list[Job], durations: dict[Job, list[float]], jobs: int,
        running: list[tuple[Job, float]] = ()) -> str:
    """The progress line's estimate: each pending job at the mean time of the same jobs so far (a training at its
    cell's), or else of its kind (random, train or evaluate), `jobs` at a time; a running job (with the seconds it
    has run) at what is left of that, so that a run about to finish beside the one just finished is not counted
    whole. A kind none of whose jobs has finished yet is counted at the shortest mean known, so the estimate is
    then a lower bound, and says so: before the first training finishes, the one-minute random-policy evaluations
    would otherwise promise a suite of hours in an hour."""
    of_kind: dict[str, list[float]] = {}
    for (kind, _), ds in durations.items():
        of_kind.setdefault(kind, []).extend(ds)
    by_kind = {k: _mean(ds) for k, ds in of_kind.items() if ds}
    jobs_left = [*((job, 0.0) for job in pending), *running]
    if not jobs_left:
        return "ETA 0 min"
    if not by_kind:
        return "ETA unknown"
    floor = min(by_kind.values())

    def expected(job: Job) -> float:
        return _mean(durations[job]) if durations.get(job) else by_kind.get(job[0], floor)

    minutes = sum(max(expected(job) - ran, 0.0) for job, ran in jobs_left) / jobs / 60
    unmeasured = sorted({kind for (kind, _), _ in jobs_left if kind not in by_kind})
    if not unmeasured:
        return f"ETA {minutes:.0f} min"
    return f"ETA at least {minutes:.0f} min (no {', '.join(_KIND_NAMES[k] for k in unmeasured)} has finished yet)"


def run_is_stale(run: Run) -> bool:
    """Whether a finished run's last.ckpt is older than its evaluation (a kill in the seconds between the final
    evaluation and the final checkpoint), so that it is not the weights eval.json judged."""
    import torch

    ckpt = run.folder / "checkpoints" / "last.ckpt"
    evaluated = json.loads((run.folder / "eval.json").read_text()).get("step")
    return not ckpt.is_file() or torch.load(ckpt, mmap=True, weights_only=True)["global_step"] != evaluated


def _stop_on_sigterm():
    """SIGTERM (a queue's time limit, `kill`) stops a suite as Ctrl-C does: its runs checkpoint and the same
    command continues it. Returns the handler it replaced (None off the main thread, where none can be set)."""
    def stop(signum, frame):
        raise KeyboardInterrupt

    try:
        return signal.signal(signal.SIGTERM, stop)
    except ValueError:
        return None


def _add_wall_time(folder: Path, seconds: float, jobs: int = 1) -> None:
    """Add one attempt's wall time (training, evaluation, start-up) to the run's record, so that a run resumed after
    an interruption reports all the time it took, not only its last part; `jobs`: how many ran side by side."""
    path = folder / WALL_TIME
    held = json.loads(path.read_text()) if path.is_file() else {"seconds": 0.0, "attempts": 0, "jobs": 1}
    if folder.is_dir():
        path.write_text(json.dumps({"seconds": held["seconds"] + seconds, "attempts": held["attempts"] + 1,
                                    "jobs": max(held.get("jobs", 1), jobs)}))
