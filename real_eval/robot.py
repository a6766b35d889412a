"""A small robot interface with safety built in, and two implementations here: the simulated WidowX and a replay of
recorded episodes. The client of the Bridge robot's server is `real_eval.widowx_remote.WidowXClient`.

    with SimRobot(image_size=128) as robot:
        obs = robot.reset()                      # {"image": uint8 (H, W, 3), "state": (7,) full_state}
        sent = robot.send_action(action)         # the action actually sent, after safety clipping

Safety (`SafetyLimits`): per-step limits (Bridge's +-0.05 m, +-0.25 rad unless tighter), a workspace that the
commanded position never leaves (the translation is shortened so the next target stays inside), the gripper in
[0, 1], and a step budget after which `send_action` refuses. Hardware code never imports policies.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tasks.widowx import BRIDGE_START_STATE, BRIDGE_WORKSPACE, MAX_ROTATION, MAX_TRANSLATION


class SafetyStop(RuntimeError):
    """The robot refused to go on (step budget spent, or a remote robot that does not answer)."""


@dataclass
class SafetyLimits:
    max_translation: float = MAX_TRANSLATION  # metres per step and axis
    max_rotation: float = MAX_ROTATION  # radians per step and axis
    workspace: np.ndarray = field(default_factory=lambda: BRIDGE_WORKSPACE.copy())  # xyz low / high
    max_steps: int = 120  # the real-robot evaluation's episode length

    def clip(self, action: np.ndarray, state: np.ndarray) -> np.ndarray:
        """The action made safe from `state` (the current full_state): step limits, then the workspace."""
        a = np.asarray(action, np.float64).reshape(7).copy()
        if not np.all(np.isfinite(a)):
            raise SafetyStop(f"refusing a non-finite action {a.tolist()}")
        a[:3] = np.clip(a[:3], -self.max_translation, self.max_translation)
        a[3:6] = np.clip(a[3:6], -self.max_rotation, self.max_rotation)
        a[6] = np.clip(a[6], 0.0, 1.0)
        target = np.clip(state[:3] + a[:3], self.workspace[0], self.workspace[1])
        a[:3] = target - state[:3]
        return a


class Robot(ABC):
    """connect / reset / get_observation / send_action / stop / disconnect; a context manager."""

    def __init__(self, safety: SafetyLimits | None = None):
        self.safety = safety or SafetyLimits()
        self.steps = 0
        self._state = BRIDGE_START_STATE.copy()

    def __enter__(self) -> Robot:
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.stop()
        finally:
            self.disconnect()

    def connect(self) -> None:  # noqa: B027  (most robots need no connection step)
        """Open the connection (a no-op for local robots)."""

    def disconnect(self) -> None:  # noqa: B027
        """Close the connection (a no-op for local robots)."""

    def reset(self) -> dict[str, np.ndarray]:
        self.steps = 0
        obs = self._reset()
        self._state = obs["state"]
        return obs

    def get_observation(self) -> dict[str, np.ndarray]:
        obs = self._observe()
        self._state = obs["state"]
        return obs

    def send_action(self, action: np.ndarray) -> np.ndarray:
        if self.steps >= self.safety.max_steps:
            raise SafetyStop(f"step budget of {self.safety.max_steps} spent; reset() to start a new episode")
        safe = self.safety.clip(action, self._state)
        self._send(safe)
        self.steps += 1
        return safe

    @abstractmethod
    def _reset(self) -> dict[str, np.ndarray]:
        """Move to the start pose; the first observation."""

    @abstractmethod
    def _observe(self) -> dict[str, np.ndarray]:
        """{"image": uint8 (H, W, 3), "state": (7,)}."""

    @abstractmethod
    def _send(self, action: np.ndarray) -> None:
        """Execute an already safe action."""

    @abstractmethod
    def stop(self) -> None:
        """Stop moving now (called on Ctrl-C, errors and exit)."""


class SimRobot(Robot):
    """The simulated WidowX in the tabletop scene (`real_eval.bridge_task.BridgeSimEnv`)."""

    def __init__(self, image_size: int = 128, goal_index: int | None = None, safety: SafetyLimits | None = None):
        super().__init__(safety)
        from real_eval.bridge_task import BridgeSimEnv

        self.env = BridgeSimEnv("image", image_size, num_eval_goals=max(1, (goal_index or 0) + 1))
        self.goal_index = goal_index

    def _reset(self):
        options = {} if self.goal_index is None else {"goal_index": self.goal_index}
        obs, _ = self.env.reset(seed=0, options=options)
        return {"image": obs["image"], "state": obs["state"].astype(np.float64)}

    def _observe(self):
        return {"image": self.env.render(), "state": self.env.scene.arm.full_state()}

    def _send(self, action):
        self.env.step(action)

    def stop(self) -> None:
        self.env.scene.arm.target = self.env.scene.arm.pose()  # hold where it is

    def disconnect(self) -> None:
        self.env.close()


class ReplayRobot(Robot):
    """Serves a recorded raw Bridge episode: observation t, then t + 1 after each action (recorded in `sent`)."""

    def __init__(self, folder: str | Path, image_size: int = 128, safety: SafetyLimits | None = None):
        from real_eval.bridge import read_raw

        self.traj = read_raw(folder, image_size)
        super().__init__(safety or SafetyLimits(max_steps=len(self.traj.actions)))
        self.t, self.sent = 0, []

    def _reset(self):
        self.t, self.sent = 0, []
        return self._observe()

    def _observe(self):
        return {"image": self.traj.images[self.t], "state": self.traj.states[self.t].astype(np.float64)}

    def _send(self, action):
        self.sent.append(action)
        self.t = min(self.t + 1, len(self.traj.images) - 1)

    def stop(self) -> None:
        pass  # nothing moves
