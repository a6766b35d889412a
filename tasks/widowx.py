"""A simulated WidowX 250 6-DOF arm and its Bridge-convention controller, shared by `tasks/` and `real_eval/`.

The model is written from primitive geometry with the real kinematic chain and joint limits (Menagerie's
`trossen_wx250s`, see docs/bridge.md); it carries an `ee` site at the Bridge end-effector
frame (`ee_gripper_link`, 0.09 m beyond `gripper_link`). `arm_mjcf()` returns MJCF fragments that a scene embeds.

`BridgeController` executes Bridge actions `[dx, dy, dz, droll, dpitch, dyaw, gripper]`: the deltas are clipped to
+-0.05 m / +-0.25 rad and applied to the previously *commanded* target pose (not the measured one), rotations about
world axes at the end-effector position, the position is clipped to the workspace, the gripper is absolute in [0, 1]
(0 closed, 1 open). Inverse kinematics is damped least squares on MuJoCo's site Jacobians, solved on a scratch
`MjData` so the simulation is never disturbed; the result becomes the arm's position-servo targets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

ARM_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")
FINGER_RANGE = (0.015, 0.037)  # metres per finger, closed .. open
MAX_TRANSLATION = 0.05  # Bridge action limits, per step
MAX_ROTATION = 0.25
BRIDGE_WORKSPACE = np.array([[0.1, -0.15, -0.1], [0.45, 0.25, 0.18]])  # xyz low / high, robot base frame
BRIDGE_START_STATE = np.array([0.3, 0.0, 0.15, 0.0, 0.0, 0.0, 1.0])
NEUTRAL_JOINTS = np.array([-0.132, -0.762, 0.445, -0.020, 1.756, -0.160])
EE_OFFSET = 0.09  # ee_gripper_link beyond gripper_link, metres

# (body, offset from parent, joint, axis, range) of Menagerie's trossen_wx250s
_CHAIN = (
    ("shoulder_link", (0, 0, 0.072), "waist", "0 0 1", (-3.14158, 3.14158)),
    ("upper_arm_link", (0, 0, 0.03865), "shoulder", "0 1 0", (-1.88496, 1.98968)),
    ("upper_forearm_link", (0.04975, 0, 0.25), "elbow", "0 1 0", (-2.14675, 1.6057)),
    ("lower_forearm_link", (0.175, 0, 0), "forearm_roll", "1 0 0", (-3.14158, 3.14158)),
    ("wrist_link", (0.075, 0, 0), "wrist_angle", "0 1 0", (-1.74533, 2.14675)),
    ("gripper_link", (0.065, 0, 0), "wrist_rotate", "1 0 0", (-3.14158, 3.14158)),
)
# a capsule from each body's origin to its child's, so the arm looks like the chain it is
_LINK_GEOMS = {
    "shoulder_link": '<geom type="cylinder" size=".04 .02" pos="0 0 .02" rgba=".15 .15 .15 1"/>',
    "upper_arm_link": '<geom type="capsule" fromto="0 0 0 .04975 0 .25" size=".022" rgba=".15 .15 .15 1"/>',
    "upper_forearm_link": '<geom type="capsule" fromto="0 0 0 .175 0 0" size=".02" rgba=".15 .15 .15 1"/>',
    "lower_forearm_link": '<geom type="capsule" fromto="0 0 0 .075 0 0" size=".018" rgba=".15 .15 .15 1"/>',
    "wrist_link": '<geom type="capsule" fromto="0 0 0 .065 0 0" size=".017" rgba=".2 .2 .2 1"/>',
}


def arm_mjcf(base_pos: tuple[float, float, float] = (0.0, 0.0, 0.0), kp: float = 200.0) -> dict[str, str]:
    """MJCF fragments of the arm: `compiler`, `default`, `worldbody` (its bodies), `actuator` and `equality`.

    Arm links do not collide with anything; the gripper palm and finger pads collide with the scene
    (contype 2, conaffinity 1), never with each other. `gravcomp` stands in for the servos' gravity
    compensation, so the position servos track the commanded joints to within a fraction of a millimetre.
    """
    def chain(i: int) -> str:
        if i == len(_CHAIN):
            return _gripper()
        body, offset, joint, axis, (lo, hi) = _CHAIN[i]
        geom = _LINK_GEOMS.get(body, "")
        # childclass: the links' geoms take the "arm" class too, so they collide with nothing (their own geoms
        # named no class, fell back to the scene's defaults, and touched the table with a contact MuJoCo cannot
        # regularise: the upper arm's reference inverse weight is 0, and the arm blew up)
        return (f'<body name="{body}" pos="{offset[0]} {offset[1]} {offset[2]}" gravcomp="1" childclass="arm">'
                f'<inertial pos="0 0 0" mass=".2" diaginertia="4e-4 4e-4 4e-4"/>'
                f'<joint name="{joint}" axis="{axis}" range="{lo} {hi}" class="arm"/>{geom}{chain(i + 1)}</body>')

    base = (f'<body name="wx250s_base" pos="{base_pos[0]} {base_pos[1]} {base_pos[2]}">'
            '<geom type="box" size=".06 .06 .018" pos="0 0 .018" rgba=".12 .12 .12 1" class="arm_visual"/>'
            f'{chain(0)}</body>')
    actuators = "".join(f'<position name="{j}" joint="{j}" kp="{kp}" dampratio="1" ctrlrange="{lo} {hi}"/>'
                        for (_, _, j, _, (lo, hi)) in _CHAIN)
    lo, hi = FINGER_RANGE
    actuators += (f'<position name="gripper" joint="left_finger" kp="600" dampratio="1" ctrlrange="{lo} {hi}" '
                  'forcerange="-20 20"/>')
    return {
        "compiler": '<compiler angle="radian"/>',  # joint ranges above are radians; MJCF's default is degrees
        "default": ('<default class="arm"><joint damping="0.5" armature="0.01"/>'
                    '<geom contype="0" conaffinity="0" group="1"/></default>'
                    '<default class="arm_visual"><geom contype="0" conaffinity="0"/></default>'
                    '<default class="finger"><geom contype="2" conaffinity="1" condim="4" friction="1.5 .02 .002" '
                    'solref=".005 1" rgba=".3 .3 .3 1"/></default>'),
        "worldbody": base,
        "actuator": actuators,
        "equality": '<joint joint1="right_finger" joint2="left_finger" polycoef="0 1 0 0 0"/>',
    }


def _gripper() -> str:
    lo, hi = FINGER_RANGE
    return (
        '<geom type="box" size=".02 .035 .012" pos=".02 0 0" class="finger"/>'  # palm
        f'<site name="ee" pos="{EE_OFFSET} 0 0" size=".005" rgba="1 0 0 0"/>'
        '<body name="left_finger_link" pos=".066 0 0" gravcomp="1">'
        '<inertial pos="0 0 0" mass=".03" diaginertia="1e-5 1e-5 1e-5"/>'
        f'<joint name="left_finger" type="slide" axis="0 1 0" range="{lo} {hi}" damping="2" armature="0.01"/>'
        '<geom type="box" size=".025 .005 .016" pos=".021 0 0" class="finger"/></body>'
        '<body name="right_finger_link" pos=".066 0 0" gravcomp="1">'
        '<inertial pos="0 0 0" mass=".03" diaginertia="1e-5 1e-5 1e-5"/>'
        f'<joint name="right_finger" type="slide" axis="0 -1 0" range="{lo} {hi}" damping="2" armature="0.01"/>'
        '<geom type="box" size=".025 .005 .016" pos=".021 0 0" class="finger"/></body>'
    )


# ------------------------------------------------------------------------------------------------ rotations
def euler_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """R = Rz(yaw) @ Ry(pitch) @ Rx(roll), the Bridge convention."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def matrix_to_euler(rot: np.ndarray) -> np.ndarray:
    """Inverse of `euler_to_matrix`; at pitch = +-pi/2 (gimbal lock) roll is set to 0 and yaw carries the rest."""
    sp = -rot[2, 0]
    pitch = np.arcsin(np.clip(sp, -1.0, 1.0))
    if abs(sp) < 1 - 1e-6:  # within ~1.4 mrad of straight down, the split of roll and yaw is numerical noise
        return np.array([np.arctan2(rot[2, 1], rot[2, 2]), pitch, np.arctan2(rot[1, 0], rot[0, 0])])
    return np.array([0.0, pitch, np.arctan2(-rot[0, 1], rot[1, 1])])


