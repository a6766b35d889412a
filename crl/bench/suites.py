"""Experiment suites: the paper's comparisons and ablations as grids of `crl.train` runs, one command each.

    python -m crl.bench suite=comparison seeds=3 preset=state out=bench-out

This module says what a suite is: its tasks and cells (each cell a list of `crl.train` overrides), the claims of
the paper its table checks, the presets, the plan of (task, cell, seed) runs, and where each run keeps its files:
`<out>/<suite>/<task>/<cell>/seed<k>`. `crl.bench.runner` runs a plan (resumably, `jobs=N` at a time, training
each network once) and `crl.bench.report` turns the finished runs into `results.csv`, `results.md` and figures.
"""

from __future__ import annotations

import re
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
    accuracy_axis: bool = False  # a sweep's figure adds held-out binary accuracy on a second axis


REFERENCE = "stable_crl"  # the cell a comparison's or an ablation's claims are about


@dataclass(frozen=True)
class Claim:
    """One statement of the paper that a suite's table can check: on `task`, the cell `cell` (stable CRL unless a
    sweep names one of its values) is `expected` ("ahead", "behind" or "not behind": level or ahead) against
    `against` (a cell; None: the best of the others)."""
    task: str
    statement: str
    expected: str
    against: str | None = None
    cell: str = REFERENCE


def _swept(key: str, value) -> str:
    """The name of a sweep's cell that sets `key` to `value`: "critic_final_init=1e-12"."""
    return f"{key.split('.')[-1]}={value}"


def _sweep(key: str, values) -> tuple[Cell, ...]:
    return tuple(Cell(_swept(key, v), (f"{key}={v}",), x=float(v)) for v in values)


BATCH, REPR_DIM, INIT, FRACTION = "data.batch_size", "algo.repr_dim", "algo.critic_final_init", "data.fraction"
COMPONENTS, BC_COEF = "algo.actor_components", "algo.bc_coef"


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
    # The appendix's sweeps, over the values it reports (plus the CPU presets' batch 256 and a 4-dim
    # representation below its 16), each with what the appendix says of them.
    "batch_size": Suite(
        "batch_size", ("drawer",), _sweep(BATCH, (256, 512, 1024, 2048, 4096)), "sweep", "batch size",
        "the appendix's batch-size sweep",
        claims=(Claim("drawer", "a larger batch is better, 512 to 2048 (App. batch-size ablation)", "ahead",
                      _swept(BATCH, 512), cell=_swept(BATCH, 2048)),
                Claim("drawer", "the gain stops past a threshold: 4096 is no better than 2048", "not behind",
                      _swept(BATCH, 4096), cell=_swept(BATCH, 2048)))),
    "repr_dim": Suite(
        "repr_dim", ("drawer",), _sweep(REPR_DIM, (4, 16, 128, 512)), "sweep", "representation dimension",
        "the appendix's representation-dimension sweep",
        claims=tuple(Claim("drawer", f"16 dimensions do considerably better than {dim} (App. repr.-dim ablation)",
                           "ahead", _swept(REPR_DIM, dim), cell=_swept(REPR_DIM, 16)) for dim in (128, 512))),
    "init_range": Suite(
        "init_range", ("drawer",), _sweep(INIT, (1e-16, 1e-12, 1e-8, 1e-4)), "sweep",
        "cold-init range r (final layers ~ Unif[-r, r])", "the appendix's init sweep",
        claims=(Claim("drawer", "r = 1e-12 beats the standard 1e-4 by 45% (App. cold-init ablation)", "ahead",
                      _swept(INIT, 1e-4), cell=_swept(INIT, 1e-12)),
                Claim("drawer", "1e-8 is only slightly worse than 1e-12 (Sec. 4.2)", "not behind",
                      _swept(INIT, 1e-8), cell=_swept(INIT, 1e-12)),
                Claim("drawer", "1e-16 is worse than 1e-12, 71.3% vs 83.2%: too cold collapses the representations",
                      "ahead", _swept(INIT, 1e-16), cell=_swept(INIT, 1e-12)))),
    "dataset_size": Suite(
        "dataset_size", ("drawer",), _sweep(FRACTION, (0.1, 0.25, 0.5, 1.0)), "sweep",
        "fraction of training episodes", "success and held-out binary accuracy against data size",
        claims=(Claim("drawer", "ten times the data lifts success 31% to 84% (100K to 1M transitions, "
                      "the dataset-size experiment)", "ahead", _swept(FRACTION, 0.1), cell=_swept(FRACTION, 1.0)),),
        accuracy_axis=True),
    # Not one of the paper's sweeps (its policy is one Gaussian): the policy head as a mixture of K Gaussians, which
    # this project found to matter once a dataset holds several behaviours from one start (docs/dataset-size.md).
    "policy_components": Suite(
        "policy_components", ("drawer",), _sweep(COMPONENTS, (1, 2, 5, 10)), "sweep",
        "Gaussians in the policy's mixture (K)", "the policy as a mixture of K Gaussians (not in the paper)"),
    # Not one of the paper's sweeps either (the authors' code fixes lambda at 0.05): lambda of Eq. 5 from the critic
    # alone (0) to behaviour cloning alone beside a trained critic (1), the direct measure of what the critic adds.
    "bc_coef": Suite(
        "bc_coef", ("drawer",), _sweep(BC_COEF, (0.0, 0.05, 0.2, 0.5, 1.0)), "sweep",
        "behaviour-cloning weight lambda (Eq. 5)", "the actor's behaviour-cloning weight lambda (not in the paper)"),
}


