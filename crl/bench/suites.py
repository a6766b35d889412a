"""Experiment suites: the paper's comparisons and ablations as grids of `crl.train` runs, one command each.

    python -m crl.bench suite=comparison seeds=3 preset=state out=bench-out

Each cell of a suite is a list of `crl.train` overrides; each (task, cell, seed) is one run in its own folder
`<out>/<suite>/<task>/<cell>/seed<k>`, run as a subprocess one after another (`jobs=N`: N at a time), trainings in
seed-major order, each evaluation as soon as it can start. A run whose folder holds `eval.json` is finished and
skipped; one with a checkpoint resumes from its newest (`interrupted.ckpt` or `last.ckpt`), so the same command
continues a suite that was stopped. The aggregate (`results.csv`, `results.md`, figures) is rewritten after
every run from whatever has finished in the suite's folder, this command's runs or an earlier one's.

Runs that would train the same weights are trained once: the five tabletop tasks learn from one mixed dataset, so
(cell, seed) gives the same network whichever task it is evaluated on. The first such run of the plan trains; the
others evaluate its final checkpoint on their own task's goals (`crl.evaluate`) and say so in `trained-in.json`.
Each training records its key in `training.json`, so a suite run into the `out=` of another finds the trainings
that suite finished (`finished_trainings`) and evaluates them in the same way.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from crl.config import ConfigError

# The paper's five simulated tasks (its Fig. 3) and what each preset trains with.
PAPER_TASKS = ("drawer", "pick_place_table", "pick_place_drawer", "push_block_open_drawer", "push_block_close_drawer")
PRESETS = {
    "cpu": ["experiment=default"],  # images, the CPU-sized default (10-30 min a run on 2 AMX cores, 90+ on AVX2)
    "state": ["experiment=state"],  # states: minutes a run, the affordable way to run the comparison here
    "paper": ["experiment=paper"],  # the paper's budget: a GPU's work
    "smoke": ["experiment=smoke"],  # seconds: checks that a suite runs end to end
}
IMAGE_ONLY = "image-only"  # a cell that only makes sense on pixels (the CNN, random crops)


@dataclass(frozen=True)
class Cell:
    name: str
    overrides: tuple[str, ...] = ()
    tags: tuple[str, ...] = ()
    x: float | None = None  # the swept value, for sweeps plotted against it


@dataclass(frozen=True)
class Suite:
    name: str
    tasks: tuple[str, ...]
    cells: tuple[Cell, ...]
    figure: str  # "bars" (one bar per cell and task) or "sweep" (success against the cell's x)
    x_label: str = ""
    description: str = ""
    claims: tuple[Claim, ...] = ()  # what the paper states of this suite's cells, checked by `check_claim`


@dataclass(frozen=True)
class Claim:
    """One statement of the paper that a suite's table can check: on `task`, the reference cell (stable CRL) is
    `expected` ("ahead", "behind" or "not behind": level or ahead) against `against` (a cell; None: the best of
    the others)."""
    task: str
    statement: str
    expected: str
    against: str | None = None


def _sweep(key: str, values, fmt=str) -> tuple[Cell, ...]:
    return tuple(Cell(f"{key.split('.')[-1]}={fmt(v)}", (f"{key}={v}",), x=float(v)) for v in values)


SUITES = {
    "comparison": Suite(
        "comparison", PAPER_TASKS,
        (Cell("stable_crl"), Cell("gcbc", ("algo=gcbc",)), Cell("gciql", ("algo=gciql",)),
         Cell("wgcsl", ("algo=wgcsl",)), Cell("gofar", ("algo=gofar",)), Cell("prior_crl", ("algo=prior_crl",))),
        "bars", description="stable CRL against the paper's baselines on its five tasks (Fig. 3)",
        claims=(Claim("drawer", "matches or surpasses every baseline (Fig. 3)", "not behind"),
                *(Claim(task, "surpasses every baseline by a marked margin; the baselines fail (Fig. 3)", "ahead")
                  for task in ("pick_place_table", "pick_place_drawer", "push_block_open_drawer")),
                Claim("push_block_close_drawer", "worse than GC-IQL (Fig. 3; the block occludes the handle)",
                      "behind", "gciql"),
                Claim("push_block_close_drawer", "worse than GCBC (Fig. 3)", "behind", "gcbc"))),
    "ablation": Suite(
        "ablation", ("drawer",),
        (Cell("stable_crl"),
         Cell("resnet18", ("algo.encoder=resnet18",), (IMAGE_ONLY,)),
         Cell("mlp(256,2)", ("algo.mlp_width=256", "algo.mlp_depth=2")),
         Cell("mlp(1024,2)", ("algo.mlp_width=1024", "algo.mlp_depth=2")),
         Cell("mlp(1024,4)", ("algo.mlp_width=1024", "algo.mlp_depth=4")),
         Cell("mlp(2048,4)", ("algo.mlp_width=2048", "algo.mlp_depth=4")),
         Cell("no_layernorm", ("algo.layernorm=false",)),
         Cell("init=1e-4", ("algo.critic_final_init=1e-4",)),
         Cell("no_augmentation", ("algo.augment_prob=0.0",), (IMAGE_ONLY,))),
        "bars", description="each design decision D1-D5 switched on drawer (Fig. 2 and the appendix)",
        claims=(Claim("drawer", "the 3-layer CNN beats ResNet-18, 81% vs 28% (D1)", "ahead", "resnet18"),
                Claim("drawer", "a wide MLP is better: (1024, 4) gives the best result (D1)", "behind", "mlp(1024,4)"),
                Claim("drawer", "layer normalisation is critical (D3)", "ahead", "no_layernorm"),
                Claim("drawer", "cold init Unif[-1e-12, 1e-12] beats Unif[-1e-4, 1e-4], 82% vs 33% (D4)", "ahead",
                      "init=1e-4"),
                Claim("drawer", "random-crop augmentation is critical (D5)", "ahead", "no_augmentation"))),
    "batch_size": Suite("batch_size", ("drawer",), _sweep("data.batch_size", (64, 128, 256, 512, 1024, 2048)),
                        "sweep", "batch size", "the appendix's batch-size sweep"),
    "repr_dim": Suite("repr_dim", ("drawer",), _sweep("algo.repr_dim", (4, 8, 16, 32, 64)), "sweep",
                      "representation dimension", "the appendix's representation-dimension sweep"),
    "init_range": Suite("init_range", ("drawer",), _sweep("algo.critic_final_init", (1e-16, 1e-12, 1e-8, 1e-4)),
                        "sweep", "cold-init range r (final layers ~ Unif[-r, r])", "the appendix's init sweep"),
    "dataset_size": Suite("dataset_size", ("drawer",), _sweep("data.fraction", (0.1, 0.25, 0.5, 1.0)), "sweep",
                          "fraction of training episodes", "success and held-out binary accuracy against data size"),
}


@dataclass(frozen=True)
class Run:
    task: str
    cell: Cell
    seed: int
    folder: Path

    @property
    def label(self) -> str:
        return f"{self.task} {self.cell.name} seed {self.seed}"


def split_names(text: str) -> tuple[str, ...]:
    """The names of a `tasks=` or `cells=` list: split at the commas outside parentheses, since a cell's name can
    hold one (`mlp(256,2)`)."""
    return tuple(name for name in re.split(r",(?![^()]*\))", text) if name)


def plan(suite: Suite, preset: str, seeds: int, out: Path, tasks: tuple[str, ...] | None = None,
         cells: tuple[str, ...] | None = None) -> list[Run]:
    """Every run of the suite, in the order they will run: seed-major, so that a stopped suite has every cell at
    the same number of seeds. `tasks`/`cells` restrict it; pixel-only cells are left out of the state preset."""
    if cells:
        unknown = [c for c in cells if c not in {cell.name for cell in suite.cells}]
        if unknown:
            raise ConfigError(f"cells: {', '.join(unknown)} not in suite {suite.name}; its cells: "
                              f"{', '.join(c.name for c in suite.cells)}")
    chosen = tasks or suite.tasks
    kept = [c for c in suite.cells
            if not (preset == "state" and IMAGE_ONLY in c.tags) and (not cells or c.name in cells)]
    return [Run(task, cell, seed, out / suite.name / task / _safe(cell.name) / f"seed{seed}")
            for seed in range(seeds) for task in chosen for cell in kept]


def grid_of(runs: list[Run]) -> dict:
    """The tasks, cells and number of seeds a command's runs span, as `suite.json` records them."""
    return {"tasks": list(dict.fromkeys(r.task for r in runs)), "cells": list(dict.fromkeys(r.cell.name for r in runs)),
            "seeds": max((r.seed + 1 for r in runs), default=0)}


