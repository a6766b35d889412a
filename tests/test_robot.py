"""Robot adapters: safety clipping, the remote client against a fake server on loopback, replay, and the run CLI."""

import json
import os
import pickle
import threading
import zlib

import numpy as np
import pytest

zmq = pytest.importorskip("zmq")

from real_eval.robot import SafetyLimits, SafetyStop, SimRobot, WidowXClient, decode, encode  # noqa: E402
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


class FakeWidowXServer:
    """A loopback stand-in for the Bridge robot server: answers every request, or goes silent after `answers`."""

    def __init__(self, answers: int | None = None, hostile: bool = False):
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.ROUTER)  # like REP, but free not to answer
        self.port = self.sock.bind_to_random_port("tcp://127.0.0.1")
        self.answers, self.hostile, self.requests = answers, hostile, []
        self.state = BRIDGE_START_STATE.copy()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _reply(self, request):
        kind = request["type"]
        if kind == "step_action":
            self.state[:3] += request["action"][:3]
        obs = {"image": np.full((1, 3 * S * S), 0.5, np.float32), "state": self.state.copy()}
        return {"status": 1, "observation": obs}

    def _serve(self):
        poller = zmq.Poller()
        poller.register(self.sock, zmq.POLLIN)
        while True:
            if not poller.poll(3000):
                return
            ident, empty, data = self.sock.recv_multipart()
            request = decode(data, "fake server")
            self.requests.append(request)
            if self.answers is not None and len(self.requests) > self.answers and request["type"] != "stop":
                continue  # stops answering (a REP socket that never replies)
            if self.hostile:
                class Exploit:
                    def __reduce__(self):
                        return (os.system, ("touch /tmp/crl-pwned-by-server",))
                reply = zlib.compress(pickle.dumps({"status": 1, "observation": Exploit()}))
            else:
                reply = encode(self._reply(request))
            self.sock.send_multipart([ident, empty, reply])
            if self.answers is not None and len(self.requests) > self.answers:
                return


def test_remote_client_round_trip_and_clipping():
    server = FakeWidowXServer()
    with WidowXClient("127.0.0.1", server.port, image_size=S, timeout_s=2) as robot:
        obs = robot.reset()
        assert obs["image"].shape == (S, S, 3) and obs["image"].dtype == np.uint8 and obs["image"][0, 0, 0] == 128
        sent = robot.send_action([0.3, 0, 0, 0, 0, 0, 1])
        assert sent[0] == pytest.approx(0.05)  # per-step limit, before anything reaches the robot
        obs = robot.get_observation()
        assert obs["state"][0] == pytest.approx(BRIDGE_START_STATE[0] + 0.05)
    kinds = [r["type"] for r in server.requests]
    assert kinds[0] == "init" and "step_action" in kinds and kinds[-1] == "stop"
    np.testing.assert_allclose(server.requests[0]["env_params"]["workspace_boundaries"], BRIDGE_WORKSPACE)


def test_a_server_that_stops_answering_times_out_cleanly_and_the_robot_is_told_to_stop():
    server = FakeWidowXServer(answers=3)  # init, reset and its first observation, then silence
    robot = WidowXClient("127.0.0.1", server.port, image_size=S, timeout_s=0.5)
    robot.connect()
    robot.reset()
    with pytest.raises(SafetyStop, match="no reply to 'get_observation' within 0.5 s; sent a stop request"):
        robot.get_observation()
    server.thread.join(timeout=5)
    assert server.requests[-1]["type"] == "stop"
    robot.disconnect()


def test_a_hostile_server_cannot_run_code_on_the_client():
    marker = "/tmp/crl-pwned-by-server"
    if os.path.exists(marker):
        os.remove(marker)
    server = FakeWidowXServer(hostile=True)
    robot = WidowXClient("127.0.0.1", server.port, image_size=S, timeout_s=2)
    with pytest.raises(pickle.UnpicklingError, match="refused to load"):
        robot.connect()
    assert not os.path.exists(marker)
    robot.disconnect()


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
    from PIL import Image

    from crl.train import main as train_main
    from real_eval.bridge import find_raw
    from real_eval.convert import convert
    from real_eval.run import main as run_main
    from real_eval.synth import synth

    raw = synth(tmp_path / "raw", episodes=2, steps=6, image_size=32, seed=3)
    data = tmp_path / "bridge"
    convert(raw, data, image_size=32, progress=False)
    run = tmp_path / "run"
    assert train_main(["experiment=bridge", f"data.path={data}", f"run_dir={run}", "task.image_size=32",
                       "trainer.max_steps=2", "trainer.val_every=2", "data.batch_size=4", "data.val_fraction=0",
                       "eval.num_goals=1", "task.horizon=2", "eval.batch_envs=1", "logger=none",
                       "trainer.progress_bar=false", "eval.random_baseline=false", "eval.videos=0"]) == 0
    ckpt = run / "checkpoints" / "last.ckpt"
    episode = find_raw(raw)[0]
    goal = tmp_path / "goal.png"
    Image.open(episode / "images0" / "im_6.jpg").save(goal)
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
