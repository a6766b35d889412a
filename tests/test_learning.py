"""Slow end-to-end learning checks (`tox -e slow`): minutes on 2 CPU cores, so not in the default suite."""

import csv
import json

import pytest

from crl.train import main

pytestmark = pytest.mark.slow

SHORT = ["trainer.max_steps=300", "trainer.val_every=1000", "trainer.progress_bar=false", "eval.num_goals=20",
         "eval.videos=0", "logger=none"]


def last_train_row(run_dir):
    with open(run_dir / "metrics.csv", newline="") as f:
        return [r for r in csv.DictReader(f) if r.get("train/critic/loss")][-1]


def test_stable_crl_beats_random_on_reach(tmp_path):
    run = tmp_path / "run"
    assert main([*SHORT, f"run_dir={run}", f"data.cache_dir={tmp_path / 'cache'}"]) == 0
    report = json.loads((run / "eval.json").read_text())
    assert report["success_rate"] >= report["random_policy"]["success_rate"] + 0.3


def test_mc_critic_separates_positives_from_negatives_in_fp32(tmp_path):
    run = tmp_path / "run"
    assert main([*SHORT, "algo=mc_crl", f"run_dir={run}", f"data.cache_dir={tmp_path / 'cache'}"]) == 0
    row = last_train_row(run)
    assert float(row["train/critic/logits_pos"]) > float(row["train/critic/logits_neg"]) + 0.05
