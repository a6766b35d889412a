"""Robot adapters: safety clipping, the remote client against a fake server on loopback, replay, and the run CLI."""

import json
import pickle
import zlib

import numpy as np
import pytest

zmq = pytest.importorskip("zmq")

pytest.importorskip("lz4")

import lz4.frame  # noqa: E402
from fake_widowx_server import FakeWidowXServer  # noqa: E402

from real_eval.robot import SafetyLimits, SafetyStop, SimRobot  # noqa: E402
from real_eval.widowx_remote import DEFAULT_ENV_PARAMS, RemoteRobotError, WidowXClient, decode, encode  # noqa: E402
from tasks.widowx import BRIDGE_START_STATE, BRIDGE_WORKSPACE  # noqa: E402

S = 16  # image size the fake server sends


def test_safety_clips_step_limits_gripper_and_workspace():
    safety = SafetyLimits()
    state = np.array([0.44, 0.0, 0.17, 0, 0, 0, 1.0])
    sent = safety.clip([0.2, -0.01, 0.05, 1.0, 0, -1.0, 3.0], state)
    np.testing.assert_allclose(sent[:3], [0.45 - 0.44, -0.01, 0.18 - 0.17])  # x and z stop at the workspace
    np.testing.assert_allclose(sent[3:], [0.25, 0, -0.25, 1.0])
    with pytest.raises(SafetyStop, match="non-finite"):
        safety.clip([np.nan] * 7, state)


def client(server, **kwargs):
    return WidowXClient("127.0.0.1", server.port, image_size=S, timeout_s=kwargs.pop("timeout_s", 2), **kwargs)


def test_handshake_init_reset_observe_step_move_gripper_with_the_servers_exact_payloads():
    server = FakeWidowXServer()
    with client(server) as robot:
        obs = robot.reset()
        assert obs["image"].shape == (S, S, 3) and obs["image"].dtype == np.uint8
        assert obs["image"][0, 0].tolist() == [64, 128, 191]  # CHW planes 0.25 / 0.5 / 0.75 -> HWC uint8
        sent = robot.send_action([0.3, 0, 0, 0, 0, 0, 1])
        assert sent[0] == pytest.approx(0.05)  # the per-step limit, applied before anything reaches the robot
        obs = robot.get_observation()
        assert obs["state"][0] == pytest.approx(BRIDGE_START_STATE[0] + 0.05)
        full = robot.observation(full_image=True)["full_image"]
        assert full.shape == (24, 32, 3) and abs(int(full[0, 0, 0]) - 200) < 8  # the JPEG, decoded
        robot.move([0.3, 0.05, 0.1, 0, 0, 0], duration=0.5, blocking=True)
        robot.gripper(0.0)
        robot.reboot_motor("wrist_angle")
    assert server.kinds() == ["hash", "init", "reset", "obs", "step_action", "obs", "obs", "move", "gripper",
                              "reboot_motor"]  # no stop request: the protocol has none
    acts = {r["key"]: r["payload"] for r in server.requests if r["type"] == "act"}
    assert set(acts["init"]) == {"env_params", "image_size"} and acts["init"]["image_size"] == S
    params = acts["init"]["env_params"]
    assert set(params) == set(DEFAULT_ENV_PARAMS) and params["camera_topics"] == [{"name": "/blue/image_raw"}]
    np.testing.assert_allclose(np.array(params["override_workspace_boundaries"])[:, :3], BRIDGE_WORKSPACE)
    assert set(acts["step_action"]) == {"action", "blocking"} and acts["step_action"]["action"].shape == (7,)
    assert acts["move"]["blocking"] is True and acts["move"]["duration"] == 0.5
    assert acts["move"]["pose"].shape == (6,)
    assert acts["gripper"] == {"open": 0.0} and acts["reboot_motor"] == {"joint_name": "wrist_angle"}
    assert acts["reset"] == {}
    obs_request = next(r for r in server.requests if r["type"] == "obs")
    assert set(obs_request["keys"]) <= set(server.config["observation_keys"])


def test_the_wire_format_is_lz4_framed_pickles():
    message = {"type": "act", "key": "reset", "payload": {}}
    assert lz4.frame.decompress(encode(message)) == pickle.dumps(message)
    assert decode(lz4.frame.compress(pickle.dumps({"status": 1})), "test") == {"status": 1}
    with pytest.raises(pickle.UnpicklingError, match="not an lz4 frame"):
        decode(zlib.compress(pickle.dumps({"status": 1})), "test")


def test_a_server_with_another_configuration_is_refused_naming_the_field():
    server = FakeWidowXServer()
    server.config = {**server.config, "version": "0.0.2"}
    robot = client(server)
    with pytest.raises(RemoteRobotError, match=r"configuration differs .*version: server '0.0.2', client '0.0.1'"):
        robot.connect()
    assert server.kinds() == ["hash"]  # nothing else was sent
    other = FakeWidowXServer()
    other.config = {**other.config, "action_keys": ["init", "reset"]}
    with pytest.raises(RemoteRobotError, match="action_keys: server"):
        client(other).connect()