def record_grid(folder: Path, runs: list[Run]) -> None:
    """Add this command's grid to the folder's `suite.json` (once), so that the table names every command that
    ran into the folder, and a part run first (`cells=`) reports the whole grid an earlier command asked for."""
    record = folder / "suite.json"
    held = json.loads(record.read_text())
    if (grid := grid_of(runs)) not in held.setdefault("grids", []):
        held["grids"].append(grid)
        record.write_text(json.dumps(held, indent=1))


def _recorded_grids(suite: Suite, out: Path) -> list[dict]:
    """The grids recorded in the folder's `suite.json`, earliest command first, less cells the suite no longer has
    (a grid left with none is dropped)."""
    record = out / suite.name / "suite.json"
    names = {c.name for c in suite.cells}
    grids = json.loads(record.read_text()).get("grids", []) if record.is_file() else []
    return [g | {"cells": cells} for g in grids if (cells := [c for c in g["cells"] if c in names])]


def reported_runs(suite: Suite, preset: str, seeds: int, out: Path, runs: list[Run]) -> list[Run]:
    """The grid a suite folder's table reports: the smallest one holding the grids of every command run into the
    folder (recorded in `suite.json`), this command's runs and every run that has finished there. So running part
    of a suite into its folder (`cells=`, `tasks=`, fewer `seeds=`, e.g. to finish the runs a question needs first)
    adds to the table the rest of it wrote rather than replacing it by the part's, under the whole command."""
    finished = {p.parent for p in (out / suite.name).glob("*/*/seed*/eval.json")}
    most = max((int(f.name[4:]) + 1 for f in finished if f.name[4:].isdigit()), default=0)
    grids = [*_recorded_grids(suite, out), grid_of(runs),
             grid_of([r for r in plan(suite, preset, max(seeds, most), out) if r.folder in finished])]
    return plan(suite, preset, max(g["seeds"] for g in grids) or seeds, out,
                tuple(dict.fromkeys(t for g in grids for t in g["tasks"])),
                tuple(dict.fromkeys(c for g in grids for c in g["cells"])))


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_=." else "_" for ch in name)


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
TRAINED_IN = "trained-in.json"  # in the folder of a run that was not trained itself: the run whose weights it evaluates


