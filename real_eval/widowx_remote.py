"""A client of the server that Bridge robots run: bridge_data_robot's `WidowXActionServer` on the edgeml transport.

The protocol, as that server and its library speak it (rail-berkeley/bridge_data_robot
`widowx_envs/widowx_envs/widowx_env_service.py`; youliangtan/edgeml `edgeml/action.py`, `edgeml/zmq_wrapper/
req_rep.py`; docs/robot.md has the whole of it):

- ZMQ request/reply on one port (default 5556). Every message, both ways, is `lz4.frame.compress(pickle.dumps(obj))`.
- Handshake: `{"type": "hash"}` -> `{"success": True, "payload": <the server's ActionConfig as compact JSON>}`;
  a client refuses a server whose configuration differs from its own.
- Actions: `{"type": "act", "key": K, "payload": P}` -> `{"status": S}` with S = 1 success, 2 execution failure
  (or an action the server does not have), 3 not initialised (anything but `init` first). Keys and payloads:
  `init {env_params, image_size}`, `reset {}`, `step_action {action, blocking}`, `move {pose, duration, blocking}`,
  `gripper {open}`, `reboot_motor {joint_name}`. A payload missing a key raises inside the server: no reply comes.
- Observations: `{"type": "obs", "keys": [...]}` -> the observation dict itself: `image` (float32, per camera 3 x S x S
  values, CHW, in [0, 1]), `state` (7,) and `full_image` (JPEG bytes of the first camera's frame).
- Anything else -> `{"success": False, "message": "Invalid payload"}`.

There is no stop request: the arm holds its pose between `step_action` calls. Stopping therefore means sending
nothing more; a timeout, Ctrl-C or an error closes the sockets and says so, and an operator-configured `safe_pose`
is the optional last command (a blocking `move`). Every reply goes through the restricted unpickler, so a hostile
server cannot run code here; every request waits at most `timeout_s`, after which the REQ socket (which cannot send
again once a reply went missing) is replaced by a fresh one.
"""

from __future__ import annotations

import io
import json
import pickle
from typing import Any

import numpy as np

from real_eval import safe_pickle
from real_eval.robot import Robot, SafetyLimits, SafetyStop

# the server's ActionConfig (edgeml.action.ActionConfig), in its field order; its compact JSON is the handshake
ACTION_CONFIG: dict[str, Any] = {
    "port_number": 5556,
    "action_keys": ["init", "move", "gripper", "reset", "step_action", "reboot_motor"],
    "observation_keys": ["image", "state", "full_image"],
    "broadcast_port": 5557,
    "version": "0.0.1",
}
# the reference client's default env params (WidowXConfigs.DefaultEnvParams); the workspace comes from SafetyLimits
DEFAULT_ENV_PARAMS: dict[str, Any] = {
    "fix_zangle": 0.1,
    "move_duration": 0.2,
    "adaptive_wait": True,
    "move_to_rand_start_freq": 1,
    "override_workspace_boundaries": [[0.1, -0.15, -0.1, -1.57, 0], [0.45, 0.25, 0.18, 1.57, 0]],
    "action_clipping": "xyz",
    "catch_environment_except": False,
    "start_state": [0.3, 0.0, 0.15, 0, 0, 0, 1],
    "skip_move_to_neutral": False,
    "return_full_image": False,
    "camera_topics": [{"name": "/blue/image_raw"}],
}
STATUS = {0: "no connection to the robot", 1: "success", 2: "execution failure, or an action the server does not have",
          3: "the robot is not initialised (init must come first)"}
SUCCESS = 1


def action_config(port: int) -> dict[str, Any]:
    return {**ACTION_CONFIG, "port_number": port, "broadcast_port": port + 1}


def config_json(config: dict[str, Any]) -> str:
    """The handshake payload: `json.dumps(dataclasses.asdict(ActionConfig), separators=(",", ":"))`."""
    return json.dumps(config, separators=(",", ":"))


def encode(message: Any) -> bytes:
    """A message as edgeml sends it: an lz4 frame of a pickle."""
    import lz4.frame

    return lz4.frame.compress(pickle.dumps(message))


def decode(data: bytes, source: str) -> Any:
    """A reply, decompressed and read by the restricted unpickler."""
    import lz4.frame

    try:
        raw = lz4.frame.decompress(data)
    except RuntimeError as exc:  # lz4 reports a bad frame as RuntimeError
        raise pickle.UnpicklingError(f"{source}: reply is not an lz4 frame ({exc})") from exc
    return safe_pickle.loads(raw, source)


class RemoteRobotError(SafetyStop):
    """The robot server refused, failed or did not answer; the episode ends with the arm holding its pose."""


