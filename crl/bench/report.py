"""A suite's table: which runs it reports, each finished run's numbers, mean ± std over seeds, the paper's claims
checked against them, and `results.csv`, `results.md` and the figures, rewritten from whatever has finished in
the suite's folder (this command's runs or an earlier one's)."""

from __future__ import annotations

import csv
import json
import math
import shlex
from functools import partial
from pathlib import Path

from crl.bench.suites import PRESETS, TRAINED_IN, WALL_TIME, Claim, Run, Suite, plan, suite_named, whose
from crl.config import ConfigError


# ------------------------------------------------------------------------------------------ the grid reported
def grid_of(runs: list[Run]) -> dict:
    """The tasks, cells and seeds a command's runs span, as `suite.json` records them: `seeds` is one past the last
    seed and `first`, kept only where it is not 0, the first (a `seeds=first:stop` command)."""
    seeds = sorted({r.seed for r in runs})
    return {"tasks": list(dict.fromkeys(r.task for r in runs)), "cells": list(dict.fromkeys(r.cell.name for r in runs)),
            "seeds": seeds[-1] + 1 if seeds else 0, **({"first": seeds[0]} if seeds and seeds[0] else {})}


def _seeds_spanned(grids: list[dict]) -> range:
    """The seeds from the first grid's first to the last grid's last: the smallest range holding every grid's."""
    spanning = [g for g in grids if g["seeds"]]
    return range(min((g.get("first", 0) for g in spanning), default=0), max((g["seeds"] for g in spanning), default=0))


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


def reported_runs(suite: Suite, preset: str, out: Path, runs: list[Run]) -> list[Run]:
    """The grid a suite folder's table reports: the smallest one holding the grids of every command run into the
    folder (recorded in `suite.json`), this command's runs and every run that has finished there. So running part
    of a suite into its folder (`cells=`, `tasks=`, fewer `seeds=`, e.g. to finish the runs a question needs first)
    adds to the table the rest of it wrote rather than replacing it by the part's, under the whole command."""
    finished = {p.parent for p in (out / suite.name).glob("*/*/seed*/eval.json")}
    most = max((int(f.name[4:]) + 1 for f in finished if f.name[4:].isdigit()), default=0)
    asked = [*_recorded_grids(suite, out), grid_of(runs)]
    every = plan(suite, preset, max(most, *(g["seeds"] for g in asked)), out)
    grids = [*asked, grid_of([r for r in every if r.folder in finished])]
    return plan(suite, preset, _seeds_spanned(grids), out,
                tuple(dict.fromkeys(t for g in grids for t in g["tasks"])),
                tuple(dict.fromkeys(c for g in grids for c in g["cells"])))


# ------------------------------------------------------------------------------------------------ aggregation
# the held-out metrics a row reports at its last validation: the critic's fit and the actor's. Binary accuracy is the
# paper's; a critic stuck at chance, calling every pair negative, scores its highest, 1 - 1/B, and only categorical
# accuracy (chance 1/B) shows it. (metrics.csv key, row key, results.md heading, its format), in the table's order
HELD_OUT_COLUMNS = (("val/critic/binary_accuracy", "binary_accuracy", "held-out binary acc.", ".3f"),
                    ("val/critic/categorical_accuracy", "categorical_accuracy", "held-out categorical acc.", ".3f"),
                    ("val/actor/bc_loss", "bc_loss", "held-out BC loss", ".2f"))
HELD_OUT = tuple((key, name) for key, name, _, _ in HELD_OUT_COLUMNS)