def training_key(run: Run, preset: str, extra: list[str]) -> str:
    """Everything a run's weights depend on: its composed config less the task's evaluation-only keys, and the
    dataset it trains on. Two runs with the same key train the same network (seeded the same, on the same data);
    the evaluation during training reads the environment's own random streams, not the training's."""
    from crl.config import load_config, to_container
    from crl.tasks import dataset_path

    cfg = load_config(run_overrides(run, preset, extra))
    held = to_container(cfg)
    for key in EVAL_ONLY_TASK_KEYS:
        held["task"].pop(key)
    return json.dumps({"config": held, "dataset": str(dataset_path(cfg))}, sort_keys=True)


TRAINING = "training.json"  # in the folder of a run that trains: its `training_key`, for other suites to find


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
                found.setdefault(record.read_text(), Run(folder.parents[1].name, Cell(_cell_named(other, folder)),
                                                         int(folder.name[4:]), folder))
    return found


def _suite_of(folder: Path) -> str:
    """The suite a run folder (`<out>/<suite>/<task>/<cell>/seed<k>`) belongs to."""
    return folder.parents[2].name


def _cell_named(suite_name: str, folder: Path) -> str:
    """The name of the cell whose runs a suite keeps in `folder` (`<task>/<cell>/seed<k>`: its name made safe)."""
    cells = SUITES[suite_name].cells if suite_name in SUITES else ()
    return next((c.name for c in cells if _safe(c.name) == folder.parent.name), folder.parent.name)


def _whose(suite: Suite, cell: str, trainer: Path) -> tuple[str, str | None, str | None]:
    """Who trained the weights a run of `cell` evaluates, as a label names them: the trainer's task, its cell (None
    where it is the run's own and the suite is this one) and its suite (None where it is this one)."""
    other = _suite_of(trainer)
    source_cell = _cell_named(other, trainer)
    same_suite = other == suite.name
    return trainer.parents[1].name, None if same_suite and source_cell == cell else source_cell, (
        None if same_suite else other)