@pytest.mark.parametrize("status, meaning", [(0, "no connection to the robot"), (2, "execution failure"),
                                             (3, "the robot is not initialised"),
                                             (7, "not a status the protocol defines")])
def test_every_failure_status_ends_in_one_clear_error(status, meaning):
    server = FakeWidowXServer(statuses={"step_action": status})
    with client(server) as robot:
        robot.reset()
        with pytest.raises(RemoteRobotError, match=rf"'step_action' failed with status {status} \({meaning}"):
            robot.send_action([0.01, 0, 0, 0, 0, 0, 1])


def test_the_servers_own_failure_replies():
    server = FakeWidowXServer()
    robot = client(server, timeout_s=0.5)
    robot._fresh_socket()
    robot.handshake()
    with pytest.raises(RemoteRobotError, match=r"'reset' failed with status 3 \(the robot is not initialised"):
        robot.act("reset", {})  # anything but init before init
    robot.act("init", {"env_params": robot.env_params, "image_size": S})
    with pytest.raises(RemoteRobotError, match=r"'stop' failed with status 2 \(execution failure, or an action"):
        robot.act("stop", {})  # an action the server does not have
    with pytest.raises(RemoteRobotError, match="no reply to 'move' within 0.5 s; the arm holds its last pose"):
        robot.act("move", {"pose": np.zeros(6)})  # a missing payload key: the server raises, nothing comes back
    robot.act("reset", {})  # the replaced socket works
    robot.disconnect()


def test_an_unknown_request_type_gets_the_servers_refusal():
    server = FakeWidowXServer()
    robot = client(server)
    robot._fresh_socket()
    assert robot._request({"type": "stop"}, "a stop request") == {"success": False, "message": "Invalid payload"}
    robot.disconnect()


def test_malformed_replies_end_in_one_clear_error():
    server = FakeWidowXServer()
    robot = client(server)
    robot._fresh_socket()
    robot.handshake()
    with pytest.raises(RemoteRobotError, match=r"malformed observation: .*state None values \(expected 7\); was the"):
        robot.observation()  # before init the server sends a random frame and an empty state
    garbage = FakeWidowXServer(garbage=True)
    with pytest.raises(pickle.UnpicklingError, match="not an lz4 frame"):
        client(garbage).connect()
    robot.disconnect()


def test_a_server_that_stops_answering_times_out_the_socket_is_replaced_and_the_arm_holds_pose():
    server = FakeWidowXServer(silent_after=4)  # hash, init, reset, its observation; then silence
    messages = []
    robot = client(server, timeout_s=0.5, log=messages.append)
    robot.connect()
    robot.reset()
    first_socket = robot.socket
    with pytest.raises(RemoteRobotError, match="no reply to 'step_action' within 0.5 s; the arm holds its last pose"):
        robot.send_action([0.01, 0, 0, 0, 0, 0, 1])
    assert robot.socket is not first_socket and not robot.responsive
    robot.stop()
    assert messages == [f"{robot.address}: stopped sending; the arm holds its last pose"]
    assert server.kinds()[-1] == "step_action"  # nothing was sent after the silence began
    robot.disconnect()


def test_a_configured_safe_pose_is_the_last_command():
    server = FakeWidowXServer()
    safe = [0.25, 0.0, 0.12, 0, 0, 0]
    with client(server, safe_pose=safe, log=lambda *_: None) as robot:
        robot.reset()
        robot.send_action([0.01, 0, 0, 0, 0, 0, 1])
    assert server.kinds()[-1] == "move"
    last = server.requests[-1]["payload"]
    np.testing.assert_allclose(last["pose"], safe) and last["blocking"] is True
    with pytest.raises(SafetyStop, match="outside the workspace"):
        client(server).move([2.0, 0, 0, 0, 0, 0])


def test_a_hostile_server_cannot_run_code_on_the_client(tmp_path):
    marker = tmp_path / "pwned"
    server = FakeWidowXServer(hostile=str(marker))
    robot = client(server)
    with pytest.raises(pickle.UnpicklingError, match="refused to load"):
        robot.connect()
    assert not marker.exists() and robot.socket is None  # refused, nothing ran, sockets closed