def read_run(run: Run) -> dict | None:
    """One finished run's numbers: sampled-action success, its per-group rates, random's, the last held-out
    metrics (`HELD_OUT`: the critic's binary and categorical accuracy; the actor's BC loss, -log pi(a | s, g), the
    only offline signal of a method without a critic), and learning curves from metrics.csv."""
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
           "groups": {g: v["success_rate"] for g, v in headline.get("by_group", {}).items()},
           "mean_action_success": report.get("mean", {}).get("success_rate")}
    # a run on borrowed weights evaluated its task once, on the final weights; its metrics.csv is the trainer's,
    # whose success curve is another task's, but whose critic is its own
    once = [(float(step), headline["success_rate"])] if borrowed and step is not None else []
    curves: dict[str, list[tuple[float, float]]] = {"success": once, **{name: [] for _, name in HELD_OUT}}
    metrics = trainer / "metrics.csv"
    keys = () if borrowed else (("eval/success_rate", "success"),)
    if metrics.is_file():
        with metrics.open() as f:
            for r in csv.DictReader(f):
                for key, name in (*keys, *HELD_OUT):
                    if r.get(key):
                        curves[name].append((float(r["step"]), float(r[key])))
    row["curves"] = curves
    wall = run.folder / WALL_TIME
    timing = json.loads(wall.read_text()) if wall.is_file() else {}
    row["wall_min"], row["jobs"] = timing["seconds"] / 60 if timing else None, timing.get("jobs", 1)
    row["commit"], row["resumed_at"] = _attempt_commits(trainer)
    row |= {name: curves[name][-1][1] if curves[name] else None for _, name in HELD_OUT}
    return row


def _attempt_commits(trainer: Path) -> tuple[str | None, list[str]]:
    """The commit a training started at and those its resumed attempts ran at (`crl.train.run_records`), so that a
    run continued across commits is not credited to its first alone."""
    from crl.train import run_records

    def commit(path: Path) -> str | None:
        return (json.loads(path.read_text()).get("git") or {}).get("commit")

    first, resumes = run_records(trainer)
    return (commit(first) if first else None), [c for path in resumes if (c := commit(path))]


# ------------------------------------------------------------------------------------- an earlier table merged
# results.csv's columns, before and after one `success_<group>` column per goal group: written by `aggregate`,
# read back by `rows_from_table`; the optional ones last, as tables written before them lack them
CSV_LEADING = ("task", "cell", "seed", "step", "success")
CSV_TRAILING = ("random", "binary_accuracy", "wall_min")
CSV_OPTIONAL = ("bc_loss", "categorical_accuracy", "mean_action_success")


def rows_from_table(path: Path, suite: Suite) -> list[dict]:
    """An earlier `results.csv` of the suite as rows like `read_run`'s, with what the table and figures read (no
    learning curves; no commits or borrowing, which only the folder's own runs' provenance tells): so that runs whose
    folders are gone (another machine's, a lost disk's) are reported beside the folder's own (`merge=`). A row
    the suite cannot hold is one error naming the file, its line and the column."""
    if not path.is_file():
        raise ConfigError(f"merge: {path} is not a file (expected a results.csv that a {suite.name} suite wrote)")
    cells = {c.name: c for c in suite.cells}
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in (*CSV_LEADING, *CSV_TRAILING) if c not in (reader.fieldnames or ())]
        if missing:
            raise ConfigError(f"merge: {path} has no column {', '.join(missing)} (expected a results.csv that "
                              f"a {suite.name} suite wrote)")
        groups = [c[len("success_"):] for c in reader.fieldnames if c.startswith("success_")]
        rows, seen = [], set()
        for line, r in enumerate(reader, start=2):
            number = partial(_number_in, path, line, r)
            if r["task"] not in suite.tasks or r["cell"] not in cells:
                wrong, valid = ("task", suite.tasks) if r["task"] not in suite.tasks else ("cell", tuple(cells))
                raise ConfigError(f"merge: {path} line {line}: {wrong} {r[wrong]!r} is not one of the {suite.name} "
                                  f"suite's ({', '.join(valid)})")
            rows.append({"task": r["task"], "cell": r["cell"], "seed": number("seed", int, required=True),
                         "x": cells[r["cell"]].x, "success": number("success", required=True),
                         "step": number("step", int), "random": number("random"),
                         "groups": {g: v for g in groups if (v := number(f"success_{g}")) is not None},
                         "curves": {"success": [], **{name: [] for _, name in HELD_OUT}},
                         "wall_min": number("wall_min"), "mean_action_success": number("mean_action_success"),
                         **{name: number(name) for _, name in HELD_OUT}})
            if (run := (r["task"], r["cell"], rows[-1]["seed"])) in seen:
                raise ConfigError(f"merge: {path} line {line}: {r['task']}'s {r['cell']} seed {r['seed']} is "
                                  "reported on an earlier line too (expected one row per run)")
            seen.add(run)
    if not rows:
        raise ConfigError(f"merge: {path} holds no rows (expected a results.csv with finished runs)")
    return rows


