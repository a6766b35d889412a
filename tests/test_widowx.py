"""The simulated WidowX 250 and its Bridge-convention controller: kinematics, rotation convention, tracking, limits."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import tasks  # noqa: F401  (EGL before mujoco)
from tasks.tabletop.scene import GRIPPER_DOWN, Scene
from tasks.widowx import MAX_ROTATION, MAX_TRANSLATION, NEUTRAL_JOINTS, euler_to_matrix, matrix_to_euler


@pytest.fixture(scope="module")
def scene():
    s = Scene(image_size=0)
    yield s
    s.close()


def _home(scene, pos=(0.3, 0.0, 0.12)):
    scene.arm.reset_to(np.array(pos), GRIPPER_DOWN, 1.0)
    scene.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))  # settle


def test_euler_convention_is_rz_ry_rx():
    rpy = np.array([0.3, -0.7, 1.9])
    expected = Rotation.from_euler("ZYX", rpy[::-1]).as_matrix()  # intrinsic z-y-x = Rz @ Ry @ Rx
    np.testing.assert_allclose(euler_to_matrix(rpy), expected, atol=1e-12)
    np.testing.assert_allclose(matrix_to_euler(euler_to_matrix(rpy)), rpy, atol=1e-12)


def test_stretched_arm_matches_the_kinematic_chain(scene):
    """Zero joints: x = 0.04975 + 0.175 + 0.075 + 0.065 + 0.09 (ee), z = 0.072 + 0.03865 + 0.25."""
    scene.data.qpos[scene.arm.qpos_idx] = 0.0
    import mujoco
    mujoco.mj_forward(scene.model, scene.data)
    np.testing.assert_allclose(scene.arm.pose().pos, [0.45475, 0.0, 0.36065], atol=1e-9)
    scene.data.qpos[scene.arm.qpos_idx] = NEUTRAL_JOINTS
    mujoco.mj_forward(scene.model, scene.data)
    assert 0.05 < scene.arm.pose().pos[0] < 0.2  # the robot's neutral pose tucks the gripper near the base


@pytest.mark.parametrize("delta", [[0.02, 0, 0], [0, -0.02, 0], [0, 0, 0.02], [0.015, 0.015, -0.015]])
def test_arm_tracks_a_commanded_delta_within_millimetres(scene, delta):
    _home(scene)
    before = scene.arm.pose().pos
    executed = scene.step(np.array([*delta, 0, 0, 0, 1.0]))
    scene.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))  # one period at rest
    np.testing.assert_allclose(executed[:3], delta, atol=1e-12)
    assert np.linalg.norm(scene.arm.pose().pos - (before + delta)) < 0.003


def test_rotation_deltas_are_about_world_axes_and_tracked(scene):
    _home(scene)
    start = scene.arm.target.rot
    scene.step(np.array([0, 0, 0, 0, 0, 0.2, 1.0]))
    scene.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))
    expected = euler_to_matrix(np.array([0, 0, 0.2])) @ start  # world yaw, applied on the left
    np.testing.assert_allclose(scene.arm.target.rot, expected, atol=1e-12)
    angle = np.arccos(np.clip((np.trace(scene.arm.pose().rot.T @ expected) - 1) / 2, -1, 1))
    assert angle < 0.01


def test_deltas_are_applied_to_the_commanded_pose_not_the_measured_one(scene):
    _home(scene)
    commanded = scene.arm.target.pos.copy()
    scene.arm.apply(np.array([0.01, 0, 0, 0, 0, 0, 1.0]))
    scene.arm.apply(np.array([0.01, 0, 0, 0, 0, 0, 1.0]))  # no physics in between: the arm has not moved
    np.testing.assert_allclose(scene.arm.target.pos, commanded + [0.02, 0, 0], atol=1e-12)


def test_actions_are_clipped_to_the_bridge_limits_and_the_workspace(scene):
    _home(scene)
    executed = scene.arm.apply(np.array([0.3, -0.3, 0, 1.0, -1.0, 0, 7.0]))
    np.testing.assert_allclose(executed[:2], [MAX_TRANSLATION, -MAX_TRANSLATION])
    np.testing.assert_allclose(executed[3:5], [MAX_ROTATION, -MAX_ROTATION])
    assert executed[6] == 1.0
    _home(scene, (0.3, 0.0, 0.03))
    for _ in range(5):
        executed = scene.arm.apply(np.array([0, 0, -0.05, 0, 0, 0, 1.0]))
    assert scene.arm.target.pos[2] == pytest.approx(scene.arm.workspace[0, 2])
    assert executed[2] == pytest.approx(0.0)  # the workspace floor is reached: nothing more executed


def test_gripper_is_absolute(scene):
    _home(scene)
    for _ in range(3):
        scene.step(np.array([0, 0, 0, 0, 0, 0, 0.0]))
    assert scene.arm.gripper_opening() < 0.05
    for _ in range(3):
        scene.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))
    assert scene.arm.gripper_opening() > 0.95
    state = scene.arm.full_state()
    assert state.shape == (7,) and state[6] > 0.95


def test_only_the_gripper_collides_the_links_do_not(scene):
    """The arm's links pass through the table, the objects and each other; only the palm and the finger pads touch
    the scene. A link touching the table made a contact MuJoCo could not regularise (the upper arm's reference
    inverse weight is 0, its centre of mass being on the shoulder axis at zero joints) and the arm blew up."""
    import mujoco

    m = scene.model
    bodies = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b): b for b in range(m.nbody)}
    for name in ("shoulder_link", "upper_arm_link", "upper_forearm_link", "lower_forearm_link", "wrist_link"):
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == bodies[name]]
        assert geoms and all(m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0 for g in geoms), name
    gripper = [g for g in range(m.ngeom) if m.geom_bodyid[g] in
               {bodies[b] for b in ("gripper_link", "left_finger_link", "right_finger_link")}]
    assert len(gripper) == 3 and all(m.geom_contype[g] == 2 for g in gripper)


def test_random_bridge_actions_never_make_the_simulation_unstable():
    """Uniform 7-D Bridge actions, rotations included, fold the arm down onto the table: the episode of evaluation
    goal 28 did so at step 75, where the simulation diverged (MuJoCo's bad-QACC warning) and reset itself."""
    import mujoco

    from crl.evaluate import goal_rng
    from real_eval.bridge_task import BridgeSimEnv

    env = BridgeSimEnv(obs="state", num_eval_goals=29)
    try:
        env.reset(seed=28, options={"goal_index": 28})
        rng = goal_rng(0, 28)
        for _ in range(80):
            env.step(rng.uniform(env.action_space.low, env.action_space.high))
        data = env.scene.data
        assert data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number == 0
        assert np.abs(data.qvel).max() < 50.0
    finally:
        env.close()