def trainer_label(run: Run, trainer: Run, suite: Suite) -> str:
    """Whose weights `run` evaluates, as its progress line says: another task of this suite (the cell named where
    it differs from the run's), or another suite's run."""
    task, cell, other = _whose(suite, run.cell.name, trainer.folder)
    if other:
        return f"{other} {trainer.label}"
    return task if cell is None else f"{task} {cell}"


def evaluation_command(run: Run, trainer: Run, preset: str, extra: list[str]) -> list[str]:
    """The `crl.evaluate` arguments that evaluate `trainer`'s final weights on `run`'s task into `run`'s folder
    (with the suite's `eval.` settings: the checkpoint's may predate them)."""
    from crl.config import load_config, to_container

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


RANDOM = Cell("random")  # the uniform-random policy: one evaluation per task, in <out>/<suite>/<task>/random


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


def _by_task(runs: list[Run]) -> dict[str, list[Run]]:
    grouped: dict[str, list[Run]] = {}
    for run in runs:
        grouped.setdefault(run.task, []).append(run)
    return grouped


def run_suite(name: str, preset: str, seeds: int, out: Path, extra: list[str],
              tasks: tuple[str, ...] | None = None, cells: tuple[str, ...] | None = None, overwrite: bool = False,
              log=print, jobs: int = 1) -> dict:
    """Run (or continue) a suite, `jobs` runs at a time, then aggregate it; returns the aggregate. A run whose
    weights an earlier run trains waits for it and evaluates its final checkpoint; the random policy is evaluated
    once per task, first."""
    if name not in SUITES:
        raise ConfigError(f"suite: expected one of {', '.join(SUITES)}, got {name!r}")
    if preset not in PRESETS:
        raise ConfigError(f"preset: expected one of {', '.join(PRESETS)}, got {preset!r}")
    suite = SUITES[name]
    runs = plan(suite, preset, seeds, out, tasks, cells)
    claim_folder(out / suite.name, {"suite": name, "preset": preset, "overrides": list(extra)}, overwrite, log)
    record_grid(out / suite.name, runs)
    reported = reported_runs(suite, preset, seeds, out, runs)
    randoms = random_runs(runs, extra)
    shared = [*resources_per_job(jobs, extra), *(["eval.random_baseline=false"] if randoms else [])]
    source, keys = shared_trainings(runs, preset, [*extra, *shared], finished_trainings(out, suite))
    for run, key in keys.items():  # so that another suite run into the same out= can find this training; the key
        record = run.folder / TRAINING  # it started under (a later command's jobs= can change the threads in it)
        if not record.is_file():
            run.folder.mkdir(parents=True, exist_ok=True)
            record.write_text(key)
    todo = [r for r in [*randoms, *runs] if not (r.folder / "eval.json").is_file()]
    finished = sum((r.folder / "eval.json").is_file() for r in runs)
    outside = sum(_suite_of(trainer.folder) != suite.name for trainer in source.values())
    log(f"{suite.name}: {len(runs)} runs ({finished} finished), {len(runs) - len(source)} of them trained"
        + (f" ({outside} evaluate weights another suite trained in {out})" if outside else "")
        + f", preset {preset}, into {out / suite.name}" + (f", {jobs} at a time" if jobs > 1 else ""))
    waiting, running, failed = list(todo), {}, set()
    durations: dict[Job, list[float]] = {}
    kind = {r: "random" if r.cell is RANDOM else "evaluate" if r in source else "train" for r in todo}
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
            if kind[run] == "random":
                report = run.folder / "eval.json"
                success = json.loads(report.read_text())["success_rate"] if report.is_file() else None
                label, how = f"{run.task} random policy", "evaluated"
            else:
                finished = _read_run(run)
                success = finished["success"] if finished else None
                label = run.label
                how = f"evaluated ({trainer_label(run, source[run], suite)}'s weights)" if run in source else "trained"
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


WALL_TIME = "suite-wall.json"  # in a run's folder: its wall time summed over the suite's attempts