def _axis_angle_matrix(vec: np.ndarray) -> np.ndarray:
    quat = np.empty(4)
    angle = float(np.linalg.norm(vec))
    mujoco.mju_axisAngle2Quat(quat, vec / angle if angle > 0 else np.array([1.0, 0, 0]), angle)
    mat = np.empty(9)
    mujoco.mju_quat2Mat(mat, quat)
    return mat.reshape(3, 3)


def rotation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """World-frame axis-angle vector that rotates `current` onto `target`."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, (target @ current.T).ravel())
    err = np.empty(3)
    mujoco.mju_quat2Vel(err, quat, 1.0)
    return err


# ------------------------------------------------------------------------------------------------ controller
@dataclass(frozen=True)
class Pose:
    pos: np.ndarray  # (3,) metres, robot base frame
    rot: np.ndarray  # (3, 3)

    @property
    def rpy(self) -> np.ndarray:
        return matrix_to_euler(self.rot)


class BridgeController:
    """Bridge-convention end-effector control of the arm in `model`/`data` (see the module docstring)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, workspace: np.ndarray = BRIDGE_WORKSPACE,
                 ik_iterations: int = 50, ik_damping: float = 1e-3, segments: int = 8, motion_fraction: float = 0.7):
        self.model, self.data = model, data
        self.segments, self.motion_fraction = segments, motion_fraction
        self.workspace = np.asarray(workspace, float)
        self.ik_iterations, self.ik_damping = ik_iterations, ik_damping
        self.site = model.site("ee").id
        self.base = model.body("wx250s_base").id
        joints = [model.joint(j) for j in ARM_JOINTS]
        self.qpos_idx = np.array([j.qposadr[0] for j in joints])
        self.dof_idx = np.array([j.dofadr[0] for j in joints])
        self.limits = np.array([j.range for j in joints])
        self.arm_act = np.array([model.actuator(j).id for j in ARM_JOINTS])
        self.grip_act = model.actuator("gripper").id
        self.finger_qpos = np.array([model.joint(f).qposadr[0] for f in ("left_finger", "right_finger")])
        self.scratch = mujoco.MjData(model)
        self._ik_jac = np.zeros((6, model.nv))  # rows 0-2 position, 3-5 rotation Jacobian of the `ee` site
        self._ik_err, self._ik_step = np.zeros(6), np.zeros(6)
        self._ik_normal = np.zeros((6, 6))
        self._ik_diag = np.diag_indices(6)
        # the arm's dofs as a slice when they are contiguous (they are, in every scene here): a view, not a copy
        contiguous = np.array_equal(self.dof_idx, np.arange(self.dof_idx[0], self.dof_idx[0] + len(self.dof_idx)))
        self._ik_cols = slice(int(self.dof_idx[0]), int(self.dof_idx[-1]) + 1) if contiguous else self.dof_idx
        mujoco.mj_kinematics(model, self.scratch)  # the base is fixed: its frame is known before any mj_forward
        self.base_pos = self.scratch.xpos[self.base].copy()
        self.base_rot = self.scratch.xmat[self.base].reshape(3, 3).copy()
        self.target = self.pose()
        self.gripper = 1.0
        self.joint_target = self.data.qpos[self.qpos_idx].copy()

    # -------------------------------------------------------------------------------------------- frames
    def pose(self, data: mujoco.MjData | None = None) -> Pose:
        """The measured end-effector pose in the robot base frame."""
        data = self.data if data is None else data
        pos = self.base_rot.T @ (data.site_xpos[self.site] - self.base_pos)
        rot = self.base_rot.T @ data.site_xmat[self.site].reshape(3, 3)
        return Pose(pos, rot)

    def gripper_opening(self) -> float:
        """Measured gripper state in [0, 1] (0 closed, 1 open), from the left finger."""
        lo, hi = FINGER_RANGE
        return float(np.clip((self.data.qpos[self.finger_qpos[0]] - lo) / (hi - lo), 0.0, 1.0))

    def full_state(self) -> np.ndarray:
        """Bridge `full_state`: [x, y, z, roll, pitch, yaw, gripper]."""
        pose = self.pose()
        return np.concatenate([pose.pos, pose.rpy, [self.gripper_opening()]])

    # -------------------------------------------------------------------------------------------- commands
    def reset_to(self, pos: np.ndarray, rpy: np.ndarray, gripper: float = 1.0,
                 seed_joints: np.ndarray = NEUTRAL_JOINTS) -> float:
        """Teleport the arm to the pose (joints from IK, zero velocity); returns the IK position error."""
        q, err = self.solve_ik(Pose(np.asarray(pos, float), euler_to_matrix(rpy)), seed_joints)
        self.data.qpos[self.qpos_idx] = q
        self.data.qvel[self.dof_idx] = 0
        width = FINGER_RANGE[0] + np.clip(gripper, 0, 1) * (FINGER_RANGE[1] - FINGER_RANGE[0])
        self.data.qpos[self.finger_qpos] = width
        mujoco.mj_forward(self.model, self.data)
        self.target, self.gripper, self.joint_target = self.pose(), float(np.clip(gripper, 0, 1)), q
        self._write_ctrl()
        return err

    def apply(self, action: np.ndarray) -> np.ndarray:
        """Update the commanded target from one Bridge action; returns the action actually executed (after
        clipping to the step limits and the workspace). `step` applies it and runs the physics."""
        action = np.asarray(action, float)
        delta_pos = np.clip(action[:3], -MAX_TRANSLATION, MAX_TRANSLATION)
        delta_rot = np.clip(action[3:6], -MAX_ROTATION, MAX_ROTATION)
        gripper = float(np.clip(action[6], 0.0, 1.0))
        previous = self.target.pos
        pos = np.clip(previous + delta_pos, self.workspace[0], self.workspace[1])
        rot = euler_to_matrix(delta_rot) @ self.target.rot  # about world axes, at the end-effector position
        self.target, self.gripper = Pose(pos, rot), gripper
        return np.concatenate([pos - previous, delta_rot, [gripper]])

    def step(self, action: np.ndarray, substeps: int) -> np.ndarray:
        """Execute one Bridge action over `substeps` physics steps; returns the executed action.

        The end effector follows the straight line (and the shortest rotation) from the previous target to the
        new one: the servo setpoints are re-solved by IK at `segments` points along it. Jumping to the final
        joint angles at once would let the joint servos trace a curve, swinging the fingers by up to a centimetre
        into whatever is beside the path.
        """
        start = self.target
        executed = self.apply(action)
        end = self.target
        turn = rotation_error(end.rot, start.rot)
        moving = max(1, round(substeps * self.motion_fraction))  # the rest of the period lets the servos settle
        segments = max(1, min(self.segments, moving))
        done = 0
        for k in range(1, segments + 1):
            f = k / segments
            rot = _axis_angle_matrix(f * turn) @ start.rot
            self.joint_target, _ = self.solve_ik(Pose(start.pos + f * (end.pos - start.pos), rot), self.joint_target)
            self._write_ctrl()
            n = round(moving * f) - done
            mujoco.mj_step(self.model, self.data, nstep=n)
            done += n
        mujoco.mj_step(self.model, self.data, nstep=substeps - done)
        return executed

    def _write_ctrl(self) -> None:
        self.data.ctrl[self.arm_act] = self.joint_target
        self.data.ctrl[self.grip_act] = FINGER_RANGE[0] + self.gripper * (FINGER_RANGE[1] - FINGER_RANGE[0])

    def solve_ik(self, target: Pose, seed: np.ndarray) -> tuple[np.ndarray, float]:
        """Damped least squares on the `ee` site's Jacobians, from joint angles `seed`, within joint limits.

        Returns the joints and the remaining position error (metres). It runs 8 times per action, up to 50
        iterations each, so its buffers are preallocated and the 6 x 6 damped system is solved by MuJoCo's
        Cholesky routines (numpy's general solver costs more in call overhead than in arithmetic here).
        """
        d, m = self.scratch, self.model
        d.qpos[:] = self.data.qpos
        lo, hi = self.limits[:, 0].copy(), self.limits[:, 1].copy()
        q = np.minimum(np.maximum(np.asarray(seed, float), lo), hi)
        jac, err, normal, step = self._ik_jac, self._ik_err, self._ik_normal, self._ik_step
        target_pos = self.base_pos + self.base_rot @ target.pos
        target_rot = self.base_rot @ target.rot
        quat = np.empty(4)
        err_pos = np.inf
        for _ in range(self.ik_iterations):
            d.qpos[self.qpos_idx] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            np.subtract(target_pos, d.site_xpos[self.site], out=err[:3])
            mujoco.mju_mat2Quat(quat, (target_rot @ d.site_xmat[self.site].reshape(3, 3).T).ravel())
            mujoco.mju_quat2Vel(err[3:], quat, 1.0)
            err_pos = math.sqrt(err[0] * err[0] + err[1] * err[1] + err[2] * err[2])
            if err_pos < 1e-5 and math.sqrt(err[3] * err[3] + err[4] * err[4] + err[5] * err[5]) < 1e-4:
                break
            mujoco.mj_jacSite(m, d, jac[:3], jac[3:], self.site)
            j = jac[:, self._ik_cols]
            np.matmul(j, j.T, out=normal)
            normal[self._ik_diag] += self.ik_damping
            mujoco.mju_cholFactor(normal, 0.0)
            mujoco.mju_cholSolve(step, normal, err)
            q += j.T @ step
            np.maximum(q, lo, out=q)
            np.minimum(q, hi, out=q)
        return q, err_pos


