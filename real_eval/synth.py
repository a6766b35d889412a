"""Synthetic Bridge episodes from the simulated WidowX, in the exact raw Bridge layout.

    python -m real_eval.synth out=<dir> episodes=N [steps=40] [image_size=128] [seed=0] [overwrite=true]

Each episode drives the arm of the tabletop scene (drawer cabinet, block, cube: a small kitchen-like table) with a
scripted reach or pick-and-place motion, recorded at 5 Hz like the robot: `images0/im_{t}.jpg` (T + 1 JPEG frames),
`obs_dict.pkl` (`full_state`, `qpos`, `desired_state`, `eef_transform`, `time_stamp`, ...), `policy_out.pkl` (T
dicts with the executed 7-D Bridge action), `agent_data.pkl` and `lang.txt`. `sim_state.json` (not part of Bridge)
keeps the scene's start and goal object state, for closed-loop replay. Tests and the README demo use these; real
Bridge data goes through the same readers.
"""

from __future__ import annotations

import datetime as _dt
import json
import pickle
import shutil
import sys
from pathlib import Path

import numpy as np
from PIL import Image

import tasks  # noqa: F401  (EGL before mujoco)
from crl.cli import Arg, Tool
from tasks.tabletop import specs
from tasks.tabletop.env import TabletopEnv
from tasks.tabletop.primitives import Pick, Place, PlanPolicy, Reach, random_arm
from tasks.tabletop.scene import TASK_WORKSPACE, SceneState
from tasks.widowx import BRIDGE_WORKSPACE, euler_to_matrix

CLI = Tool("python -m real_eval.synth", "Synthetic Bridge episodes (raw layout) recorded from the simulated WidowX.", {
    "out": Arg(Path, help="the folder to write (Bridge raw layout)"),
    "episodes": Arg(int, min=1, help="how many episodes"),
    "steps": Arg(int, 40, min=1, help="actions per episode (5 Hz)"),
    "image_size": Arg(int, 128, min=8, help="JPEG frame size in pixels"),
    "seed": Arg(int, 0, help="seed of the scenes and motions"),
    "overwrite": Arg(bool, False, help="replace an existing out folder"),
})
RECORDED = "2026-01-01_12-00-00"  # after 2021-07-23: no latency shift


def _in_bounds(xyz: np.ndarray, workspace: np.ndarray) -> bool:
    return bool(np.all(xyz[:2] >= workspace[0, :2] + 0.01) and np.all(xyz[:2] <= workspace[1, :2] - 0.01))


def _motion(rng: np.random.Generator, env: TabletopEnv) -> tuple[list, str]:
    """A pick-and-place when the cube and a target for it are inside Bridge's workspace, else a reach."""
    state, workspace = env.state(), env.scene.arm.workspace
    place = specs._cube_target(rng, state)
    if rng.random() < 0.5 and place is not None and _in_bounds(state.cube, workspace) and _in_bounds(place, workspace):
        where = "in the drawer" if place[2] > 0.03 else "on the table"
        return [Pick(), Place(place)], f"put the red cube {where}"
    target = random_arm(rng)
    return [Reach(target)], f"move the gripper to x={target[0]:.2f} y={target[1]:.2f} z={target[2]:.2f}"


