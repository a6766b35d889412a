"""The observation space every goal-conditioned task shares (`crl.tasks` protocol)."""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np


def goal_observation_space(state_dim: int, image_size: int, obs: str) -> gym.spaces.Dict:
    """float `state`/`goal_state` of `state_dim`, plus uint8 `image`/`goal_image` (H, W, 3) when obs == "image"."""
    state = gym.spaces.Box(-np.inf, np.inf, (state_dim,), np.float32)
    spaces = {"state": state, "goal_state": state}
    if obs == "image":
        image = gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
        spaces |= {"image": image, "goal_image": image}
    return gym.spaces.Dict(spaces)


def goal_observation(obs: str, state: np.ndarray, goal_state: np.ndarray, render: Callable[[], np.ndarray],
                     goal_image: np.ndarray | None) -> dict[str, np.ndarray]:
    """One observation of `goal_observation_space`: the states, and when obs == "image" the camera's frame (`render`
    is called only then) and a copy of the goal image, so that no two steps share an array a caller may keep."""
    observation = {"state": state, "goal_state": goal_state}
    if obs == "image":
        observation |= {"image": render(), "goal_image": goal_image.copy()}
    return observation