# ------------------------------------------------------------------------------------------------ arm alone
def arm_scene_xml(timestep: float = 0.004) -> str:
    """The arm on an empty table: what Bridge episodes are replayed on (their objects are not recorded)."""
    arm = arm_mjcf()
    return f"""
<mujoco model="wx250s_alone">
  {arm['compiler']}
  <option timestep="{timestep}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual><quality shadowsize="0" offsamples="0"/><global offwidth="640" offheight="640"/></visual>
  <default>{arm['default']}</default>
  <worldbody>
    <light pos="0.3 -0.2 1.2" dir="0 0.15 -1" directional="true" diffuse=".75 .75 .75" ambient=".35 .35 .35"/>
    <geom name="table" type="box" size=".42 .42 .02" pos=".28 0 -.12" rgba=".62 .52 .4 1"/>
    {arm['worldbody']}
  </worldbody>
  <actuator>{arm['actuator']}</actuator>
  <equality>{arm['equality']}</equality>
</mujoco>
"""


class SimulatedArm:
    """A WidowX 250 alone, driven by Bridge actions at `1 / control_dt` Hz within the Bridge workspace.

    The table sits 0.1 m below the base, under the workspace's lowest point (z = -0.1), so no target is unreachable
    because of it."""

    def __init__(self, control_dt: float = 0.2, workspace: np.ndarray = BRIDGE_WORKSPACE):
        self.model = mujoco.MjModel.from_xml_string(arm_scene_xml())
        self.data = mujoco.MjData(self.model)
        self.controller = BridgeController(self.model, self.data, workspace=workspace)
        self.substeps = max(1, round(control_dt / self.model.opt.timestep))

    def reset(self, full_state: np.ndarray = BRIDGE_START_STATE) -> float:
        """Put the arm at a Bridge `full_state` [x, y, z, roll, pitch, yaw, gripper]; returns the IK error."""
        s = np.asarray(full_state, float)
        mujoco.mj_resetData(self.model, self.data)
        return self.controller.reset_to(s[:3], s[3:6], float(s[6]))

    def step(self, action: np.ndarray) -> np.ndarray:
        return self.controller.step(action, self.substeps)

    def full_state(self) -> np.ndarray:
        return self.controller.full_state()