class WidowXClient(Robot):
    """The Bridge WidowX behind `WidowXActionServer`, as a `Robot`.

    `send_action` clips with `SafetyLimits` first (the base class), then sends a relative 7-D `step_action`.
    `safe_pose` (x, y, z, roll, pitch, yaw), when given, is where `stop()` moves the arm, blocking, as its last
    command; without it `stop()` sends nothing and the arm holds its pose. Opt-in: it connects only to the host
    and port it is given.
    """

    def __init__(self, host: str, port: int = 5556, image_size: int = 128, timeout_s: float = 5.0,
                 safety: SafetyLimits | None = None, env_params: dict | None = None,
                 safe_pose: np.ndarray | None = None, blocking: bool = False, log=print):
        super().__init__(safety)
        self.address = f"tcp://{host}:{port}"
        self.port, self.image_size, self.timeout_ms = port, image_size, int(timeout_s * 1000)
        workspace = self.safety.workspace
        self.env_params = {**DEFAULT_ENV_PARAMS, **(env_params or {})}
        self.env_params["override_workspace_boundaries"] = [[*map(float, workspace[0]), -1.57, 0],
                                                            [*map(float, workspace[1]), 1.57, 0]]
        self.safe_pose = None if safe_pose is None else np.asarray(safe_pose, np.float64).reshape(6)
        self.blocking, self.log = blocking, log
        self.socket = None
        self.responsive = False
        self.stopped = False

    # ------------------------------------------------------------------------------------------- transport
    def _fresh_socket(self) -> None:
        import zmq

        if self.socket is not None:
            self.socket.close(linger=0)
        self.socket = zmq.Context.instance().socket(zmq.REQ)
        self.socket.setsockopt(zmq.RCVTIMEO, self.timeout_ms)
        self.socket.setsockopt(zmq.SNDTIMEO, self.timeout_ms)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.connect(self.address)

    def _request(self, message: dict, what: str) -> Any:
        import zmq

        if self.socket is None:
            self._fresh_socket()
        try:
            self.socket.send(encode(message))
            data = self.socket.recv()
        except zmq.Again as exc:
            self.responsive = False
            self._fresh_socket()  # a REQ socket that missed its reply cannot send again
            raise RemoteRobotError(f"{self.address}: no reply to {what} within {self.timeout_ms / 1000:g} s; the "
                                   "arm holds its last pose (the protocol has no stop request); socket replaced"
                                   ) from exc
        self.responsive = True
        return decode(data, f"{self.address} ({what})")

    def act(self, key: str, payload: dict) -> None:
        """An action request; anything but status 1 raises `RemoteRobotError` naming the status."""
        reply = self._request({"type": "act", "key": key, "payload": payload}, f"'{key}'")
        if not isinstance(reply, dict):
            raise RemoteRobotError(f"{self.address}: '{key}' got a malformed reply ({type(reply).__name__}, "
                                   "expected a dict with 'status')")
        if reply.get("success") is False:
            raise RemoteRobotError(f"{self.address}: '{key}' was refused ({reply.get('message', 'no message')}); "
                                   "is this a WidowXActionServer?")
        status = reply.get("status")
        if status != SUCCESS:
            meaning = STATUS.get(status, "not a status the protocol defines") if isinstance(status, int) else \
                "no status in the reply"
            raise RemoteRobotError(f"{self.address}: '{key}' failed with status {status} ({meaning})")

    # ---------------------------------------------------------------------------------------------- protocol
    def handshake(self) -> None:
        """Compare the server's ActionConfig with ours; a difference names the fields that differ."""
        reply = self._request({"type": "hash"}, "the handshake")
        if not isinstance(reply, dict) or reply.get("success") is not True or not isinstance(reply.get("payload"), str):
            raise RemoteRobotError(f"{self.address}: the handshake got a malformed reply (expected "
                                   "{'success': True, 'payload': <config JSON>})")
        ours = config_json(action_config(self.port))
        if reply["payload"] != ours:
            try:
                theirs = json.loads(reply["payload"])
            except json.JSONDecodeError:
                theirs = {}
            mine = json.loads(ours)
            fields = [k for k in dict.fromkeys([*mine, *theirs]) if mine.get(k) != theirs.get(k)] or ["field order"]
            detail = "; ".join(f"{k}: server {theirs.get(k)!r}, client {mine.get(k)!r}" for k in fields
                               if k != "field order") or "the same fields in another order"
            raise RemoteRobotError(f"{self.address}: the server's configuration differs from this client's "
                                   f"({detail}); refusing to talk to it")

    def connect(self) -> None:
        self._fresh_socket()
        try:
            self.handshake()
            self.act("init", {"env_params": self.env_params, "image_size": self.image_size})
        except BaseException:
            self.disconnect()  # `with` does not call __exit__ when __enter__ fails
            raise

    def observation(self, full_image: bool = False) -> dict[str, np.ndarray]:
        """The current observation: the first camera's image as uint8 (S, S, 3), the 7-D state, and with
        `full_image` the first camera's full frame decoded from its JPEG."""
        keys = ["image", "state"] + (["full_image"] if full_image else [])
        reply = self._request({"type": "obs", "keys": keys}, "an observation")
        if not isinstance(reply, dict) or "image" not in reply or "state" not in reply:
            keys = sorted(reply) if isinstance(reply, dict) else ""
            raise RemoteRobotError(f"{self.address}: malformed observation (expected a dict with 'image' and "
                                   f"'state', got {type(reply).__name__} {keys})")
        s = self.image_size
        image = np.asarray(reply["image"], np.float32).reshape(-1)
        state = np.asarray(reply["state"], np.float64).reshape(-1) if not isinstance(reply["state"], dict) else None
        if image.size < 3 * s * s or image.size % (3 * s * s) or state is None or state.size != 7:
            raise RemoteRobotError(f"{self.address}: malformed observation: image of {image.size} values (expected "
                                   f"a multiple of 3x{s}x{s}), state {None if state is None else state.size} values "
                                   "(expected 7); was the robot initialised?")
        first = image[: 3 * s * s].reshape(3, s, s).transpose(1, 2, 0)  # the first camera, CHW -> HWC
        obs = {"image": (first * 255).round().clip(0, 255).astype(np.uint8), "state": state}
        if full_image:
            obs["full_image"] = _jpeg(reply.get("full_image"), self.address)
        return obs

    def move(self, pose: np.ndarray, duration: float = 1.0, blocking: bool = False) -> None:
        """Move to an absolute pose: (6,) xyz + rpy, or a (4, 4) transform; the position must lie in the workspace."""
        pose = np.asarray(pose, np.float64)
        if pose.shape not in ((6,), (4, 4)):
            raise ValueError(f"move: pose must be (6,) xyz+rpy or (4, 4), got shape {pose.shape}")
        xyz = pose[:3] if pose.shape == (6,) else pose[:3, 3]
        if np.any(xyz < self.safety.workspace[0]) or np.any(xyz > self.safety.workspace[1]):
            raise SafetyStop(f"move: position {xyz.round(3).tolist()} lies outside the workspace "
                             f"{self.safety.workspace.tolist()}")
        self.act("move", {"pose": pose, "duration": float(duration), "blocking": bool(blocking)})

    def gripper(self, open_fraction: float) -> None:
        """Open (> 0.5) or close the gripper."""
        self.act("gripper", {"open": float(open_fraction)})

    def reboot_motor(self, joint_name: str) -> None:
        self.act("reboot_motor", {"joint_name": str(joint_name)})

    # ------------------------------------------------------------------------------------------- Robot API
    def _reset(self):
        self.stopped = False
        self.act("reset", {})
        return self._observe()

    def _observe(self):
        return self.observation()

    def _send(self, action):
        self.stopped = False
        self.act("step_action", {"action": np.asarray(action, np.float64), "blocking": self.blocking})

    def stop(self) -> None:
        """Send nothing more; with a configured safe pose and a server that still answers, move there first.
        Stopping twice (Ctrl-C, then leaving the `with` block) acts once."""
        if self.stopped:
            return
        self.stopped = True
        if self.safe_pose is not None and self.responsive:
            try:
                self.move(self.safe_pose, duration=2.0, blocking=True)
                self.log(f"{self.address}: moved to the safe pose {self.safe_pose.round(3).tolist()}")
                return
            except SafetyStop as exc:
                self.log(f"{self.address}: could not move to the safe pose ({exc})")
        self.log(f"{self.address}: stopped sending; the arm holds its last pose")

    def disconnect(self) -> None:
        if self.socket is not None:
            self.socket.close(linger=0)
            self.socket = None


def _jpeg(data: Any, source: str) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    if not isinstance(data, (bytes, bytearray)):
        raise RemoteRobotError(f"{source}: full_image is {type(data).__name__}, expected JPEG bytes")
    try:
        with Image.open(io.BytesIO(data)) as im:
            return np.asarray(im.convert("RGB"))
    except (UnidentifiedImageError, OSError) as exc:
        raise RemoteRobotError(f"{source}: full_image is not a readable JPEG ({exc})") from exc
