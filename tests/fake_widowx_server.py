"""A loopback stand-in for bridge_data_robot's `WidowXActionServer` on the edgeml transport, with only the arm faked.

It follows the server's protocol (real_eval/widowx_remote.py, docs/robot.md), including its failures: status 2
for an action it does not have, status 3 for anything but `init` before init, no reply at all when a payload key
is missing (the real server raises and its launcher restarts it), `{"success": False, ...}` for an unknown request
type. Faults for tests: `silent_after` (stop answering after that many requests), `hostile` (answer with a pickle
that would run code), `config` (a different ActionConfig), `statuses` (force a status for an action key),
`garbage` (answer with bytes that are not an lz4 frame).
"""

from __future__ import annotations

import io
import json
import os
import pickle
import threading

import lz4.frame
import numpy as np
import zmq
from PIL import Image

from real_eval.widowx_remote import ACTION_CONFIG, action_config
from tasks.widowx import BRIDGE_START_STATE

PAYLOAD_KEYS = {"init": ("env_params", "image_size"), "move": ("pose", "duration", "blocking"), "gripper": ("open",),
                "reset": (), "step_action": ("action", "blocking"), "reboot_motor": ("joint_name",)}


class _Exploit:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


class FakeWidowXServer:
    def __init__(self, silent_after: int | None = None, hostile: str | None = None, config: dict | None = None,
                 statuses: dict | None = None, garbage: bool = False, cameras: int = 1):
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.ROUTER)  # like REP, but free not to answer
        self.port = self.sock.bind_to_random_port("tcp://127.0.0.1")
        self.config = config or action_config(self.port)
        self.silent_after, self.hostile, self.statuses, self.garbage = silent_after, hostile, statuses or {}, garbage
        self.cameras = cameras
        self.requests: list = []
        self.initialised, self.image_size = False, None
        self.state = BRIDGE_START_STATE.copy()
        self.gripper_open = 1.0
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    # ---------------------------------------------------------------------------------------- the protocol
    def _act(self, key, payload):
        if key in self.statuses:
            return {"status": self.statuses[key]}
        if key not in PAYLOAD_KEYS:
            return {"status": 2}
        if key != "init" and not self.initialised:
            return {"status": 3}
        missing = [k for k in PAYLOAD_KEYS[key] if k not in payload]
        if missing or (key == "init" and "camera_topics" not in payload["env_params"]):
            return None  # KeyError inside the server: no reply
        if key == "init":
            self.initialised, self.image_size = True, int(payload["image_size"])
        elif key == "step_action":
            self.state[:3] += np.asarray(payload["action"])[:3]
        elif key == "move":
            pose = np.asarray(payload["pose"])
            self.state[:3] = pose[:3] if pose.shape == (6,) else pose[:3, 3]
        elif key == "gripper":
            self.gripper_open = float(payload["open"] > 0.5)
        elif key == "reset":
            self.state = BRIDGE_START_STATE.copy()
        return {"status": 1}

    def _observe(self):
        if not self.initialised:  # what the real server answers before init: a random frame, an empty state
            frame = np.random.default_rng().integers(0, 255, (48, 64, 3), dtype=np.uint8)
            return {"image": frame, "state": {}, "full_image": frame}
        s = self.image_size
        chw = np.stack([np.full((s, s), v, np.float32) for v in (0.25, 0.5, 0.75)])  # R, G, B planes
        image = np.concatenate([chw.reshape(-1)] + [np.zeros(3 * s * s, np.float32)] * (self.cameras - 1))
        jpeg = io.BytesIO()
        Image.fromarray(np.full((24, 32, 3), 200, np.uint8)).save(jpeg, format="JPEG")
        return {"image": image, "state": self.state.copy(), "full_image": jpeg.getvalue()}

    def reply(self, request):
        kind = request.get("type") if isinstance(request, dict) else None
        if kind == "hash":
            return {"success": True, "payload": json.dumps(self.config, separators=(",", ":"))}
        if kind == "act":
            return self._act(request["key"], request["payload"])
        if kind == "obs":
            return self._observe()
        return {"success": False, "message": "Invalid payload"}

    # ---------------------------------------------------------------------------------------- transport
    def _serve(self):
        poller = zmq.Poller()
        poller.register(self.sock, zmq.POLLIN)
        while True:
            if not poller.poll(5000):
                return
            ident, empty, data = self.sock.recv_multipart()
            request = pickle.loads(lz4.frame.decompress(data))
            self.requests.append(request)
            if self.silent_after is not None and len(self.requests) > self.silent_after:
                continue
            if self.garbage:
                out = b"not an lz4 frame"
            elif self.hostile:
                out = lz4.frame.compress(pickle.dumps({"success": True, "payload": _Exploit(self.hostile)}))
            else:
                answer = self.reply(request)
                if answer is None:
                    continue
                out = lz4.frame.compress(pickle.dumps(answer))
            self.sock.send_multipart([ident, empty, out])

    def kinds(self):
        return [r["type"] if r["type"] != "act" else r["key"] for r in self.requests]


assert ACTION_CONFIG["action_keys"] == list(PAYLOAD_KEYS)
