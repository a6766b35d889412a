"""`TabletopEnv`: one of the five goal-conditioned tasks on the tabletop scene, with the Gymnasium API.

Actions are 5-D in [-1, 1]: `[dx, dy, dz, dyaw, gripper]` (the authors' simulated action space), scaled by
`max_translation` / `max_yaw` and executed as Bridge actions `[dx, dy, dz, 0, 0, dyaw, (gripper + 1) / 2]` by the
arm's controller at `1 / control_dt` Hz. Observations carry the current and goal images and 12-D states
(`SceneState.vector`). `reset(options={"goal_index": k})` starts evaluation goal k of the task's fixed, seeded set;
a reset without it samples a scene of the offline-data distribution (used by collection).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from crl.tasks import goal_index
from tasks.spaces import goal_observation, goal_observation_space
from tasks.tabletop import specs
from tasks.tabletop.scene import STATE_DIM, Scene, SceneState

DEFAULTS: dict[str, Any] = {
    "control_dt": 0.2,  # seconds per action: 5 Hz, as the Bridge robot
    "max_translation": 0.03,  # metres per step at |action| = 1 (the Bridge controller allows up to 0.05)
    "max_yaw": 0.1,  # radians per step at |action| = 1
    "drawer_threshold": 0.065,  # success: drawer handle within this of its goal (paper)
    "object_threshold": 0.08,  # success: a moved object within this of its goal (paper) ...
    "height_threshold": 0.01,  # ... and with a height error under this (paper)
    "eval_seed": 2024,  # seeds each task's fixed evaluation set
    "camera": "front",  # front | top
    "settle_steps": 25,  # physics steps after a reset teleports the scene
    "supersample": 1,  # render k times larger and area-average: antialiased images (1: off, the authors' look)
}
CAMERAS = ("front", "top")


def check_options(options: dict[str, Any]) -> dict[str, Any]:
    unknown = set(options) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"task.options: unknown option(s) {sorted(unknown)}; valid: {sorted(DEFAULTS)}")
    merged = DEFAULTS | options
    if merged["camera"] not in CAMERAS:
        raise ValueError(f"task.options.camera: expected one of {list(CAMERAS)}, got {merged['camera']!r}")
    k = merged["supersample"]
    if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= 8:
        raise ValueError(f"task.options.supersample: expected an integer from 1 to 8, got {k!r}")
    return merged


class TabletopEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}
    render_mode = "rgb_array"  # render() returns the camera image

    def __init__(self, task: str = "drawer", obs: str = "image", image_size: int = 48, horizon: int = 400,
                 num_eval_goals: int = 50, **options: Any):
        if task not in specs.TASKS:
            raise ValueError(f"unknown tabletop task {task!r}; valid tasks: {', '.join(specs.TASK_NAMES)}")
        if obs not in ("image", "state"):
            raise ValueError(f"obs: expected 'image' or 'state', got {obs!r}")
        self.task, self.obs_mode, self.horizon = task, obs, horizon
        self.options = check_options(options)
        self.scene = Scene(image_size if obs == "image" else 0, self.options["camera"], self.options["control_dt"],
                           self.options["supersample"])
        self.eval_set = specs.evaluation_set(task, num_eval_goals, self.options["eval_seed"])
        self._goal_images: dict[int, np.ndarray] = {}
        self.action_space = gym.spaces.Box(-1.0, 1.0, (5,), np.float32)
        self.observation_space = goal_observation_space(STATE_DIM, image_size, obs)
        self.goal: SceneState | None = None
        self.goal_image = None
        self.cube_in_hand = False
        self._t = 0

    # ----------------------------------------------------------------------------------------------- goals
    def goal_label(self, k: int) -> str | None:
        """Which way evaluation goal k moves the drawer, "open" or "close" (None for tasks that leave it alone):
        success is reported per label, since random actions close a drawer far more often than they open one."""
        if "drawer" not in specs.TASKS[self.task].moves:
            return None
        start, goal = self.eval_set[k]
        return "open" if goal.drawer > start.drawer else "close"

    def goal_image_for(self, k: int) -> np.ndarray:
        """The rendered goal image of evaluation goal k (rendered once, then kept)."""
        if k not in self._goal_images:
            self.scene.set_state(self.eval_set[k][1], settle_steps=self.options["settle_steps"])
            self._goal_images[k] = self.scene.render()
        return self._goal_images[k]

    def bridge_action(self, action: np.ndarray) -> np.ndarray:
        a = np.clip(np.asarray(action, float), -1.0, 1.0)
        t, r = self.options["max_translation"], self.options["max_yaw"]
        return np.array([a[0] * t, a[1] * t, a[2] * t, 0.0, 0.0, a[3] * r, (a[4] + 1.0) / 2.0])

    # ------------------------------------------------------------------------------------------- gymnasium
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        k = goal_index(options, len(self.eval_set))
        if k is not None:
            if self.obs_mode == "image":
                self.goal_image = self.goal_image_for(k)
            start, self.goal = self.eval_set[k]
            self.cube_in_hand = False
        else:  # a scene of the offline-data distribution; its goal is an unrelated scene of the same kind
            start, self.cube_in_hand = specs.sample_data_scene(self.np_random)
            self.goal, _ = specs.sample_data_scene(self.np_random)
            if self.obs_mode == "image":
                self.scene.set_state(self.goal, settle_steps=self.options["settle_steps"])
                self.goal_image = self.scene.render()
        self.scene.set_state(start, self.cube_in_hand, settle_steps=self.options["settle_steps"])
        self._t = 0
        return self._observation(), {"success": self._success()}

    def step(self, action: np.ndarray):
        self.scene.step(self.bridge_action(action))
        self._t += 1
        success = self._success()
        return self._observation(), 0.0, False, self._t >= self.horizon, {"success": success}

    def state(self) -> SceneState:
        return self.scene.state()

    def _success(self) -> bool:
        return specs.success(self.task, self.scene.state(), self.goal, self.options)

    def _observation(self) -> dict[str, np.ndarray]:
        return goal_observation(self.obs_mode, self.scene.state().vector(), self.goal.vector(), self.scene.render,
                                self.goal_image)

    def render(self) -> np.ndarray:
        return self.scene.render()

    def close(self) -> None:
        self.scene.close()