def _pose_matrix(full_state: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = euler_to_matrix(full_state[3:6]), full_state[:3]
    return m


def synth_episode(env: TabletopEnv, folder: Path, steps: int, rng: np.random.Generator) -> None:
    env.reset(seed=int(rng.integers(1 << 31)))
    # the robot's own workspace clipping, within the scene's: replays on the Bridge workspace clip the same way
    env.scene.arm.workspace = np.array([np.maximum(TASK_WORKSPACE[0], BRIDGE_WORKSPACE[0]),
                                        np.minimum(TASK_WORKSPACE[1], BRIDGE_WORKSPACE[1])])
    if env.cube_in_hand:  # Bridge episodes start with an empty gripper
        env.scene.set_state(env.state().with_(cube=np.array([0.3, -0.15, 0.015])), settle_steps=25)
    primitives, instruction = _motion(rng, env)
    policy = PlanPolicy(primitives, env.options["max_translation"], env.options["max_yaw"], noise=0.05)
    start = env.state()
    frames, full, qpos, desired, actions = [], [], [], [], []
    arm = env.scene.arm

    def record():
        frames.append(env.render())
        full.append(arm.full_state())
        qpos.append(env.scene.data.qpos[arm.qpos_idx].copy())
        desired.append(np.concatenate([arm.target.pos, arm.target.rpy, [arm.gripper]]))

    record()
    for _ in range(steps):
        if policy.done:
            policy.primitives.append(Reach(random_arm(rng)))
        executed = env.scene.step(env.bridge_action(policy.act(env.state(), arm.target.pos, rng)))
        actions.append(executed)
        record()
    (folder / "images0").mkdir(parents=True)
    for t, frame in enumerate(frames):
        Image.fromarray(frame).save(folder / "images0" / f"im_{t}.jpg", quality=95)
    full_state = np.array(full)
    obs = {"full_state": full_state, "state": full_state.copy(), "qpos": np.array(qpos),
           "qvel": np.zeros_like(np.array(qpos)), "desired_state": np.array(desired),
           "eef_transform": np.stack([_pose_matrix(s) for s in full_state]),
           "time_stamp": [0.2 * t for t in range(len(frames))], "env_done": [False] * len(frames)}
    policy_out = [{"actions": a, "new_robot_transform": _pose_matrix(full_state[t + 1]),
                   "delta_robot_transform": np.linalg.inv(_pose_matrix(full_state[t])) @ _pose_matrix(
                       full_state[t + 1]), "policy_type": "scripted"} for t, a in enumerate(actions)]
    for name, value in (("obs_dict.pkl", obs), ("policy_out.pkl", policy_out),
                        ("agent_data.pkl", {"traj_ok": True, "term_t": steps, "camera_info": {}})):
        with open(folder / name, "wb") as f:
            pickle.dump(value, f, protocol=4)
    (folder / "lang.txt").write_text(f"{instruction}\nconfidence: 1\n")
    (folder / "sim_state.json").write_text(json.dumps(
        {"start": start.vector().tolist(), "goal": env.state().vector().tolist(),
         "cube_in_hand": False, "state_layout": "tasks.tabletop.scene.SceneState.vector"}))


def synth(out: str | Path, episodes: int, steps: int = 40, image_size: int = 128, seed: int = 0,
          overwrite: bool = False) -> Path:
    """Write `episodes` synthetic trajectories below `out/widowx_sim/kitchen/synthetic/00/<date>/raw/traj_group0/`."""
    out = Path(out).expanduser()
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"out: {out} already holds files; choose another out or pass overwrite=true")
    tmp = out.parent / f".{out.name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    group = tmp / "widowx_sim" / "kitchen" / "synthetic" / "00" / RECORDED / "raw" / "traj_group0"
    env = TabletopEnv("drawer", obs="image", image_size=image_size)
    rng = np.random.default_rng(seed)
    try:
        for i in range(episodes):
            synth_episode(env, group / f"traj{i}", steps, rng)
        (group.parent.parent / "collection_metadata.json").write_text(json.dumps(
            {"source": "real_eval.synth", "seed": seed, "episodes": episodes, "steps": steps,
             "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        env.close()
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return out


def read_sim_state(folder: str | Path) -> tuple[SceneState, SceneState] | None:
    """The (start, goal) scene state a synthetic episode recorded, or None for real data."""
    file = Path(folder) / "sim_state.json"
    if not file.is_file():
        return None
    data = json.loads(file.read_text())
    return SceneState.from_vector(np.array(data["start"])), SceneState.from_vector(np.array(data["goal"]))


def main(argv: list[str] | None = None) -> int:
    def run(args: dict) -> int:
        path = synth(args["out"], args["episodes"], args["steps"], args["image_size"], args["seed"],
                     args["overwrite"])
        print(f"{path}: {args['episodes']} synthetic Bridge episodes")
        return 0

    return CLI.main(argv, run, errors=(ValueError, FileExistsError))


if __name__ == "__main__":
    sys.exit(main())
