"""Scripted primitives with access to object state: reach, pick (grasp + lift), place, push the block, open and
close the drawer. Each plans a short list of end-effector waypoints from the scene state at its start; a
`WaypointFollower` turns waypoints into normalised 5-D task actions `[dx, dy, dz, dyaw, gripper]`.

Primitives are the parts from which the offline data (`MixedDataPolicy`, one or two primitives per trajectory) and
the multi-stage `Oracle` (all stages of a task, noise-free) are built.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from tasks.tabletop.scene import (
    BLOCK_HALF,
    CUBE_HALF,
    CUBE_IN_HAND,
    DRAWER_FLOOR_Z,
    DRAWER_FRONT_Y,
    DRAWER_TRAVEL,
    DRAWER_X,
    TASK_WORKSPACE,
    TRAY_DEPTH,
    SceneState,
    handle_position,
)

CLEAR_Z = 0.14  # travel height: a held cube clears the drawer walls (0.075 m)
GRASP_Z = CUBE_HALF + 0.011  # end effector when the finger pads straddle a cube resting on a surface
PUSH_Z = 0.032  # end effector when the closed fingers push the block low down
HANDLE_EE_Z = 0.047  # end effector when the fingertips hook under the handle bar's bottom edge
FINGER_HALF_X = 0.016  # closed fingers' half extent along x (they spread along y)
FINGER_HALF_Y = 0.02  # closed fingers' half extent along y
HANDLE_HALF_THICKNESS = 0.005
GAP_CENTRE = 0.0325  # behind the handle bar: midway between the bar (back face) and the drawer front


@dataclass(frozen=True)
class Waypoint:
    pos: np.ndarray  # end-effector target, metres
    gripper: float  # 1 open, 0 closed
    tol: float = 0.006  # reached when this close ...
    hold: int = 0  # ... and after this many steps at the waypoint (lets the fingers close or open)
    timeout: int = 40  # give up on the waypoint after this many steps (something blocks the arm)


class Primitive(ABC):
    """A named behaviour: waypoints from the scene state at its start, and a test of its sub-goal."""

    name = "primitive"

    @abstractmethod
    def plan(self, state: SceneState) -> list[Waypoint]:
        """The end-effector waypoints, planned from the scene state at the primitive's start."""

    @abstractmethod
    def achieved(self, start: SceneState, state: SceneState) -> bool:
        """Whether the primitive's sub-goal holds in `state`, given the state it started from."""


@dataclass
class Reach(Primitive):
    target: np.ndarray
    name = "reach"

    def plan(self, state: SceneState) -> list[Waypoint]:
        return [Waypoint(np.asarray(self.target, float), state.gripper > 0.5)]

    def achieved(self, start: SceneState, state: SceneState) -> bool:
        return bool(np.linalg.norm(state.ee - self.target) < 0.01)


@dataclass
class Pick(Primitive):
    """Grasp the cube from above and lift it to `lift_z`."""

    lift_z: float = CLEAR_Z
    name = "pick"

    def plan(self, state: SceneState) -> list[Waypoint]:
        c = state.cube
        return [Waypoint(np.array([c[0], c[1], CLEAR_Z]), 1.0, tol=0.01),
                Waypoint(np.array([c[0], c[1], c[2] - CUBE_HALF + GRASP_Z]), 1.0, tol=0.004),
                Waypoint(np.array([c[0], c[1], c[2] - CUBE_HALF + GRASP_Z]), 0.0, hold=3),
                Waypoint(np.array([c[0], c[1], self.lift_z]), 0.0, tol=0.01)]

    def achieved(self, start: SceneState, state: SceneState) -> bool:
        return bool(state.cube[2] > start.cube[2] + 0.05 and np.linalg.norm(state.cube - state.ee - CUBE_IN_HAND)
                    < 0.02)


