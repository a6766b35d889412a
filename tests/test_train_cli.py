"""End-to-end runs of `python -m crl.train` on tiny data: artifacts, step counting, exact resume, bad input."""

import csv
import json
import re
import shutil

import numpy as np
import pytest
import torch

from crl.train import main

ARTIFACTS = ["config.yaml", "checkpoints/last.ckpt", "metrics.csv", "eval.json", "learning_curve.png",
             "videos/goal_00.gif"]


def test_fifty_step_run_writes_every_artifact(smoke_args, tmp_path, capsys):
    assert main(smoke_args) == 0
    # without a progress bar (the smoke preset's), a line per validation: step, pace, time left, validation loss
    progress = [line for line in capsys.readouterr().out.splitlines() if line.startswith("step ")]
    assert [line.split(":")[0] for line in progress] == ["step 20/50", "step 40/50"]
    assert re.fullmatch(r"step 40/50: \d+\.\d{3} s/step since step 20, training left 0:00:\d\d, "
                        r"val/critic/loss \d\.\d{4}", progress[1]), progress[1]
    run = tmp_path / "run"
    for name in ARTIFACTS:
        assert (run / name).is_file(), name
    assert list((run / "checkpoints").glob("best-step*.ckpt")), "best-by-validation checkpoint"
    assert list((run / "tensorboard").glob("events.out.tfevents.*"))
    ckpt = torch.load(run / "checkpoints/last.ckpt", weights_only=True)  # no arbitrary unpickling needed
    assert ckpt["global_step"] == 50  # one actor + one critic update count as one step
    report = json.loads((run / "eval.json").read_text())
    assert report["step"] == 50 and report["num_goals"] == 4 and len(report["success"]) == 4
    assert 0.0 <= report["success_rate"] <= 1.0 and "random_policy" in report
    header = (run / "metrics.csv").read_text().splitlines()[0].split(",")
    for key in ("train/critic/loss", "train/actor/loss", "train/actor/bc_loss", "train/actor/q",
                "train/critic/logits_pos", "train/critic/logits_neg", "train/critic/binary_accuracy",
                "val/critic/loss", "val/critic/binary_accuracy", "val/actor/bc_loss", "eval/success_rate"):
        assert key in header, key


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _params(path):
    return torch.load(path, weights_only=True)["state_dict"]


def test_resume_continues_exactly_where_it_stopped(smoke_args, tmp_path, capsys):
    straight = [a for a in smoke_args if not a.startswith("run_dir=")]
    assert main([*straight, f"run_dir={tmp_path / 'straight'}", "trainer.max_steps=30"]) == 0
    assert main([*straight, f"run_dir={tmp_path / 'split'}", "trainer.max_steps=15"]) == 0
    first_leg = _rows(tmp_path / "split/metrics.csv")
    ckpt = tmp_path / "split/checkpoints/last.ckpt"
    assert torch.load(ckpt, weights_only=True)["global_step"] == 15
    capsys.readouterr()
    assert main([*straight, f"run_dir={tmp_path / 'split'}", "trainer.max_steps=30", f"ckpt_path={ckpt}"]) == 0
    assert re.search(r"^step 20/30: \d+\.\d{3} s/step since step 15,", capsys.readouterr().out, re.M)  # from the resume
    resumed = torch.load(ckpt, weights_only=True)
    assert resumed["global_step"] == 30
    a, b = _params(tmp_path / "straight/checkpoints/last.ckpt"), resumed["state_dict"]
    assert a.keys() == b.keys()
    for key in a:  # same batches, same augmentation and action noise, same optimiser state
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=key)
    rows = _rows(tmp_path / "split/metrics.csv")
    kept = [{k: row[k] for k in first_leg[0]} for row in rows[:len(first_leg)]]
    assert kept == first_leg  # the first leg's metrics are kept (columns may have been added)
    assert len(rows) > len(first_leg)
    assert max(int(r["step"]) for r in rows) == 30  # the final evaluation logs at global_step 30
    assert list((tmp_path / "split").glob("config.resume-*.yaml"))


