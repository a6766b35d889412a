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


HORIZONS = {"reach": 50, **dict.fromkeys(TABLETOP, 400), **dict.fromkeys(ROBOSUITE, 200)}


def gym_id(name: str) -> str:
    """The Gymnasium id of a task: drawer -> crl/Drawer-v0, pick_place_table -> crl/PickPlaceTable-v0."""
    return "crl/" + "".join(part.capitalize() for part in name.split("_")) + "-v0"


def make(name: str, obs: str = "image", image_size: int = 48, render_mode: str | None = None, **kwargs: Any):
    """A task's Gymnasium environment: `tasks.make("drawer", obs="image", image_size=48)`, or
    `gymnasium.make("crl/Drawer-v0", obs="state")` (registered when `tasks` is imported)."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(sorted(TASKS))}")
    if render_mode not in (None, "rgb_array"):
        raise ValueError(f"render_mode: the tasks render 'rgb_array' images, got {render_mode!r}")
    module = importlib.import_module(TASKS[name])
    if TASKS[name] == "tasks.reach":
        return module.make_env_from_kwargs(obs=obs, image_size=image_size, **kwargs)
    return module.make_env_from_kwargs(name, obs=obs, image_size=image_size, **kwargs)


def _register() -> None:
    import gymnasium as gym

    for name in TASKS:
        if gym_id(name) not in gym.registry:
            gym.register(gym_id(name), entry_point="tasks:make", kwargs={"name": name},
                         max_episode_steps=HORIZONS[name])


_register()
