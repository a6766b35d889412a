"""The tabletop scene: the WidowX 250 on a table with a drawer cabinet, a green push block and a red cube.

World frame = robot base frame (x forward, y left, z up), table top at z = 0. The drawer slides out along -y,
towards the workspace centre; its U-shaped handle leaves a gap between bar and drawer front into which the
gripper's fingers fit, so a down-pointing gripper can pull the drawer open and push it closed.

`Scene` owns the model, the data, the arm controller and the renderer, and reads and writes the scene's
object-level state (`SceneState`) that tasks sample, compare and render as goals.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import mujoco  # tasks/__init__.py has chosen the EGL backend
import numpy as np

from tasks.rendering import offscreen_renderer
from tasks.widowx import BridgeController, arm_mjcf

# geometry, metres (see the module docstring); tasks and primitives read these, never literals
DRAWER_X = 0.33  # centre of the cabinet and drawer along x
DRAWER_FRONT_Y = 0.155  # outer face of the closed drawer's front wall
DRAWER_TRAVEL = 0.12  # fully open
HANDLE_STANDOFF = 0.06  # handle bar centre, in front of the drawer face
HANDLE_Z = 0.045
DRAWER_FLOOR_Z = 0.025  # top of the tray's floor
TRAY_DEPTH = 0.12  # along y; its inside (0.11 m) must take the open fingers (0.084 m)
BLOCK_HALF = 0.0225  # push block, a cube
CUBE_HALF = 0.015  # pickable cube
GRIPPER_DOWN = np.array([0.0, np.pi / 2, 0.0])  # roll, pitch, yaw of a gripper pointing at the table
TASK_WORKSPACE = np.array([[0.12, -0.26, 0.024], [0.46, 0.24, 0.20]])  # end-effector target bounds


@dataclass(frozen=True)
class SceneState:
    """Everything a task's start, goal and success test talk about."""

    ee: np.ndarray  # (3,) end-effector position
    yaw: float  # gripper rotation about the vertical
    gripper: float  # 0 closed .. 1 open
    drawer: float  # opening, 0 (closed) .. DRAWER_TRAVEL
    block: np.ndarray  # (3,) push-block centre
    cube: np.ndarray  # (3,) pickable-cube centre

    def vector(self) -> np.ndarray:
        """The 12-D state observation: ee (3), yaw, gripper, drawer, block (3), cube (3)."""
        return np.concatenate([self.ee, [self.yaw, self.gripper, self.drawer], self.block, self.cube]).astype(
            np.float32)

    @classmethod
    def from_vector(cls, v: np.ndarray) -> SceneState:
        v = np.asarray(v, float)
        part = {name: v[where] for name, where in STATE_PARTS.items()}
        return cls(part["ee"].copy(), float(part["yaw"][0]), float(part["gripper"][0]), float(part["drawer"][0]),
                   part["block"].copy(), part["cube"].copy())

    def with_(self, **changes) -> SceneState:
        return replace(self, **changes)

    @property
    def handle(self) -> np.ndarray:
        return handle_position(self.drawer)


STATE_DIM = 12
# where each field lies in `SceneState.vector()`, for code that reads state observations by part
STATE_PARTS = {"ee": slice(0, 3), "yaw": slice(3, 4), "gripper": slice(4, 5), "drawer": slice(5, 6),
               "block": slice(6, 9), "cube": slice(9, 12)}
CUBE_IN_HAND = np.array([0.0, 0.0, -0.008])  # cube centre relative to the end effector when held


def handle_position(drawer: float) -> np.ndarray:
    return np.array([DRAWER_X, DRAWER_FRONT_Y - HANDLE_STANDOFF - drawer, HANDLE_Z])


def _lookat_xyaxes(eye: np.ndarray, target: np.ndarray) -> str:
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0, 0, 1])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return " ".join(f"{v:.4f}" for v in (*right, *up))


