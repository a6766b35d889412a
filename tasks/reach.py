"""`reach`: a small, fast MuJoCo goal-reaching task seen from above in 48x48 renders.

A red fingertip moves on a table on two position-servoed slide joints. An action in [-1, 1]^2 shifts the
commanded target by up to `max_delta` metres per axis (deltas applied to the previously commanded target, as in
the Bridge convention); the servo tracks it. The goal is an image of the fingertip at the goal position;
success is judged on state: the fingertip within `success_threshold` of the goal at the final step.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco  # tasks/__init__.py has chosen the EGL backend
import numpy as np
from omegaconf import DictConfig, OmegaConf

from crl.tasks import collection_key, goal_index, observation_kind
from tasks.collect import collect_dataset, episode_sizes
from tasks.rendering import offscreen_renderer
from tasks.spaces import goal_observation, goal_observation_space

# Raise whenever the scene, the scripted policy or rendering change what is collected (part of the cache key).
COLLECTION_VERSION = 1

DEFAULTS = {
    "max_delta": 0.02,  # metres per step and axis at |action| = 1
    "workspace": 0.12,  # the fingertip target stays in [-workspace, workspace]^2
    "success_threshold": 0.03,  # metres, at the final step
    "min_goal_distance": 0.1,  # evaluation goals start at least this far from the goal
    "eval_seed": 2024,  # seeds the fixed evaluation-goal set
    "frame_skip": 5,  # physics steps of 0.01 s per control step
}

_XML = """
<mujoco model="reach">
  <option timestep="0.01"/>
  <default><geom contype="0" conaffinity="0"/></default>  <!-- nothing collides: the tip moves on joints -->
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="512" offheight="512"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".62 .60 .55" rgb2=".52 .50 .46" width="64" height="64"/>
    <material name="table" texture="grid" texrepeat="3 3"/>
  </asset>
  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1" directional="true" diffuse=".8 .8 .8" ambient=".3 .3 .3"/>
    <camera name="top" pos="0 0 0.6" fovy="38"/>
    <geom name="table" type="plane" size=".2 .2 .01" material="table"/>
    <!-- coloured corner marks: fixed landmarks in every frame -->
    <geom name="mark_a" type="box" pos=".17 .17 .001" size=".02 .02 .001" rgba=".2 .3 .8 1"/>
    <geom name="mark_b" type="box" pos="-.17 .17 .001" size=".02 .02 .001" rgba=".2 .7 .3 1"/>
    <geom name="mark_c" type="box" pos="-.17 -.17 .001" size=".02 .02 .001" rgba=".8 .7 .2 1"/>
    <body name="finger" pos="0 0 .025">
      <joint name="x" type="slide" axis="1 0 0" range="-.16 .16" damping="6"/>
      <joint name="y" type="slide" axis="0 1 0" range="-.16 .16" damping="6"/>
      <geom name="tip" type="sphere" size=".025" mass=".1" rgba=".9 .15 .15 1"/>
    </body>
  </worldbody>
  <actuator>
    <position name="ax" joint="x" kp="100" ctrlrange="-.16 .16"/>
    <position name="ay" joint="y" kp="100" ctrlrange="-.16 .16"/>
  </actuator>
