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

from crl.data.format import DatasetError, EpisodeDataset, open_dataset
from crl.data.sampling import TransitionSampler, split_episodes

_TRAIN, _VAL = 0, 1  # stream ids mixed into the seeds


def gather_batch(dataset: EpisodeDataset, indices: dict[str, np.ndarray], field: str = "image",
                 extra: tuple[str, ...] = ()) -> dict[str, torch.Tensor]:
    """Frame indices -> tensors of the observed `field`: uint8 images (B, H, W, 3), scaled on the device, or
    float states (B, S); `goal_offset` (B,) counts frames from observation to goal. `extra` names further frames
    to gather (`initial_observation`: the first frame of the sample's episode)."""
    frames = getattr(dataset, field)
    t = indices["observation"]
    batch = {
        "observation": torch.from_numpy(np.asarray(frames[t])),
        "action": torch.from_numpy(np.asarray(dataset.action[t])),
        "next_observation": torch.from_numpy(np.asarray(frames[indices["next_observation"]])),
        "goal": torch.from_numpy(np.asarray(frames[indices["goal"]])),
        "goal_offset": torch.from_numpy(indices["goal"] - t),
    }
    return batch | {name: torch.from_numpy(np.asarray(frames[indices[name]])) for name in extra}


def field_statistics(dataset: EpisodeDataset, episodes: np.ndarray, field: str) -> dict[str, list[float]]:
    """Per-dimension mean and std of a frame field over `episodes` (the training split), std floored at 1e-6."""
    bounds = dataset.episode_bounds
    values = np.concatenate([np.asarray(getattr(dataset, field)[bounds[e]:bounds[e + 1]]) for e in episodes])
    mean, std = values.mean(axis=0), np.maximum(values.std(axis=0), 1e-6)
    return {"mean": mean.astype(float).tolist(), "std": std.astype(float).tolist()}


def action_statistics(dataset: EpisodeDataset, episodes: np.ndarray) -> dict[str, list[float]]:
    return field_statistics(dataset, episodes, "action")


class BatchStream(IterableDataset):
    """Endless stream of whole batches; batch for `step` comes from rng([seed, stream, rank, step]).

    `rank` is the distributed process index, so each GPU of a multi-GPU run draws its own batches.
    """

    def __init__(self, path: Path, episodes: np.ndarray, batch_size: int, goal_sampling: str, discount: float,
                 seed: int, stream: int, start_step: int = 0, num_steps: int | None = None, rank: int = 0,
                 field: str = "image", extra: tuple[str, ...] = ()):
        self.path, self.episodes, self.batch_size, self.field, self.extra = path, episodes, batch_size, field, extra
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
        return gather_batch(dataset, sampler.sample(rng, self.batch_size), self.field, self.extra)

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
    """Batches of (observation, action, next observation, future goal) from a dataset folder.

    `obs` chooses what is observed: "image" (the `image` field) or "state" (the `state` field, whose training-split
    statistics are exposed as `state_stats` for the networks to standardise by). `batch_size` is the global batch:
    each of the `world_size` processes of a multi-device run draws batch_size / world_size of it. `extra_fields`
    are frames beyond (s, s', g) that the algorithm needs (its module's `batch_fields`).
    """

    def __init__(self, path: str | Path, batch_size: int, goal_sampling: str, goal_discount: float,
                 val_fraction: float, val_batches: int, num_workers: int, seed: int, normalize_actions: bool = False,
                 obs: str = "image", extra_fields: tuple[str, ...] = (), fraction: float = 1.0):
        super().__init__()
        if not 0.0 < fraction <= 1.0:
            raise ValueError(f"data.fraction: expected a share in (0, 1], got {fraction}")
        self.extra_fields = tuple(extra_fields)
        self.path = Path(path).expanduser()
        self.batch_size, self.goal_sampling, self.goal_discount = batch_size, goal_sampling, goal_discount
        self.val_fraction, self.val_batches, self.num_workers, self.seed = val_fraction, val_batches, num_workers, seed
        if obs not in ("image", "state"):
            raise ValueError(f"obs: expected 'image' or 'state', got {obs!r}")
        self.field = obs
        self.dataset = open_dataset(self.path)  # validate early: a bad dataset fails before any run folder exists
        if obs == "image" and 0 in self.dataset.image_shape[:2]:
            raise DatasetError(f"{self.path / 'image.npy'}: this dataset has no images (image_size "
                               f"{list(self.dataset.image_shape[:2])}), so nothing for task.obs=image; valid here: "
                               "task.obs=state")
        if obs == "state" and (self.dataset.state.ndim != 2 or self.dataset.state.shape[1] == 0):
            raise DatasetError(f"{self.path / 'state.npy'}: field 'state' has shape {self.dataset.state.shape}, so "
                               "this dataset has no state observations for task.obs=state; valid here: task.obs=image")
        self.train_episodes, self.val_episodes = split_episodes(self.dataset.num_episodes, val_fraction, seed,
                                                                fraction)
        self.action_stats = action_statistics(self.dataset, self.train_episodes) if normalize_actions else None
        self.state_stats = field_statistics(self.dataset, self.train_episodes, "state") if obs == "state" else None

    @classmethod
    def from_config(cls, path: str | Path, cfg, **overrides) -> GoalDataModule:
        """From a run config (`data.*`, `task.obs`, `seed`); keyword overrides replace single settings (the
        benchmark turns validation off)."""
        from crl.algorithms import module_class

        d = cfg.data
        kwargs = dict(extra_fields=module_class(cfg.algo.method).batch_fields,
                      batch_size=d.batch_size, goal_sampling=d.goal_sampling.value, goal_discount=d.goal_discount,
                      val_fraction=d.val_fraction, fraction=d.fraction, val_batches=d.val_batches,
                      num_workers=d.num_workers,
                      normalize_actions=d.normalize_actions, obs=cfg.task.obs.value, seed=cfg.seed)
        return cls(path, **(kwargs | overrides))

    @property
    def obs_shape(self) -> tuple[int, ...]:
        """(H, W, 3) for images, (S,) for states."""
        return self.dataset.image_shape if self.field == "image" else tuple(self.dataset.state.shape[1:])

    @property
    def image_shape(self) -> tuple[int, int, int]:
        return self.dataset.image_shape

    @property
    def action_dim(self) -> int:
        return self.dataset.action_dim

    def _stream(self, episodes: np.ndarray, stream: int, start: int, num: int | None) -> BatchStream:
        rank, world = (self.trainer.global_rank, self.trainer.world_size) if self.trainer is not None else (0, 1)
        if self.batch_size % world:
            raise ValueError(f"data.batch_size: {self.batch_size} does not split evenly over {world} processes")
        return BatchStream(self.path, episodes, self.batch_size // world, self.goal_sampling, self.goal_discount,
                           self.seed, stream, start, num, rank, self.field, self.extra_fields)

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
