"""Batches: uint8 images, a pure function of (seed, step), identical with or without worker processes."""

import numpy as np
import torch
from torch.utils.data import DataLoader

from crl.data.datamodule import BatchStream, GoalDataModule
from crl.data.format import open_dataset


def stream(path, start=0, num=6, seed=0, rank=0):
    ds = open_dataset(path)
    return BatchStream(path, np.arange(ds.num_episodes), 8, "geometric", 0.99, seed, 0, start, num, rank)


def test_batches_are_uint8_images_and_float_actions(reach_dataset):
    batch = next(iter(stream(reach_dataset)))
    for key in ("observation", "next_observation", "goal"):
        assert batch[key].dtype == torch.uint8 and batch[key].shape == (8, 48, 48, 3)
    assert batch["action"].dtype == torch.float32 and batch["action"].shape == (8, 2)


def test_batch_depends_only_on_seed_and_step(reach_dataset):
    full = list(stream(reach_dataset, start=0, num=6))
    tail = list(stream(reach_dataset, start=3, num=3))  # a resumed stream
    for a, b in zip(full[3:], tail, strict=True):
        for key in a:
            assert torch.equal(a[key], b[key])
    other_seed = next(iter(stream(reach_dataset, seed=1)))
    assert not torch.equal(other_seed["observation"], full[0]["observation"])
    other_rank = next(iter(stream(reach_dataset, rank=1)))  # each GPU of a multi-GPU run samples its own
    assert not torch.equal(other_rank["observation"], full[0]["observation"])


def test_worker_processes_keep_the_batch_order(reach_dataset):
    serial = list(DataLoader(stream(reach_dataset), batch_size=None, num_workers=0))
    parallel = list(DataLoader(stream(reach_dataset), batch_size=None, num_workers=2))
    assert len(serial) == len(parallel) == 6
    for a, b in zip(serial, parallel, strict=True):
        for key in a:
            assert torch.equal(a[key], b[key])


def test_split_is_by_episode_and_validation_is_fixed(reach_dataset):
    dm = GoalDataModule(reach_dataset, 8, "geometric", 0.99, 0.25, 2, 0, seed=0)
    assert len(dm.val_episodes) == 3 and not set(dm.val_episodes) & set(dm.train_episodes)
    first = [b["goal"] for b in dm.val_dataloader()]
    second = [b["goal"] for b in dm.val_dataloader()]
    assert len(first) == 2 and all(torch.equal(a, b) for a, b in zip(first, second, strict=True))
    bounds = dm.dataset.episode_bounds
    val_frames = np.concatenate([np.arange(bounds[e], bounds[e + 1]) for e in dm.val_episodes])
    ds = open_dataset(reach_dataset)
    for batch in dm.val_dataloader():  # every validation observation comes from a held-out episode
        images = batch["observation"].numpy()
        assert all(any(np.array_equal(img, ds.image[f]) for f in val_frames) for img in images[:3])