</mujoco>
"""


def task_options(task_cfg: DictConfig | dict | None) -> dict[str, Any]:
    given = {} if task_cfg is None else dict(OmegaConf.to_container(task_cfg.options, resolve=True)
                                             if isinstance(task_cfg, DictConfig) else task_cfg.get("options", {}))
    unknown = set(given) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"task.options: unknown reach option(s) {sorted(unknown)}; valid: {sorted(DEFAULTS)}")
    return DEFAULTS | given


def evaluation_goals(num_goals: int, options: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """The fixed (start, goal) fingertip positions of the evaluation set, (num_goals, 2) each."""
    rng = np.random.default_rng(options["eval_seed"])
    w = options["workspace"]
    starts, goals = [], []
    while len(starts) < num_goals:
        start, goal = rng.uniform(-w, w, 2), rng.uniform(-w, w, 2)
        if np.linalg.norm(goal - start) >= options["min_goal_distance"]:
            starts.append(start)
            goals.append(goal)
    return np.array(starts), np.array(goals)


class ReachEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}
    render_mode = "rgb_array"  # render() returns the camera image

    def __init__(self, image_size: int = 48, horizon: int = 50, num_eval_goals: int = 50, obs: str = "image",
                 **options: Any):
        if obs not in ("image", "state"):
            raise ValueError(f"obs: expected 'image' or 'state', got {obs!r}")
        self.options = task_options({"options": options})
        self.image_size, self.horizon, self.obs_mode = image_size, horizon, obs
        self.model = mujoco.MjModel.from_xml_string(_XML)
        self.data = mujoco.MjData(self.model)
        self.renderer = offscreen_renderer(self.model, image_size, image_size)
        self.camera = self.model.camera("top").id
        self.eval_starts, self.eval_goals = evaluation_goals(num_eval_goals, self.options)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = goal_observation_space(4, image_size, obs)
        self._goal_xy = np.zeros(2)
        self._goal_image = np.zeros((image_size, image_size, 3), np.uint8)
        self._t = 0

    # ------------------------------------------------------------------------------------------------ state
    @property
    def fingertip(self) -> np.ndarray:
        return self.data.qpos[:2].copy()

    def _set_fingertip(self, xy: np.ndarray) -> None:
        self.data.qpos[:2] = xy
        self.data.qvel[:] = 0
        self.data.ctrl[:] = xy
        mujoco.mj_forward(self.model, self.data)

    def _state(self) -> np.ndarray:
        return np.concatenate([self.data.qpos[:2], self.data.qvel[:2]]).astype(np.float32)

    def render(self) -> np.ndarray:
        self.renderer.update_scene(self.data, camera=self.camera)
        return self.renderer.render().copy()

    def _observation(self) -> dict[str, np.ndarray]:
        goal_state = np.array([*self._goal_xy, 0, 0], np.float32)
        return goal_observation(self.obs_mode, self._state(), goal_state, self.render, self._goal_image)

    # ------------------------------------------------------------------------------------------ gymnasium
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        k = goal_index(options, len(self.eval_goals))
        mujoco.mj_resetData(self.model, self.data)
        w = self.options["workspace"]
        if k is not None:
            start, goal = self.eval_starts[k], self.eval_goals[k]
        else:  # a random start and goal (data collection ignores the goal)
            start, goal = self.np_random.uniform(-w, w, 2), self.np_random.uniform(-w, w, 2)
        self._goal_xy = np.asarray(goal, float)
        if self.obs_mode == "image":
            self._set_fingertip(self._goal_xy)
            self._goal_image = self.render()
        self._set_fingertip(np.asarray(start, float))
        self._t = 0
        return self._observation(), {"success": self._success()}

    def step(self, action: np.ndarray):
        action = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        w = self.options["workspace"]
        target = np.clip(self.data.ctrl[:2] + self.options["max_delta"] * action, -w, w)
        self.data.ctrl[:2] = target
        mujoco.mj_step(self.model, self.data, nstep=self.options["frame_skip"])
        self._t += 1
        success = self._success()
        info = {"success": success, "distance": float(np.linalg.norm(self.fingertip - self._goal_xy))}
        return self._observation(), 0.0, False, self._t >= self.horizon, info

    def _success(self) -> bool:
        return bool(np.linalg.norm(self.fingertip - self._goal_xy) < self.options["success_threshold"])

    def close(self) -> None:
        if getattr(self, "renderer", None) is not None:
            self.renderer.close()
            self.renderer = None


class ScriptedReacher:
    """Noisy scripted data policy: head for random waypoints (never the evaluation goals), a new one on arrival."""

    def __init__(self, noise: float):
        self.noise = noise
        self.waypoint = np.zeros(2)

    def reset(self, env: ReachEnv, rng: np.random.Generator) -> None:
        self.waypoint = rng.uniform(-env.options["workspace"], env.options["workspace"], 2)

    def select_action(self, obs: dict, env: ReachEnv, rng: np.random.Generator) -> np.ndarray:
        target = env.data.ctrl[:2]
        if np.linalg.norm(self.waypoint - target) < 0.01:
            self.waypoint = rng.uniform(-env.options["workspace"], env.options["workspace"], 2)
        action = np.clip((self.waypoint - target) / env.options["max_delta"], -1, 1)
        return np.clip(action + rng.normal(0, self.noise, 2), -1, 1).astype(np.float32)


# ---------------------------------------------------------------------------------------- crl.tasks protocol
def make_env(task_cfg: DictConfig, obs: str | None = None) -> ReachEnv:
    obs = obs or observation_kind(task_cfg)
    return ReachEnv(task_cfg.image_size, task_cfg.horizon, task_cfg.num_eval_goals, obs, **task_options(task_cfg))


def collect(task_cfg: DictConfig, out: str | Path, overwrite: bool = False, progress: bool = True) -> Path:
    c = task_cfg.collect
    options = task_options(task_cfg)
    return collect_dataset(
        out, task=task_cfg.name, env_factory=functools.partial(ReachEnv, task_cfg.image_size, **options),
        policy_factory=functools.partial(ScriptedReacher, c.action_noise), **episode_sizes(c),
        seed=c.seed, workers=c.workers, overwrite=overwrite, progress=progress,
        collection={"policy": "ScriptedReacher", "key": collection_key(task_cfg),
                    **OmegaConf.to_container(c, resolve=True), "options": options},
    )


def make_env_from_kwargs(obs: str = "image", image_size: int = 48, horizon: int = 50, num_eval_goals: int = 50,
                         **options: Any) -> ReachEnv:
    return ReachEnv(image_size, horizon, num_eval_goals, obs, **options)
