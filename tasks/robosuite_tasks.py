"""Goal-conditioned image tasks backed by robosuite (Panda arm, end-effector OSC_POSE controller).

    robosuite_lift   lift the cube to the goal's height and place in the air
    robosuite_door   open the door to the goal's hinge angle
    robosuite_stack  put the red cube on the green one

Needs the `robosuite` extra (robosuite 1.5.2 runs on mujoco 3.3.x; `tox -e robosuite`). Goal k of a task is made
from a seeded robosuite reset: the scripted oracle solves it, and the state it reaches is the goal state, rendered as
the goal image; the episode then starts from the reset. Success is judged on object state at the final step.
Images are rendered by a `mujoco.Renderer` on robosuite's model with the fast offscreen settings
(docs/performance.md), not by robosuite's camera pipeline (~100x slower on a CPU).

Actions are robosuite's 7-D `[dx, dy, dz, drx, dry, drz, gripper]` in [-1, 1] (OSC_POSE deltas of up to 0.05 m and
0.5 rad per step; gripper -1 open, +1 closed). The scripted policies keep the orientation fixed.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from omegaconf import DictConfig, OmegaConf

from crl.tasks import collection_key, goal_index, observation_kind
from tasks.collect import collect_dataset, episode_sizes
from tasks.rendering import offscreen_renderer
from tasks.spaces import goal_observation, goal_observation_space

# Raise whenever the scripted solvers or rendering change what is collected (part of the cache key).
COLLECTION_VERSION = 1

SUITE_ENVS = {"robosuite_lift": "Lift", "robosuite_door": "Door", "robosuite_stack": "Stack"}
DEFAULTS: dict[str, Any] = {
    "control_freq": 20,  # Hz, robosuite's default
    "camera": "agentview",
    "position_threshold": 0.05,  # success: the judged object within this of its goal position (metres)
    "angle_threshold": 0.15,  # success (door): hinge within this of its goal angle (radians)
    "eval_seed": 2024,
    "oracle_steps": 150,  # budget of the oracle that makes each goal
}
_GOAL_CACHE: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}  # (task, seed, k, size) -> goal


def check_options(options: dict[str, Any]) -> dict[str, Any]:
    unknown = set(options) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"task.options: unknown option(s) {sorted(unknown)}; valid: {sorted(DEFAULTS)}")
    return DEFAULTS | options


class RobosuiteGoalEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}
    render_mode = "rgb_array"  # render() returns the camera image

    def __init__(self, task: str = "robosuite_lift", obs: str = "image", image_size: int = 48, horizon: int = 200,
                 num_eval_goals: int = 50, **options: Any):
        if task not in SUITE_ENVS:
            raise ValueError(f"unknown robosuite task {task!r}; valid tasks: {', '.join(SUITE_ENVS)}")
        if obs not in ("image", "state"):
            raise ValueError(f"obs: expected 'image' or 'state', got {obs!r}")
        try:
            import robosuite
            from robosuite.controllers import load_composite_controller_config
        except ImportError as exc:
            raise ImportError(f"{task} needs robosuite: pip install -e '.[robosuite]' (robosuite 1.5.2 with mujoco "
                              "3.3.x and numpy < 2; tox -e robosuite runs its tests)") from exc

        self.task, self.obs_mode, self.horizon, self.num_eval_goals = task, obs, horizon, num_eval_goals
        self.options = check_options(options)
        kwargs = {"use_latch": False} if task == "robosuite_door" else {}
        self.suite = robosuite.make(
            SUITE_ENVS[task], robots="Panda", controller_configs=load_composite_controller_config(controller="BASIC"),
            has_renderer=False, has_offscreen_renderer=False, use_camera_obs=False, ignore_done=True,
            hard_reset=False, horizon=10**9, control_freq=self.options["control_freq"],
            seed=self.options["eval_seed"], **kwargs)
        self.suite.reset()
        self.model, self.data = self.suite.sim.model._model, self.suite.sim.data._data
        self.model.vis.quality.shadowsize, self.model.vis.quality.offsamples = 0, 0
        self.image_size = image_size
        self.renderer = offscreen_renderer(self.model, image_size, image_size) if obs == "image" else None
        self.robot = self.suite.robots[0]
        self.robot_base = np.array(self.data.xpos[self.model.body(self.robot.robot_model.root_body).id])
        state_dim = len(self._state())
        self.action_space = gym.spaces.Box(-1.0, 1.0, (7,), np.float32)
        self.observation_space = goal_observation_space(state_dim, image_size, obs)
        self.goal_state = np.zeros(state_dim, np.float32)
        self.goal_image = np.zeros((image_size, image_size, 3), np.uint8)
        self._t = 0

    # ----------------------------------------------------------------------------------------- state
    def eef(self) -> np.ndarray:
        return np.array(self.data.site_xpos[self.robot.eef_site_id["right"]])

    def objects(self) -> np.ndarray:
        """The judged object state: cube position (lift), hinge angle and handle position (door), both cubes
        (stack: the red one first)."""
        s, d = self.suite, self.data
        if self.task == "robosuite_lift":
            return np.array(d.xpos[s.cube_body_id])
        if self.task == "robosuite_door":
            return np.array([d.qpos[s.hinge_qpos_addr], *d.site_xpos[s.door_handle_site_id]])
        return np.concatenate([d.xpos[s.cubeA_body_id], d.xpos[s.cubeB_body_id]])

    def _state(self) -> np.ndarray:
        fingers = self.data.qpos[self.robot._ref_gripper_joint_pos_indexes["right"]]
        return np.concatenate([self.eef(), fingers, self.objects()]).astype(np.float32)

    def render(self) -> np.ndarray:
        self.renderer.update_scene(self.data, camera=self.options["camera"])
        return self.renderer.render().copy()

    # ----------------------------------------------------------------------------------------- goals
    def _seeded_reset(self, seed: Any) -> None:
        self.suite.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
        self.suite.reset()

    def _make_goal(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Solve goal k's reset with the oracle; returns (goal state vector, goal image)."""
        key = (self.task, self.options["eval_seed"], k, self.image_size if self.obs_mode == "image" else 0)
        if key not in _GOAL_CACHE:
            oracle = ScriptedSolver(self.task)
            for _ in range(self.options["oracle_steps"]):
                self.suite.step(oracle.action(self))
            if not oracle.goal_reached(self):
                raise RuntimeError(f"{self.task}: the scripted solver did not reach a goal for goal_index {k}")
            image = self.render() if self.obs_mode == "image" else np.zeros(0, np.uint8)
            _GOAL_CACHE[key] = (self._state(), image)
            self._seeded_reset([self.options["eval_seed"], k])  # the same start as when the goal is cached
        return _GOAL_CACHE[key]

    def solved_by(self, objects: np.ndarray, goal_objects: np.ndarray) -> bool:
        """Success on object state (see the module docstring)."""
        o = self.options
        if self.task == "robosuite_door":
            return bool(abs(objects[0] - goal_objects[0]) < o["angle_threshold"])
        return bool(np.linalg.norm(objects[:3] - goal_objects[:3]) < o["position_threshold"])

    def _success(self) -> bool:
        return self.solved_by(self.objects(), self.goal_state[-len(self.objects()):])

    # ------------------------------------------------------------------------------------- gymnasium
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        k = goal_index(options, self.num_eval_goals)
        if k is not None:
            self._seeded_reset([self.options["eval_seed"], k])
            self.goal_state, self.goal_image = self._make_goal(k)
        else:  # a fresh random scene (data collection): its goal is the scene itself
            self._seeded_reset([self.options["eval_seed"] + 1, int(self.np_random.integers(1 << 31))])
            self.goal_state = self._state()
            self.goal_image = self.render() if self.obs_mode == "image" else self.goal_image
        self._t = 0
        return self._observation(), {"success": self._success()}

    def step(self, action: np.ndarray):
        self.suite.step(np.clip(np.asarray(action, float), -1.0, 1.0))
        self._t += 1
        return self._observation(), 0.0, False, self._t >= self.horizon, {"success": self._success()}

    def _observation(self) -> dict[str, np.ndarray]:
        return goal_observation(self.obs_mode, self._state(), self.goal_state, self.render, self.goal_image)

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
        self.suite.close()