def suite_named(name: str) -> Suite:
    """The suite of that name; any other name is one ConfigError listing the suites."""
    if name not in SUITES:
        raise ConfigError(f"suite: expected one of {', '.join(SUITES)}, got {name!r}")
    return SUITES[name]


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


def seed_range(text: str) -> range:
    """The seeds a `seeds=` value names: a count `n` (seeds 0 to n-1) or `first:stop` (seeds first to stop-1), the
    form for splitting a suite's seeds over machines whose run folders are then copied into one `out=`."""
    first, sep, stop = text.partition(":")
    try:
        seeds = range(int(first), int(stop)) if sep else range(int(text))
    except ValueError:
        seeds = range(0)
    if not seeds or seeds.start < 0:
        raise ConfigError(f"seeds: expected a count n >= 1 (seeds 0 to n-1) or first:stop with 0 <= first < stop "
                          f"(seeds first to stop-1), got {text!r}")
    return seeds


def plan(suite: Suite, preset: str, seeds: int | range, out: Path, tasks: tuple[str, ...] | None = None,
         cells: tuple[str, ...] | None = None) -> list[Run]:
    """Every run of the suite, in the order they will run: seed-major, so that a stopped suite has every cell at
    the same number of seeds. `seeds` is a count (seeds 0 to n-1) or a range; `tasks`/`cells` restrict it;
    pixel-only cells are left out of the state preset."""
    if cells:
        unknown = [c for c in cells if c not in {cell.name for cell in suite.cells}]
        if unknown:
            raise ConfigError(f"cells: {', '.join(unknown)} not in suite {suite.name}; its cells: "
                              f"{', '.join(c.name for c in suite.cells)}")
    chosen = tasks or suite.tasks
    kept = [c for c in suite.cells
            if not (preset == "state" and IMAGE_ONLY in c.tags) and (not cells or c.name in cells)]
    return [Run(task, cell, seed, out / suite.name / task / safe_name(cell.name) / f"seed{seed}")
            for seed in (range(seeds) if isinstance(seeds, int) else seeds) for task in chosen for cell in kept]


def safe_name(name: str) -> str:
    """A cell's name as its runs' folder name (`mlp(256,2)` -> `mlp_256_2_`)."""
    return "".join(ch if ch.isalnum() or ch in "-_=." else "_" for ch in name)


# What a run's folder holds besides crl.train's own files, for the runner to write and the report to read
TRAINED_IN = "trained-in.json"  # in the folder of a run that was not trained itself: the run whose weights it evaluates
TRAINING = "training.json"  # in the folder of a run that trains: its `training_key`, for other suites to find
RANDOM = Cell("random")  # the uniform-random policy: one evaluation per task, in <out>/<suite>/<task>/random
WALL_TIME = "suite-wall.json"  # in a run's folder: its wall time summed over the suite's attempts


def suite_of(folder: Path) -> str:
    """The suite a run folder (`<out>/<suite>/<task>/<cell>/seed<k>`) belongs to."""
    return folder.parents[2].name


def cell_named(suite_name: str, folder: Path) -> str:
    """The name of the cell whose runs a suite keeps in `folder` (`<task>/<cell>/seed<k>`: its name made safe)."""
    cells = SUITES[suite_name].cells if suite_name in SUITES else ()
    return next((c.name for c in cells if safe_name(c.name) == folder.parent.name), folder.parent.name)


def whose(suite: Suite, cell: str, trainer: Path) -> tuple[str, str | None, str | None]:
    """Who trained the weights a run of `cell` evaluates, as a label names them: the trainer's task, its cell (None
    where it is the run's own and the suite is this one) and its suite (None where it is this one)."""
    other = suite_of(trainer)
    source_cell = cell_named(other, trainer)
    same_suite = other == suite.name
    return trainer.parents[1].name, None if same_suite and source_cell == cell else source_cell, (
        None if same_suite else other)
