"""Closed-loop hand-over probe of two state-based `drawer` policies: which phase of an episode does one of them fail?

Each of the evaluation's goals is rolled out with policy A for the first `k` steps and policy B for the rest, and
the other way round, as A's evaluation steps them (`crl.evaluate.replay_evaluation`: its seeds, per-goal action
noise and batches of goals; sampled actions): with k = 0 each pure rollout reproduces its run's `eval.json` where
the two runs' evaluations share their settings. If a failing policy B succeeds once A has acted for its first k
steps, B fails before step k (the approach); if B still fails, it fails later, in the manipulation, or undoes what A
did. The probe prints, per k and order, success at the final step (the evaluation's test) and the success the first
policy alone has reached by the hand-over (its rollout cut to k steps), for the open and the close goals apart. Both
runs must evaluate the same task and goals. Used for the paper-sized-dataset diagnosis in docs/dataset-size.md:

    python tools/handover_probe.py runs/good runs/bad --steps 0 10 40
"""
import argparse

import numpy as np
from omegaconf import OmegaConf

from crl.config import from_container
from crl.evaluate import num_eval_goals, replay_evaluation, success_by_group, task_goal_groups
from crl.policy import load_policy


class HandOver:
    """Acts as `first` for the first k steps of an episode and as `then` after. `rollout` asks for one batch of
    actions a step and `replay_evaluation` resets the policy at each batch of goals, so the step is the number of
    calls since `reset`."""

    observation = "state"

    def __init__(self, first, then, k: int):
        self.first, self.then, self.k, self.calls = first, then, k, 0

    def reset(self, seed: int | None = None) -> None:
        self.calls = 0
        self.first.reset(seed)
        self.then.reset(seed)

    def select_action(self, obs: np.ndarray, goal: np.ndarray, rngs: list | None = None) -> np.ndarray:
        policy = self.first if self.calls < self.k else self.then
        self.calls += 1
        return policy.select_action(obs, goal, rngs=rngs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", help="run folder of policy A (usually the one that succeeds)")
    parser.add_argument("b", help="run folder of policy B, on the same task and goals")
    parser.add_argument("--steps", type=int, nargs="+", default=[0, 10, 40], help="hand-over steps k")
    parser.add_argument("--goals", type=int, default=None, help="default: as many as A's evaluation")
    args = parser.parse_args()
    a, b = (load_policy(f"{run}/checkpoints/last.ckpt", sample=True) for run in (args.a, args.b))
    cfg, cfg_b = from_container(a.config), from_container(b.config)
    if (cfg.task.name, cfg.eval.seed, cfg.task.options) != (cfg_b.task.name, cfg_b.eval.seed, cfg_b.task.options):
        raise SystemExit(f"{args.a} and {args.b}: the two runs evaluate different tasks or goals (task.name, "
                         "eval.seed, task.options must match)")
    goals = list(range(args.goals or num_eval_goals(cfg.task, cfg.eval)))
    groups = task_goal_groups(cfg.task, goals)
    for k in args.steps:
        for label, first, then in (("A then B", a, b), ("B then A", b, a)):
            final = replay_evaluation(HandOver(first, then, k), cfg.task, cfg.eval, goals).success
            if not k:  # the second policy throughout
                print(success_by_group(f"{label[-1]} alone: final", final, groups), flush=True)
                continue
            cut = OmegaConf.merge(cfg.task, {"horizon": k})  # the first policy alone, cut at the hand-over
            reached = replay_evaluation(first, cut, cfg.eval, goals).success
            print(success_by_group(f"k={k} {label}: final", final, groups) + "; "
                  + success_by_group(f"{label[0]} alone by step {k}", reached, groups), flush=True)


if __name__ == "__main__":
    main()
