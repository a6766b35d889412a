"""LightningDataModule serving relabelled goal-reaching batches from an on-disk episode dataset.

Each training batch is a pure function of (seed, step): its generator is seeded with [seed, step]. Resuming
at step n therefore replays exactly the batches an uninterrupted run would have seen, whatever the number of
DataLoader workers, and the sampler needs no state of its own beyond the step it starts from.
"""

from __future__ import annotations

from pathlib import Path

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from crl.data.format import EpisodeDataset, open_dataset
from crl.data.sampling import TransitionSampler, split_episodes

_TRAIN, _VAL = 0, 1  # stream ids mixed into the seeds


def gather_batch(dataset: EpisodeDataset, indices: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """Frame indices -> tensors. Images stay uint8 (B, H, W, 3); they are scaled on the device."""
    t = indices["observation"]
    return {
        "observation": torch.from_numpy(dataset.image[t]),
        "action": torch.from_numpy(np.asarray(dataset.action[t])),
        "next_observation": torch.from_numpy(dataset.image[indices["next_observation"]]),
        "goal": torch.from_numpy(dataset.image[indices["goal"]]),
    }


def action_statistics(dataset: EpisodeDataset, episodes: np.ndarray) -> dict[str, list[float]]:
    """Per-dimension mean and std of the actions of `episodes` (the training split), std floored at 1e-6."""
    bounds = dataset.episode_bounds
    actions = np.concatenate([np.asarray(dataset.action[bounds[e]:bounds[e + 1]]) for e in episodes])
    mean, std = actions.mean(axis=0), np.maximum(actions.std(axis=0), 1e-6)
    return {"mean": mean.astype(float).tolist(), "std": std.astype(float).tolist()}


class BatchStream(IterableDataset):
    """Endless stream of whole batches; batch for `step` comes from rng([seed, stream, rank, step]).

    `rank` is the distributed process index, so each GPU of a multi-GPU run draws its own batches.
    """

    def __init__(self, path: Path, episodes: np.ndarray, batch_size: int, goal_sampling: str, discount: float,
                 seed: int, stream: int, start_step: int = 0, num_steps: int | None = None, rank: int = 0):
        self.path, self.episodes, self.batch_size = path, episodes, batch_size
        self.goal_sampling, self.discount, self.seed, self.stream = goal_sampling, discount, seed, stream
        self.start_step, self.num_steps, self.rank = start_step, num_steps, rank
        self._dataset: EpisodeDataset | None = None
        self._sampler: TransitionSampler | None = None

    def _open(self) -> tuple[EpisodeDataset, TransitionSampler]:
        # opened lazily in each worker: a memory map must not be pickled into worker processes
        if self._dataset is None:
            self._dataset = open_dataset(self.path)
            self._sampler = TransitionSampler(self._dataset.episode_bounds, self.episodes, self.goal_sampling,
                                              self.discount)
        return self._dataset, self._sampler

    def batch(self, step: int) -> dict[str, torch.Tensor]:
        dataset, sampler = self._open()
        rng = np.random.default_rng([self.seed, self.stream, self.rank, step])
        return gather_batch(dataset, sampler.sample(rng, self.batch_size))

    def __iter__(self):
        info = get_worker_info()
        worker, workers = (info.id, info.num_workers) if info else (0, 1)
        # DataLoader reads workers round-robin, so worker w serving steps w, w + n, ... keeps the order exact
        step = self.start_step + worker
        stop = None if self.num_steps is None else self.start_step + self.num_steps
        while stop is None or step < stop:
            yield self.batch(step)
            step += workers

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_dataset"] = state["_sampler"] = None
        return state


class GoalDataModule(L.LightningDataModule):
    def __init__(self, path: str | Path, batch_size: int, goal_sampling: str, goal_discount: float,
                 val_fraction: float, val_batches: int, num_workers: int, seed: int, normalize_actions: bool = False):
        super().__init__()
        self.path = Path(path).expanduser()
        self.batch_size, self.goal_sampling, self.goal_discount = batch_size, goal_sampling, goal_discount
        self.val_fraction, self.val_batches, self.num_workers, self.seed = val_fraction, val_batches, num_workers, seed
        self.dataset = open_dataset(self.path)  # validate early: a bad dataset fails before any run folder exists
        self.train_episodes, self.val_episodes = split_episodes(self.dataset.num_episodes, val_fraction, seed)
        self.action_stats = action_statistics(self.dataset, self.train_episodes) if normalize_actions else None

    @classmethod
    def from_config(cls, path: str | Path, data_cfg, seed: int, **overrides) -> GoalDataModule:
        """From a `DataConfig`; keyword overrides replace single settings (the benchmark turns validation off)."""
        kwargs = dict(batch_size=data_cfg.batch_size, goal_sampling=data_cfg.goal_sampling.value,
                      goal_discount=data_cfg.goal_discount, val_fraction=data_cfg.val_fraction,
                      val_batches=data_cfg.val_batches, num_workers=data_cfg.num_workers,
                      normalize_actions=data_cfg.normalize_actions)
        return cls(path, seed=seed, **(kwargs | overrides))

    @property
    def image_shape(self) -> tuple[int, int, int]:
        return self.dataset.image_shape

    @property
    def action_dim(self) -> int:
        return self.dataset.action_dim

    def _stream(self, episodes: np.ndarray, stream: int, start: int, num: int | None) -> BatchStream:
        rank = self.trainer.global_rank if self.trainer is not None else 0
        return BatchStream(self.path, episodes, self.batch_size, self.goal_sampling, self.goal_discount,
                           self.seed, stream, start, num, rank)

    def train_dataloader(self) -> DataLoader:
        # Lightning restores a checkpoint's step before it asks for this loader, so a resumed run starts
        # the stream at the batch an uninterrupted run would draw next
        start = self.trainer.global_step if self.trainer is not None else 0
        return DataLoader(self._stream(self.train_episodes, _TRAIN, start, None), batch_size=None,
                          num_workers=self.num_workers, persistent_workers=False,
                          pin_memory=torch.cuda.is_available())

    def val_dataloader(self) -> DataLoader | list:
        if len(self.val_episodes) == 0 or self.val_batches == 0:
            return []
        # the same val_batches batches at every validation, so curves compare across steps
        return DataLoader(self._stream(self.val_episodes, _VAL, 0, self.val_batches), batch_size=None,
                          num_workers=0)