def _add_wall_time(folder: Path, seconds: float, jobs: int = 1) -> None:
    """Add one attempt's wall time (training, evaluation, start-up) to the run's record, so that a run resumed after
    an interruption reports all the time it took, not only its last part; `jobs`: how many ran side by side."""
    path = folder / WALL_TIME
    held = json.loads(path.read_text()) if path.is_file() else {"seconds": 0.0, "attempts": 0, "jobs": 1}
    if folder.is_dir():
        path.write_text(json.dumps({"seconds": held["seconds"] + seconds, "attempts": held["attempts"] + 1,
                                    "jobs": max(held.get("jobs", 1), jobs)}))


# ------------------------------------------------------------------------------------------------ aggregation
def _read_run(run: Run) -> dict | None:
    """One finished run's numbers: sampled-action success, its per-group rates, random's, the last held-out
    binary accuracy, and learning curves from metrics.csv."""
    path = run.folder / "eval.json"
    if not path.is_file():
        return None
    report = json.loads(path.read_text())
    headline = report.get("sampled", report)
    trained_in = run.folder / TRAINED_IN
    trainer = Path(json.loads(trained_in.read_text())["folder"]) if trained_in.is_file() else run.folder
    borrowed = trainer != run.folder
    step = report.get("step")
    if borrowed and (trainer / "eval.json").is_file():
        step = json.loads((trainer / "eval.json").read_text()).get("step")
    row = {"task": run.task, "cell": run.cell.name, "seed": run.seed, "x": run.cell.x,
           "success": headline["success_rate"], "step": step, "trained_in": trainer if borrowed else None,
           "random": (report.get("random_policy") or _task_random(run)).get("success_rate"),
           "groups": {g: v["success_rate"] for g, v in headline.get("by_group", {}).items()}}
    # a run on borrowed weights evaluated its task once, on the final weights; its metrics.csv is the trainer's,
    # whose success curve is another task's, but whose critic is its own
    once = [(float(step), headline["success_rate"])] if borrowed and step is not None else []
    curves: dict[str, list[tuple[float, float]]] = {"success": once, "binary_accuracy": []}
    metrics = trainer / "metrics.csv"
    keys = () if borrowed else (("eval/success_rate", "success"),)
    if metrics.is_file():
        with metrics.open() as f:
            for r in csv.DictReader(f):
                for key, name in (*keys, ("val/critic/binary_accuracy", "binary_accuracy")):
                    if r.get(key):
                        curves[name].append((float(r["step"]), float(r[key])))
    row["curves"] = curves
    wall = run.folder / WALL_TIME
    timing = json.loads(wall.read_text()) if wall.is_file() else {}
    row["wall_min"], row["jobs"] = timing["seconds"] / 60 if timing else None, timing.get("jobs", 1)
    row["commit"], row["resumed_at"] = _attempt_commits(trainer)
    row["binary_accuracy"] = curves["binary_accuracy"][-1][1] if curves["binary_accuracy"] else None
    return row


def _attempt_commits(trainer: Path) -> tuple[str | None, list[str]]:
    """The commit a training started at and those its resumed attempts ran at (`crl.train.run_records`), so that a
    run continued across commits is not credited to its first alone."""
    from crl.train import run_records

    def commit(path: Path) -> str | None:
        return (json.loads(path.read_text()).get("git") or {}).get("commit")

    first, resumes = run_records(trainer)
    return (commit(first) if first else None), [c for path in resumes if (c := commit(path))]


def _task_random(run: Run) -> dict:
    """The random policy's report on the run's task, from the suite's one evaluation of it ({} if none)."""
    path = run.folder.parents[1] / "random" / "eval.json"
    return json.loads(path.read_text()).get("random_policy", {}) if path.is_file() else {}


def _mean_std(values: list[float]) -> tuple[float, float]:
    mean = sum(values) / len(values)
    std = math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1)) if len(values) > 1 else 0.0
    return mean, std


def aggregate(suite: Suite, runs: list[Run], folder: Path) -> dict:
    """results.csv (one row per finished run), results.md (mean ± std over seeds per task and cell, per goal
    group, random beside it) and the figures, from the finished runs."""
    rows = [r for r in (_read_run(run) for run in runs) if r is not None]
    folder.mkdir(parents=True, exist_ok=True)
    groups = sorted({g for r in rows for g in r["groups"]})
    with (folder / "results.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["task", "cell", "seed", "step", "success", *[f"success_{g}" for g in groups], "random",
                         "binary_accuracy", "wall_min"])
        for r in rows:
            writer.writerow([r["task"], r["cell"], r["seed"], r["step"], r["success"],
                             *[r["groups"].get(g, "") for g in groups], r["random"] if r["random"] is not None else "",
                             r["binary_accuracy"] if r["binary_accuracy"] is not None else "",
                             "" if r["wall_min"] is None else round(r["wall_min"], 2)])
    table = summarise(rows, suite)
    setting = json.loads((folder / "suite.json").read_text()) if (folder / "suite.json").is_file() else None
    (folder / "results.md").write_text(results_markdown(suite, table, groups, setting, rows, runs))
    if rows:
        from crl.plots import suite_figures

        suite_figures(suite, table, rows, folder)
    return {"rows": rows, "table": table}