def test_a_folder_holding_a_run_is_refused_and_one_without_a_checkpoint_is_reused(smoke_args, tmp_path, capsys):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "last.ckpt").write_bytes(b"a run's checkpoint")
    assert main(smoke_args) == 2
    assert "holds checkpoints, but not the config.yaml and last.ckpt" in capsys.readouterr().err
    assert (run / "checkpoints" / "last.ckpt").read_bytes() == b"a run's checkpoint"
    other = tmp_path / "notes"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    args = [a for a in smoke_args if not a.startswith("run_dir=")] + [f"run_dir={other}", "trainer.max_steps=2"]
    assert main(args) == 0
    assert (other / "notes.txt").read_text() == "keep me" and (other / "eval.json").is_file()


def test_a_run_records_its_command_commit_versions_and_the_digest_of_its_data(smoke_args, tmp_path, reach_dataset):
    from crl.data.format import verify_dataset

    assert main([*smoke_args, "trainer.max_steps=2"]) == 0
    record = json.loads((tmp_path / "run" / "run.json").read_text())
    assert record["dataset"] == {"path": str(reach_dataset), "content_sha256": verify_dataset(reach_dataset)}
    assert record["argv"] == [*smoke_args, "trainer.max_steps=2"]
    assert record["command"].startswith("python -m crl.train experiment=smoke")
    assert set(record["versions"]) >= {"torch", "lightning", "mujoco", "numpy"}
    assert record["versions"]["torch"] is not None
    assert "commit" in record["git"] and "dirty" in record["git"]


