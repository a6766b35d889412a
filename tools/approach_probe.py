"""Offline probe of state-based policies on the dataset's own drawer episodes, by the end effector's distance to the
drawer handle: how well each run's mean action matches the data's (median cosine of the xyz parts, the ratio of
their mean lengths, the mean squared error) in each distance band. Every episode that moves the drawer by more
than 0.05 m is used, each frame with its episode's last frame as the goal. It tells whether a run that stalls short
of the handle in closed loop (tools/drawer_probe.py) has learnt the approach worse than another. Used for the
paper-sized-dataset diagnosis in docs/results.md:

    python tools/approach_probe.py runs/a runs/b --data ~/.cache/crl/datasets/<key>
"""
import argparse

import numpy as np
import torch

from crl.data.format import open_dataset
from crl.policy import load_policy
from tasks.tabletop.scene import SceneState


def drawer_frames(path: str, min_move: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(states, goals, actions, end effector to handle distances) of every transition frame of the episodes that
    move the drawer by more than `min_move`; the goal of a frame is its episode's last frame."""
    data = open_dataset(path)
    states, actions, bounds = np.asarray(data.state), np.asarray(data.action), data.episode_bounds
    scene = SceneState.from_vector
    frames, goals = [], []
    for start, end in zip(bounds[:-1], bounds[1:], strict=True):
        if abs(scene(states[end - 1]).drawer - scene(states[start]).drawer) > min_move:
            frames.append(np.arange(start, end - 1))
            goals.append(np.full(end - 1 - start, end - 1))
    if not frames:
        raise SystemExit(f"{path}: no episode moves the drawer by more than {min_move} m (--min-move)")
    frames, goals = np.concatenate(frames), np.concatenate(goals)
    distance = np.array([np.linalg.norm(s.ee - s.handle) for s in map(scene, states[frames])])
    return states[frames], states[goals], actions[frames], distance


def report(run: str, states, goals, actions, distance, bands: list[float]) -> str:
    policy = load_policy(f"{run}/checkpoints/last.ckpt", sample=False)
    mean = np.concatenate([policy.select_action(states[i:i + 4096], goals[i:i + 4096])
                           for i in range(0, len(states), 4096)])
    parts = []
    for lo, hi in zip(bands[:-1], bands[1:], strict=True):
        k = (distance >= lo) & (distance < hi)
        data_xyz, policy_xyz = actions[k, :3], mean[k, :3]
        norms = np.linalg.norm(data_xyz, axis=1), np.linalg.norm(policy_xyz, axis=1)
        cosine = (data_xyz * policy_xyz).sum(1) / (norms[0] * norms[1] + 1e-9)
        parts.append(f"[{lo:.2f}, {hi:.2f}) m, {k.sum()} frames: cosine {np.median(cosine):.2f}, length ratio "
                     f"{norms[1].mean() / norms[0].mean():.2f}, mse {((actions[k] - mean[k]) ** 2).sum(1).mean():.3f}")
    return f"{run}:\n  " + "\n  ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run folders of state-based trainings on the tabletop data")
    parser.add_argument("--data", required=True, help="dataset folder")
    parser.add_argument("--bands", type=float, nargs="+", default=[0.0, 0.03, 0.06, 0.1, 1.0],
                        help="edges of the distance bands, in metres")
    parser.add_argument("--min-move", type=float, default=0.05, help="drawer travel that makes a drawer episode")
    args = parser.parse_args()
    torch.set_num_threads(1)
    states, goals, actions, distance = drawer_frames(args.data, args.min_move)
    print(f"{len(states)} frames of drawer episodes")
    for run in args.runs:
        print(report(run, states, goals, actions, distance, args.bands))


if __name__ == "__main__":
    main()