def scene_xml() -> str:
    arm = arm_mjcf()
    fy, t = DRAWER_FRONT_Y, 0.005  # wall half-thickness
    cab_y0, cab_y1, cab_hx, cab_h = fy + 0.012, fy + TRAY_DEPTH + 0.012, 0.085, 0.105
    side = f'size="{t} {(cab_y1 - cab_y0) / 2} {cab_h / 2}"'  # the cabinet's side walls
    tray_hx, tray_depth, wall_lo, wall_hi = 0.075, TRAY_DEPTH, 0.008, 0.075  # the tray clears the table
    wall_hz, wall_z = (wall_hi - wall_lo) / 2, (wall_hi + wall_lo) / 2
    bar_y = fy - HANDLE_STANDOFF
    eye = np.array([0.66, -0.36, 0.40])
    camera = _lookat_xyaxes(eye, np.array([0.29, 0.0, 0.03]))
    return f"""
<mujoco model="widowx_tabletop">
  {arm['compiler']}
  <option timestep="0.004" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="640" offheight="640"/>
  </visual>
  <default>
    {arm['default']}
    <default class="scene"><geom contype="1" conaffinity="1" condim="3" friction=".8 .01 .001"/></default>
  </default>
  <asset>
    <texture name="wood" type="2d" builtin="checker" rgb1=".68 .58 .45" rgb2=".62 .52 .40" width="64" height="64"/>
    <material name="table" texture="wood" texrepeat="6 6"/>
  </asset>
  <worldbody>
    <light pos="0.3 -0.2 1.2" dir="0 0.15 -1" directional="true" diffuse=".75 .75 .75" ambient=".35 .35 .35"/>
    <camera name="front" pos="{eye[0]} {eye[1]} {eye[2]}" xyaxes="{camera}" fovy="45"/>
    <camera name="top" pos="0.30 0.0 0.85" xyaxes="0 -1 0 1 0 0" fovy="45"/>
    <geom name="table" type="box" size=".42 .42 .02" pos=".28 0 -.02" material="table" class="scene"/>
    {arm['worldbody']}
    <body name="cabinet" pos="{DRAWER_X} 0 0">
      <geom type="box" size="{cab_hx} {(cab_y1 - cab_y0) / 2} {t}" pos="0 {(cab_y0 + cab_y1) / 2} {cab_h - t}"
            rgba=".55 .35 .2 1" class="scene"/>
      <geom type="box" size="{cab_hx} {t} {cab_h / 2}" pos="0 {cab_y1} {cab_h / 2}" rgba=".55 .35 .2 1" class="scene"/>
      <geom type="box" {side} pos="{-cab_hx} {(cab_y0 + cab_y1) / 2} {cab_h / 2}"
            rgba=".55 .35 .2 1" class="scene"/>
      <geom type="box" {side} pos="{cab_hx} {(cab_y0 + cab_y1) / 2} {cab_h / 2}"
            rgba=".55 .35 .2 1" class="scene"/>
    </body>
    <body name="drawer" pos="{DRAWER_X} 0 0">
      <joint name="drawer" type="slide" axis="0 -1 0" range="0 {DRAWER_TRAVEL}" damping="4" armature=".05"/>
      <inertial pos="0 {fy + tray_depth / 2} .04" mass=".4" diaginertia="1e-3 1e-3 1e-3"/>
      <geom type="box" size="{tray_hx} {tray_depth / 2} {t}" pos="0 {fy + tray_depth / 2} {DRAWER_FLOOR_Z - t}"
            rgba=".8 .65 .45 1" class="scene"/>
      <geom type="box" size="{tray_hx} {t} {wall_hz}" pos="0 {fy + t} {wall_z}" rgba=".8 .65 .45 1" class="scene"/>
      <geom type="box" size="{tray_hx} {t} {wall_hz}" pos="0 {fy + tray_depth - t} {wall_z}"
            rgba=".8 .65 .45 1" class="scene"/>
      <geom type="box" size="{t} {tray_depth / 2} {wall_hz}" pos="{-tray_hx} {fy + tray_depth / 2} {wall_z}"
            rgba=".8 .65 .45 1" class="scene"/>
      <geom type="box" size="{t} {tray_depth / 2} {wall_hz}" pos="{tray_hx} {fy + tray_depth / 2} {wall_z}"
            rgba=".8 .65 .45 1" class="scene"/>
      <geom name="handle" type="box" size=".05 {t} .008" pos="0 {bar_y} {HANDLE_Z}" rgba=".2 .2 .7 1" class="scene"/>
      <geom type="box" size=".006 {(fy - bar_y) / 2} .006" pos="-.044 {(fy + bar_y) / 2} {HANDLE_Z}" rgba=".2 .2 .7 1"
            class="scene"/>
      <geom type="box" size=".006 {(fy - bar_y) / 2} .006" pos=".044 {(fy + bar_y) / 2} {HANDLE_Z}" rgba=".2 .2 .7 1"
            class="scene"/>
    </body>
    <body name="block" pos=".2 -.1 {BLOCK_HALF}">
      <freejoint name="block"/>
      <geom type="box" size="{BLOCK_HALF} {BLOCK_HALF} {BLOCK_HALF}" mass=".15" rgba=".15 .7 .2 1" class="scene"
            friction=".5 .01 .001"/>
    </body>
    <body name="cube" pos=".3 -.15 {CUBE_HALF}">
      <freejoint name="cube"/>
      <geom type="box" size="{CUBE_HALF} {CUBE_HALF} {CUBE_HALF}" mass=".03" rgba=".85 .15 .15 1" class="scene"
            friction="1.5 .02 .002"/>
    </body>
  </worldbody>
  <contact><exclude body1="cabinet" body2="drawer"/></contact>
  <actuator>{arm['actuator']}</actuator>
  <equality>{arm['equality']}</equality>
</mujoco>
"""


