"""Scripted offline data collection shared by every task: parallel rollouts, one atomic dataset write.

    python -m tasks.collect task=<name|all> [transitions=250000 | episodes=N] [out=<path>] [workers=2]
                            [image_size=48] [seed=0] [overwrite=true | resume=true] [task.<key>=<value> ...]

`task=all` is the mixed tabletop dataset that serves all five manipulation tasks. Without `out=` the dataset goes
where `python -m crl.train task=<name>` looks for it (its cache), so collecting first and training later reuse it;
`task.<key>=` overrides (say `task.options.supersample=2`) give the dataset a run with the same overrides looks for.

A task supplies an environment factory and a scripted policy with `reset(env, rng)` and
`select_action(obs, env, rng)` (and optionally `episode_info()`, a dict of labels such as the primitives it ran,
summarised into the dataset's metadata). Episodes are seeded by their index and their lengths are drawn up front,
so the data do not depend on the number of worker processes.
"""

from __future__ import annotations

import atexit
import multiprocessing as mp
import sys
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from crl.cli import OVERRIDES, Arg, Tool
from crl.data.format import DatasetWriter

EnvFactory = Callable[[], Any]
PolicyFactory = Callable[[], Any]


_NO_IMAGE = np.zeros((0, 0, 3), np.uint8)  # the frame of a task observed by its state alone


def rollout_episode(env: Any, policy: Any, length: int, seed: int) -> dict[str, np.ndarray]:
    """One scripted episode of `length` frames: image, state and the action chosen at each frame."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)  # no goal_index: a random scene
    policy.reset(env, rng)
    images, states, actions = [], [], []
    for t in range(length):
        action = policy.select_action(obs, env, rng)
        images.append(obs["image"] if "image" in obs else _NO_IMAGE)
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


def _init_pool_worker(env_factory: EnvFactory, policy_factory: PolicyFactory) -> None:
    _init_worker(env_factory, policy_factory)
    # a pool's worker never hears that the work is done: close its renderer before the interpreter tears down the
    # EGL bindings, whose late __del__ otherwise prints tracebacks on every collection
    atexit.register(_close_worker_env)


def _close_worker_env() -> None:
    if "env" in _worker:
        _worker.pop("env").close()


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
    return [(s, n) for s, (_, n) in zip(seeds, plan, strict=True)]


def episode_sizes(collect_cfg) -> dict[str, Any]:
    """`collect_dataset`'s size arguments from a task's `collect` config: fixed or ranged lengths, and a number of
    episodes or of transitions."""
    c = collect_cfg
    lengths = c.episode_length if c.episode_length_max is None else (c.episode_length, c.episode_length_max)
    size = {"transitions": c.transitions} if c.transitions else {"episodes": c.episodes}
    return {"episode_length": lengths, **size}


def collect_dataset(out: str | Path, *, task: str, env_factory: EnvFactory, policy_factory: PolicyFactory,
                    episode_length: int | tuple[int, int], seed: int, workers: int, collection: dict,
                    episodes: int | None = None, transitions: int | None = None,
                    overwrite: bool = False, progress: bool = True) -> Path:
    """Roll out scripted episodes (`episodes` of them, or enough for `transitions`) with `workers` processes and
    write them as one dataset."""
    probe = env_factory()  # the spaces name the dataset's shapes and action bounds
    space, observations = probe.action_space, probe.observation_space
    state_dim = observations["state"].shape[0]
    image_size = observations["image"].shape[:2] if "image" in observations.spaces else (0, 0)  # states alone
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
                pool = ProcessPoolExecutor(workers, mp.get_context("spawn"), _init_pool_worker,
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
        _close_worker_env()
        _worker.clear()
    writer.meta["collection"]["episode_labels"] = dict(sorted(labels.items()))
    return writer.close()


# ------------------------------------------------------------------------------------------------------ CLI
CLI = Tool("python -m tasks.collect", "Collect a task's offline dataset with its scripted data policies, into "
           "the cache folder training uses (or out=). Atomic: an interrupted collection leaves nothing behind.", {
    "task": Arg(str, help="a task name, or all: the mixed tabletop dataset the five tabletop tasks share"),
    "transitions": Arg(int, None, min=1, help="collect until this many transitions (default: the task's)"),
    "episodes": Arg(int, None, min=1, help="collect this many episodes instead"),
    "out": Arg(Path, None, help="the dataset folder (default: the cache folder training looks in)"),
    "workers": Arg(int, None, min=1, help="collection processes (default: the task's)"),
    "image_size": Arg(int, None, min=8, help="square image size (default: the task's)"),
    "seed": Arg(int, None, help="collection seed (default: the task's)"),
    "overwrite": Arg(bool, False, help="replace an existing dataset"),
    "resume": Arg(bool, False, help="keep an existing dataset collected with the same settings"),
}, passthrough="task.", passthrough_help="any key of the task's config, as crl.train takes it (e.g. "
   "task.options.supersample=2): the dataset that training with it looks for")


def main(argv: list[str] | None = None) -> int:
    from crl.config import ConfigError, load_config
    from crl.data.format import DatasetError, open_dataset
    from crl.tasks import collection_key, dataset_path, load_task

    def run(args: dict) -> int:
        overwrite, resume = args["overwrite"], args["resume"]
        if overwrite and resume:
            raise ValueError("overwrite=true and resume=true exclude each other")
        name = "drawer" if args["task"] == "all" else args["task"]  # the five tabletop tasks share one dataset
        overrides = [f"task={name}"]
        if args["transitions"] is not None:
            overrides += [f"task.collect.transitions={args['transitions']}"]
        if args["episodes"] is not None:
            overrides += [f"task.collect.episodes={args['episodes']}", "task.collect.transitions=null"]
        overrides += [f"task.collect.{k}={args[k]}" for k in ("workers", "seed") if args[k] is not None]
        overrides += [f"task.image_size={args['image_size']}"] if args["image_size"] is not None else []
        overrides += args[OVERRIDES]
        try:
            cfg = load_config(overrides)
        except ConfigError as exc:
            if "unknown task" in str(exc):
                raise ConfigError(f"{exc} (or all: the mixed tabletop dataset)") from None
            raise
        out = args["out"] or dataset_path(cfg)
        if out.exists() and not overwrite:
            if not resume:
                raise FileExistsError(f"out: {out} already exists; pass overwrite=true to replace it or resume=true "
                                      "to keep it if it was collected with the same settings")
            found = open_dataset(out).meta.get("collection", {}).get("key")
            if found != collection_key(cfg.task):
                raise FileExistsError(f"out: {out} holds a dataset collected with other settings (key {found}, "
                                      f"these settings: {collection_key(cfg.task)}); choose another out or "
                                      "overwrite=true")
            print(f"{out}: complete, collected with these settings; nothing to do (collection is atomic, so a "
                  "dataset that exists is whole)")
            return 0
        start = time.perf_counter()
        path = load_task(cfg.task).collect(cfg.task, out, overwrite=overwrite)
        meta = open_dataset(path).meta
        transitions = meta["num_frames"] - meta["num_episodes"]
        print(f"{path}: {meta['num_episodes']} episodes, {meta['num_frames']} frames, {transitions} transitions "
              f"in {time.perf_counter() - start:.0f} s")
        return 0

    return CLI.main(argv, run, errors=(ValueError, ConfigError, DatasetError, FileExistsError))


if __name__ == "__main__":
    import tasks  # noqa: F401  selects the EGL backend before any task imports mujoco

    sys.exit(main())