def _number_in(path: Path, line: int, row: dict, column: str, cast=float, required: bool = False):
    """One cell of a merged results.csv as a number (None where empty and not required), or one error naming it."""
    text = row.get(column) or ""
    if not text and not required:
        return None
    try:
        return cast(text)
    except ValueError:
        raise ConfigError(f"merge: {path} line {line}: column {column} is {text!r} (expected "
                          f"{'an integer' if cast is int else 'a number'})") from None


def _merged(suite: Suite, own: list[dict], earlier: list[dict], merge: Path | None) -> list[dict]:
    """The folder's rows and an earlier table's, in the plan's order (seed, task, cell); a run both report is
    refused, as the table cannot tell which to keep."""
    if not earlier:
        return own
    mine = {(r["task"], r["cell"], r["seed"]) for r in own}
    if clash := sorted(k for k in ((r["task"], r["cell"], r["seed"]) for r in earlier) if k in mine):
        task, cell, seed = clash[0]
        raise ConfigError(f"merge: {merge} reports {task}'s {cell} seed {seed}, which has finished in this folder "
                          f"too ({len(clash)} such run(s)); merge a table of other runs, or remove those rows")
    tasks = {t: i for i, t in enumerate(dict.fromkeys(r["task"] for r in [*own, *earlier]))}
    cells = {c.name: i for i, c in enumerate(suite.cells)}
    return sorted([*earlier, *own], key=lambda r: (r["seed"], tasks[r["task"]], cells[r["cell"]]))


def _merge_provenance(merge: Path, earlier: list[dict]) -> str:
    """The provenance's sentence on merged rows: which they are, where from, and that table's own account of how
    they were run (its results.md's provenance paragraph, where it lies beside the file)."""
    seeds_of: dict[str, set[int]] = {}
    for r in earlier:
        seeds_of.setdefault(r["cell"], set()).add(r["seed"])
    by_seeds: dict[tuple[int, ...], list[str]] = {}  # cells with the same seeds named together, in the file's order
    for cell, seeds in seeds_of.items():
        by_seeds.setdefault(tuple(sorted(seeds)), []).append(cell)
    which = ", ".join(f"seed{'s' if len(s) > 1 else ''} {', '.join(map(str, s))} of {_and(cells)}"
                      for s, cells in by_seeds.items())
    text = (f"The table adds {len(earlier)} rows of `{merge}` ({which}), runs whose folders are not in this one, so "
            "its learning curves are this folder's runs alone")
    earlier_md = merge.parent / "results.md"
    paragraphs = earlier_md.read_text().split("\n\n") if earlier_md.is_file() else []
    if len(paragraphs) > 1 and paragraphs[0].startswith("# ") and paragraphs[1].strip() != SUCCESS_NOTE:
        return f"{text}; that table's account of them: {paragraphs[1].strip()}"
    return text + "."


def _task_random(run: Run) -> dict:
    """The random policy's report on the run's task, from the suite's one evaluation of it ({} if none)."""
    path = run.folder.parents[1] / "random" / "eval.json"
    return json.loads(path.read_text()).get("random_policy", {}) if path.is_file() else {}