def summarise(rows: list[dict], suite: Suite) -> list[dict]:
    """Mean ± std over seeds for each (task, cell), in the suite's order."""
    out = []
    for task in dict.fromkeys(r["task"] for r in rows):
        for cell in suite.cells:
            mine = [r for r in rows if r["task"] == task and r["cell"] == cell.name]
            if not mine:
                continue
            mean, std = _mean_std([r["success"] for r in mine])
            randoms = [r["random"] for r in mine if r["random"] is not None]
            accuracies = [r["binary_accuracy"] for r in mine if r["binary_accuracy"] is not None]
            walls = [r["wall_min"] for r in mine if r.get("wall_min") is not None]
            out.append({"task": task, "cell": cell.name, "x": cell.x, "n": len(mine), "mean": mean, "std": std,
                        "groups": {g: _mean_std([r["groups"][g] for r in mine if g in r["groups"]])[0]
                                   for g in {g for r in mine for g in r["groups"]}},
                        "random": _mean_std(randoms)[0] if randoms else None,
                        "binary_accuracy": _mean_std(accuracies)[0] if accuracies else None,
                        "wall_min": _mean_std(walls)[0] if walls else None})
    return out


def _provenance(suite: Suite, setting: dict, rows: list[dict], runs: list[Run]) -> str:
    """The command of the whole plan (not only of what has finished), how much of it has finished, the commits its
    runs ran at, and whether runs went side by side."""
    preset = setting["preset"]
    tasks = list(dict.fromkeys(r.task for r in runs))
    cells = [c.name for c in suite.cells if c.name in {r.cell.name for r in runs}]
    offered = plan(suite, preset, 1, Path("."))  # every task and cell the preset runs: no restriction to name
    restrict = ([f"tasks={','.join(tasks)}"] if set(tasks) != {r.task for r in offered} else []) + (
        [f"cells={','.join(cells)}"] if set(cells) != {r.cell.name for r in offered} else [])
    command = shlex.join(["python", "-m", "crl.bench", f"suite={suite.name}", f"seeds={len({r.seed for r in runs})}",
                          f"preset={preset}", *restrict, *setting.get("overrides", [])])  # quoted where needed
    commits = sorted({r["commit"][:7] for r in rows if r.get("commit")})
    resumed = sorted({c[:7] for r in rows for c in r.get("resumed_at", ())} - set(commits))
    most = max(r.get("jobs", 1) for r in rows)
    borrowed: dict[str, list[str]] = {}  # whose weights were borrowed: the runs that borrowed them
    for row in rows:
        if trainer := row.get("trained_in"):
            whose, who = _borrowing(suite, row["task"], row["cell"], trainer)
            if who not in borrowed.setdefault(whose, []):
                borrowed[whose].append(who)
    shared = (" Runs whose network an earlier one trains (tasks that learn from the same data, cells that compose "
              "the same config) are not trained again: "
              + "; ".join(f"{_and(who)} runs evaluate the final weights of {whose}" for whose, who in borrowed.items())
              + " (the same config and dataset give the same weights); their wall time is the evaluation alone."
              ) if borrowed else ""
    return (f"`{command} out=<dir>` (preset `{preset}`: `{' '.join(PRESETS[preset])}`): {len(rows)} of its "
            f"{len(runs)} runs finished" + (f", runs started at commit {', '.join(commits)}" if commits else "")
            + (f" and resumed at {', '.join(resumed)}" if resumed else "")
            + (f"; up to {most} runs side by side (`jobs={most}`), each on its share of the cores" if most > 1 else "")
            + "." + shared)