# ---------------------------------------------------------------------------------------- scripted policies
class ScriptedSolver:
    """State-access solver: end-effector waypoints with gripper commands, planned from the object positions at the
    first step (so a carried object does not drag its own targets along), followed by proportional OSC deltas.
    Door: after grasping the handle it pulls it around the hinge until the door is `DOOR_OPEN` radians open."""

    GAIN = 1.0 / 0.05  # action 1 = 0.05 m
    DOOR_OPEN = 0.6

    def __init__(self, task: str, noise: float = 0.0, rng: np.random.Generator | None = None):
        self.task, self.noise, self.rng = task, noise, rng or np.random.default_rng(0)
        self.phase, self.wait, self.stalled = 0, 0, 0
        self.waypoints: list[tuple[np.ndarray, float, int]] | None = None
        self.last_eef = np.zeros(3)

    def _plan(self, env: RobosuiteGoalEnv) -> list[tuple[np.ndarray, float, int]]:
        """(position, gripper, steps to hold once there) per phase."""
        obj = env.objects()
        if self.task == "robosuite_lift":
            cube = obj[:3]
            return [(cube + [0, 0, 0.08], -1, 0), (cube + [0, 0, -0.002], -1, 0), (cube, 1, 10),
                    (cube + [0, 0, 0.15], 1, 5)]
        if self.task == "robosuite_stack":
            a, b = obj[:3], obj[3:6]
            top = b + [0, 0, 0.05]
            return [(a + [0, 0, 0.08], -1, 0), (a + [0, 0, -0.002], -1, 0), (a, 1, 10), (a + [0, 0, 0.12], 1, 0),
                    (top + [0, 0, 0.06], 1, 0), (top + [0, 0, 0.005], 1, 3), (top + [0, 0, 0.005], -1, 8),
                    (top + [0, 0, 0.1], -1, 0)]
        handle = obj[1:4]
        front = (env.robot_base[:2] - handle[:2]) / np.linalg.norm(env.robot_base[:2] - handle[:2])
        approach = handle + [*(0.08 * front), 0.0]  # level with the handle, on the robot's side of it
        return [(approach, -1, 0), (handle, -1, 2), (handle, 1, 8)]

    def goal_reached(self, env: RobosuiteGoalEnv) -> bool:
        """Whether the solver's run produced the kind of state the task asks for."""
        obj, table = env.objects(), env.suite.table_offset[2] if hasattr(env.suite, "table_offset") else 0.0
        if self.task == "robosuite_lift":
            return bool(obj[2] > table + 0.1)
        if self.task == "robosuite_door":
            return bool(obj[0] > 0.3)  # robosuite's own success threshold
        a, b = obj[:3], obj[3:6]
        return bool(np.linalg.norm(a[:2] - b[:2]) < 0.02 and 0.03 < a[2] - b[2] < 0.06)

    def action(self, env: RobosuiteGoalEnv) -> np.ndarray:
        if self.waypoints is None:
            self.waypoints = self._plan(env)
        eef = env.eef()
        if self.phase < len(self.waypoints):
            target, grip, hold = self.waypoints[self.phase]
            # a waypoint is reached when close, or when contact stops the arm short of it (the door handle)
            self.stalled = self.stalled + 1 if np.linalg.norm(eef - self.last_eef) < 0.001 else 0
            if np.linalg.norm(target - eef) < 0.01 or self.stalled >= 5:
                self.wait += 1
                if self.wait > hold:
                    self.phase, self.wait, self.stalled = self.phase + 1, 0, 0
            move = np.clip((target - eef) * self.GAIN, -1, 1)
        elif self.task == "robosuite_door" and env.objects()[0] < self.DOOR_OPEN:
            move, grip = self._pull(env), 1
        else:
            move, grip = np.zeros(3), self.waypoints[-1][1]
        self.last_eef = eef
        action = np.concatenate([move, np.zeros(3), [grip]])
        if self.noise:
            action[:3] += self.rng.normal(0, self.noise, 3)
        return np.clip(action, -1, 1).astype(np.float32)

    @staticmethod
    def _pull(env: RobosuiteGoalEnv) -> np.ndarray:
        """Along the handle's circle about the hinge, the way that brings it towards the robot."""
        hinge = env.data.xanchor[env.model.joint(env.suite.door.joints[0]).id]
        radial = env.eef()[:2] - hinge[:2]
        radial /= max(np.linalg.norm(radial), 1e-6)
        tangent = np.array([radial[1], -radial[0]])
        if tangent @ (env.robot_base[:2] - env.eef()[:2]) < 0:
            tangent = -tangent
        return np.array([*(0.5 * tangent), 0.0])


