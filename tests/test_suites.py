"""Experiment suites (`python -m crl.bench suite=...`): the plan of runs, their commands, resuming, and the
aggregate worked out by hand from run folders written by the test."""

from __future__ import annotations

import csv
import json
import os
import signal

import pytest

from crl.bench.report import aggregate, read_run, record_grid, reported_runs
from crl.bench.runner import _add_wall_time, claim_folder, command, next_to_start
from crl.bench.suites import IMAGE_ONLY, PRESETS, SUITES, Run, plan, seed_range
from crl.config import ConfigError


def test_a_plan_is_seed_major_over_the_suites_tasks_and_cells(tmp_path):
    suite = SUITES["comparison"]
    runs = plan(suite, "cpu", 2, tmp_path)
    assert len(runs) == 2 * len(suite.tasks) * len(suite.cells)
    assert [r.seed for r in runs] == sorted(r.seed for r in runs)  # every cell gets seed 0 before any gets seed 1
    assert {r.task for r in runs} == set(suite.tasks) == {"drawer", "pick_place_table", "pick_place_drawer",
                                                          "push_block_open_drawer", "push_block_close_drawer"}
    assert {r.cell.name for r in runs} == {"stable_crl", "gcbc", "gciql", "wgcsl", "gofar", "prior_crl"}
    assert runs[0].folder == tmp_path / "comparison" / "drawer" / "stable_crl" / "seed0"
    assert len({r.folder for r in runs}) == len(runs)


def test_a_ready_evaluation_starts_before_any_training_and_trainings_keep_the_plans_order(tmp_path):
    """Once drawer's seed-0 network is trained, its evaluation on another task goes ahead of the trainings still
    waiting, so that a suite stopped later has that network's row on every task."""
    runs = plan(SUITES["comparison"], "cpu", 2, tmp_path, tasks=("drawer", "push_block_open_drawer"),
                cells=("stable_crl", "gcbc"))
    drawer_crl0, drawer_bc0, borrow_crl0, borrow_bc0, drawer_crl1, drawer_bc1, borrow_crl1, borrow_bc1 = runs
    kind = {r: "evaluate" if r.task == "push_block_open_drawer" else "train" for r in runs}
    waiting = [drawer_bc0, borrow_crl0, borrow_bc0, drawer_crl1, drawer_bc1, borrow_crl1, borrow_bc1]
    trained = {drawer_crl0}

    def can_start(run):  # an evaluation waits for the training of its (cell, seed) on drawer
        return kind[run] == "train" or any(t.cell == run.cell and t.seed == run.seed for t in trained)

    assert next_to_start(waiting, can_start, kind) is borrow_crl0  # ahead of drawer_bc0, first in the plan
    waiting.remove(borrow_crl0)
    assert next_to_start(waiting, can_start, kind) is drawer_bc0  # no evaluation can start: the plan's order
    assert next_to_start([borrow_bc0, borrow_bc1], can_start, kind) is None  # their trainings have not finished


def test_a_seed_range_plans_those_seeds_and_its_folder_reports_them_with_the_seeds_run_elsewhere(tmp_path):
    """`seeds=1:3` on a second machine, its run folders copied into the first machine's out= where seed 0 has
    finished: one table over seeds 0-2."""
    assert seed_range("3") == range(3) and seed_range("1:3") == range(1, 3)
    suite = SUITES["ablation"]
    second = plan(suite, "cpu", seed_range("1:3"), tmp_path, cells=("stable_crl", "no_layernorm"))
    assert [(r.cell.name, r.seed) for r in second] == [("stable_crl", 1), ("no_layernorm", 1),
                                                        ("stable_crl", 2), ("no_layernorm", 2)]
    whole = plan(suite, "cpu", 3, tmp_path, cells=("stable_crl", "no_layernorm"))
    assert second == whole[2:]  # the same folders as the whole command's
    for run, success in zip(whole, (0.7, 0.3, 0.6, 0.4, 0.8, 0.2), strict=True):
        _finished(run, success, success, success, 0.34, [])
    (tmp_path / "ablation" / "suite.json").write_text(json.dumps({"suite": "ablation", "preset": "cpu",
                                                                  "overrides": []}))
    reported = reported_runs(suite, "cpu", tmp_path, second)
    assert reported == whole
    aggregate(suite, reported, tmp_path / "ablation")
    md = (tmp_path / "ablation" / "results.md").read_text()
    assert "| stable_crl | 0.70 ± 0.10 |" in md and "| no_layernorm | 0.30 ± 0.10 |" in md
    assert "`python -m crl.bench suite=ablation seeds=3 preset=cpu cells=stable_crl,no_layernorm" in md


def test_a_later_seed_range_run_into_a_new_folder_reports_only_its_seeds_under_its_own_command(tmp_path):
    """`seeds=4:5` into an empty out=: the table is that seed's two runs under `seeds=4:5`, not 2 of seeds 0-4's
    10 under `seeds=5`."""
    suite, folder = SUITES["ablation"], tmp_path / "ablation"
    runs = plan(suite, "cpu", seed_range("4:5"), tmp_path, cells=("stable_crl", "no_layernorm"))
    claim_folder(folder, {"suite": "ablation", "preset": "cpu", "overrides": []}, overwrite=False)
    record_grid(folder, runs)
    assert json.loads((folder / "suite.json").read_text())["grids"] == [
        {"tasks": ["drawer"], "cells": ["stable_crl", "no_layernorm"], "seeds": 5, "first": 4}]
    for run, success in zip(runs, (0.7, 0.3), strict=True):
        _finished(run, success, success, success, 0.34, [])
    reported = reported_runs(suite, "cpu", tmp_path, [])  # report=true: the recorded grid and the finished runs
    assert reported == runs
    aggregate(suite, reported, folder)
    assert ("`python -m crl.bench suite=ablation seeds=4:5 preset=cpu cells=stable_crl,no_layernorm out=<dir>` "
            "(preset `cpu`: `experiment=default`): 2 of its 2 runs finished") in (folder / "results.md").read_text()


def test_pixel_only_cells_are_left_out_of_the_state_preset_and_cells_can_be_chosen(tmp_path):
    ablation = SUITES["ablation"]
    image_only = {c.name for c in ablation.cells if IMAGE_ONLY in c.tags}
    assert image_only == {"resnet18", "no_augmentation"}
    assert not image_only & {r.cell.name for r in plan(ablation, "state", 1, tmp_path)}
    assert image_only <= {r.cell.name for r in plan(ablation, "cpu", 1, tmp_path)}
    chosen = plan(SUITES["comparison"], "state", 1, tmp_path, tasks=("reach",), cells=("gcbc", "gciql"))
    assert [(r.task, r.cell.name) for r in chosen] == [("reach", "gcbc"), ("reach", "gciql")]
    with pytest.raises(ConfigError, match=r"^cells: bogus not in suite comparison; its cells: stable_crl, gcbc"):
        plan(SUITES["comparison"], "state", 1, tmp_path, cells=("bogus",))


def test_every_sweep_value_is_a_config_override_of_its_cell():
    for name, key, values in (("batch_size", "data.batch_size", [256, 512, 1024, 2048, 4096]),
                              ("repr_dim", "algo.repr_dim", [4, 16, 128, 512]),
                              ("init_range", "algo.critic_final_init", [1e-16, 1e-12, 1e-8, 1e-4]),
                              ("dataset_size", "data.fraction", [0.1, 0.25, 0.5, 1.0]),
                              ("policy_components", "algo.actor_components", [1, 2, 5, 10]),
                              ("bc_coef", "algo.bc_coef", [0.0, 0.05, 0.2, 0.5, 1.0])):
        cells = SUITES[name].cells
        assert [c.x for c in cells] == values
        assert [c.overrides for c in cells] == [(f"{key}={v}",) for v in values]