def _borrowing(suite: Suite, task: str, cell: str, trainer: Path) -> tuple[str, str]:
    """A borrowed run's clause of the provenance: whose runs trained its weights, and the run's own name, the cell
    named only where it differs from its trainer's and the suite only where it is another."""
    source_task, source_cell, other = _whose(suite, cell, trainer)
    if source_cell is None:
        return f"{source_task}'s", f"{task}'s"
    return f"{source_task}'s {source_cell} runs" + (f" of the {other} suite" if other else ""), f"{task}'s {cell}"


def _and(words: list[str]) -> str:
    return words[0] if len(words) == 1 else f"{', '.join(words[:-1])} and {words[-1]}"


REFERENCE = "stable_crl"  # the cell every claim is about


def check_claim(claim: Claim, table: list[dict]) -> str:
    """What the measured table says of one claim: the reference's success against the other cell's (or the best
    other's), and whether the gap is beyond the seed spread (the larger of the two standard deviations). With one
    seed there is no spread, and the verdict says so rather than calling a difference real."""
    mine = {t["cell"]: t for t in table if t["task"] == claim.task}
    ref = mine.get(REFERENCE)
    others = [t for name, t in mine.items() if name != REFERENCE and (claim.against in (None, name))]
    if ref is None or not others:
        return "not measured"
    other = max(others, key=lambda t: t["mean"])
    gap, spread = ref["mean"] - other["mean"], max(ref["std"], other["std"])
    n = min(ref["n"], other["n"])
    side = "ahead" if gap > 0 else "behind" if gap < 0 else "level"
    if n < 2:
        verdict = f"{side} on {n} seed (no spread measured)"
    elif abs(gap) <= spread:
        verdict = "within the seed spread: " + ("reproduced" if claim.expected == "not behind" else "not reproduced")
    else:
        kept = side == claim.expected or (claim.expected, side) == ("not behind", "ahead")
        verdict = ("reproduced" if kept else "contradicted") + f" ({side} beyond the seed spread)"
    return f"{REFERENCE} {_success_text(ref)} against {other['cell']} {_success_text(other)}: {verdict}"


def _success_text(row: dict) -> str:
    """A cell's success as mean ± std, or the bare value on one seed, where a std of 0.00 would read as no spread."""
    return f"{row['mean']:.2f}" if row["n"] < 2 else f"{row['mean']:.2f} ± {row['std']:.2f}"


def results_markdown(suite: Suite, table: list[dict], all_groups: list[str], setting: dict | None = None,
                     rows: list[dict] = (), runs: list[Run] = ()) -> str:
    """The suite's tables; with its setting and plan, first the command that reproduces it and how much of it has
    finished."""
    lines = [f"# {suite.name}: {suite.description}", ""]
    if setting and rows and runs:
        lines += [_provenance(suite, setting, rows, runs), ""]
    lines += ["Success at the final evaluation with sampled actions, mean ± std over seeds (n); random is a "
              "uniform-random policy on the same goals; wall time is a run's mean, training and evaluation, "
              "summed over its resumed attempts.", ""]
    for task in dict.fromkeys(t["task"] for t in table):
        groups = [g for g in all_groups if any(g in t["groups"] for t in table if t["task"] == task)]
        lines += [f"## {task}", "",
                  "| " + " | ".join(["cell", "success", *groups, "random", "held-out binary acc.", "wall min", "n"])
                  + " |",
                  "| " + " | ".join(["---"] * (6 + len(groups))) + " |"]
        for t in (t for t in table if t["task"] == task):
            cells = [t["cell"], _success_text(t),
                     *[f"{t['groups'][g]:.2f}" if g in t["groups"] else "" for g in groups],
                     "" if t["random"] is None else f"{t['random']:.2f}",
                     "" if t["binary_accuracy"] is None else f"{t['binary_accuracy']:.3f}",
                     "" if t.get("wall_min") is None else f"{t['wall_min']:.1f}", str(t["n"])]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    claims = [c for c in suite.claims if c.task in {t["task"] for t in table}]
    if claims:
        lines += ["## Against the paper", "",
                  "The paper's statement beside this table's: a claim is reproduced when the gap has the paper's sign "
                  "and exceeds the seed spread (the larger standard deviation of the two cells).", "",
                  "| task | the paper | here |", "| --- | --- | --- |"]
        lines += [f"| {c.task} | {c.statement} | {check_claim(c, table)} |" for c in claims]
        lines.append("")
    return "\n".join(lines)