def _mean_std(values: list[float]) -> tuple[float, float]:
    mean = sum(values) / len(values)
    std = math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1)) if len(values) > 1 else 0.0
    return mean, std


def aggregate(suite: Suite, runs: list[Run], folder: Path, merge: Path | None = None) -> dict:
    """results.csv (one row per finished run), results.md (mean ± std over seeds per task and cell, per goal
    group, random beside it) and the figures, from the finished runs; with `merge`, an earlier results.csv whose
    rows join them (`rows_from_table`)."""
    own = [r for r in (read_run(run) for run in runs) if r is not None]
    earlier = rows_from_table(merge, suite) if merge else []
    rows = _merged(suite, own, earlier, merge)
    folder.mkdir(parents=True, exist_ok=True)
    groups = sorted({g for r in rows for g in r["groups"]})
    with (folder / "results.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow([*CSV_LEADING, *[f"success_{g}" for g in groups], *CSV_TRAILING, *CSV_OPTIONAL])
        for r in rows:
            r = {**r, "wall_min": None if r["wall_min"] is None else round(r["wall_min"], 2)}
            # csv writes None (no value: a group the run lacks, no random baseline) as an empty cell
            writer.writerow([*(r[c] for c in CSV_LEADING), *(r["groups"].get(g) for g in groups),
                             *(r[c] for c in (*CSV_TRAILING, *CSV_OPTIONAL))])
    table = summarise(rows, suite)
    setting = json.loads((folder / "suite.json").read_text()) if (folder / "suite.json").is_file() else None
    (folder / "results.md").write_text(results_markdown(suite, table, groups, setting, own, runs,
                                                        _merge_provenance(merge, earlier) if merge else "", rows))
    if rows:
        from crl.plots import suite_figures

        suite_figures(suite, table, rows, folder, setting)
    return {"rows": rows, "table": table, "merged": len(earlier)}


def _mean_of(rows: list[dict], key: str) -> float | None:
    """The mean of `key` over the rows that have a value for it (None where none has)."""
    values = [r[key] for r in rows if r.get(key) is not None]
    return _mean_std(values)[0] if values else None


def summarise(rows: list[dict], suite: Suite) -> list[dict]:
    """Mean ± std over seeds for each (task, cell), in the suite's order."""
    out = []
    for task in dict.fromkeys(r["task"] for r in rows):
        for cell in suite.cells:
            mine = [r for r in rows if r["task"] == task and r["cell"] == cell.name]
            if not mine:
                continue
            mean, std = _mean_std([r["success"] for r in mine])
            out.append({"task": task, "cell": cell.name, "x": cell.x, "n": len(mine), "mean": mean, "std": std,
                        "groups": {g: _mean_std([r["groups"][g] for r in mine if g in r["groups"]])[0]
                                   for g in {g for r in mine for g in r["groups"]}},
                        **{key: _mean_of(mine, key) for key in ("random", "wall_min", *(n for _, n in HELD_OUT))}})
    return out


def report_suite(name: str, out: Path, merge: Path | None = None) -> dict:
    """Rewrite a suite folder's table and figures from the runs finished there, starting nothing: to read a
    suite a command is still running (its table is otherwise rewritten only as each run ends) or one stopped
    part-way, or to redraw it after this code changed. The preset and grid come from the folder's `suite.json`.
    `merge`: an earlier results.csv of the suite whose rows join the table (`rows_from_table`)."""
    suite, folder = suite_named(name), out / name
    record = folder / "suite.json"
    if not record.is_file():
        raise ConfigError(f"out: {folder} holds no suite.json, so no {name} suite has run into {out}; nothing to "
                          "report")
    setting = json.loads(record.read_text())
    return aggregate(suite, reported_runs(suite, setting["preset"], out, []), folder, merge)


def _provenance(suite: Suite, setting: dict, rows: list[dict], runs: list[Run]) -> str:
    """The command of the whole plan (not only of what has finished), how much of it has finished, the commits its
    runs ran at, and whether runs went side by side."""
    preset = setting["preset"]
    tasks = list(dict.fromkeys(r.task for r in runs))
    cells = [c.name for c in suite.cells if c.name in {r.cell.name for r in runs}]
    offered = plan(suite, preset, 1, Path("."))  # every task and cell the preset runs: no restriction to name
    restrict = ([f"tasks={','.join(tasks)}"] if set(tasks) != {r.task for r in offered} else []) + (
        [f"cells={','.join(cells)}"] if set(cells) != {r.cell.name for r in offered} else [])
    command = shlex.join(["python", "-m", "crl.bench", f"suite={suite.name}", f"seeds={_seeds_argument(runs)}",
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


def _seeds_argument(runs: list[Run]) -> str:
    """The `seeds=` value that plans these runs' seeds: `n` for seeds 0 to n-1, `first:stop` for a later range."""
    first, stop = min(r.seed for r in runs), max(r.seed for r in runs) + 1
    return f"{first}:{stop}" if first else str(stop)


def _borrowing(suite: Suite, task: str, cell: str, trainer: Path) -> tuple[str, str]:
    """A borrowed run's clause of the provenance: whose runs trained its weights, and the run's own name, the cell
    named only where it differs from its trainer's and the suite only where it is another."""
    source_task, source_cell, other = whose(suite, cell, trainer)
    if source_cell is None:
        return f"{source_task}'s", f"{task}'s"
    return f"{source_task}'s {source_cell} runs" + (f" of the {other} suite" if other else ""), f"{task}'s {cell}"


def _and(words: list[str]) -> str:
    return words[0] if len(words) == 1 else f"{', '.join(words[:-1])} and {words[-1]}"


def check_claim(claim: Claim, table: list[dict]) -> str:
    """What the measured table says of one claim: the reference's success against the other cell's (or the best
    other's), and whether the gap is beyond the seed spread (the larger of the two standard deviations), with
    Welch's p beside it (`welch_p`). With one seed there is no spread, and the verdict says so rather than calling
    a difference real."""
    mine = {t["cell"]: t for t in table if t["task"] == claim.task}
    ref = mine.get(claim.cell)
    others = [t for name, t in mine.items() if name != claim.cell and (claim.against in (None, name))]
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
    p = welch_p(ref, other)
    return (f"{claim.cell} {_success_text(ref)} against {other['cell']} {_success_text(other)}: {verdict}"
            + (f"; Welch's t-test over seeds p = {p:.2f}" if p is not None else ""))


def welch_p(a: dict, b: dict) -> float | None:
    """The two-sided p-value of Welch's t-test (unequal variances) on two cells' seeds, from their means, sample
    standard deviations and seed counts; None with fewer than two seeds in either, or no spread in both. At three
    seeds a cell it calls different at p < 0.05 is different indeed, but one it does not can still be."""
    if min(a["n"], b["n"]) < 2 or a["std"] == b["std"] == 0:
        return None
    from scipy.stats import ttest_ind_from_stats

    return float(ttest_ind_from_stats(a["mean"], a["std"], a["n"], b["mean"], b["std"], b["n"],
                                      equal_var=False).pvalue)


def _success_text(row: dict) -> str:
    """A cell's success as mean ± std, or the bare value on one seed, where a std of 0.00 would read as no spread."""
    return f"{row['mean']:.2f}" if row["n"] < 2 else f"{row['mean']:.2f} ± {row['std']:.2f}"


SUCCESS_NOTE = ("Success at the final evaluation with sampled actions, mean ± std over seeds (n); random is a "
                "uniform-random policy on the same goals; wall time is a run's mean, training and evaluation, summed "
                "over its resumed attempts.")


def _seed_text(row: dict, groups: list[str]) -> str:
    """One run's sampled-action success, its goal groups' in brackets and its mean actions' after them."""
    text = f"{row['success']:.2f}"
    if in_groups := [f"{g} {row['groups'][g]:.2f}" for g in groups if g in row["groups"]]:
        text += f" ({', '.join(in_groups)})"
    if row.get("mean_action_success") is not None:
        text += f" [mean actions {row['mean_action_success']:.2f}]"
    return text


def per_seed_lines(suite: Suite, task: str, all_rows: list[dict], groups: list[str]) -> list[str]:
    """A task's runs one by one, a row per cell and a column per seed, where its runs span more than one seed:
    the numbers behind each mean ± std."""
    mine = [r for r in all_rows if r["task"] == task]
    seeds = sorted({r["seed"] for r in mine})
    if len(seeds) < 2:
        return []
    by_run = {(r["cell"], r["seed"]): r for r in mine}
    lines = ["Per seed (sampled actions; the goal groups' success in brackets, then the mean actions'):", "",
             "| " + " | ".join(["cell", *(f"seed {s}" for s in seeds)]) + " |",
             "| " + " | ".join(["---"] * (1 + len(seeds))) + " |"]
    for cell in (c.name for c in suite.cells if any(r["cell"] == c.name for r in mine)):
        lines.append("| " + " | ".join([cell, *(_seed_text(by_run[cell, s], groups) if (cell, s) in by_run else ""
                                                for s in seeds)]) + " |")
    return [*lines, ""]


def results_markdown(suite: Suite, table: list[dict], all_groups: list[str], setting: dict | None = None,
                     rows: list[dict] = (), runs: list[Run] = (), merged: str = "", all_rows: list[dict] = ()) -> str:
    """The suite's tables; with its setting and plan, first the command that reproduces it and how much of it has
    finished (`rows`: the folder's own), and `merged`, the sentence on an earlier table's rows joined to them;
    with `all_rows` (the folder's and the merged ones), each task's runs seed by seed under its table."""
    lines = [f"# {suite.name}: {suite.description}", ""]
    if setting and rows and runs:
        lines += [_provenance(suite, setting, rows, runs) + (f" {merged}" if merged else ""), ""]
    elif merged:
        lines += [merged, ""]
    lines += [SUCCESS_NOTE, ""]
    for task in dict.fromkeys(t["task"] for t in table):
        groups = [g for g in all_groups if any(g in t["groups"] for t in table if t["task"] == task)]
        lines += [f"## {task}", "",
                  "| " + " | ".join(["cell", "success", *groups, "random",
                                     *(heading for _, _, heading, _ in HELD_OUT_COLUMNS), "wall min", "n"]) + " |",
                  "| " + " | ".join(["---"] * (5 + len(groups) + len(HELD_OUT_COLUMNS))) + " |"]
        for t in (t for t in table if t["task"] == task):
            cells = [t["cell"], _success_text(t),
                     *[f"{t['groups'][g]:.2f}" if g in t["groups"] else "" for g in groups],
                     "" if t["random"] is None else f"{t['random']:.2f}",
                     *("" if t[name] is None else format(t[name], fmt) for _, name, _, fmt in HELD_OUT_COLUMNS),
                     "" if t.get("wall_min") is None else f"{t['wall_min']:.1f}", str(t["n"])]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        lines += per_seed_lines(suite, task, all_rows, groups)
    claims = [c for c in suite.claims if c.task in {t["task"] for t in table}]
    if claims:
        lines += ["## Against the paper", "",
                  "The paper's statement beside this table's: a claim is reproduced when the gap has the paper's sign "
                  "and exceeds the seed spread (the larger standard deviation of the two cells); with two seeds or "
                  "more in both cells, Welch's t-test over seeds gives the gap's p-value beside it.", "",
                  "| task | the paper | here |", "| --- | --- | --- |"]
        lines += [f"| {c.task} | {c.statement} | {check_claim(c, table)} |" for c in claims]
        lines.append("")
    return "\n".join(lines)