def test_a_runs_command_has_preset_task_cell_seed_and_resumes_from_its_newest_checkpoint(tmp_path):
    run = plan(SUITES["ablation"], "state", 2, tmp_path, cells=("no_layernorm",))[1]
    args = command(run, "state", ["trainer.max_steps=5"])
    assert args == [*PRESETS["state"], "task=drawer", "algo.layernorm=false", "seed=1", "trainer.max_steps=5",
                    f"run_dir={run.folder}", "trainer.progress_bar=false"]
    (run.folder / "checkpoints").mkdir(parents=True)
    (run.folder / "checkpoints" / "last.ckpt").write_bytes(b"")
    assert command(run, "state", [])[-1] == f"ckpt_path={run.folder / 'checkpoints' / 'last.ckpt'}"
    last, interrupted = run.folder / "checkpoints" / "last.ckpt", run.folder / "checkpoints" / "interrupted.ckpt"
    interrupted.write_bytes(b"")  # a Ctrl-C after last.ckpt was written
    os.utime(interrupted, ns=(last.stat().st_mtime_ns + 10**9,) * 2)
    assert command(run, "state", [])[-1] == f"ckpt_path={interrupted}"
    os.utime(last, ns=(interrupted.stat().st_mtime_ns + 10**9,) * 2)  # resumed from it, then validated again
    assert command(run, "state", [])[-1] == f"ckpt_path={last}"


def _finished(run: Run, success: float, close: float, open_: float, random: float, accuracy: list[float],
              bc_loss: list[float] = (), categorical: list[float] = (), mean_action: float | None = None):
    run.folder.mkdir(parents=True)
    groups = {"close": {"success_rate": close, "num_goals": 20}, "open": {"success_rate": open_, "num_goals": 30}}
    report = {"step": 30, "success_rate": success, "num_goals": 50,
              "sampled": {"success_rate": success, "num_goals": 50, "by_group": groups},
              "random_policy": {"success_rate": random}}
    if mean_action is not None:
        report["mean"] = {"success_rate": mean_action, "num_goals": 50}
    (run.folder / "eval.json").write_text(json.dumps(report))
    rows = [{"step": 10 * (i + 1), "val/critic/binary_accuracy": a} for i, a in enumerate(accuracy)]
    for row, c in zip(rows, categorical, strict=False):
        row["val/critic/categorical_accuracy"] = c
    rows += [{"step": 10 * (i + 1), "val/actor/bc_loss": b} for i, b in enumerate(bc_loss)]  # Lightning's own rows
    rows.append({"step": 30, "eval/success_rate": success})
    with (run.folder / "metrics.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, ["step", "val/critic/binary_accuracy", "val/critic/categorical_accuracy",
                                    "val/actor/bc_loss", "eval/success_rate"])
        writer.writeheader()
        writer.writerows(rows)