def test_run_cli_drives_the_widowx_adapter_against_the_fake_server(tmp_path, capsys):
    from real_eval.run import main as run_main

    ckpt, goal = _trained_bridge_policy(tmp_path)
    server = FakeWidowXServer()
    out = tmp_path / "widowx"
    assert run_main(["adapter=widowx", "host=127.0.0.1", f"port={server.port}", f"ckpt={ckpt}", f"goal_image={goal}",
                     "steps=4", "image_size=32", f"out={out}"]) == 0
    record = json.loads((out / "episode.json").read_text())
    assert len(record["sent"]) == 4 and record["stopped_by"] is None
    assert server.kinds()[:4] == ["hash", "init", "reset", "obs"] and server.kinds().count("step_action") == 4
    mismatched = FakeWidowXServer()
    mismatched.config = {**mismatched.config, "version": "9"}
    assert run_main(["adapter=widowx", "host=127.0.0.1", f"port={mismatched.port}", f"ckpt={ckpt}",
                     f"goal_image={goal}", "steps=2", "image_size=32", f"out={tmp_path / 'w2'}"]) == 3
    assert "configuration differs" in capsys.readouterr().err


_TRAINED: dict = {}


def _trained_bridge_policy(tmp_path):
    """A 2-step Bridge-format policy at 32 px and one of its episodes' frames as a goal image (made once)."""
    if "ckpt" in _TRAINED and _TRAINED["ckpt"].exists():
        return _TRAINED["ckpt"], _TRAINED["goal"]
    from PIL import Image

    from crl.train import main as train_main
    from real_eval.bridge import find_raw
    from real_eval.convert import convert
    from real_eval.synth import synth

    raw = synth(tmp_path / "raw", episodes=2, steps=6, image_size=32, seed=3)
    data = tmp_path / "bridge"
    convert(raw, data, image_size=32, progress=False)
    run = tmp_path / "run"
    assert train_main(["experiment=bridge", f"data.path={data}", f"run_dir={run}", "task.image_size=32",
                       "trainer.max_steps=2", "trainer.val_every=2", "data.batch_size=4", "data.val_fraction=0",
                       "eval.num_goals=1", "task.horizon=2", "eval.batch_envs=1", "logger=none",
                       "trainer.progress_bar=false", "eval.random_baseline=false", "eval.videos=0"]) == 0
    goal = tmp_path / "goal.png"
    Image.open(find_raw(raw)[0] / "images0" / "im_6.jpg").save(goal)
    _TRAINED.update(ckpt=run / "checkpoints" / "last.ckpt", goal=goal, raw=raw)
    return _TRAINED["ckpt"], goal


def test_step_budget_and_sim_robot():
    with SimRobot(image_size=32, safety=SafetyLimits(max_steps=2)) as robot:
        obs = robot.reset()
        assert obs["image"].shape == (32, 32, 3) and obs["state"].shape == (7,)
        robot.send_action([0.01, 0, 0, 0, 0, 0, 1])
        robot.send_action([0.01, 0, 0, 0, 0, 0, 1])
        with pytest.raises(SafetyStop, match="step budget of 2"):
            robot.send_action([0.01, 0, 0, 0, 0, 0, 1])
        assert robot.get_observation()["state"][0] == pytest.approx(obs["state"][0] + 0.02, abs=0.004)


def test_run_cli_on_replay_and_sim_adapters(tmp_path):
    from real_eval.bridge import find_raw
    from real_eval.run import main as run_main

    ckpt, goal = _trained_bridge_policy(tmp_path)
    episode = find_raw(_TRAINED["raw"])[0]
    assert run_main(["adapter=replay", f"ckpt={ckpt}", f"goal_image={goal}", f"data={episode}",
                     f"out={tmp_path / 'replay'}"]) == 0
    record = json.loads((tmp_path / "replay" / "episode.json").read_text())
    assert len(record["sent"]) == 6 and "action_mae_vs_recorded" in record  # the episode's own step budget
    assert run_main(["adapter=sim", f"ckpt={ckpt}", f"goal_image={goal}", "steps=3", "max_translation=0.001",
                     f"out={tmp_path / 'sim'}"]) == 0
    record = json.loads((tmp_path / "sim" / "episode.json").read_text())
    assert np.abs(np.array(record["sent"])[:, :3]).max() <= 0.001 + 1e-12
    assert (tmp_path / "sim" / "episode.gif").is_file()
    assert run_main(["adapter=widowx", f"ckpt={ckpt}", f"goal_image={goal}"]) == 2  # no host: refused


def test_ctrl_c_stops_the_robot_before_the_episode_ends():
    from real_eval.run import run_episode

    class InterruptedPolicy:
        calls = 0

        def reset(self, seed=None):
            pass

        def select_action(self, image, goal):
            self.calls += 1
            if self.calls == 3:
                raise KeyboardInterrupt
            return np.array([0.01, 0, 0, 0, 0, 0, 1.0])

    class Recording(SimRobot):
        stops = 0

        def stop(self):
            self.stops += 1
            super().stop()

    with Recording(image_size=16) as robot:
        record = run_episode(robot, InterruptedPolicy(), np.zeros((16, 16, 3), np.uint8), steps=10)
        assert record["stopped_by"] == "Ctrl-C" and len(record["sent"]) == 2 and robot.stops == 1
    assert robot.stops == 2  # and again on leaving the context