@dataclass
class Place(Primitive):
    """Carry the held cube above `target` (the cube's resting centre), lower it, release, and retreat upward."""

    target: np.ndarray
    name = "place"

    def plan(self, state: SceneState) -> list[Waypoint]:
        t = np.asarray(self.target, float)
        release = np.array([t[0], t[1], t[2] - CUBE_HALF + GRASP_Z + 0.004])
        return [Waypoint(np.array([state.ee[0], state.ee[1], CLEAR_Z]), 0.0, tol=0.015),
                Waypoint(np.array([t[0], t[1], CLEAR_Z]), 0.0, tol=0.008),
                Waypoint(release, 0.0, tol=0.005),
                Waypoint(release, 1.0, hold=3),
                Waypoint(np.array([t[0], t[1], CLEAR_Z]), 1.0, tol=0.015)]

    def achieved(self, start: SceneState, state: SceneState) -> bool:
        return bool(np.linalg.norm(state.cube - self.target) < 0.03)


@dataclass
class PushBlock(Primitive):
    """Put the closed fingers behind the block and push it in a straight line to `target` (x, y)."""

    target: np.ndarray
    name = "push_block"

    def plan(self, state: SceneState) -> list[Waypoint]:
        start, goal = state.block[:2], np.asarray(self.target, float)[:2]
        direction = (goal - start) / max(np.linalg.norm(goal - start), 1e-6)
        # the contact point of the fingers' outline, which is wider along y than along x
        reach = BLOCK_HALF + 0.006 + abs(direction[0]) * FINGER_HALF_X + abs(direction[1]) * FINGER_HALF_Y
        behind, done = start - reach * direction, goal - reach * direction
        return [Waypoint(np.array([*behind, CLEAR_Z]), 0.0, tol=0.01),
                Waypoint(np.array([*behind, PUSH_Z]), 0.0, tol=0.005),
                Waypoint(np.array([*done, PUSH_Z]), 0.0, tol=0.004, timeout=60),
                Waypoint(np.array([*(done - 0.02 * direction), CLEAR_Z]), 0.0, tol=0.015)]

    def achieved(self, start: SceneState, state: SceneState) -> bool:
        return bool(np.linalg.norm(state.block[:2] - np.asarray(self.target)[:2]) < 0.03)


@dataclass
class OpenDrawer(Primitive):
    """Hook the closed fingers behind the handle bar and pull the drawer out to opening `target`."""

    target: float
    name = "open_drawer"

    def plan(self, state: SceneState) -> list[Waypoint]:
        h = handle_position(state.drawer)
        gap = h[1] + GAP_CENTRE
        end = gap - (self.target - state.drawer) - 0.004  # a little further: the drawer lags the fingers
        return [Waypoint(np.array([h[0], gap, CLEAR_Z]), 0.0, tol=0.006),
                Waypoint(np.array([h[0], gap, HANDLE_EE_Z]), 0.0, tol=0.004),
                Waypoint(np.array([h[0], end, HANDLE_EE_Z]), 0.0, tol=0.004, timeout=60),
                Waypoint(np.array([h[0], end, CLEAR_Z]), 0.0, tol=0.015)]

    def achieved(self, start: SceneState, state: SceneState) -> bool:
        return bool(abs(state.drawer - self.target) < 0.02)


@dataclass
class CloseDrawer(Primitive):
    """Lower the closed fingers in front of the handle bar and push the drawer in to opening `target`."""

    target: float
    name = "close_drawer"

    def plan(self, state: SceneState) -> list[Waypoint]:
        h = handle_position(state.drawer)
        contact = HANDLE_HALF_THICKNESS + FINGER_HALF_Y + 0.006
        front = h[1] - contact
        end = front + (state.drawer - self.target) + 0.004
        return [Waypoint(np.array([h[0], front, CLEAR_Z]), 0.0, tol=0.006),
                Waypoint(np.array([h[0], front, HANDLE_EE_Z]), 0.0, tol=0.004),
                Waypoint(np.array([h[0], end, HANDLE_EE_Z]), 0.0, tol=0.004, timeout=60),
                Waypoint(np.array([h[0], end - 0.01, CLEAR_Z]), 0.0, tol=0.015)]

    def achieved(self, start: SceneState, state: SceneState) -> bool:
        return bool(abs(state.drawer - self.target) < 0.02)


