"""Statistics of a collected tabletop dataset, and the check that no trajectory solves an evaluation task.

A trajectory *completes* evaluation pair k of a task when its first frame matches the pair's start (every object
the task judges within the success thresholds of its start position) but not its goal, and its last frame
satisfies the task's success rule for goal k. The paper's datasets have none; `completions` counts them.
`goal_reaches` is a looser count: trajectories that begin outside and end inside some evaluation goal's success
region, from any start.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from crl.data.format import open_dataset
from tasks.tabletop import specs
from tasks.tabletop.env import DEFAULTS
from tasks.tabletop.scene import STATE_PARTS, SceneState


def dataset_report(path: str | Path, num_goals: int = 50, eval_seed: int = DEFAULTS["eval_seed"]) -> dict[str, Any]:
    ds = open_dataset(path)
    bounds = ds.episode_bounds
    first = [SceneState.from_vector(ds.state[b]) for b in bounds[:-1]]
    last = [SceneState.from_vector(ds.state[b - 1]) for b in bounds[1:]]
    lengths = np.diff(bounds)
    labels = ds.meta.get("collection", {}).get("episode_labels", {})
    report: dict[str, Any] = {
        "path": str(path), "episodes": ds.num_episodes, "frames": ds.num_frames,
        "collect": ds.meta.get("collection", {}).get("collect", {}),
        "transitions": int(ds.num_frames - ds.num_episodes),
        "episode_length": {"min": int(lengths.min()), "mean": float(lengths.mean()), "max": int(lengths.max())},
        "plans": {k.split("=", 1)[1]: v for k, v in labels.items() if k.startswith("plan=")},
        "primitives": {k.split("=", 1)[1]: v for k, v in labels.items() if k.startswith("primitive=")},
        "completions": {}, "goal_reaches": {},
    }
    for task in specs.TASK_NAMES:
        pairs = specs.evaluation_set(task, num_goals, eval_seed)
        completes = reaches = 0
        for s0, s1 in zip(first, last, strict=True):
            at_start = [specs.success(task, s0, start, DEFAULTS) for start, _ in pairs]
            at_goal_before = [specs.success(task, s0, goal, DEFAULTS) for _, goal in pairs]
            at_goal_after = [specs.success(task, s1, goal, DEFAULTS) for _, goal in pairs]
            completes += any(a and not b and c for a, b, c in zip(at_start, at_goal_before, at_goal_after, strict=True))
            reaches += any(b and not a for a, b in zip(at_goal_before, at_goal_after, strict=True))
        report["completions"][task] = completes
        report["goal_reaches"][task] = reaches
    return report


def drawer_episode_starts(data, moved: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The episodes of an opened dataset that move the drawer by `moved` m or more, and frame indices of their first
    frame as the observation and their last as the goal: the data's version of an evaluation episode, with the
    script's first action. Read from the (memory-mapped) states at those frames only."""
    drawer = STATE_PARTS["drawer"].start
    first, last = data.episode_bounds[:-1], data.episode_bounds[1:] - 1
    moving = np.abs(data.state[last, drawer] - data.state[first, drawer]) >= moved
    return np.flatnonzero(moving), {"observation": first[moving], "next_observation": first[moving] + 1,
                                    "goal": last[moving]}


def evaluation_start_states(pairs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An evaluation's (start, goal) scene pairs as state observations: the starts, (N, 12), the goals, (N, 12), and
    which goals open the drawer further than its start, (N,) bool (on `drawer`, the open goals; the rest close)."""
    scenes, goals = (np.stack([p[i].vector() for p in pairs]).astype(np.float32) for i in (0, 1))
    drawer = STATE_PARTS["drawer"].start
    return scenes, goals, goals[:, drawer] > scenes[:, drawer]


def evaluation_starts_by_direction(task_cfg) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """A `drawer` run's own evaluation as the probes read it: {"evaluation, open goals": (starts, goals),
    "evaluation, close goals": (starts, goals)}, state observations of the task's fixed (start, goal) pairs."""
    from crl.tasks import load_task

    scenes, goals, opening = evaluation_start_states(load_task(task_cfg).make_env(task_cfg).eval_set)
    return {"evaluation, open goals": (scenes[opening], goals[opening]),
            "evaluation, close goals": (scenes[~opening], goals[~opening])}
