"""Faults that lose nothing: a process killed with SIGKILL (no handler runs) in the middle of writing, then the same
command again, gives exactly what an uninterrupted run gives, and nothing half-written ever appears under the
final name."""

import csv
import os
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from crl.data.format import open_dataset

COLLECT = [sys.executable, "-m", "tasks.collect", "task=reach", "episodes=60", "workers=1", "seed=3"]
ENV = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}


def _kill_once_writing(cmd, tmp_pattern, parent, timeout=120):
    process = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + timeout
    while time.time() < deadline and process.poll() is None:
        if any(f.stat().st_size > 0 for f in parent.glob(tmp_pattern)):
            break
        time.sleep(0.05)
    assert process.poll() is None, "finished before it could be killed: make the job larger"
    process.send_signal(signal.SIGKILL)
    process.wait()


def _killed_then_rerun_equals_uninterrupted(command, tmp_path):
    """SIGKILL `command + [out=killed]` while it writes, run it again, and compare with an uninterrupted run."""
    killed, clean = tmp_path / "killed", tmp_path / "clean"
    _kill_once_writing([*command, f"out={killed}"], ".killed.tmp-*/image.npy", tmp_path)
    assert not killed.exists()  # the half-written dataset lives only in its temporary folder
    assert subprocess.run([*command, f"out={killed}"], env=ENV, capture_output=True).returncode == 0
    assert subprocess.run([*command, f"out={clean}"], env=ENV, capture_output=True).returncode == 0
    a, b = open_dataset(killed), open_dataset(clean)
    for field in ("image", "state", "action", "episode_bounds"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field


def test_collection_killed_while_writing_then_rerun_equals_an_uninterrupted_collection(tmp_path):
    _killed_then_rerun_equals_uninterrupted(COLLECT, tmp_path)


def test_resuming_from_a_truncated_checkpoint_names_it_and_offers_the_others(smoke_args, tmp_path, capsys):
    from crl.train import main

    assert main([*smoke_args, "eval.num_goals=1", "eval.videos=0", "eval.random_baseline=false"]) == 0
    run = tmp_path / "run"  # smoke_args' run_dir
    last = run / "checkpoints" / "last.ckpt"
    data = last.read_bytes()
    last.write_bytes(data[: len(data) // 2])  # what a kill during the write, or a full disk, leaves
    before = sorted(p.name for p in run.rglob("*"))
    assert main([*smoke_args, f"ckpt_path={last}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"ckpt_path: {last} is truncated or corrupt" in err[0]
    assert "other checkpoints there, newest first: best-step" in err[0]
    assert sorted(p.name for p in run.rglob("*")) == before  # nothing written


_SAVER = """
import sys, torch
from crl.checkpoint_io import atomic_torch_save
target, version = sys.argv[1], 0
while True:  # rewrite the checkpoint forever, as ModelCheckpoint rewrites last.ckpt
    version += 1
    atomic_torch_save({"version": version, "weights": torch.full((6_000_000,), float(version))}, target)
"""


def test_a_checkpoint_killed_while_being_rewritten_is_the_old_one_or_the_new_one(tmp_path):
    import torch

    target = tmp_path / "checkpoints" / "last.ckpt"
    seen = []
    for _ in range(4):
        process = subprocess.Popen([sys.executable, "-c", _SAVER, str(target)], env=ENV)
        deadline = time.time() + 120
        while time.time() < deadline and not (target.exists() and any(  # caught rewriting a whole checkpoint
                _size(f) > 0 for f in target.parent.glob(".tmp-last.ckpt-*"))):
            time.sleep(0.005)
        assert process.poll() is None
        process.send_signal(signal.SIGKILL)
        process.wait()
        ckpt = torch.load(target, weights_only=True)  # whole: the old version or the new one
        assert torch.equal(ckpt["weights"], torch.full((6_000_000,), float(ckpt["version"])))
        seen.append(ckpt["version"])
    assert len(seen) == 4
    assert [p.name for p in target.parent.glob("*.ckpt")] == ["last.ckpt"]  # partial writes stay under .tmp- names


def _size(path):
    try:
        return path.stat().st_size
    except FileNotFoundError:  # renamed into place meanwhile
        return 0


def test_a_conversion_killed_while_writing_then_rerun_equals_an_uninterrupted_one(tmp_path):
    src = tmp_path / "bridge"
    synth = subprocess.run([sys.executable, "-m", "real_eval.synth", f"out={src}", "episodes=40", "steps=30",
                            "image_size=64"], env=ENV, capture_output=True, text=True)
    assert synth.returncode == 0, synth.stderr[-2000:]
    _killed_then_rerun_equals_uninterrupted([sys.executable, "-m", "real_eval.convert", f"src={src}", "image_size=64"],
                                            tmp_path)


def _train(dataset, run):
    # Checkpoints of some 100 MB (wide MLPs and their Adam moments), so that a kill can land inside a write.
    return [sys.executable, "-m", "crl.train", "experiment=smoke", f"data.path={dataset}", f"run_dir={run}",
            "logger=none", "algo.mlp_width=1024", "algo.mlp_depth=2", "trainer.max_steps=60", "trainer.val_every=6",
            "trainer.log_every=2", "eval.num_goals=2", "eval.videos=0", "eval.random_baseline=false"]


@pytest.fixture(scope="module")
def uninterrupted_run(reach_dataset, tmp_path_factory):
    """The training of `_train` run once without interruption: what every killed-and-rerun training must equal."""
    clean = tmp_path_factory.mktemp("uninterrupted") / "run"
    done = subprocess.run(_train(reach_dataset, clean), env=ENV, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    return clean


@pytest.mark.parametrize("when", ["during a checkpoint write", "between checkpoints"])
def test_training_killed_then_the_same_command_again_equals_an_uninterrupted_run(reach_dataset, uninterrupted_run,
                                                                                 tmp_path, when):
    import json

    import torch

    killed, clean = tmp_path / "killed", uninterrupted_run
    command = _train(reach_dataset, killed)
    process = subprocess.Popen(command, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpts, deadline = killed / "checkpoints", time.time() + 300
    writing = (lambda: any(_size(f) > 0 for f in ckpts.glob(".tmp-last.ckpt-*"))) if when.startswith("during") \
        else (lambda: (ckpts / "last.ckpt").exists() and time.sleep(random.uniform(0.0, 1.0)) is None)
    while process.poll() is None and time.time() < deadline and not ((ckpts / "last.ckpt").exists() and writing()):
        time.sleep(0.001)
    assert process.poll() is None, "finished before it could be killed: make the run longer"
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert not (killed / "eval.json").exists()
    again = subprocess.run(command, env=ENV, capture_output=True, text=True)  # the very same command
    assert again.returncode == 0, again.stderr[-2000:]
    assert f"resuming the run in {killed}" in again.stdout
    a, b = (torch.load(run / "checkpoints" / "last.ckpt", weights_only=True) for run in (killed, clean))
    assert a["global_step"] == b["global_step"] == 60
    for key in b["state_dict"]:  # resume is exact: same batches, augmentation, noise and optimiser state
        torch.testing.assert_close(a["state_dict"][key], b["state_dict"][key], rtol=0, atol=0, msg=key)
    import lightning

    # Lightning 2.4 validates the step a run resumes at once more (an extra validation row); 2.6 does not
    exact_validation = tuple(int(x) for x in lightning.__version__.split(".")[:2]) >= (2, 6)

    def rows(run):  # every column but the wall-clock one
        with open(run / "metrics.csv", newline="") as f:
            read = [{k: v for k, v in r.items() if k != "eval/minutes"} for r in csv.DictReader(f)]
        return [r for r in read if exact_validation or not r.get("val/critic/loss")]

    assert rows(killed) == rows(clean)
    success = [json.loads((run / "eval.json").read_text())["success"] for run in (killed, clean)]
    assert success[0] == success[1]
    assert [p.name for p in ckpts.iterdir() if p.name.startswith(".tmp-")] == []  # the partial write was removed


def test_the_same_command_on_a_finished_run_or_other_settings_is_refused_and_nothing_is_written(smoke_args, tmp_path,
                                                                                              capsys):
    from crl.train import main

    args = [*smoke_args, "trainer.max_steps=4", "eval.num_goals=1", "eval.videos=0", "eval.random_baseline=false"]
    assert main(args) == 0
    run = tmp_path / "run"
    before = {p: p.stat().st_mtime_ns for p in run.rglob("*")}
    assert main(args) == 2
    assert f"run_dir: {run} holds a finished run (eval.json)" in capsys.readouterr().err
    assert {p: p.stat().st_mtime_ns for p in run.rglob("*")} == before
    (run / "eval.json").rename(run / "eval.kept.json")
    before = {p: p.stat().st_mtime_ns for p in run.rglob("*")}
    assert main([*args, "seed=5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "holds a run with other settings (seed: 0 there, 5 here)" in err[0]
    assert f"ckpt_path={run / 'checkpoints' / 'last.ckpt'}" in err[0]
    assert {p: p.stat().st_mtime_ns for p in run.rglob("*")} == before