class NoisySolverPolicy:
    """Offline data: the solver with Gaussian noise, stopped after a random number of phases and followed by
    reaching moves to random points, so trajectories show parts of the task rather than all of it."""

    def __init__(self, noise: float):
        self.noise = noise

    def reset(self, env: RobosuiteGoalEnv, rng: np.random.Generator) -> None:
        self.solver = ScriptedSolver(env.task, self.noise, rng)
        self.stop_phase = int(rng.integers(1, 5))
        self.target = None

    def select_action(self, obs: dict, env: RobosuiteGoalEnv, rng: np.random.Generator) -> np.ndarray:
        if self.solver.phase < self.stop_phase:
            return self.solver.action(env)
        if self.target is None or np.linalg.norm(self.target - env.eef()) < 0.02:
            self.target = env.eef() + rng.uniform([-0.15, -0.15, -0.05], [0.15, 0.15, 0.1])
        move = np.clip((self.target - env.eef()) * ScriptedSolver.GAIN, -1, 1) + rng.normal(0, self.noise, 3)
        return np.clip(np.concatenate([move, np.zeros(3), [rng.choice([-1.0, 1.0])]]), -1, 1).astype(np.float32)

    def episode_info(self) -> dict[str, list[str]]:
        return {"phases": [str(self.stop_phase)]}