def test_the_aggregate_gives_mean_and_std_over_seeds_per_cell_with_groups_random_and_figures(tmp_path):
    suite = SUITES["comparison"]
    runs = plan(suite, "state", 2, tmp_path, tasks=("drawer",), cells=("stable_crl", "gcbc"))
    by = {(r.cell.name, r.seed): r for r in runs}
    _finished(by["stable_crl", 0], 0.6, 0.9, 0.4, 0.34, [0.7, 0.8], [9.0, 5.0], [0.01, 0.05])
    _finished(by["stable_crl", 1], 0.4, 0.7, 0.2, 0.34, [0.6, 0.996], [8.0, 4.0], [0.01, 0.004],  # at chance
              mean_action=0.1)
    _finished(by["gcbc", 0], 0.2, 0.5, 0.0, 0.34, [], [3.5])  # gcbc seed 1 has not finished: left out, n = 1
    _add_wall_time(by["stable_crl", 0].folder, 240.0)
    _add_wall_time(by["stable_crl", 0].folder, 120.0)  # interrupted, then resumed: both attempts count
    _add_wall_time(by["stable_crl", 1].folder, 180.0)
    (tmp_path / "comparison" / "suite.json").write_text(json.dumps({"suite": "comparison", "preset": "state",
                                                                    "overrides": ["trainer.max_steps=30"]}))
    result = aggregate(suite, runs, tmp_path / "comparison")
    table = {t["cell"]: t for t in result["table"]}
    assert table["stable_crl"]["mean"] == pytest.approx(0.5)
    assert table["stable_crl"]["std"] == pytest.approx(0.1414, abs=1e-4)  # sample std of (0.6, 0.4)
    assert table["stable_crl"]["groups"] == pytest.approx({"close": 0.8, "open": 0.3})
    assert table["stable_crl"]["binary_accuracy"] == pytest.approx(0.898)  # the last held-out value, averaged
    assert table["stable_crl"]["categorical_accuracy"] == pytest.approx(0.027)
    assert (table["gcbc"]["n"], table["gcbc"]["std"], table["gcbc"]["binary_accuracy"]) == (1, 0.0, None)
    assert (table["stable_crl"]["bc_loss"], table["gcbc"]["bc_loss"]) == (4.5, 3.5)  # the last held-out, averaged
    folder = tmp_path / "comparison"
    md = (folder / "results.md").read_text()
    assert "| stable_crl | 0.50 ± 0.14 | 0.80 | 0.30 | 0.34 | 0.898 | 0.027 | 4.50 | 4.5 | 2 |" in md  # (6 + 3) / 2
    assert "| gcbc | 0.20 | 0.50 | 0.00 | 0.34 |  |  | 3.50 |  | 1 |" in md
    # the runs behind the means, a column per seed; gcbc's seed 1 has not finished
    assert ("| cell | seed 0 | seed 1 |\n| --- | --- | --- |\n"
            "| stable_crl | 0.60 (close 0.90, open 0.40) | 0.40 (close 0.70, open 0.20) [mean actions 0.10] |\n"
            "| gcbc | 0.20 (close 0.50, open 0.00) |  |\n") in md
    # the command of the whole plan, not of what has finished so far
    assert ("`python -m crl.bench suite=comparison seeds=2 preset=state tasks=drawer cells=stable_crl,gcbc "
            "trainer.max_steps=30 out=<dir>` (preset `state`: `experiment=state`): 3 of its 4 runs finished") in md
    with (folder / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["cell"], r["seed"], float(r["success"]), r["wall_min"], r["bc_loss"], r["categorical_accuracy"],
             r["mean_action_success"]) for r in rows] == [("stable_crl", "0", 0.6, "6.0", "5.0", "0.05", ""),
                                                          ("gcbc", "0", 0.2, "", "3.5", "", ""),
                                                          ("stable_crl", "1", 0.4, "3.0", "4.0", "0.004", "0.1")]
    for png in ("comparison.png", "comparison-curves.png"):
        assert (folder / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_run_on_borrowed_weights_has_its_own_final_success_on_the_curve_and_its_trainers_accuracy(tmp_path):
    """push_block_open_drawer evaluated drawer's final weights once: its success curve is that one point, at the
    trainer's step, not the trainer's success on drawer (and not empty); its binary accuracy is the trainer's."""
    suite = SUITES["comparison"]
    trainer, borrower = plan(suite, "cpu", 1, tmp_path, tasks=("drawer", "push_block_open_drawer"),
                             cells=("stable_crl",))
    _finished(trainer, 0.6, 0.9, 0.4, 0.34, [0.7, 0.8])
    borrower.folder.mkdir(parents=True)
    (borrower.folder / "trained-in.json").write_text(json.dumps({"folder": str(trainer.folder)}))
    (borrower.folder / "eval.json").write_text(json.dumps({"sampled": {"success_rate": 0.1}}))
    row = read_run(borrower)
    assert row["step"] == 30 and row["success"] == 0.1
    assert row["curves"] == {"success": [(30.0, 0.1)], "binary_accuracy": [(10.0, 0.7), (20.0, 0.8)], "bc_loss": [],
                             "categorical_accuracy": []}


def test_part_of_a_suite_run_into_its_folder_adds_to_the_table_instead_of_replacing_it(tmp_path):
    """`cells=stable_crl,gcbc seeds=2` into a folder where GC-IQL has finished seeds 0 and 2: the table still
    reports every finished cell and seed, under the command of the smallest grid that holds them."""
    suite = SUITES["comparison"]
    whole = plan(suite, "cpu", 3, tmp_path, tasks=("drawer",), cells=("stable_crl", "gcbc", "gciql"))
    by = {(r.cell.name, r.seed): r for r in whole}
    for cell, seed in [("stable_crl", 0), ("gcbc", 0), ("gciql", 0), ("gciql", 2)]:
        _finished(by[cell, seed], 0.5, 0.6, 0.4, 0.34, [])
    (tmp_path / "comparison" / "suite.json").write_text(json.dumps({"suite": "comparison", "preset": "cpu",
                                                                    "overrides": []}))
    part = plan(suite, "cpu", 2, tmp_path, tasks=("drawer",), cells=("stable_crl", "gcbc"))
    reported = reported_runs(suite, "cpu", tmp_path, part)
    assert reported == whole  # three cells, seeds 0-2
    aggregate(suite, reported, tmp_path / "comparison")
    md = (tmp_path / "comparison" / "results.md").read_text()
    assert "| gciql | 0.50 ± 0.00 | 0.60 | 0.40 | 0.34 |  |  |  |  | 2 |" in md
    assert ("`python -m crl.bench suite=comparison seeds=3 preset=cpu tasks=drawer cells=stable_crl,gcbc,gciql "
            "out=<dir>` (preset `cpu`: `experiment=default`): 4 of its 9 runs finished") in md
    fresh = plan(suite, "cpu", 2, tmp_path / "new", tasks=("drawer",), cells=("stable_crl", "gcbc"))
    assert reported_runs(suite, "cpu", tmp_path / "new", fresh) == fresh  # an empty folder: the command's grid


def test_a_part_run_after_the_whole_command_keeps_the_whole_command_in_the_table(tmp_path):
    """The whole comparison started, then `cells=stable_crl,gcbc` run into the same folder to finish those first:
    `suite.json` records both grids, and the table reports the first command's 36 runs, not the part's 12."""
    suite = SUITES["comparison"]
    folder = tmp_path / "comparison"
    setting = {"suite": "comparison", "preset": "cpu", "overrides": []}
    tasks = ("drawer", "push_block_open_drawer")
    claim_folder(folder, setting, overwrite=False)
    whole = plan(suite, "cpu", 3, tmp_path, tasks=tasks)
    record_grid(folder, whole)
    _finished(whole[0], 0.5, 0.6, 0.4, 0.34, [])
    part = plan(suite, "cpu", 3, tmp_path, tasks=tasks, cells=("stable_crl", "gcbc"))
    claim_folder(folder, setting, overwrite=False)  # the recorded grids do not make it another setting
    record_grid(folder, part)
    record_grid(folder, part)  # the same command again adds nothing
    assert json.loads((folder / "suite.json").read_text())["grids"] == [
        {"tasks": list(tasks), "cells": [c.name for c in suite.cells], "seeds": 3},
        {"tasks": list(tasks), "cells": ["stable_crl", "gcbc"], "seeds": 3}]
    reported = reported_runs(suite, "cpu", tmp_path, part)
    assert reported == whole
    aggregate(suite, reported, folder)
    assert ("`python -m crl.bench suite=comparison seeds=3 preset=cpu tasks=drawer,push_block_open_drawer "
            "out=<dir>` (preset `cpu`: `experiment=default`): 1 of its 36 runs finished") in (
        folder / "results.md").read_text()


def test_report_true_rewrites_a_suites_table_from_its_finished_runs_and_starts_nothing(tmp_path, capsys,
                                                                                       monkeypatch):
    import subprocess

    from crl.bench import main

    monkeypatch.setattr(subprocess, "Popen", lambda *a, **k: pytest.fail("report=true started a run"))
    suite, folder = SUITES["comparison"], tmp_path / "comparison"
    runs = plan(suite, "state", 2, tmp_path, tasks=("drawer",), cells=("stable_crl", "gcbc"))
    claim_folder(folder, {"suite": "comparison", "preset": "state", "overrides": []}, overwrite=False)
    record_grid(folder, runs)
    by = {(r.cell.name, r.seed): r for r in runs}
    for (cell, seed), success in {("stable_crl", 0): 0.6, ("stable_crl", 1): 0.4, ("gcbc", 0): 0.2}.items():
        _finished(by[cell, seed], success, success, success, 0.34, [])
    assert main(["suite=comparison", f"out={tmp_path}", "report=true"]) == 0  # preset and grid: suite.json's
    assert capsys.readouterr().out.startswith(f"3 finished runs; results: {folder}/results.md")
    md = (folder / "results.md").read_text()
    assert ("`python -m crl.bench suite=comparison seeds=2 preset=state tasks=drawer cells=stable_crl,gcbc "
            "out=<dir>` (preset `state`: `experiment=state`): 3 of its 4 runs finished") in md
    assert "| stable_crl | 0.50 ± 0.14 |" in md and "| gcbc | 0.20 |" in md
    assert not (by["gcbc", 1].folder).exists()

    assert main(["suite=ablation", f"out={tmp_path}", "report=true"]) == 2
    assert f"out: {tmp_path / 'ablation'} holds no suite.json" in capsys.readouterr().err
    assert not (tmp_path / "ablation").exists()
    assert main(["suite=speed", f"out={tmp_path}", "report=true"]) == 2  # a timing benchmark has no table
    assert "report: report=true redraws an experiment suite's table; suite=speed" in capsys.readouterr().err


def _ablation_folder(out, seeds, successes):
    """An ablation folder of the stable_crl and no_layernorm cells, `seeds` finished with `successes` in order."""
    suite, folder = SUITES["ablation"], out / "ablation"
    runs = plan(suite, "cpu", seeds, out, cells=("stable_crl", "no_layernorm"))
    claim_folder(folder, {"suite": "ablation", "preset": "cpu", "overrides": []}, overwrite=False)
    record_grid(folder, runs)
    for run, success in zip(runs, successes, strict=True):
        _finished(run, success, success, success, 0.34, [0.8], [10 * success])
    return suite, folder, runs


def test_merge_adds_an_earlier_tables_rows_to_the_folders_and_quotes_that_tables_account(tmp_path, capsys):
    """Seeds 0-1 ran on a machine since lost, only their results.csv and results.md kept; seed 2 ran into a new
    folder: `report=true merge=<that results.csv>` reports seeds 0-2 as one table."""
    from crl.bench import main

    suite, lost, lost_runs = _ablation_folder(tmp_path / "lost", 2, (0.7, 0.3, 0.5, 0.5))
    aggregate(suite, lost_runs, lost)
    kept = tmp_path / "kept"
    kept.mkdir()
    for name in ("results.csv", "results.md"):
        (kept / name).write_text((lost / name).read_text())
    _, folder, _ = _ablation_folder(tmp_path / "new", seed_range("2:3"), (0.9, 0.1))

    assert main(["suite=ablation", f"out={tmp_path / 'new'}", "report=true", f"merge={kept / 'results.csv'}"]) == 0
    assert capsys.readouterr().out.startswith(f"6 finished runs (4 of them from {kept / 'results.csv'}); results:")
    with (folder / "results.csv").open() as f:
        assert [(r["cell"], r["seed"], r["success"]) for r in csv.DictReader(f)] == [
            ("stable_crl", "0", "0.7"), ("no_layernorm", "0", "0.3"), ("stable_crl", "1", "0.5"),
            ("no_layernorm", "1", "0.5"), ("stable_crl", "2", "0.9"), ("no_layernorm", "2", "0.1")]
    md = (folder / "results.md").read_text()
    # (0.7, 0.5, 0.9): mean 0.7, std 0.2; held-out BC loss (7, 5, 9), the merged rows' read back from their csv
    assert "| stable_crl | 0.70 ± 0.20 | 0.70 | 0.70 | 0.34 | 0.800 |  | 7.00 |" in md
    assert "| no_layernorm | 0.30 ± 0.20 |" in md
    assert "| stable_crl | 0.70 (close 0.70, open 0.70) | 0.50 (close 0.50, open 0.50) | 0.90 (" in md  # seed by seed
    assert ("`python -m crl.bench suite=ablation seeds=2:3 preset=cpu cells=stable_crl,no_layernorm out=<dir>` "
            "(preset `cpu`: `experiment=default`): 2 of its 2 runs finished. The table adds 4 rows of "
            f"`{kept / 'results.csv'}` (seeds 0, 1 of stable_crl and no_layernorm), runs whose folders are not in "
            "this one, so its learning curves are this folder's runs alone; that table's account of them: "
            "`python -m crl.bench suite=ablation seeds=2 preset=cpu cells=stable_crl,no_layernorm out=<dir>`") in md


def test_merge_names_each_cells_seeds_where_the_cells_of_the_earlier_table_have_different_seeds(tmp_path):
    suite, folder, runs = _ablation_folder(tmp_path / "new", seed_range("2:3"), (0.9, 0.1))
    earlier = tmp_path / "earlier.csv"
    earlier.write_text("task,cell,seed,step,success,random,binary_accuracy,wall_min\n"
                       "drawer,stable_crl,0,30,0.7,0.34,0.8,1.0\ndrawer,init=1e-4,0,30,0.6,0.34,0.7,1.0\n"
                       "drawer,stable_crl,1,30,0.5,0.34,0.8,1.0\n")
    aggregate(suite, runs, folder, earlier)
    md = (folder / "results.md").read_text()
    assert (f"The table adds 3 rows of `{earlier}` (seeds 0, 1 of stable_crl, seed 0 of init=1e-4), runs whose "
            "folders are not in this one") in md
    # a table written before the BC-loss column merges: its rows have none, the cell's is this folder's run's
    assert "| stable_crl | 0.70 ± 0.20 | 0.90 | 0.90 | 0.34 | 0.800 |  | 9.00 | 1.0 | 3 |" in md


def test_merge_refuses_a_run_both_tables_report_and_a_row_it_cannot_read_and_writes_nothing(tmp_path, capsys):
    from crl.bench import main

    suite, folder, runs = _ablation_folder(tmp_path, 1, (0.7, 0.3))
    aggregate(suite, runs, folder)
    table = folder / "results.md"
    before = table.read_text()
    earlier = tmp_path / "earlier.csv"
    header = "task,cell,seed,step,success,success_close,success_open,random,binary_accuracy,wall_min\n"
    for rows, message in [
            ("drawer,stable_crl,0,30,0.7,0.7,0.7,0.34,0.8,1.0\n",
             f"merge: {earlier} reports drawer's stable_crl seed 0, which has finished in this folder too"),
            ("drawer,stable_crl,1,30,0.7,,,0.34,0.8,1.0\ndrawer,wider,1,30,0.5,,,0.34,0.8,1.0\n",
             f"merge: {earlier} line 3: cell 'wider' is not one of the ablation suite's (stable_crl, "),
            ("drawer,stable_crl,1,30,0.7,,,0.34,0.8,1.0\ndrawer,stable_crl,1,30,0.5,,,0.34,0.8,1.0\n",
             f"merge: {earlier} line 3: drawer's stable_crl seed 1 is reported on an earlier line too"),
            ("reach,stable_crl,1,30,0.7,,,0.34,0.8,1.0\n",
             f"merge: {earlier} line 2: task 'reach' is not one of the ablation suite's (drawer)"),
            ("drawer,stable_crl,one,30,0.7,,,0.34,0.8,1.0\n",
             f"merge: {earlier} line 2: column seed is 'one' (expected an integer)"),
            ("", f"merge: {earlier} holds no rows")]:
        earlier.write_text(header + rows)
        assert main(["suite=ablation", f"out={tmp_path}", "report=true", f"merge={earlier}"]) == 2
        assert message in capsys.readouterr().err
        assert table.read_text() == before
    earlier.write_text("task,cell,success\n")
    assert main(["suite=ablation", f"out={tmp_path}", "report=true", f"merge={earlier}"]) == 2
    assert f"merge: {earlier} has no column seed, step, random, binary_accuracy, wall_min" in capsys.readouterr().err
    assert main(["suite=ablation", f"out={tmp_path}", f"merge={earlier}"]) == 2  # it adds to report=true's table
    assert "merge: merge= adds an earlier results.csv's rows to the table that report=true" in capsys.readouterr().err


def test_each_claim_of_the_paper_is_checked_against_the_seed_spread_with_welchs_p_beside_it():
    from crl.bench.report import check_claim, welch_p
    from crl.bench.suites import Claim

    def row(cell, mean, std, n=3, task="t"):
        return {"task": task, "cell": cell, "mean": mean, "std": std, "n": n}

    ahead = Claim("t", "leads", "ahead")
    table = [row("stable_crl", 0.6, 0.1), row("gcbc", 0.3, 0.1), row("gciql", 0.45, 0.05)]
    # against the best other cell (gciql 0.45): a gap of 0.15 beyond the larger std 0.1; Welch's t = 0.15 /
    # sqrt(0.1²/3 + 0.05²/3) = 2.32 on (v1 + v2)² / (v1²/2 + v2²/2) = 2.94 degrees of freedom: p = 0.104
    assert welch_p(table[0], table[2]) == pytest.approx(0.1045, abs=1e-4)
    assert check_claim(ahead, table) == ("stable_crl 0.60 ± 0.10 against gciql 0.45 ± 0.05: reproduced (ahead "
                                         "beyond the seed spread); Welch's t-test over seeds p = 0.10")
    assert check_claim(Claim("t", "trails GCBC", "behind", "gcbc"), table).endswith(
        "contradicted (ahead beyond the seed spread); Welch's t-test over seeds p = 0.02")  # t = 3.67, 4 dof
    close = [row("stable_crl", 0.5, 0.2), row("gcbc", 0.4, 0.05)]
    assert check_claim(ahead, close).endswith("within the seed spread: not reproduced; Welch's t-test over seeds "
                                              "p = 0.48")
    matches = Claim("t", "matches or surpasses", "not behind")
    assert check_claim(matches, close).endswith("within the seed spread: reproduced; Welch's t-test over seeds "
                                                "p = 0.48")
    assert check_claim(matches, table).endswith("reproduced (ahead beyond the seed spread); Welch's t-test over seeds "
                                                "p = 0.10")
    assert check_claim(matches, [row("stable_crl", 0.1, 0.05), row("gcbc", 0.5, 0.1)]).endswith(
        "contradicted (behind beyond the seed spread); Welch's t-test over seeds p = 0.01")
    one_seed = [row("stable_crl", 0.5, 0.0, n=1), row("gcbc", 0.4, 0.0, n=1)]
    assert check_claim(ahead, one_seed).endswith("ahead on 1 seed (no spread measured)")
    two_against_one = [row("stable_crl", 0.5, 0.1, n=2), row("gcbc", 0.4, 0.0, n=1)]
    assert check_claim(ahead, two_against_one).endswith("ahead on 1 seed (no spread measured)")  # no p: one seed
    assert welch_p(row("a", 0.5, 0.0), row("b", 0.4, 0.0)) is None  # no spread on either side: no test
    assert check_claim(Claim("other", "x", "ahead"), table) == "not measured"


def test_the_comparison_table_ends_with_the_papers_claims(tmp_path):
    suite = SUITES["comparison"]
    runs = plan(suite, "state", 1, tmp_path, tasks=("push_block_close_drawer",), cells=("stable_crl", "gciql"))
    for run, success in zip(runs, (0.1, 0.3), strict=True):
        _finished(run, success, success, success, 0.0, [0.6])
    aggregate(suite, runs, tmp_path / "comparison")
    md = (tmp_path / "comparison" / "results.md").read_text()
    assert ("| push_block_close_drawer | worse than GC-IQL (Fig. 3; the block occludes the handle) | stable_crl "
            "0.10 against gciql 0.30: behind on 1 seed (no spread measured) |") in md
    assert "| push_block_close_drawer | worse than GCBC (Fig. 3) | not measured |" in md
    assert "| drawer |" not in md.split("## Against the paper")[1]  # only the tasks that ran


def test_every_claim_names_one_of_its_suites_tasks_and_cells():
    for suite in SUITES.values():
        names = {c.name for c in suite.cells}
        for claim in suite.claims:
            assert claim.task in suite.tasks, (suite.name, claim)
            assert claim.cell in names and claim.against in names | {None}, (suite.name, claim)
    assert all(SUITES[name].claims for name in ("batch_size", "repr_dim", "init_range", "dataset_size"))


def test_a_sweeps_claims_are_about_its_named_value_and_close_its_table(tmp_path):
    suite = SUITES["init_range"]
    runs = plan(suite, "state", 2, tmp_path)
    successes = {"critic_final_init=1e-16": (0.5, 0.6), "critic_final_init=1e-12": (0.8, 0.7),
                 "critic_final_init=1e-08": (0.8, 0.8), "critic_final_init=0.0001": (0.3, 0.4)}
    for run in runs:
        success = successes[run.cell.name][run.seed]
        _finished(run, success, success, success, 0.3, [0.7])
    aggregate(suite, runs, tmp_path / "init_range")
    claims = (tmp_path / "init_range" / "results.md").read_text().split("## Against the paper")[1]
    # 1e-12: 0.75 ± 0.07 over its two seeds; 1e-4: 0.35 ± 0.07, a gap of 0.40 beyond the spread
    assert ("| drawer | r = 1e-12 beats the standard 1e-4 by 45% (App. cold-init ablation) | critic_final_init=1e-12 "
            "0.75 ± 0.07 against critic_final_init=0.0001 0.35 ± 0.07: reproduced (ahead beyond the seed spread)"
            ) in claims
    # 1e-8: 0.80 ± 0.00, 0.05 ahead of 1e-12, within 1e-12's spread: "level or ahead" holds
    assert ("critic_final_init=1e-12 0.75 ± 0.07 against critic_final_init=1e-08 0.80 ± 0.00: within the seed "
            "spread: reproduced") in claims
    assert "against critic_final_init=1e-16 0.55 ± 0.07: reproduced (ahead beyond the seed spread)" in claims
    assert "stable_crl" not in claims


def test_the_provenance_names_every_task_that_borrowed_one_tasks_weights_in_one_clause(tmp_path):
    from crl.bench.report import _provenance

    suite = SUITES["comparison"]
    runs = plan(suite, "state", 1, tmp_path, tasks=("drawer", "pick_place_table", "push_block_open_drawer"),
                cells=("stable_crl",))
    trained = tmp_path / "comparison" / "drawer" / "stable_crl" / "seed0"
    rows = [{"task": "drawer", "cell": "stable_crl", "commit": "abcdef0123", "jobs": 2},
            *({"task": t, "cell": "stable_crl", "commit": "abcdef0123", "jobs": 2, "trained_in": trained}
              for t in ("pick_place_table", "push_block_open_drawer"))]
    text = _provenance(suite, {"preset": "state"}, rows, runs)
    assert ("pick_place_table's and push_block_open_drawer's runs evaluate the final weights of drawer's"
            in text)
    assert "3 of its 3 runs finished, runs started at commit abcdef0; up to 2 runs side by side" in text


def test_a_run_continued_across_commits_is_credited_to_every_commit_its_attempts_ran_at(tmp_path):
    """crl.train keeps the first attempt's run.json and writes run.resume-<time>.json per resume: the table names
    the commits the runs started at and, apart, those they were resumed at."""
    from crl.bench.report import _attempt_commits, _provenance

    trainer = tmp_path / "seed0"
    trainer.mkdir()
    for name, commit in (("run.json", "aaaaaaa111"), ("run.resume-20261218-103224.json", "ccccccc333"),
                         ("run.resume-20261218-091121.json", "bbbbbbb222")):
        (trainer / name).write_text(json.dumps({"git": {"commit": commit, "dirty": False}}))
    assert _attempt_commits(trainer) == ("aaaaaaa111", ["bbbbbbb222", "ccccccc333"])  # in the order they ran
    assert _attempt_commits(tmp_path / "never-trained") == (None, [])

    suite = SUITES["comparison"]
    runs = plan(suite, "state", 1, tmp_path, tasks=("drawer",), cells=("stable_crl", "gcbc"))
    rows = [{"task": "drawer", "cell": "stable_crl", "commit": "aaaaaaa111", "resumed_at": ["bbbbbbb222"]},
            {"task": "drawer", "cell": "gcbc", "commit": "bbbbbbb222", "resumed_at": []}]
    text = _provenance(suite, {"preset": "state"}, rows, runs)
    # bbbbbbb started a run, so it is named once, among the starts
    assert "2 of its 2 runs finished, runs started at commit aaaaaaa, bbbbbbb." in text
    rows[1]["commit"] = "ddddddd444"
    assert ("runs started at commit aaaaaaa, ddddddd and resumed at bbbbbbb."
            in _provenance(suite, {"preset": "state"}, rows, runs))


def test_the_provenance_names_the_cell_and_the_suite_a_run_borrowed_from_where_they_differ(tmp_path):
    """In the ablation at preset=cpu the (256, 2) MLP cell is the reference cell's config, and the reference cell
    is the comparison's stable CRL run: the clause says which cell, and which suite, trained the weights."""
    from crl.bench.report import _provenance

    suite = SUITES["ablation"]
    runs = plan(suite, "cpu", 1, tmp_path, cells=("stable_crl", "mlp(256,2)"))
    own, there = (tmp_path / name / "drawer" / "stable_crl" / "seed0" for name in ("ablation", "comparison"))
    rows = [{"task": "drawer", "cell": "stable_crl", "trained_in": there},
            {"task": "drawer", "cell": "mlp(256,2)", "trained_in": own}]
    text = _provenance(suite, {"preset": "cpu"}, rows, runs)
    assert ("drawer's stable_crl runs evaluate the final weights of drawer's stable_crl runs of the comparison "
            "suite; drawer's mlp(256,2) runs evaluate the final weights of drawer's stable_crl runs ") in text


def test_a_cell_list_splits_at_the_commas_outside_a_cells_parentheses():
    from crl.bench.suites import split_names

    assert split_names("stable_crl,mlp(256,2),init=1e-4") == ("stable_crl", "mlp(256,2)", "init=1e-4")
    assert split_names("mlp(1024,4),,no_layernorm,") == ("mlp(1024,4)", "no_layernorm")


def test_the_cli_takes_an_mlp_cell_and_names_only_the_unknown_cell(tmp_path, capsys):
    from crl.bench import main

    assert main(["suite=ablation", "preset=cpu", f"out={tmp_path}", "cells=mlp(256,2),bogus"]) == 2
    err = capsys.readouterr().err
    assert "cells: bogus not in suite ablation" in err and "mlp(256,2)" in err.split("its cells:")[1]
    assert not (tmp_path / "ablation").exists()  # refused before anything is written


def test_the_tables_command_quotes_the_arguments_the_shell_needs_quoted_and_only_those(tmp_path):
    from crl.bench.report import _provenance

    suite = SUITES["ablation"]
    runs = plan(suite, "cpu", 1, tmp_path, cells=("stable_crl", "mlp(256,2)"))
    setting = {"preset": "cpu", "overrides": ["trainer.max_steps=5"]}
    text = _provenance(suite, setting, [{"task": "drawer", "cell": "stable_crl"}], runs)
    assert "preset=cpu 'cells=stable_crl,mlp(256,2)' trainer.max_steps=5 out=<dir>" in text


def test_the_progress_line_names_the_cell_whose_weights_a_cell_evaluates(tmp_path):
    """In the ablation at preset=cpu the (256, 2) MLP cell evaluates the reference cell's weights on the same task,
    so its line names that cell; a task evaluating another task's weights of the same cell names the task."""
    from crl.bench.runner import trainer_label

    reference, mlp = plan(SUITES["ablation"], "cpu", 1, tmp_path, cells=("stable_crl", "mlp(256,2)"))
    assert trainer_label(mlp, reference, SUITES["ablation"]) == "drawer stable_crl"
    drawer, multi_stage = plan(SUITES["comparison"], "cpu", 1, tmp_path, cells=("stable_crl",),
                               tasks=("drawer", "push_block_open_drawer"))
    assert trainer_label(multi_stage, drawer, SUITES["comparison"]) == "drawer"


def test_a_sweep_figure_is_drawn_against_the_swept_value(tmp_path):
    suite = SUITES["dataset_size"]
    runs = plan(suite, "state", 1, tmp_path)
    for run, success in zip(runs, (0.1, 0.2, 0.3, 0.5), strict=True):
        _finished(run, success, success, success, 0.3, [0.6])
    result = aggregate(suite, runs, tmp_path / "dataset_size")
    assert [t["x"] for t in result["table"]] == [0.1, 0.25, 0.5, 1.0]
    assert (tmp_path / "dataset_size" / "dataset_size.png").is_file()


def test_a_suite_runs_through_the_cli_skips_finished_runs_and_resumes_an_unfinished_one(reach_dataset, tmp_path,
                                                                                      capsys):
    import torch

    from crl.bench import main

    args = ["suite=comparison", "preset=smoke", "seeds=2", f"out={tmp_path}", "tasks=reach", "cells=gcbc",
            f"data.path={reach_dataset}", "trainer.max_steps=4", "trainer.val_every=2", "eval.num_goals=2",
            "logger=none", "eval.random_baseline=false"]
    assert main([*args, "jobs=2"]) == 0  # both seeds side by side
    out = capsys.readouterr().out
    assert "comparison: 2 runs (0 finished), 2 of them trained, preset smoke" in out and "2 at a time" in out
    assert "[1/2] reach gcbc seed" in out and "[2/2] reach gcbc seed" in out
    folder = tmp_path / "comparison"
    md = (folder / "results.md").read_text()
    assert "| gcbc |" in md
    assert (f"`python -m crl.bench suite=comparison seeds=2 preset=smoke {' '.join(args[4:])} out=<dir>` "
            "(preset `smoke`: `experiment=smoke`): 2 of its 2 runs finished") in md  # the command behind the table
    assert "up to 2 runs side by side (`jobs=2`)" in md
    unfinished = folder / "reach" / "gcbc" / "seed1"
    (unfinished / "eval.json").unlink()  # as if the run had stopped after its last checkpoint
    finished = folder / "reach" / "gcbc" / "seed0" / "eval.json"
    before = finished.stat().st_mtime_ns
    assert main(args) == 0
    out = capsys.readouterr().out
    # only the unfinished run ran, and it succeeded: a run folder holding a checkpoint is refused unless resumed
    assert "comparison: 2 runs (1 finished)" in out and "[1/1] reach gcbc seed 1: success" in out
    assert (unfinished / "eval.json").is_file() and finished.stat().st_mtime_ns == before
    assert torch.load(unfinished / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 4
    assert main([*args, "trainer.max_steps=6"]) == 2  # other settings: refused, nothing run
    assert "holds results of another setting" in capsys.readouterr().err


def test_tasks_that_share_their_data_train_once_and_the_others_evaluate_those_weights(tmp_path, capsys):
    """The five tabletop tasks learn from one dataset: a (cell, seed) trains once, on the plan's first task, and the
    other tasks' runs evaluate its final checkpoint. What they report is what training on their own task gives:
    the same weights (though the evaluation during training ran on other goals) and the same evaluation."""
    import torch

    from crl.bench import main
    from crl.train import main as train

    small = [f"data.cache_dir={tmp_path / 'cache'}", "task.collect.transitions=200", "task.horizon=8",
             "task.num_eval_goals=2", "eval.batch_envs=2", "eval.workers=1", "trainer.max_steps=10",
             "trainer.val_every=5", "eval.every=5", "logger=none"]
    args = ["suite=comparison", "preset=smoke", "seeds=1", f"out={tmp_path / 'out'}",
            "tasks=drawer,push_block_open_drawer", "cells=stable_crl", *small]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "comparison: 2 runs (0 finished), 1 of them trained" in out
    assert "push_block_open_drawer stable_crl seed 0: success" in out and "evaluated (drawer's weights)" in out
    suite = tmp_path / "out" / "comparison"
    trained = suite / "drawer" / "stable_crl" / "seed0"
    borrowed = suite / "push_block_open_drawer" / "stable_crl" / "seed0"
    assert not (borrowed / "checkpoints").exists()
    assert json.loads((borrowed / "trained-in.json").read_text()) == {"folder": str(trained)}

    alone = tmp_path / "alone"  # the same run trained on its own task
    assert train(["experiment=smoke", "task=push_block_open_drawer", "seed=0", *small, f"run_dir={alone}",
                  "trainer.progress_bar=false"]) == 0
    mine = torch.load(trained / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    theirs = torch.load(alone / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    assert mine.keys() == theirs.keys() and all(torch.equal(mine[k], theirs[k]) for k in mine)
    report, own = (json.loads((folder / "eval.json").read_text()) for folder in (borrowed, alone))
    assert report["task"] == own["task"] == "push_block_open_drawer"
    for mode in ("sampled", "mean"):
        assert report[mode]["success"] == own[mode]["success"]
        assert report[mode]["final_distance"] == pytest.approx(own[mode]["final_distance"])

    # the random policy was evaluated once per task, not beside every run, and is what a run would measure
    assert "random_policy" not in report and (suite / "push_block_open_drawer" / "random" / "eval.json").is_file()
    assert "push_block_open_drawer random policy: success" in out
    rows = list(csv.DictReader((suite / "results.csv").open()))
    assert [(r["task"], r["step"]) for r in rows] == [("drawer", "10"), ("push_block_open_drawer", "10")]
    assert float(rows[1]["random"]) == own["random_policy"]["success_rate"]
    assert rows[0]["binary_accuracy"] == rows[1]["binary_accuracy"] != ""  # the critic is the one trained
    assert ("push_block_open_drawer's runs evaluate the final weights of drawer's"
            in (suite / "results.md").read_text())


def test_a_dataset_the_cache_lacks_is_collected_once_before_runs_side_by_side_start(tmp_path, capsys):
    """Two runs started side by side on an empty cache would each collect the same dataset, keep one copy and
    count the collection in their wall time; the suite collects it once, first, with all the cores."""
    from crl.bench import main

    cache = tmp_path / "cache"
    args = ["suite=comparison", "preset=smoke", "seeds=2", f"out={tmp_path / 'out'}", "tasks=drawer", "cells=gcbc",
            "jobs=2", f"data.cache_dir={cache}", "task.collect.transitions=200", "task.horizon=8",
            "task.num_eval_goals=2", "eval.batch_envs=2", "trainer.max_steps=4", "trainer.val_every=2",
            "eval.every=4", "logger=none", "eval.random_baseline=false"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert out.count("collecting the 'drawer' dataset") == 1
    assert out.index("before the runs (in no run's wall time)") < out.index("[1/2] drawer gcbc seed")
    runs = tmp_path / "out" / "comparison" / "drawer" / "gcbc"
    assert not any("collecting" in (runs / f"seed{s}.log").read_text() for s in (0, 1))
    assert len(list(cache.iterdir())) == 1  # one dataset, no copy left behind


def test_a_suites_missing_data_path_is_one_error_before_any_run_starts(tmp_path, capsys):
    from crl.bench import main

    missing = tmp_path / "nowhere"
    assert main(["suite=comparison", "preset=smoke", "seeds=2", f"out={tmp_path / 'out'}", "tasks=reach",
                 "cells=gcbc", f"data.path={missing}"]) == 2
    assert f"error: data.path: {missing} does not exist" in capsys.readouterr().err
    assert not list((tmp_path / "out" / "comparison").glob("reach/gcbc/seed*.log"))  # no run started


def test_the_ablations_reference_and_each_sweeps_default_are_the_comparisons_stable_crl_training(tmp_path):
    """What sharing trainings across suites saves at preset=cpu: one training per seed in each suite but the first."""
    from crl.bench.runner import training_key

    def key(run):
        return training_key(run, "cpu", ["perf.threads=1"])

    reference = key(plan(SUITES["comparison"], "cpu", 1, tmp_path, tasks=("drawer",), cells=("stable_crl",))[0])
    same = {name: [r.cell.name for r in plan(SUITES[name], "cpu", 1, tmp_path) if key(r) == reference]
            for name in ("ablation", "batch_size", "repr_dim", "init_range", "dataset_size", "policy_components",
                         "bc_coef")}
    assert same == {"ablation": ["stable_crl", "mlp(256,2)"], "batch_size": ["batch_size=256"],
                    "repr_dim": ["repr_dim=16"], "init_range": ["critic_final_init=1e-12"],
                    "dataset_size": ["fraction=1.0"], "policy_components": ["actor_components=1"],
                    "bc_coef": ["bc_coef=0.05"]}


def test_a_bitwise_exact_perf_setting_leaves_the_training_key_as_it_was(tmp_path):
    """A run trained before `perf.bf16_images` existed keeps its key; a setting that changes the numbers does not."""
    from crl.bench.runner import training_key

    run = plan(SUITES["comparison"], "cpu", 1, tmp_path, tasks=("drawer",), cells=("stable_crl",))[0]
    recorded = json.loads(training_key(run, "cpu", []))
    recorded["config"]["perf"].pop("bf16_images", None)  # the key as it read before the setting existed
    assert json.loads(training_key(run, "cpu", ["perf.bf16_images=false"])) == recorded
    assert training_key(run, "cpu", ["perf.bf16_images=true"]) == training_key(run, "cpu", [])
    assert training_key(run, "cpu", ["perf.share_encodings=false"]) != training_key(run, "cpu", [])


@pytest.mark.parametrize("key, changed", [("critic_weights", "runs/a/checkpoints/last.ckpt"),
                                          ("actor_mlp_width", 1024), ("actor_mlp_depth", 3)])
def test_an_algo_setting_added_later_leaves_the_training_key_as_it_was_at_its_default(tmp_path, key, changed):
    from crl.bench.runner import training_key

    run = plan(SUITES["comparison"], "cpu", 1, tmp_path, tasks=("drawer",), cells=("stable_crl",))[0]
    recorded = json.loads(training_key(run, "cpu", []))
    assert key not in recorded["config"]["algo"]  # as the key read before the setting existed
    assert json.loads(training_key(run, "cpu", [f"algo.{key}={changed}"]))["config"]["algo"][key] == changed


def test_only_finished_trainings_of_other_suites_are_offered_for_borrowing(tmp_path):
    """A run still training, a run that itself evaluated borrowed weights, and the suite's own runs are not
    trainings another run can borrow; a finished one is, under its key and with its cell's own name."""
    from crl.bench.runner import finished_trainings
    from crl.bench.suites import TRAINED_IN, TRAINING

    def run_folder(suite, cell, seed, key, finished=True, borrowed=False):
        folder = tmp_path / suite / "drawer" / cell / f"seed{seed}"
        folder.mkdir(parents=True)
        (folder / TRAINING).write_text(key)
        if finished:
            (folder / "eval.json").write_text("{}")
        if borrowed:
            (folder / TRAINED_IN).write_text(json.dumps({"folder": "elsewhere"}))
        return folder

    done = run_folder("ablation", "mlp_1024_4_", 0, "k1")
    run_folder("ablation", "mlp_1024_4_", 1, "k2", finished=False)
    run_folder("ablation", "stable_crl", 0, "k3", borrowed=True)
    run_folder("comparison", "stable_crl", 0, "k4")
    found = finished_trainings(tmp_path, SUITES["comparison"])
    assert list(found) == ["k1"]
    assert (found["k1"].folder, found["k1"].cell.name, found["k1"].seed) == (done, "mlp(1024,4)", 0)


def test_a_suite_run_into_the_out_of_another_evaluates_the_weights_that_suite_trained(tmp_path, capsys):
    """The ablation's reference cell composes the same config as the comparison's stable CRL run on drawer: run
    into the same out=, the ablation evaluates those weights instead of training them again, and its report is the
    one the comparison's run made of the same weights on the same goals."""
    from crl.bench import main

    small = [f"data.cache_dir={tmp_path / 'cache'}", "task.collect.transitions=200", "task.horizon=8",
             "task.num_eval_goals=2", "eval.batch_envs=2", "eval.workers=1", "trainer.max_steps=6",
             "trainer.val_every=3", "logger=none", "eval.random_baseline=false"]
    out = tmp_path / "out"
    assert main(["suite=comparison", "preset=smoke", "seeds=1", f"out={out}", "tasks=drawer", "cells=stable_crl",
                 *small]) == 0
    trained = out / "comparison" / "drawer" / "stable_crl" / "seed0"
    key = (trained / "training.json").read_text()
    # the key is the one the run trained under: the same command with other threads (jobs=2) keeps it
    assert main(["suite=comparison", "preset=smoke", "seeds=1", f"out={out}", "tasks=drawer", "cells=stable_crl",
                 *small, "jobs=2"]) == 0
    assert (trained / "training.json").read_text() == key
    capsys.readouterr()
    assert main(["suite=ablation", "preset=smoke", "seeds=1", f"out={out}", "cells=stable_crl", *small]) == 0
    log = capsys.readouterr().out
    assert "ablation: 1 runs (0 finished), 0 of them trained (1 evaluate weights another suite trained" in log
    assert "drawer stable_crl seed 0: success" in log and "(comparison drawer stable_crl seed 0's weights)" in log
    borrowed = out / "ablation" / "drawer" / "stable_crl" / "seed0"
    assert json.loads((borrowed / "trained-in.json").read_text()) == {"folder": str(trained)}
    assert not (borrowed / "checkpoints").exists()
    mine, theirs = (json.loads((folder / "eval.json").read_text()) for folder in (borrowed, trained))
    for mode in ("sampled", "mean"):
        assert mine[mode]["success"] == theirs[mode]["success"]
        assert mine[mode]["final_distance"] == pytest.approx(theirs[mode]["final_distance"])
    assert "of drawer's stable_crl runs of the comparison suite" in (out / "ablation" / "results.md").read_text()
    # a cell of another config trains its own weights: the comparison has none of its kind
    assert main(["suite=ablation", "preset=smoke", "seeds=1", f"out={out}", "cells=init=1e-4", *small]) == 0
    assert "ablation: 1 runs (0 finished), 1 of them trained, preset smoke" in capsys.readouterr().out


def test_the_random_policy_is_evaluated_once_per_task_that_still_needs_it(tmp_path):
    """Runs that measured the random policy beside themselves (older suites) need no separate evaluation; a task with
    a run still to go gets one; a user who set eval.random_baseline gets what they asked for in every run."""
    from crl.bench.runner import random_runs

    runs = plan(SUITES["comparison"], "state", 1, tmp_path, tasks=("drawer", "pick_place_drawer"), cells=("gcbc",))
    done = runs[0].folder
    done.mkdir(parents=True)
    (done / "eval.json").write_text(json.dumps({"success_rate": 0.5, "random_policy": {"success_rate": 0.3}}))
    assert [(r.task, r.folder) for r in random_runs(runs, [])] == [
        ("pick_place_drawer", tmp_path / "comparison" / "pick_place_drawer" / "random")]
    assert random_runs(runs, ["eval.random_baseline=true"]) == []


def test_a_terminated_suite_stops_its_runs_keeps_their_time_and_says_how_to_continue(reach_dataset, tmp_path, capsys,
                                                                                 monkeypatch):
    import crl.bench.runner as runner
    from crl.bench import main

    run = tmp_path / "comparison" / "reach" / "gcbc" / "seed0"
    wait = runner.time.sleep

    def interrupt_once_training(seconds):  # SIGTERM (a queue's time limit) once the run has started training
        if (run / "checkpoints" / "last.ckpt").is_file():
            os.kill(os.getpid(), signal.SIGTERM)
        wait(seconds)

    monkeypatch.setattr(runner.time, "sleep", interrupt_once_training)
    args = ["suite=comparison", "preset=smoke", "seeds=1", f"out={tmp_path}", "tasks=reach", "cells=gcbc",
            f"data.path={reach_dataset}", "trainer.max_steps=100000", "trainer.val_every=2", "logger=none",
            "eval.random_baseline=false"]
    assert main(args) == 130
    assert f"stopped; the same command continues the suite from {tmp_path / 'comparison'}" in capsys.readouterr().err
    wall = json.loads((run / "suite-wall.json").read_text())
    assert wall["attempts"] == 1 and wall["seconds"] > 0 and not (run / "eval.json").exists()
    assert (run / "checkpoints" / "interrupted.ckpt").is_file()  # stopped by SIGTERM, it saved where it was


def test_the_eta_counts_each_kind_at_its_mean_and_says_when_it_is_only_a_lower_bound():
    from crl.bench.runner import eta

    minute = 60.0
    train, random, evaluate = ("train", "stable_crl"), ("random", None), ("evaluate", None)
    durations = {random: [1 * minute, 3 * minute]}
    # two trainings and a random evaluation pending, two at a time; no training has finished, so each is
    # counted at the shortest mean known (random's 2 min): (2 + 2 + 2) / 2 = 3 min, and the line says so
    assert eta([train, train, random], durations, jobs=2) == (
        "ETA at least 3 min (no training has finished yet)")
    durations[train] = [40 * minute]
    assert eta([train, train, random], durations, jobs=2) == "ETA 41 min"  # (40 + 40 + 2) / 2
    assert eta([evaluate], durations, jobs=1) == (
        "ETA at least 2 min (no borrowed-weights evaluation has finished yet)")
    assert eta([], durations, jobs=2) == "ETA 0 min"
    assert eta([train], {}, jobs=1) == "ETA unknown"


def test_the_eta_counts_a_training_at_its_cells_mean_once_one_of_that_cell_has_finished():
    """The ablation's (2048, 4) MLP trains several times longer than its other cells: seed 1's estimate takes each
    cell's own time from seed 0, and a cell not yet measured the mean of all trainings."""
    from crl.bench.runner import eta

    minute = 60.0
    durations = {("train", "stable_crl"): [20 * minute], ("train", "mlp(2048,4)"): [100 * minute]}
    assert eta([("train", "mlp(2048,4)"), ("train", "stable_crl"), ("train", "no_layernorm")], durations,
               jobs=1) == "ETA 180 min"  # 100 + 20 + the mean training's 60


def test_the_eta_counts_a_running_job_at_what_is_left_of_it():
    """Two trainings side by side: when one finishes, the other, 95 of its expected 98 minutes in, is counted at the
    3 minutes left, not at 98 (which, halved for two jobs, read "ETA 49 min" a minute before the suite ended); one
    running past its mean counts nothing."""
    from crl.bench.runner import eta

    minute = 60.0
    durations = {("train", "no_layernorm"): [98 * minute]}
    assert eta([], durations, jobs=1, running=[(("train", "no_layernorm"), 95 * minute)]) == "ETA 3 min"
    assert eta([("train", "no_layernorm")], durations, jobs=2,
               running=[(("train", "no_layernorm"), 120 * minute)]) == "ETA 49 min"  # (98 + 0) / 2
    assert eta([], durations, jobs=1, running=[(("train", "no_augmentation"), 10 * minute)]) == "ETA 88 min"


def test_runs_side_by_side_share_the_cores_unless_the_user_chose_threads():
    from crl.bench.runner import resources_per_job

    assert resources_per_job(1, [], cores=2) == []
    assert resources_per_job(2, [], cores=2) == ["perf.threads=1", "eval.workers=1"]
    assert resources_per_job(2, ["perf.threads=2"], cores=8) == ["eval.workers=4"]
    assert resources_per_job(4, [], cores=2) == ["perf.threads=1", "eval.workers=1"]  # never below one


def test_bad_suite_arguments_name_the_key(capsys, tmp_path):
    from crl.bench import main

    assert main(["suite=nope"]) == 2
    expected = "suite: expected one of step, speed, pieces, precision, profile, comparison, ablation"
    assert expected in capsys.readouterr().err
    assert main(["suite=comparison", "preset=gpu"]) == 2
    assert "preset: expected one of cpu, state, paper, smoke, got 'gpu'" in capsys.readouterr().err
    for bad in ("0", "2:1", "-1:2", "a", "1:b", "1:2:3"):
        assert main(["suite=comparison", f"seeds={bad}", f"out={tmp_path / 'out'}"]) == 2
        assert (f"seeds: expected a count n >= 1 (seeds 0 to n-1) or first:stop with 0 <= first < stop (seeds first "
                f"to stop-1), got '{bad}'") in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_suite_folder_of_another_setting_is_refused_and_overwrite_sets_it_aside(tmp_path):
    folder = tmp_path / "comparison"
    mine = {"suite": "comparison", "preset": "state", "overrides": ["trainer.max_steps=5"]}
    claim_folder(folder, mine, overwrite=False)
    (folder / "drawer").mkdir()
    claim_folder(folder, mine, overwrite=False)  # the same setting continues
    other = mine | {"preset": "cpu"}
    with pytest.raises(ConfigError, match=r"^out: .*comparison holds results of another setting \(preset: 'state' "
                                          r"there, 'cpu' now\); run with that setting"):
        claim_folder(folder, other, overwrite=False)
    assert (folder / "drawer").is_dir()  # nothing touched
    claim_folder(folder, other, overwrite=True, log=lambda *_: None)
    aside = [p for p in tmp_path.iterdir() if p.name.startswith("comparison.replaced-")]
    assert len(aside) == 1 and (aside[0] / "drawer").is_dir()  # set aside, not deleted
    assert json.loads((folder / "suite.json").read_text()) == other
    stranger = tmp_path / "ablation"
    stranger.mkdir()
    (stranger / "notes.txt").write_text("keep")
    with pytest.raises(ConfigError, match="holds files but no suite.json"):
        claim_folder(stranger, mine | {"suite": "ablation"}, overwrite=False)
    assert (stranger / "notes.txt").read_text() == "keep"
