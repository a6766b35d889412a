"""How crl meets the task packages: the dataset cache key names every setting that changes the data, and the task
module's COLLECTION_VERSION, so data collected by older code is never reused."""

import types

import pytest

import crl.tasks
from crl.config import load_config
from crl.tasks import collection_key


@pytest.fixture
def fake_task(monkeypatch):
    module = types.ModuleType("fake_task")
    monkeypatch.setattr(crl.tasks, "load_task", lambda task_cfg: module)
    return module


def test_the_collection_version_is_part_of_the_cache_key(fake_task):
    task = load_config(["task=reach"]).task
    unversioned = collection_key(task)
    fake_task.COLLECTION_VERSION = 1
    v1 = collection_key(task)
    fake_task.COLLECTION_VERSION = 2
    assert len({unversioned, v1, collection_key(task)}) == 3


def test_the_key_follows_data_settings_but_not_the_number_of_collection_workers(fake_task):
    key = collection_key(load_config(["task=reach"]).task)
    assert collection_key(load_config(["task=reach", "task.collect.workers=7"]).task) == key
    assert collection_key(load_config(["task=reach", "task.image_size=32"]).task) != key


@pytest.mark.parametrize("module", ["tasks.reach", "tasks.tabletop"])
def test_the_projects_task_modules_declare_a_collection_version(module):
    import importlib

    assert importlib.import_module(module).COLLECTION_VERSION >= 1
