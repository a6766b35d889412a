"""Run one goal-reaching episode of a trained policy on a robot.

    python -m real_eval.run adapter=sim|widowx|replay ckpt=<policy> goal_image=<png> [steps=120]
                            [host=<robot host> port=5556 timeout_s=5 safe_pose=x,y,z,roll,pitch,yaw]
                            [data=<recorded episode folder>] [out=<dir>] [max_translation=0.05] [max_rotation=0.25]

Safety: actions are clipped to the per-step limits and the workspace (`real_eval.robot.SafetyLimits`), the episode
stops after `steps`, and Ctrl-C stops the robot before the program exits: nothing more is sent, and the arm holds its
pose (or, with `safe_pose=`, moves there as the last command). `adapter=widowx` needs `host=` (opt-in) and speaks
the protocol of bridge_data_robot's server (`real_eval.widowx_remote`);
`adapter=replay` serves a recorded episode (`data=`) and compares the policy's actions with the recorded ones.
Writes `<out>/episode.json` (actions proposed and sent, states) and `<out>/episode.gif`.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import imageio.v3 as iio
import numpy as np
from PIL import Image

from crl.cli import Arg, Tool, UsageError
from real_eval.robot import ReplayRobot, Robot, SafetyLimits, SafetyStop, SimRobot

CLI = Tool("python -m real_eval.run", "Run a policy towards a goal image on a robot adapter: the simulated arm, a "
           "recorded episode, or a WidowX behind bridge_data_robot's action server. Every action is clipped by "
           "the safety limits before it is sent.", {
    "adapter": Arg(str, choices=("sim", "widowx", "replay"), help="where the actions go"),
    "ckpt": Arg(Path, help="the policy: a Lightning checkpoint, TorchScript or ONNX file"),
    "goal_image": Arg(Path, help="the goal as an image file"),
    "steps": Arg(int, 120, min=1, help="actions to send at most"),
    "image_size": Arg(int, None, min=8, help="observation size (default: the policy's)"),
    "max_translation": Arg(float, 0.05, min=0, help="per-step end-effector translation limit, metres"),
    "max_rotation": Arg(float, 0.25, min=0, help="per-step rotation limit, radians"),
    "data": Arg(Path, None, help="adapter=replay: the recorded episode folder"),
    "host": Arg(str, None, help="adapter=widowx: the action server's host"),
    "port": Arg(int, 5556, min=1, help="adapter=widowx: its port"),
    "timeout_s": Arg(float, 5.0, min=0.1, help="adapter=widowx: seconds to wait for each reply"),
    "safe_pose": Arg(str, None, help="adapter=widowx: x,y,z,roll,pitch,yaw to move to when the episode ends"),
    "out": Arg(Path, None, help="record folder (default: runs/robot-<adapter>-<time>)"),
})


def load_goal(path: str | Path, size: int) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"goal_image: {path} does not exist")
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB").resize((size, size), Image.BILINEAR))


def make_robot(args: dict, safety: SafetyLimits, image_size: int) -> Robot:
    adapter = args["adapter"]
    if adapter == "sim":
        return SimRobot(image_size, safety=safety)
    if adapter == "replay":
        if args["data"] is None:
            raise UsageError("adapter=replay needs data=<recorded episode folder>")
        robot = ReplayRobot(args["data"], image_size, safety)
        safety.max_steps = min(safety.max_steps, len(robot.traj.actions))  # no further than the recording
        return robot
    if adapter == "widowx":
        from real_eval.widowx_remote import WidowXClient

        if args["host"] is None:
            raise UsageError("adapter=widowx needs host= (and port=, default 5556): the robot is opt-in")
        return WidowXClient(args["host"], args["port"], image_size, timeout_s=args["timeout_s"], safety=safety,
                            safe_pose=parse_pose(args["safe_pose"]))
    raise ValueError(f"adapter: expected sim, widowx or replay, got {adapter!r}")


def parse_pose(text: str | None) -> list[float] | None:
    if text is None:
        return None
    try:
        pose = [float(v) for v in text.split(",")]
    except ValueError:
        pose = []
    if len(pose) != 6:
        raise UsageError(f"safe_pose: expected x,y,z,roll,pitch,yaw (6 numbers), got {text!r}")
    return pose


def run_episode(robot: Robot, policy, goal: np.ndarray, steps: int) -> dict:
    """Reset, then `steps` actions; Ctrl-C or a safety stop ends the episode with the robot stopped."""
    record = {"proposed": [], "sent": [], "states": [], "frames": [], "stopped_by": None}
    obs = robot.reset()
    policy.reset(seed=0)
    try:
        for _ in range(steps):
            record["frames"].append(obs["image"])
            record["states"].append(np.asarray(obs["state"]).tolist())
            action = np.asarray(policy.select_action(obs["image"], goal), np.float64)
            record["proposed"].append(action.tolist())
            record["sent"].append(robot.send_action(action).tolist())
            obs = robot.get_observation()
    except KeyboardInterrupt:
        robot.stop()
        record["stopped_by"] = "Ctrl-C"
    except SafetyStop as exc:
        robot.stop()
        record["stopped_by"] = str(exc)
    record["frames"].append(obs["image"])
    record["states"].append(np.asarray(obs["state"]).tolist())
    return record


def main(argv: list[str] | None = None) -> int:
    def run(args: dict) -> int:
        from crl.policy import load_policy

        policy = load_policy(args["ckpt"], sample=False)
        size = args["image_size"] or policy.image_size[0]
        goal = load_goal(args["goal_image"], size)
        steps = args["steps"]
        robot = make_robot(args, SafetyLimits(args["max_translation"], args["max_rotation"], max_steps=steps), size)
        out = args["out"] or Path(f"runs/robot-{args['adapter']}-{time.strftime('%Y%m%d-%H%M%S')}")
        out.mkdir(parents=True, exist_ok=True)
        try:
            with robot:
                record = run_episode(robot, policy, goal, min(steps, robot.safety.max_steps))
        except SafetyStop as exc:  # connecting failed (handshake, init) or the first reset did not come back
            print(f"error: {exc}", file=sys.stderr)
            return 3
        frames = record.pop("frames")
        iio.imwrite(out / "episode.gif", np.stack([np.concatenate([f, goal], 1) for f in frames]), duration=200,
                    loop=0)
        proposed, sent = np.array(record["proposed"]), np.array(record["sent"])
        record["clipped_steps"] = int(np.sum(np.any(np.abs(proposed - sent) > 1e-9, axis=1))) if len(sent) else 0
        if isinstance(robot, ReplayRobot) and len(sent):
            recorded = robot.traj.actions[:len(sent)]
            record["action_mae_vs_recorded"] = np.abs(sent - recorded).mean(0).round(5).tolist()
        (out / "episode.json").write_text(json.dumps(record, indent=1))
        print(f"{out}: {len(sent)} steps sent ({record['clipped_steps']} clipped for safety)"
              + (f"; stopped by {record['stopped_by']}" if record["stopped_by"] else ""))
        return 130 if record["stopped_by"] == "Ctrl-C" else 0

    return CLI.main(argv, run, errors=(ValueError, FileNotFoundError))


if __name__ == "__main__":
    sys.exit(main())