class Scene:
    """Model, data, arm controller and renderer of the tabletop scene."""

    def __init__(self, image_size: int = 48, camera: str = "front", control_dt: float = 0.2, supersample: int = 1):
        self.model = mujoco.MjModel.from_xml_string(scene_xml())
        self.data = mujoco.MjData(self.model)
        self.arm = BridgeController(self.model, self.data, workspace=TASK_WORKSPACE)
        self.substeps = max(1, round(control_dt / self.model.opt.timestep))
        self.image_size, self.supersample = image_size, supersample
        size = image_size * supersample
        if size > self.model.vis.global_.offwidth:
            raise ValueError(f"task.options.supersample: {supersample} x image_size {image_size} = {size} px exceeds "
                             f"the scene's {self.model.vis.global_.offwidth} px offscreen buffer")
        self.renderer = offscreen_renderer(self.model, size, size) if image_size else None
        self.camera = self.model.camera(camera).id
        self._drawer_q = self.model.joint("drawer").qposadr[0]
        self._block_q = self.model.joint("block").qposadr[0]
        self._cube_q = self.model.joint("cube").qposadr[0]
        self._block_v = self.model.joint("block").dofadr[0]
        self._cube_v = self.model.joint("cube").dofadr[0]

    # ------------------------------------------------------------------------------------------ state
    def state(self) -> SceneState:
        q, pose = self.data.qpos, self.arm.pose()
        yaw = float(np.arctan2(-pose.rot[0, 1], pose.rot[1, 1]))  # finger axis heading; robust when pointing down
        return SceneState(pose.pos, yaw, self.arm.gripper_opening(), float(q[self._drawer_q]),
                          q[self._block_q:self._block_q + 3].copy(), q[self._cube_q:self._cube_q + 3].copy())

    def set_state(self, s: SceneState, cube_in_hand: bool = False, settle_steps: int = 0) -> None:
        """Teleport arm and objects to `s` (objects upright, at rest). With `cube_in_hand` the cube is put
        between the closed fingers instead (its position in `s` is ignored). `settle_steps` physics steps follow."""
        mujoco.mj_resetData(self.model, self.data)
        q = self.data.qpos
        q[self._drawer_q] = s.drawer
        q[self._block_q:self._block_q + 7] = [*s.block, 1, 0, 0, 0]
        cube = s.ee + CUBE_IN_HAND if cube_in_hand else s.cube
        turn = s.yaw / 2 if cube_in_hand else 0.0  # a held cube is square to the fingers
        q[self._cube_q:self._cube_q + 7] = [*cube, np.cos(turn), 0, 0, np.sin(turn)]
        self.arm.reset_to(s.ee, GRIPPER_DOWN + np.array([0, 0, s.yaw]), 0.0 if cube_in_hand else s.gripper)
        if cube_in_hand:  # fingers touching the cube's faces; the closed command then squeezes it
            q[self.arm.finger_qpos] = CUBE_HALF + 0.005
        for _ in range(settle_steps):
            mujoco.mj_step(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)

    def step(self, bridge_action: np.ndarray) -> np.ndarray:
        """One control period: the Bridge action through the controller, then physics."""
        return self.arm.step(bridge_action, self.substeps)

    def render(self) -> np.ndarray:
        """The camera image at `image_size`; with `supersample` k > 1, rendered at k times the size and
        area-averaged over k x k blocks, an antialiased image (edges of thin parts such as the handle blend with
        the background instead of flickering in and out of single pixels as things move)."""
        self.renderer.update_scene(self.data, camera=self.camera)
        image = self.renderer.render()
        k = self.supersample
        if k == 1:
            return image.copy()
        n = self.image_size
        return np.rint(image.reshape(n, k, n, k, 3).mean(axis=(1, 3), dtype=np.float32)).astype(np.uint8)

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
