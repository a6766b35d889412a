"""Scripted offline data collection shared by every task: parallel rollouts, one atomic dataset write.

A task supplies an environment factory and a scripted policy with `reset(env, rng)` and
`select_action(obs, env, rng)` (and optionally `episode_info()`, a dict of labels such as the primitives it ran,
summarised into the dataset's metadata). Episodes are seeded by their index and their lengths are drawn up front,
so the data do not depend on the number of worker processes.
"""

from __future__ import annotations

import multiprocessing as mp
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from crl.data.format import DatasetWriter

EnvFactory = Callable[[], Any]
PolicyFactory = Callable[[], Any]


def rollout_episode(env: Any, policy: Any, length: int, seed: int) -> dict[str, np.ndarray]:
    """One scripted episode of `length` frames: image, state and the action chosen at each frame."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)  # no goal_index: a random scene
    policy.reset(env, rng)
    images, states, actions = [], [], []
    for t in range(length):
        action = policy.select_action(obs, env, rng)
        images.append(obs["image"])
        states.append(obs["state"])
        actions.append(action)
        if t + 1 < length:  # the last frame's action is recorded but its outcome is not needed
            obs, *_ = env.step(action)
    info = policy.episode_info() if hasattr(policy, "episode_info") else {}
    return {"image": np.stack(images), "state": np.stack(states).astype(np.float32),
            "action": np.stack(actions).astype(np.float32), "info": info}


_worker: dict[str, Any] = {}


def _init_worker(env_factory: EnvFactory, policy_factory: PolicyFactory) -> None:
    _worker["env"], _worker["policy"] = env_factory(), policy_factory()


def _run_chunk(jobs: list[tuple[int, int]]) -> list[dict[str, np.ndarray]]:
    return [rollout_episode(_worker["env"], _worker["policy"], length, seed) for seed, length in jobs]


def episode_plan(seed: int, episode_length: int | tuple[int, int], episodes: int | None = None,
                 transitions: int | None = None) -> list[tuple[int, int]]:
    """(seed, length) of every episode: `episodes` of them, or as many as give >= `transitions` transitions
    (an episode of L frames holds L - 1). Lengths are fixed or uniform in [lo, hi]."""
    if (episodes is None) == (transitions is None):
        raise ValueError("give exactly one of episodes and transitions")
    lo, hi = (episode_length, episode_length) if isinstance(episode_length, int) else episode_length
    if not 2 <= lo <= hi:
        raise ValueError(f"episode_length: expected 2 <= min <= max, got {episode_length}")
    root, rng = np.random.SeedSequence(seed), np.random.default_rng([seed, 1])
    plan: list[tuple[int, int]] = []
    while (len(plan) < episodes) if episodes is not None else (sum(n - 1 for _, n in plan) < transitions):
        plan.append((0, int(rng.integers(lo, hi + 1))))
    seeds = [int(s.generate_state(1)[0]) for s in root.spawn(len(plan))]
    return [(s, n) for s, (_, n) in zip(seeds, plan)]


def collect_dataset(out: str | Path, *, task: str, env_factory: EnvFactory, policy_factory: PolicyFactory,
                    episode_length: int | tuple[int, int], seed: int, workers: int, collection: dict,
                    episodes: int | None = None, transitions: int | None = None,
                    overwrite: bool = False, progress: bool = True) -> Path:
    """Roll out scripted episodes (`episodes` of them, or enough for `transitions`) with `workers` processes and
    write them as one dataset."""
    probe = env_factory()  # the spaces name the dataset's shapes and action bounds
    space, observations = probe.action_space, probe.observation_space
    state_dim, image_size = observations["state"].shape[0], observations["image"].shape[:2]
    probe.close()
    # seeds from a SeedSequence: independent streams per episode, reproducible from `seed`
    jobs = episode_plan(seed, episode_length, episodes, transitions)
    chunk = max(1, min(25, len(jobs) // max(1, 4 * workers)))
    chunks = [jobs[i:i + chunk] for i in range(0, len(jobs), chunk)]
    labels: Counter = Counter()
    writer = DatasetWriter(out, task=task, image_size=tuple(image_size), state_dim=state_dim,
                           action_low=space.low, action_high=space.high, collection=collection, overwrite=overwrite)
    columns = (TextColumn("collecting {task.fields[name]}"), BarColumn(), MofNCompleteColumn(),
               TimeRemainingColumn())
    try:
        with Progress(*columns, disable=not progress, transient=True) as bar:
            job = bar.add_task("collect", total=len(jobs), name=task)
            if workers <= 1:
                _init_worker(env_factory, policy_factory)
                results = map(_run_chunk, chunks)
            else:
                # spawn: each worker opens its own offscreen GL context
                pool = ProcessPoolExecutor(workers, mp.get_context("spawn"), _init_worker,
                                           (env_factory, policy_factory))
                results = pool.map(_run_chunk, chunks)
            for episode_chunk in results:
                for episode in episode_chunk:
                    for key, value in episode.pop("info").items():
                        labels.update(f"{key}={v}" for v in np.atleast_1d(value))
                    writer.add_episode(**episode)
                bar.advance(job, len(episode_chunk))
            if workers > 1:
                pool.shutdown()
    except BaseException:
        writer.abort()  # Ctrl-C or a failure leaves nothing half-written behind
        raise
    finally:
        if "env" in _worker:
            _worker["env"].close()
        _worker.clear()
    writer.meta["collection"]["episode_labels"] = dict(sorted(labels.items()))
    return writer.close()
