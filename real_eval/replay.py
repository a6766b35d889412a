"""Replay Bridge episodes on the simulated WidowX 250.

    python -m real_eval.replay data=<dir of raw trajectories> [ckpt=<policy>] [out=<report.json>] [image_size=128]

Per episode:
  (a) action replay: the recorded actions, open loop, on the simulated arm from the recorded start pose; the
      end-effector tracking error against the recorded `full_state` validates the arm and the action semantics;
  (b) with `ckpt=`, policy replay: at each step the policy sees the recorded frame and the episode's goal image (its
      last frame); its action is applied to the arm put at the recorded pose, and compared with the recorded next
      pose; and the policy's actions chained from the start give the pose they reach, compared with the goal pose;
  (c) with `ckpt=` and a synthetic episode (`sim_state.json`), closed loop: the policy sees the simulator's own
      renders from the recorded scene, success judged on state (end effector within 0.03 m of the goal's, and the
      cube within 0.08 m of its goal when the episode moved it).
Errors are end-effector positions in metres (robot base frame).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

import tasks  # noqa: F401  (EGL before mujoco)
from crl.cli import Arg, Tool
from real_eval.bridge import Trajectory, TrajectoryError, find_raw, read_raw
from real_eval.synth import read_sim_state
from tasks.widowx import SimulatedArm

CLI = Tool("python -m real_eval.replay", "Replay recorded Bridge episodes on the simulated WidowX: action replay "
           "against the recorded states, and with a policy, one-step and closed-loop errors.", {
    "data": Arg(Path, help="the Bridge raw data folder"),
    "ckpt": Arg(Path, None, help="a policy to evaluate on the episodes"),
    "out": Arg(Path, None, help="write the full report there as JSON"),
    "image_size": Arg(int, 128, min=8, help="frame size the policy sees"),
})
EE_SUCCESS = 0.03  # closed loop: end effector within this of the goal's
CUBE_SUCCESS = 0.08  # closed loop: the cube within this of its goal (the paper's object threshold)


def action_replay(traj: Trajectory, arm: SimulatedArm) -> dict:
    """(a): per-step tracking error of the recorded actions executed open loop."""
    arm.reset(traj.states[0])
    errors = []
    for t, action in enumerate(traj.actions):
        arm.step(action)
        errors.append(float(np.linalg.norm(arm.full_state()[:3] - traj.states[t + 1, :3])))
    return {"steps": len(errors), "mean_error": float(np.mean(errors)), "max_error": float(np.max(errors)),
            "final_error": errors[-1]}


def policy_replay(traj: Trajectory, arm: SimulatedArm, policy) -> dict:
    """(b): one-step errors from the recorded poses, and the pose the chained policy actions reach."""
    goal = traj.images[-1]
    policy.reset(seed=0)
    actions = np.asarray(policy.select_action(traj.images[:-1], np.repeat(goal[None], len(traj.actions), 0)))
    one_step = []
    for t, action in enumerate(actions):
        arm.reset(traj.states[t])
        arm.step(action)
        one_step.append(float(np.linalg.norm(arm.full_state()[:3] - traj.states[t + 1, :3])))
    arm.reset(traj.states[0])
    for action in actions:
        arm.step(action)
    reached = arm.full_state()
    return {"mean_step_error": float(np.mean(one_step)),
            "chained_goal_distance": float(np.linalg.norm(reached[:3] - traj.states[-1, :3])),
            "recorded_goal_distance": float(np.linalg.norm(traj.states[0, :3] - traj.states[-1, :3])),
            "action_mae": np.abs(actions - traj.actions).mean(0).round(5).tolist()}


def closed_loop(folder: Path, policy, steps: int, image_size: int) -> dict | None:
    """(c): the policy in the simulated scene the synthetic episode was recorded in."""
    recorded = read_sim_state(folder)
    if recorded is None:
        return None
    from tasks.tabletop.env import TabletopEnv

    start, goal = recorded
    env = TabletopEnv("drawer", obs="image", image_size=image_size)
    try:
        env.scene.set_state(goal, settle_steps=25)
        goal_image = env.render()
        env.scene.set_state(start, settle_steps=25)
        policy.reset(seed=0)
        for _ in range(steps):
            env.scene.step(np.asarray(policy.select_action(env.render(), goal_image)))
        final = env.state()
    finally:
        env.close()
    cube_moved = np.linalg.norm(goal.cube - start.cube) > CUBE_SUCCESS
    ee = float(np.linalg.norm(final.ee - goal.ee))
    cube = float(np.linalg.norm(final.cube - goal.cube))
    return {"ee_distance": ee, "cube_distance": cube, "judged_cube": bool(cube_moved),
            "success": bool(ee < EE_SUCCESS and (cube < CUBE_SUCCESS or not cube_moved))}


def replay(data: str | Path, ckpt: str | None = None, image_size: int = 128) -> dict:
    folders = find_raw(data)
    if not folders:
        raise FileNotFoundError(f"data: no raw Bridge trajectories under {data}")
    policy = None
    if ckpt:
        from crl.policy import load_policy
        policy = load_policy(ckpt)
    arm, episodes, skipped = SimulatedArm(), [], []
    for folder in folders:
        try:
            traj = read_raw(folder, image_size)
        except TrajectoryError as exc:
            skipped.append({"trajectory": str(folder), "reason": str(exc)})
            continue
        row = {"trajectory": str(folder), "language": traj.language, "action_replay": action_replay(traj, arm)}
        if policy is not None:
            row["policy_replay"] = policy_replay(traj, arm, policy)
            row["closed_loop"] = closed_loop(folder, policy, len(traj.actions), image_size)
        episodes.append(row)
    summary = {"episodes": len(episodes),
               "action_replay_mean_error": float(np.mean([e["action_replay"]["mean_error"] for e in episodes])),
               "action_replay_max_error": float(np.max([e["action_replay"]["max_error"] for e in episodes]))}
    if policy is not None:
        summary["policy_mean_step_error"] = float(np.mean([e["policy_replay"]["mean_step_error"] for e in episodes]))
        summary["policy_chained_goal_distance"] = float(np.mean(
            [e["policy_replay"]["chained_goal_distance"] for e in episodes]))
        loops = [e["closed_loop"] for e in episodes if e["closed_loop"]]
        if loops:
            summary["closed_loop_success"] = float(np.mean([c["success"] for c in loops]))
    return {"summary": summary, "episodes": episodes, "skipped": skipped}


def main(argv: list[str] | None = None) -> int:
    def run(args: dict) -> int:
        report = replay(args["data"], args["ckpt"], args["image_size"])
        if args["out"]:
            args["out"].write_text(json.dumps(report, indent=2))
        print(json.dumps(report["summary"], indent=2))
        return 0

    return CLI.main(argv, run, errors=(ValueError, FileNotFoundError))


if __name__ == "__main__":
    sys.exit(main())