# ------------------------------------------------------------------------------------------------- execution
class WaypointFollower:
    """Proportional end-effector control towards the current waypoint, in normalised task actions.

    Bridge deltas add to the *commanded* pose, so the step is computed from the commanded position: computing it
    from the measured one would add the servo's lag under contact (pushing, pulling) to the command at every step
    and overshoot. A waypoint counts as reached when the commanded position is within its tolerance.
    """

    def __init__(self, max_translation: float, max_yaw: float):
        self.max_translation, self.max_yaw = max_translation, max_yaw
        self.waypoints: list[Waypoint] = []
        self.index = self.steps = 0

    def start(self, waypoints: list[Waypoint]) -> None:
        self.waypoints, self.index, self.steps = list(waypoints), 0, 0

    @property
    def done(self) -> bool:
        return self.index >= len(self.waypoints)

    def act(self, state: SceneState, command: np.ndarray) -> np.ndarray:
        """Action towards the current waypoint (the last one once done), from the commanded end-effector position;
        advances when the waypoint is reached."""
        if not self.done:
            wp = self.waypoints[self.index]
            self.steps += 1
            close = np.linalg.norm(wp.pos - command) < wp.tol
            if (close and self.steps > wp.hold) or self.steps >= wp.timeout:
                self.index, self.steps = self.index + 1, 0
        wp = self.waypoints[min(self.index, len(self.waypoints) - 1)]
        target = np.clip(wp.pos, TASK_WORKSPACE[0], TASK_WORKSPACE[1])
        move = np.clip((target - command) / self.max_translation, -1.0, 1.0)
        turn = np.clip(-state.yaw / self.max_yaw, -1.0, 1.0)  # keep the fingers square to the scene
        return np.array([*move, turn, 2.0 * wp.gripper - 1.0])


class PlanPolicy:
    """Runs a list of primitives one after another; each plans from the state at its start."""

    def __init__(self, primitives: list[Primitive], max_translation: float, max_yaw: float, noise: float = 0.0):
        self.primitives, self.noise = list(primitives), noise
        self.follower = WaypointFollower(max_translation, max_yaw)
        self.current = -1
        self.starts: list[SceneState] = []

    @property
    def done(self) -> bool:
        return self.current >= len(self.primitives) - 1 and self.follower.done

    def act(self, state: SceneState, command: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """The next action, from the scene state and the arm's commanded end-effector position."""
        while self.follower.done and self.current < len(self.primitives) - 1:
            self.current += 1
            self.starts.append(state)
            self.follower.start(self.primitives[self.current].plan(state))
        action = self.follower.act(state, command)
        if self.noise and rng is not None:
            action[:4] += rng.normal(0.0, self.noise, 4)
        return np.clip(action, -1.0, 1.0).astype(np.float32)


# ------------------------------------------------------------------------------------------------ placements
TABLE_REGION = np.array([[0.17, -0.22], [0.43, 0.02]])  # free table area in front of the drawer's path
DRAWER_INSIDE = np.array([DRAWER_X, DRAWER_FRONT_Y + TRAY_DEPTH / 2])  # tray floor centre when closed; moves -y


DRAWER_SPOT_SPREAD = np.array([0.03, 0.008])  # the open fingers (0.084 m along y) must clear the tray's walls


def cube_in_drawer(drawer: float, rng: np.random.Generator) -> np.ndarray:
    """A random resting place of the cube on the tray's floor."""
    offset = rng.uniform(-DRAWER_SPOT_SPREAD, DRAWER_SPOT_SPREAD)
    return np.array([DRAWER_INSIDE[0] + offset[0], DRAWER_INSIDE[1] - drawer + offset[1], DRAWER_FLOOR_Z + CUBE_HALF])


def random_arm(rng: np.random.Generator) -> np.ndarray:
    """An end-effector position clear of everything: fingertips above the drawer walls, open fingers short of
    the cabinet (y > 0.16)."""
    return rng.uniform([0.18, -0.15, 0.1], [0.42, 0.1, 0.16])


def drawer_fully(rng: np.random.Generator, open_: bool) -> float:
    return float(rng.uniform(0.1, DRAWER_TRAVEL) if open_ else rng.uniform(0.0, 0.01))
