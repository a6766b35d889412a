"""Offline probe of state-based tabletop policies: near a pure reaching goal, does the mean action point at it?

For each of the run's evaluation (start, goal) pairs, the scene is kept as at the start and the arm is placed at
`radius` from the goal's end-effector position, in random directions; the goal is the same scene with the arm at
that position, so the only thing to do is to move the arm back. The probe prints, per radius, the median cosine
between the mean action's xyz part and the direction to the target, and the median length of that part. It tells
whether a run that comes less close to the goal's arm position in closed loop (tools/drawer_probe.py) has learnt
fine reaching worse than another. Used for the paper-sized-dataset diagnosis in docs/dataset-size.md:

    python tools/reach_probe.py runs/a runs/b
"""
import argparse

import numpy as np
import torch

from crl.config import from_container
from crl.policy import load_policy
from crl.tasks import load_task


def displaced_arms(pairs, radius: float, per_pair: int, rng: np.random.Generator):
    """(states, reaching goals, directions back to the target) for arms `radius` from each goal's arm position."""
    states, goals, back = [], [], []
    for start, goal in pairs:
        target = start.with_(ee=goal.ee)
        for _ in range(per_pair):
            offset = rng.normal(size=3)
            offset *= radius / np.linalg.norm(offset)
            states.append(start.with_(ee=goal.ee + offset).vector())
            goals.append(target.vector())
            back.append(-offset / radius)
    return np.stack(states), np.stack(goals), np.stack(back)


def report(run: str, radii: list[float], per_pair: int, seed: int) -> str:
    policy = load_policy(f"{run}/checkpoints/last.ckpt", sample=False)
    cfg = from_container(policy.config)
    pairs = load_task(cfg.task).make_env(cfg.task).eval_set  # the run's own evaluation pairs
    rng = np.random.default_rng(seed)
    parts = []
    for radius in radii:
        states, goals, back = displaced_arms(pairs, radius, per_pair, rng)
        move = policy.select_action(states, goals)[:, :3]
        length = np.linalg.norm(move, axis=1)
        cosine = (move * back).sum(axis=1) / np.maximum(length, 1e-9)
        parts.append(f"{radius * 100:.0f} cm: cosine {np.median(cosine):.2f}, length {np.median(length):.2f}")
    return f"{run}: " + "; ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run folders of state-based trainings on a tabletop task")
    parser.add_argument("--radii", type=float, nargs="+", default=[0.01, 0.02, 0.04, 0.08],
                        help="distances of the displaced arm from the target, in metres")
    parser.add_argument("--per-pair", type=int, default=8, help="random directions per evaluation pair")
    parser.add_argument("--seed", type=int, default=0, help="seeds the directions (the same for every run)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    for run in args.runs:
        print(report(run, args.radii, args.per_pair, args.seed), flush=True)


if __name__ == "__main__":
    main()
