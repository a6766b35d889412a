"""The observation space every goal-conditioned task shares (`crl.tasks` protocol)."""

from __future__ import annotations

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
