"""Shared fixtures: a tiny config shrunk once, and one small reach dataset collected per test session."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

from crl.config import load_config


@pytest.fixture(scope="session")
def reach_dataset(tmp_path_factory):
    """12 scripted reach episodes of 12 frames (the smoke experiment's settings), collected once."""
    from crl.tasks import ensure_dataset

    cache = tmp_path_factory.mktemp("cache")
    cfg = load_config(["experiment=smoke", f"data.cache_dir={cache}"])
    return ensure_dataset(cfg, log=lambda *_: None)


@pytest.fixture
def smoke_args(tmp_path, reach_dataset):
    """Command-line arguments of a seconds-long run writing into tmp_path."""
    return ["experiment=smoke", f"data.path={reach_dataset}", f"run_dir={tmp_path / 'run'}", "logger=tensorboard"]
