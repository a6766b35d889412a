"""`task=bridge`: train on Bridge-format data at 128x128 (`crl.tasks` protocol).

With `data.path=<converted Bridge dataset>` (`python -m real_eval.convert`) the run trains on real data. Without it,
`collect` makes the embedded default: synthetic Bridge episodes of the simulated WidowX (`real_eval.synth`),
converted like real data, so `python -m crl.train experiment=bridge` runs with no download.

The evaluation environment is the real-robot protocol on the simulated arm: the arm is moved to a goal pose and
that image is the goal (the JAX code's default), 7-D Bridge actions, `horizon` steps (120 on the robot); success when
the end effector ends within `ee_threshold` of the goal pose. It checks a policy against the simulated arm; a
policy trained on real images is not expected to transfer to renders.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from omegaconf import DictConfig, OmegaConf

import tasks  # noqa: F401  (EGL before mujoco)
from crl.tasks import goal_index, observation_kind
from real_eval.convert import ACTION_HIGH, ACTION_LOW, convert
from real_eval.synth import synth
from tasks.spaces import goal_observation, goal_observation_space
from tasks.tabletop import specs
from tasks.tabletop.primitives import random_arm
from tasks.tabletop.scene import TASK_WORKSPACE, Scene, SceneState
from tasks.widowx import BRIDGE_WORKSPACE

DEFAULTS: dict[str, Any] = {
    "ee_threshold": 0.03,  # success: end effector within this of the goal pose at the final step (metres)
    "min_goal_distance": 0.08,  # evaluation goal poses start at least this far from the start pose
    "eval_seed": 2024,
    "synthetic_steps": 40,  # frames - 1 per synthetic episode (embedded default data)
}
WORKSPACE = np.array([np.maximum(TASK_WORKSPACE[0], BRIDGE_WORKSPACE[0]),
                      np.minimum(TASK_WORKSPACE[1], BRIDGE_WORKSPACE[1])])


def check_options(options: dict[str, Any]) -> dict[str, Any]:
    unknown = set(options) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"task.options: unknown option(s) {sorted(unknown)}; valid: {sorted(DEFAULTS)}")
    return DEFAULTS | options


def evaluation_set(num_goals: int, options: dict[str, Any]) -> list[tuple[SceneState, np.ndarray]]:
    """(scene at the start, goal end-effector position) pairs, fixed by the seed."""
    rng = np.random.default_rng(options["eval_seed"])
    pairs = []
    while len(pairs) < num_goals:
        scene, _ = specs.sample_data_scene(rng)
        goal = random_arm(rng)
        if np.linalg.norm(goal - scene.ee) >= options["min_goal_distance"]:
            pairs.append((scene, goal))
    return pairs


class BridgeSimEnv(gym.Env):
    """Goal-pose reaching with Bridge actions on the simulated WidowX, in the tabletop scene."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}
    render_mode = "rgb_array"  # render() returns the camera image

    def __init__(self, obs: str = "image", image_size: int = 128, horizon: int = 120, num_eval_goals: int = 50,
                 **options: Any):
        if obs not in ("image", "state"):
            raise ValueError(f"obs: expected 'image' or 'state', got {obs!r}")
        self.options = check_options(options)
        self.obs_mode, self.horizon = obs, horizon
        self.scene = Scene(image_size if obs == "image" else 0)
        self.scene.arm.workspace = WORKSPACE
        self.eval_set = evaluation_set(num_eval_goals, self.options)
        self.action_space = gym.spaces.Box(ACTION_LOW, ACTION_HIGH, dtype=np.float32)
        self.observation_space = goal_observation_space(7, image_size, obs)
        self.goal_state = np.zeros(7, np.float32)
        self.goal_image = None
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        k = goal_index(options, len(self.eval_set))
        if k is not None:
            scene, goal = self.eval_set[k]
        else:
            scene, _ = specs.sample_data_scene(self.np_random)
            goal = random_arm(self.np_random)
        self.scene.set_state(scene.with_(ee=goal), settle_steps=25)  # move the arm to the goal pose, take the image
        self.goal_state = self.scene.arm.full_state().astype(np.float32)
        if self.obs_mode == "image":
            self.goal_image = self.scene.render()
        self.scene.set_state(scene, settle_steps=25)
        self._t = 0
        return self._observation(), {"success": self._success()}

    def step(self, action: np.ndarray):
        self.scene.step(np.asarray(action, float))
        self._t += 1
        return self._observation(), 0.0, False, self._t >= self.horizon, {"success": self._success()}

    def _success(self) -> bool:
        distance = np.linalg.norm(self.scene.arm.pose().pos - self.goal_state[:3])
        return bool(distance < self.options["ee_threshold"])

    def _observation(self) -> dict[str, np.ndarray]:
        return goal_observation(self.obs_mode, self.scene.arm.full_state().astype(np.float32), self.goal_state,
                                self.scene.render, self.goal_image)

    def render(self) -> np.ndarray:
        return self.scene.render()

    def close(self) -> None:
        self.scene.close()


# ---------------------------------------------------------------------------------------- crl.tasks protocol
def task_options(task_cfg: DictConfig) -> dict[str, Any]:
    return check_options(dict(OmegaConf.to_container(task_cfg.options, resolve=True)))


def make_env(task_cfg: DictConfig, obs: str | None = None) -> BridgeSimEnv:
    obs = obs or observation_kind(task_cfg)
    return BridgeSimEnv(obs, task_cfg.image_size, task_cfg.horizon, task_cfg.num_eval_goals, **task_options(task_cfg))


def collection_settings(task_cfg: DictConfig) -> dict[str, Any]:
    c = OmegaConf.to_container(task_cfg.collect, resolve=True)
    return {"dataset": "bridge-synthetic", "image_size": task_cfg.image_size, "episodes": c["episodes"],
            "seed": c["seed"], "steps": task_options(task_cfg)["synthetic_steps"]}


def collect(task_cfg: DictConfig, out: str | Path, overwrite: bool = False, progress: bool = True) -> Path:
    """The embedded default: synthetic Bridge episodes, written in the raw layout and converted like real data."""
    s = collection_settings(task_cfg)
    with tempfile.TemporaryDirectory() as tmp:
        raw = synth(Path(tmp) / "raw", s["episodes"], s["steps"], s["image_size"], s["seed"])
        convert(raw, out, "raw", s["image_size"], overwrite=overwrite, progress=progress)
    return Path(out)


def make_env_from_kwargs(obs: str = "image", image_size: int = 128, **kwargs: Any) -> BridgeSimEnv:
    return BridgeSimEnv(obs, image_size, **kwargs)
