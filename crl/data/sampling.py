"""Vectorised sampling of (s, a, s', g) index tuples with future-goal relabelling.

For a transition at frame t of an episode of T frames (local index), the goal offset k lies in [0, T - t - 2] and
the goal is frame t + 1 + k: always a strict future frame of the same episode, never past its end.
`geometric` draws k with probability proportional to gamma^k (a geometric truncated and renormalised inside the
episode, as in the authors' simulation code); `uniform` draws it uniformly (their real-robot code).
"""

from __future__ import annotations

import numpy as np

from crl.config import GoalSampling


def truncated_geometric(rng: np.random.Generator, max_offset: np.ndarray, discount: float) -> np.ndarray:
    """k in [0, max_offset] with P(k) = gamma^k (1 - gamma) / (1 - gamma^(max_offset + 1)), by inverse CDF.

    CDF(k) = (1 - gamma^(k+1)) / (1 - gamma^(K+1)); solving u = CDF(k) gives k = ceil(log(1 - u Z) / log gamma) - 1
    with Z = 1 - gamma^(K+1).
    """
    max_offset = np.asarray(max_offset)
    u = rng.random(max_offset.shape)
    z = -np.expm1((max_offset + 1) * np.log(discount))  # 1 - gamma^(K+1), accurate for gamma near 1
    k = np.ceil(np.log1p(-u * z) / np.log(discount)) - 1
    return np.clip(k, 0, max_offset).astype(np.int64)


def uniform_offsets(rng: np.random.Generator, max_offset: np.ndarray) -> np.ndarray:
    return rng.integers(0, np.asarray(max_offset) + 1)


class TransitionSampler:
    """Draws batches of frame indices for (observation, next observation, future goal) from chosen episodes.

    `episode_bounds` are the dataset's (E + 1,) boundaries; `episodes` the episode ids this sampler may use (a
    train or validation split). Every transition frame of those episodes is equally likely (uniform, with
    replacement), so long episodes contribute more transitions, as in the authors' replay buffer.
    """

    def __init__(self, episode_bounds: np.ndarray, episodes: np.ndarray, goal_sampling: GoalSampling | str,
                 discount: float):
        bounds = np.asarray(episode_bounds, dtype=np.int64)
        episodes = np.asarray(episodes, dtype=np.int64)
        if len(episodes) == 0:
            raise ValueError("TransitionSampler needs at least one episode")
        starts, ends = bounds[episodes], bounds[episodes + 1]
        # transition frames are t in [start, end - 2]: each has a next frame inside the episode
        counts = ends - starts - 1
        if (counts < 1).any():
            raise ValueError("every sampled episode needs at least 2 frames")
        self.frames = np.concatenate([np.arange(s, e - 1) for s, e in zip(starts, ends, strict=True)])
        self.episode_start = np.repeat(starts, counts)  # first frame of each transition frame's episode
        self.episode_end = np.repeat(ends, counts)  # exclusive end of each transition frame's episode
        self.goal_sampling = GoalSampling(goal_sampling)
        self.discount = discount

    def __len__(self) -> int:
        return len(self.frames)

    def sample(self, rng: np.random.Generator, batch_size: int) -> dict[str, np.ndarray]:
        pick = rng.integers(0, len(self.frames), size=batch_size)
        t = self.frames[pick]
        max_offset = self.episode_end[pick] - t - 2  # goal t + 1 + k <= end - 1
        if self.goal_sampling is GoalSampling.geometric:
            k = truncated_geometric(rng, max_offset, self.discount)
        else:
            k = uniform_offsets(rng, max_offset)
        return {"observation": t, "next_observation": t + 1, "goal": t + 1 + k,
                "initial_observation": self.episode_start[pick]}


def split_episodes(num_episodes: int, val_fraction: float, seed: int,
                   fraction: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Train/validation split by episode (so validation frames are never neighbours of training frames); with
    `fraction` < 1 (`data.fraction`) the training episodes are a seeded subset of that share, the validation ones
    stay as they are, so runs on any share are validated alike."""
    order = np.random.default_rng([seed, 7919]).permutation(num_episodes)
    num_val = int(round(val_fraction * num_episodes))
    if val_fraction > 0 and num_episodes >= 2:
        num_val = min(max(num_val, 1), num_episodes - 1)
    else:
        num_val = 0
    train, val = np.sort(order[num_val:]), np.sort(order[:num_val])
    if fraction < 1.0:  # a seeded subset, not the first episodes: collection order follows the primitives
        keep = max(1, round(fraction * len(train)))
        train = np.sort(np.random.default_rng([seed, 104729]).permutation(train)[:keep])
    return train, val
