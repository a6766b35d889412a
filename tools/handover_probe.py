"""Closed-loop hand-over probe of two state-based `drawer` policies: which phase of an episode does one of them fail?

Each of the evaluation's goals is rolled out with policy A for the first `k` steps and policy B for the rest, and
the other way round, on the evaluation's own seeds and action noise (sampled actions, as the evaluation): with
k = 0 each pure rollout reproduces its run's `eval.json`. If a failing policy B succeeds once A has acted for its
first k steps, B fails before step k (the approach); if B still fails, it fails later, in the manipulation, or
undoes what A did. The probe prints, per k and order, success at the final step (the evaluation's test), at any
step and already at the hand-over, for the open and the close goals apart. Both runs must evaluate the same task
and goals. Used for the paper-sized-dataset diagnosis in docs/dataset-size.md:

    python tools/handover_probe.py runs/good runs/bad --steps 0 10 40
"""
import argparse
import json

import numpy as np
import torch

from crl.config import from_container
from crl.evaluate import goal_rng, num_eval_goals
from crl.policy import load_policy
from crl.tasks import load_task


def rollout(first, then, k: int, cfg, goals: int) -> np.ndarray:
    """(3, goals) booleans: success at the final step, at any step, and at step k, with `first` acting for the
    first k steps of every goal and `then` after; all goals step together, each in its own environment."""
    seed, task = cfg.eval.seed, load_task(cfg.task)
    envs = [task.make_env(cfg.task) for _ in range(goals)]
    obs = [env.reset(seed=seed + g, options={"goal_index": g})[0] for g, env in enumerate(envs)]
    rngs = [goal_rng(seed, g) for g in range(goals)]
    final, ever, at_k = np.zeros(goals, bool), np.zeros(goals, bool), np.zeros(goals, bool)
    for t in range(cfg.task.horizon):
        if t == k:
            at_k = ever.copy()
        policy = first if t < k else then
        actions = policy.select_action(np.stack([o["state"] for o in obs]), np.stack([o["goal_state"] for o in obs]),
                                       rngs=rngs)
        for g, env in enumerate(envs):
            obs[g], _, _, _, info = env.step(actions[g])
            final[g] = info["success"]
        ever |= final
    return np.stack([final, ever, at_k if k < cfg.task.horizon else ever])


def describe(outcome: np.ndarray, groups: dict[str, np.ndarray]) -> str:
    parts = []
    for label, row in zip(("final", "any step", "at hand-over"), outcome, strict=True):
        by_group = ", ".join(f"{name} {row[idx].mean():.2f}" for name, idx in groups.items())
        parts.append(f"{label} {row.mean():.2f} ({by_group})")
    return "; ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", help="run folder of policy A (usually the one that succeeds)")
    parser.add_argument("b", help="run folder of policy B, on the same task and goals")
    parser.add_argument("--steps", type=int, nargs="+", default=[0, 10, 40], help="hand-over steps k")
    parser.add_argument("--goals", type=int, default=None, help="default: as many as A's evaluation")
    args = parser.parse_args()
    torch.set_num_threads(1)
    a, b = (load_policy(f"{run}/checkpoints/last.ckpt", sample=True) for run in (args.a, args.b))
    cfg, cfg_b = from_container(a.config), from_container(b.config)
    if (cfg.task.name, cfg.eval.seed, cfg.task.options) != (cfg_b.task.name, cfg_b.eval.seed, cfg_b.task.options):
        raise SystemExit(f"{args.a} and {args.b}: the two runs evaluate different tasks or goals (task.name, "
                         "eval.seed, task.options must match)")
    goals = args.goals or num_eval_goals(cfg.task, cfg.eval)
    with open(f"{args.a}/eval.json") as f:
        groups = {name: np.array([i for i in idx if i < goals], int) for name, idx in json.load(f)["groups"].items()}
    for k in args.steps:
        for label, first, then in (("A then B", a, b), ("B then A", b, a)):
            label = f"{label[-1]} alone" if k == 0 else f"k={k} {label}"  # k = 0: the second policy throughout
            print(f"{label}: " + describe(rollout(first, then, k, cfg, goals), groups), flush=True)


if __name__ == "__main__":
    main()
