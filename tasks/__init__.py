"""Simulated goal-conditioned tasks. Each task module implements the `crl.tasks` protocol."""

from __future__ import annotations

import importlib
import os
from typing import Any

# offscreen rendering on the CPU through EGL; must be set before any task module imports mujoco
os.environ.setdefault("MUJOCO_GL", "egl")

TABLETOP = ("drawer", "pick_place_table", "pick_place_drawer", "push_block_open_drawer", "push_block_close_drawer")
ROBOSUITE = ("robosuite_lift", "robosuite_door", "robosuite_stack")
# task name -> module implementing it (the crl.tasks protocol)
TASKS = {"reach": "tasks.reach", **dict.fromkeys(TABLETOP, "tasks.tabletop"),
         **dict.fromkeys(ROBOSUITE, "tasks.robosuite_tasks")}


def make(name: str, obs: str = "image", image_size: int = 48, **kwargs: Any):
    """A task's Gymnasium environment: `tasks.make("drawer", obs="image", image_size=48)`."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(sorted(TASKS))}")
    module = importlib.import_module(TASKS[name])
    if TASKS[name] == "tasks.reach":
        return module.make_env_from_kwargs(obs=obs, image_size=image_size, **kwargs)
    return module.make_env_from_kwargs(name, obs=obs, image_size=image_size, **kwargs)