@pytest.mark.parametrize("bad, message", [
    ("trainer.accelerator=quantum", "trainer (accelerator=quantum"),
    ("trainer.precision=17-bit", "precision=17-bit"),
    ("trainer.devices=0", "devices=0"),
    ("data.batch_size=100000", "data.batch_size: 100000 is larger than the"),
    ("task.options.bogus=1", "task.options: unknown reach option(s) ['bogus']; valid:"),
])
def test_bad_trainer_settings_fail_in_one_line_before_anything_is_written(smoke_args, tmp_path, capsys, bad, message):
    assert main([*smoke_args, bad]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("damage, message", [
    (lambda p: (p / "meta.json").unlink(), "meta.json: missing"),
    (lambda p: (p / "image.npy").write_bytes((p / "image.npy").read_bytes()[:1000]), "field 'image' cannot be read"),
    (lambda p: np.save(p / "action.npy", np.zeros((3, 2), np.float32)), "field 'action' has shape"),
])
def test_bad_dataset_gives_one_error_and_writes_nothing(smoke_args, reach_dataset, tmp_path, capsys, damage, message):
    broken = tmp_path / "broken"
    shutil.copytree(reach_dataset, broken)
    damage(broken)
    args = [a for a in smoke_args if not a.startswith("data.path=")] + [f"data.path={broken}"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {broken}") and message in err and "\n" not in err
    assert not (tmp_path / "run").exists()


def test_missing_explicit_dataset_path(smoke_args, tmp_path, capsys):
    args = [a for a in smoke_args if not a.startswith("data.path=")] + [f"data.path={tmp_path / 'none'}"]
    assert main(args) == 2
    assert "data.path:" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_mc_objective_and_prior_baseline_train(smoke_args, tmp_path):
    for algo in ("mc_crl", "prior_crl"):
        args = [a for a in smoke_args if not a.startswith("run_dir=")]
        assert main([*args, f"algo={algo}", f"run_dir={tmp_path / algo}", "trainer.max_steps=10",
                     "algo.mlp_width=64", "algo.mlp_depth=1"]) == 0
        ckpt = torch.load(tmp_path / algo / "checkpoints/last.ckpt", weights_only=True)
        assert ("target_critic.encoder.net.0.weight" in ckpt["state_dict"]) == (algo == "prior_crl")


def test_with_a_moving_average_of_the_actor_the_checkpoints_policy_is_the_average_and_resumes_keep_it(smoke_args,
                                                                                                      tmp_path):
    from crl.algorithms import module_from_checkpoint
    from crl.policy import Policy

    straight = [a for a in smoke_args if not a.startswith("run_dir=")] + ["algo.actor_ema=0.9", "logger=none",
                                                                         "eval.num_goals=2"]
    assert main([*straight, f"run_dir={tmp_path / 'straight'}", "trainer.max_steps=12"]) == 0
    assert main([*straight, f"run_dir={tmp_path / 'split'}", "trainer.max_steps=6"]) == 0
    ckpt = tmp_path / "split/checkpoints/last.ckpt"
    assert main([*straight, f"run_dir={tmp_path / 'split'}", "trainer.max_steps=12", f"ckpt_path={ckpt}"]) == 0
    a, b = _params(tmp_path / "straight/checkpoints/last.ckpt"), _params(ckpt)
    assert int(b["actor_average.n_averaged"]) == 12  # one update per step, across the resume
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=key)
    module = module_from_checkpoint(ckpt)
    policy = Policy.from_checkpoint(ckpt)
    for acting, average in zip(policy.head.actor.parameters(), module.actor_average.module.parameters(), strict=True):
        torch.testing.assert_close(acting, average, rtol=0, atol=0)
    assert any(not torch.equal(x, y) for x, y in zip(module.actor_average.module.parameters(),
                                                     module.actor.parameters(), strict=True))


def test_evaluate_cli_on_a_checkpoint(smoke_args, tmp_path, capsys):
    from crl.evaluate import main as evaluate_main

    assert main([*smoke_args, "trainer.max_steps=5"]) == 0
    ckpt = tmp_path / "run/checkpoints/last.ckpt"
    out = tmp_path / "eval"
    assert evaluate_main([f"ckpt={ckpt}", f"out={out}", "eval.num_goals=2", "eval.random_baseline=false"]) == 0
    report = json.loads((out / "eval.json").read_text())
    assert report["num_goals"] == 2 and "random_policy" not in report
    assert evaluate_main([f"ckpt={ckpt}", f"out={out}"]) == 2  # never overwrites a report
    assert "already exists" in capsys.readouterr().err


def test_the_random_policy_alone_gets_what_it_gets_beside_a_trained_policy(smoke_args, tmp_path, capsys):
    """`policy=random` evaluates the uniform-random floor on the goals a training config evaluates on, without a
    checkpoint: the same rollouts as the `random_policy` entry of that training's own evaluation."""
    from crl.evaluate import main as evaluate_main

    assert main([*smoke_args, "trainer.max_steps=3"]) == 0
    beside = json.loads((tmp_path / "run/eval.json").read_text())["random_policy"]
    data = next(a for a in smoke_args if a.startswith("data.path="))
    out = tmp_path / "random"
    assert evaluate_main(["policy=random", "experiment=smoke", data, f"out={out}"]) == 0
    report = json.loads((out / "eval.json").read_text())
    assert report["policy"] == "random" and report["random_policy"] == beside
    assert report["success"] == beside["success"] and report["num_goals"] == len(beside["success"])
    assert "random policy: success rate" in capsys.readouterr().out


def test_wandb_logger_runs_offline_into_the_run_folder(smoke_args, tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    args = [a for a in smoke_args if not a.startswith("logger=")]
    assert main([*args, "logger=wandb", "trainer.max_steps=5"]) == 0
    assert list((tmp_path / "run/wandb").glob("offline-run-*"))
    assert (tmp_path / "run/metrics.csv").is_file()  # CSV is always written


def test_evaluate_cli_errors(tmp_path, capsys):
    from crl.evaluate import main as evaluate_main

    assert evaluate_main([]) == 2
    assert "ckpt=<file> (or policy=random) is required" in capsys.readouterr().err
    assert evaluate_main(["policy=expert", f"out={tmp_path / 'e'}"]) == 2
    assert "policy=expert: expected policy=random" in capsys.readouterr().err
    assert evaluate_main([f"ckpt={tmp_path / 'none.ckpt'}"]) == 2
    assert "no such checkpoint file" in capsys.readouterr().err
    corrupt = tmp_path / "corrupt.ckpt"
    corrupt.write_bytes(b"not a checkpoint")
    assert evaluate_main([f"ckpt={corrupt}", f"out={tmp_path / 'e'}"]) == 2
    assert "not a loadable checkpoint" in capsys.readouterr().err
    other = tmp_path / "other.ckpt"
    torch.save({"state_dict": {}, "hyper_parameters": {"kind": "something_else"}}, other)
    assert evaluate_main([f"ckpt={other}", f"out={tmp_path / 'e'}"]) == 2
    assert "not a stable_crl checkpoint" in capsys.readouterr().err
    assert evaluate_main([f"ckpt={other}", "eval.num_goalz=3"]) == 2
    assert "unknown key 'eval.num_goalz'" in capsys.readouterr().err


def test_real_entry_point_in_a_subprocess(smoke_args, tmp_path):
    import subprocess
    import sys

    result = subprocess.run([sys.executable, "-m", "crl.train", *smoke_args, "trainer.max_steps=3", "logger=none"],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "success: sampled actions" in result.stdout and (tmp_path / "run/eval.json").is_file()
    bad = subprocess.run([sys.executable, "-m", "crl.train", "algo=nope"], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.strip().splitlines() == [
        "error: unknown algo 'nope'; choose one of: gcbc, gciql, gofar, mc_crl, prior_crl, stable_crl, wgcsl"]


def test_ddp_on_two_cpu_processes_trains_and_evaluates(smoke_args, tmp_path):
    import subprocess
    import sys

    args = [a for a in smoke_args if not a.startswith("logger=")]
    result = subprocess.run([sys.executable, "-m", "crl.train", *args, "trainer.accelerator=cpu", "trainer.devices=2",
                             "trainer.strategy=ddp", "trainer.max_steps=6", "trainer.val_every=3", "logger=none",
                             "eval.workers=1"], capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    run = tmp_path / "run"
    ckpt = torch.load(run / "checkpoints/last.ckpt", weights_only=True)
    assert ckpt["global_step"] == 6
    assert json.loads((run / "eval.json").read_text())["num_goals"] == 4  # rank 0 evaluated
    rows = _rows(run / "metrics.csv")
    assert any(r.get("val/critic/loss") for r in rows)


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_an_interrupted_run_saves_a_checkpoint_and_the_printed_command_resumes_it(smoke_args, tmp_path, sig):
    import re
    import shlex
    import signal
    import subprocess
    import sys
    import time

    # A step budget no machine finishes before the signal arrives; the resume below sets a reachable one.
    args = [*smoke_args, "trainer.max_steps=1000000", "data.batch_size=8", "algo.mlp_width=16",
            "trainer.val_every=1000000", "eval.num_goals=2", "eval.workers=1", "logger=none"]
    # A shell without job control starts background jobs with SIGINT ignored, and Python then never turns Ctrl-C
    # into KeyboardInterrupt: give the run the default disposition a terminal gives it, whoever started pytest.
    proc = subprocess.Popen([sys.executable, "-m", "crl.train", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    metrics = tmp_path / "run" / "metrics.csv"
    deadline = time.time() + 300
    while not (metrics.exists() and metrics.read_text().count("\n") > 3) and time.time() < deadline:
        time.sleep(0.2)  # training is under way: some metrics rows are written
    assert proc.poll() is None, "the run ended before it could be interrupted"
    proc.send_signal(getattr(signal, sig))
    out, err = proc.communicate(timeout=300)
    assert proc.returncode != 0
    ckpt = tmp_path / "run" / "checkpoints" / "interrupted.ckpt"
    assert ckpt.is_file(), err[-2000:]
    stopped = torch.load(ckpt, weights_only=True)["global_step"]
    assert stopped > 0
    command = re.search(r"Resume with:\n  (python -m crl\.train .*)", err).group(1)
    assert f"ckpt_path={ckpt}" in command
    target = stopped + 20
    resumed = subprocess.run([sys.executable, *shlex.split(command)[1:], f"trainer.max_steps={target}"],
                             capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == target


# Run as a script file (a DDP run starts its other ranks by running it again) or with `python -c`: crl.train's main
# with a callback that sends each rank (rank 0 alone in a one-process run) SIGINT just before the optimizer steps
# named for it in CTRL_C_AT ({rank: [counts]}, counts of optimizer steps so far: step k's actor step is 2k + 1, its
# critic step 2k + 2), as a terminal's Ctrl-C reaching processes at different moments would.
_WITH_CTRL_C = """
import json, os, signal, sys
import lightning as L
import crl.train

class CtrlC(L.Callback):
    optimizer_steps = 0

    def on_before_optimizer_step(self, trainer, pl_module, optimizer):
        self.optimizer_steps += 1
        at = json.loads(os.environ["CTRL_C_AT"])[str(trainer.global_rank)]
        for _ in range(at.count(self.optimizer_steps)):
            signal.raise_signal(signal.SIGINT)

build = crl.train.build_trainer

def build_with_ctrl_c(*args, **kwargs):
    trainer = build(*args, **kwargs)
    trainer.callbacks.append(CtrlC())
    return trainer

crl.train.build_trainer = build_with_ctrl_c
sys.exit(crl.train.main(sys.argv[1:]))
"""


def test_ctrl_c_inside_a_step_stops_at_its_end_and_the_resumed_run_equals_one_never_stopped(smoke_args, tmp_path):
    import os
    import signal
    import subprocess
    import sys

    args = [a for a in smoke_args if not a.startswith(("run_dir=", "logger="))] + [
        "data.batch_size=8", "algo.mlp_width=16", "trainer.val_every=4", "eval.num_goals=2", "eval.workers=1",
        "logger=none"]
    # in step 5, before its critic's optimizer step: the actor's has already moved the actor
    env = {**os.environ, "CTRL_C_AT": json.dumps({0: [12]})}
    stopped = subprocess.run([sys.executable, "-c", _WITH_CTRL_C, *args, f"run_dir={tmp_path / 'split'}",
                              "trainer.max_steps=1000000"], capture_output=True, text=True, timeout=600, env=env,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert stopped.returncode == 128 + signal.SIGINT, stopped.stderr[-2000:]
    assert "stopping at the end of this step" in stopped.stderr
    assert "SIGTERM" not in stopped.stdout + stopped.stderr  # the path it takes inside is not the user's business
    ckpt = tmp_path / "split" / "checkpoints" / "interrupted.ckpt"
    assert torch.load(ckpt, weights_only=True)["global_step"] == 6  # steps 0-5, step 5 finished
    assert main([*args, f"run_dir={tmp_path / 'split'}", "trainer.max_steps=13", f"ckpt_path={ckpt}"]) == 0
    assert not ckpt.exists()  # a finished run leaves no interrupted.ckpt for a later resume to pick
    assert main([*args, f"run_dir={tmp_path / 'straight'}", "trainer.max_steps=13"]) == 0

    def validations(run):
        rows = _rows(tmp_path / run / "metrics.csv")
        return [(r["step"], r["val/critic/loss"]) for r in rows if r["val/critic/loss"]]

    assert [step for step, _ in validations("straight")] == ["3", "7", "11"]  # every 4 steps
    assert validations("split") == validations("straight")  # the same steps, the same values
    a, b = _params(tmp_path / "straight/checkpoints/last.ckpt"), _params(tmp_path / "split/checkpoints/last.ckpt")
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=key)


def _ddp_run_with_ctrl_c(smoke_args, tmp_path, ctrl_c_at: dict, max_steps: int):
    """A two-process CPU run of the smoke experiment, validating every 4 steps, given Ctrl-C where `ctrl_c_at`
    says; its completed process and arguments."""
    import os
    import signal
    import subprocess
    import sys

    script = tmp_path / "with_ctrl_c.py"
    script.write_text(_WITH_CTRL_C)
    args = [a for a in smoke_args if not a.startswith("logger=")] + [
        "data.batch_size=8", "algo.mlp_width=16", "trainer.val_every=4", "eval.num_goals=2", "eval.workers=1",
        "logger=none", "trainer.accelerator=cpu", "trainer.devices=2", "trainer.strategy=ddp",
        f"trainer.max_steps={max_steps}"]
    env = {**os.environ, "CTRL_C_AT": json.dumps(ctrl_c_at)}
    stopped = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=600,
                             env=env, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    return stopped, args


def test_ddp_ranks_signalled_a_step_apart_all_stop_at_the_first_ones_step_end(smoke_args, tmp_path):
    import signal

    # rank 1 in step 5 and rank 0 in step 6, each before its critic's optimizer step
    stopped, _ = _ddp_run_with_ctrl_c(smoke_args, tmp_path, {0: [14], 1: [12]}, max_steps=1000000)
    # Ranks that stopped on their own, a step apart, waited in different collectives: this timed out.
    assert stopped.returncode == 128 + signal.SIGINT, stopped.stderr[-3000:]
    assert stopped.stderr.count("interrupted at step 6") == 1  # rank 0 prints it
    ckpt = tmp_path / "run" / "checkpoints" / "interrupted.ckpt"
    assert torch.load(ckpt, weights_only=True)["global_step"] == 6  # both stopped after step 5, rank 1's signal


def test_a_second_ctrl_c_to_a_ddp_run_ends_every_rank_at_once_and_it_resumes_from_last_ckpt(smoke_args, tmp_path):
    import signal
    import subprocess
    import sys

    # twice within step 5: on rank 0 before its actor's and before its critic's step, on rank 1 both before its critic's
    stopped, args = _ddp_run_with_ctrl_c(smoke_args, tmp_path, {0: [11, 12], 1: [12, 12]}, max_steps=8)
    # A KeyboardInterrupt on each rank had each save interrupted.ckpt mid-step (exit 1); ranks caught in different
    # collectives then waited for each other for ever.
    assert stopped.returncode == -signal.SIGINT, stopped.stderr[-3000:]  # ended by the signal, as a shell reports
    assert "Ctrl-C again to end every process at once" in stopped.stderr
    checkpoints = tmp_path / "run" / "checkpoints"
    assert not (checkpoints / "interrupted.ckpt").exists()
    assert torch.load(checkpoints / "last.ckpt", weights_only=True)["global_step"] == 4  # the step-4 validation's
    resumed = subprocess.run([sys.executable, "-m", "crl.train", *args], capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert torch.load(checkpoints / "last.ckpt", weights_only=True)["global_step"] == 8


def test_a_terminals_ctrl_c_during_a_goal_evaluation_in_its_workers_stops_the_run_when_the_evaluation_ends(
        smoke_args, tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    args = [a for a in smoke_args if not a.startswith("logger=")] + [
        "trainer.max_steps=1000000", "trainer.val_every=2", "eval.every=2", "eval.num_goals=16", "eval.workers=2",
        "eval.random_baseline=false", "logger=none"]
    # its own process group, and SIGINT's default disposition whoever started pytest (as in the test above)
    run = subprocess.Popen([sys.executable, "-m", "crl.train", *args], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, start_new_session=True,
                           preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline, workers = time.time() + 300, []
        while len(workers) < 2 and time.time() < deadline:
            time.sleep(0.2)  # the step-2 evaluation's two worker processes
            workers = subprocess.run(["pgrep", "-P", str(run.pid), "-f", "spawn_main"], capture_output=True,
                                     text=True).stdout.split()
        assert len(workers) == 2, "no evaluation workers appeared"
        os.killpg(run.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the workers get it too
        _, err = run.communicate(timeout=300)
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)  # a run the signal did not stop must not outlive the test
    assert run.returncode == 128 + signal.SIGINT, err[-2000:]
    assert "BrokenProcessPool" not in err
    ckpt = tmp_path / "run" / "checkpoints" / "interrupted.ckpt"
    assert torch.load(ckpt, weights_only=True)["global_step"] == 2  # the step that evaluated, finished


def test_a_run_stopped_during_its_final_evaluation_is_evaluated_when_resumed(smoke_args, tmp_path):
    args = [*smoke_args, "trainer.max_steps=4", "trainer.val_every=2", "eval.num_goals=2", "logger=none"]
    assert main(args) == 0
    run = tmp_path / "run"
    (run / "eval.json").unlink()  # training finished; the evaluation did not
    assert main([*args, f"ckpt_path={run / 'checkpoints' / 'last.ckpt'}"]) == 0  # trains nothing, evaluates
    assert json.loads((run / "eval.json").read_text())["step"] == 4


_DDP_VALIDATE = r"""
import json, sys
import lightning as L
import torch
from crl.config import load_config, to_container
from crl.module import _VAL_STREAM, StableCRL

out = sys.argv[1]
cfg = load_config(["experiment=smoke", "algo.mlp_width=8", "algo.mlp_depth=1", "algo.cnn_channels=[4,4,4]",
                   "algo.critic_final_init=null", "algo.actor_final_init=null"])
torch.manual_seed(0)
module = StableCRL(to_container(cfg), (16, 16, 3), 2, [-1.0, -1.0], [1.0, 1.0])


class RankBatch(torch.utils.data.IterableDataset):  # each process validates on a batch of its own
    def __iter__(self):
        g = torch.Generator().manual_seed(100 + trainer.global_rank)
        image = lambda: torch.randint(0, 256, (5, 16, 16, 3), generator=g, dtype=torch.uint8)
        yield {"observation": image(), "action": torch.rand(5, 2, generator=g) * 2 - 1,
               "next_observation": image(), "goal": image()}


trainer = L.Trainer(accelerator="cpu", devices=2, strategy="ddp", logger=False, enable_progress_bar=False,
                    enable_model_summary=False, enable_checkpointing=False)
logged = trainer.validate(module, dataloaders=torch.utils.data.DataLoader(RankBatch(), batch_size=None),
                          verbose=False)[0]
batch = next(iter(RankBatch()))
b = module.prepare_batch(batch)
own, _ = module.critic_objective(b["observation"], b["action"], b["next_observation"], b["goal"],
                                 module._generator(_VAL_STREAM, 0))
json.dump({"logged": logged["val/critic/loss"], "own": own.item()}, open(f"{out}/rank{trainer.global_rank}.json", "w"))
"""


def test_validation_metrics_are_averaged_over_the_processes_of_a_ddp_run(tmp_path):
    import subprocess
    import sys

    script = tmp_path / "validate.py"
    script.write_text(_DDP_VALIDATE)
    done = subprocess.run([sys.executable, str(script), str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    ranks = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert ranks[0]["own"] != pytest.approx(ranks[1]["own"])  # the two shards differ
    mean = (ranks[0]["own"] + ranks[1]["own"]) / 2
    assert ranks[0]["logged"] == pytest.approx(mean, rel=1e-5) and ranks[1]["logged"] == pytest.approx(mean, rel=1e-5)


@pytest.mark.parametrize("fast_bf16, ran", [(False, "32-true"), (True, "bf16-mixed")])
def test_perf_fast_trains_in_fp32_where_bf16_would_be_emulated(smoke_args, tmp_path, capsys, monkeypatch,
                                                               fast_bf16, ran):
    import crl.perf

    monkeypatch.setattr(crl.perf, "native_bf16", lambda device: fast_bf16)
    assert main([*smoke_args, "perf=fast", "trainer.max_steps=2"]) == 0
    out = capsys.readouterr().out
    assert f"precision {ran}" in out
    assert ("falls back to 32-true: the cpu device has no fast bf16 path" in out) == (not fast_bf16)
    config = (tmp_path / "run/config.yaml").read_text()
    assert f"precision: {ran}" in config and "bf16_fallback: true" in config
    hparams = torch.load(tmp_path / "run/checkpoints/last.ckpt", weights_only=True)["hyper_parameters"]
    assert hparams["config"]["trainer"]["precision"] == ran  # what a resumed or evaluated run reads


def test_worker_processes_assemble_the_same_batches_so_a_run_ends_with_the_same_weights(smoke_args, tmp_path):
    """`data.num_workers=2` (for a GPU whose step is shorter than a batch's assembly) changes where batches are
    made, not which: worker w serves steps w, w + 2, ... and the loader reads them round-robin."""
    straight = [a for a in smoke_args if not a.startswith("run_dir=")]
    for workers in (0, 2):
        assert main([*straight, f"run_dir={tmp_path / f'w{workers}'}", "trainer.max_steps=12",
                     f"data.num_workers={workers}", "eval.num_goals=1", "eval.random_baseline=false"]) == 0
    a, b = (_params(tmp_path / f"w{w}/checkpoints/last.ckpt") for w in (0, 2))
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=key)


def test_a_run_starts_its_resnet_encoders_from_a_weights_file_and_its_checkpoint_needs_no_file(smoke_args, tmp_path,
                                                                                                capsys):
    from torchvision.models import resnet18

    from crl.policy import load_policy

    weights = tmp_path / "resnet18-f37072fd.pth"
    torch.save(resnet18(weights=None).state_dict(), weights)
    args = [*smoke_args, "algo.encoder=resnet18", "trainer.max_steps=2", "eval.num_goals=1",
            "eval.random_baseline=false"]
    assert main([*args, f"algo.encoder_weights={tmp_path / 'cnn.pth'}"]) == 2  # no such file: nothing written
    assert "algo.encoder_weights:" in capsys.readouterr().err and not (tmp_path / "run").exists()
    assert main([*args, f"algo.encoder_weights={weights}"]) == 0
    weights.unlink()  # the checkpoint holds the weights: acting on a robot needs no ImageNet file
    policy = load_policy(tmp_path / "run/checkpoints/last.ckpt", sample=False)
    obs = np.zeros((1, 48, 48, 3), np.uint8)
    assert np.isfinite(policy.select_action(obs, obs)).all()


def test_an_actor_trains_against_a_fixed_critic_taken_from_another_run(smoke_args, tmp_path, capsys):
    """`algo.critic_weights` with `algo.critic_lr=0`: the run's critic is the given run's, unchanged by training,
    while its own actor learns; a missing file, a critic of other networks or a baseline are refused, writing
    nothing."""
    base = [a for a in smoke_args if not a.startswith("run_dir=")]
    base += ["trainer.max_steps=12", "eval.num_goals=1", "eval.random_baseline=false"]
    assert main([*base, f"run_dir={tmp_path / 'a'}"]) == 0
    given = tmp_path / "a/checkpoints/last.ckpt"
    capsys.readouterr()
    assert main([*base, f"run_dir={tmp_path / 'b'}", f"algo.critic_weights={given}", "algo.critic_lr=0"]) == 0
    assert "differs from this run's by up to 0.0% of a standard deviation" in capsys.readouterr().out  # same data
    a, b = _params(given), _params(tmp_path / "b/checkpoints/last.ckpt")
    critic = [k for k in a if k.startswith("critic.")]
    assert critic and all(torch.equal(a[k], b[k]) for k in critic)
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("actor."))  # its own actor, trained

    for bad, message in [([f"algo.critic_weights={tmp_path / 'none.ckpt'}"], "no such checkpoint file"),
                         ([f"algo.critic_weights={given}", "algo.repr_dim=8"], "does not fit this run's networks"),
                         ([f"algo.critic_weights={given}", "algo=gcbc"], "null unless algo.method=stable_crl")]:
        assert main([*base, f"run_dir={tmp_path / 'c'}", *bad]) == 2
        err = capsys.readouterr().err
        assert "algo.critic_weights: " in err and message in err and err.count("\n") == 1, err
        assert not (tmp_path / "c").exists()
