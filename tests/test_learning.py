"""End-to-end learning checks: the image-based ones take minutes on 2 CPU cores (slow tier, `tox -e slow`); the
state-based one (marked `learning`) runs in the default tier."""

import csv
import json

import pytest

from crl.train import main

# Two goals of twenty above random, which reaches none on `reach`. Which goals a policy reaches varies with the CPU's
# float kernels: 0.30 or more on an Intel machine with AMX, 0.20 on a 2-core AMD EPYC (0.15 and 0.45 there after 3000
# steps at seeds 0 and 1), so a margin of 0.3 failed on a correct build.
MARGIN_OVER_RANDOM = 0.1

SHORT = ["trainer.max_steps=300", "trainer.val_every=1000", "trainer.progress_bar=false", "eval.num_goals=20",
         "eval.videos=0", "logger=none"]


def last_train_row(run_dir):
    with open(run_dir / "metrics.csv", newline="") as f:
        return [r for r in csv.DictReader(f) if r.get("train/critic/loss")][-1]


@pytest.mark.slow
def test_stable_crl_beats_random_on_reach(tmp_path):
    run = tmp_path / "run"
    assert main([*SHORT, f"run_dir={run}", f"data.cache_dir={tmp_path / 'cache'}"]) == 0
    report = json.loads((run / "eval.json").read_text())
    assert report["success_rate"] >= report["random_policy"]["success_rate"] + MARGIN_OVER_RANDOM


@pytest.mark.slow
def test_mc_critic_separates_positives_from_negatives_in_fp32(tmp_path):
    run = tmp_path / "run"
    assert main([*SHORT, "algo=mc_crl", f"run_dir={run}", f"data.cache_dir={tmp_path / 'cache'}"]) == 0
    row = last_train_row(run)
    assert float(row["train/critic/logits_pos"]) > float(row["train/critic/logits_neg"]) + 0.05


@pytest.mark.learning
def test_stable_crl_from_states_separates_futures_and_beats_random_on_reach(tmp_path):
    """The default tier's learning check (well under a minute): from states, on a small reach dataset, the critic
    tells true futures from other states and the policy clearly beats uniform-random actions."""
    run = tmp_path / "run"
    assert main(["experiment=smoke", "task.obs=state", "task.collect.episodes=150", "task.collect.episode_length=30",
                 "algo.mlp_width=64", "algo.mlp_depth=2", "algo.state_encoder=[64]", "data.batch_size=128",
                 "data.val_fraction=0.1", "trainer.max_steps=1500", "trainer.val_every=500", "trainer.log_every=100",
                 "task.horizon=30", "task.num_eval_goals=20", "eval.actions=mean", "eval.workers=1", "eval.videos=0",
                 "logger=none", f"run_dir={run}", f"data.cache_dir={tmp_path / 'cache'}"]) == 0
    report = json.loads((run / "eval.json").read_text())
    assert report["success_rate"] >= report["random_policy"]["success_rate"] + MARGIN_OVER_RANDOM
    with open(run / "metrics.csv", newline="") as f:
        val = [r for r in csv.DictReader(f) if r.get("val/critic/categorical_accuracy")][-1]
    assert float(val["val/critic/categorical_accuracy"]) > 5 / 128  # five times chance
    # Measured gaps after 1500 steps: 0.22 and 0.25 (cold-initialised heads start at a gap of ~0).
    assert float(val["val/critic/logits_pos"]) > float(val["val/critic/logits_neg"]) + 0.1