# ---------------------------------------------------------------------------------------- crl.tasks protocol
def task_options(task_cfg: DictConfig) -> dict[str, Any]:
    return check_options(dict(OmegaConf.to_container(task_cfg.options, resolve=True)))


def make_env(task_cfg: DictConfig, obs: str | None = None) -> RobosuiteGoalEnv:
    obs = obs or observation_kind(task_cfg)
    return RobosuiteGoalEnv(task_cfg.name, obs, task_cfg.image_size, task_cfg.horizon, task_cfg.num_eval_goals,
                            **task_options(task_cfg))


def collect(task_cfg: DictConfig, out: str | Path, overwrite: bool = False, progress: bool = True) -> Path:
    c = task_cfg.collect
    return collect_dataset(  # partials of module-level classes: picklable for the spawned workers
        out, task=task_cfg.name,
        env_factory=functools.partial(RobosuiteGoalEnv, task_cfg.name, "image", task_cfg.image_size,
                                      **task_options(task_cfg)),
        policy_factory=functools.partial(NoisySolverPolicy, c.action_noise), seed=c.seed, workers=c.workers,
        overwrite=overwrite, progress=progress, **episode_sizes(c),
        collection={"policy": "NoisySolverPolicy", "key": collection_key(task_cfg),
                    **OmegaConf.to_container(c, resolve=True), "options": task_options(task_cfg)},
    )


def make_env_from_kwargs(task: str, obs: str = "image", image_size: int = 48, **kwargs: Any) -> RobosuiteGoalEnv:
    return RobosuiteGoalEnv(task, obs, image_size, **kwargs)
