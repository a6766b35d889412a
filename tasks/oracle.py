"""The state-access oracle on each task's fixed evaluation goals: shows the tasks are solvable and their
success thresholds sane.

    python -m tasks.oracle task=all goals=50 [horizon=400] [out=oracle.json]

Prints a markdown table (task, successes, rate, mean steps until the oracle's plan finished).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

import tasks
from crl.cli import key_values
from tasks.tabletop import TASK_NAMES
from tasks.tabletop.env import TabletopEnv
from tasks.tabletop.policies import Oracle

USAGE = "usage: python -m tasks.oracle [task=all|<name>] [goals=50] [horizon=400] [out=<file.json>]"


def run_oracle(task: str, goals: int = 50, horizon: int = 400) -> dict:
    """Success of the oracle on the first `goals` evaluation goals of `task`, judged at the final step."""
    env = TabletopEnv(task, obs="state", horizon=horizon, num_eval_goals=goals)
    successes, plan_steps = [], []
    try:
        for k in range(goals):
            env.reset(options={"goal_index": k})
            oracle = Oracle()
            oracle.reset(env)
            finished = horizon
            for t in range(horizon):
                _, _, _, _, info = env.step(oracle.select_action({}, env))
                if oracle.plan.done and finished == horizon:
                    finished = t + 1
            successes.append(bool(info["success"]))
            plan_steps.append(finished)
    finally:
        env.close()
    return {"task": task, "goals": goals, "horizon": horizon, "successes": int(np.sum(successes)),
            "success_rate": float(np.mean(successes)), "mean_plan_steps": float(np.mean(plan_steps)),
            "failed_goals": [k for k, ok in enumerate(successes) if not ok]}


def main(argv: list[str] | None = None) -> int:
    try:
        args = key_values(sys.argv[1:] if argv is None else argv, {"task", "goals", "horizon", "out"})
    except ValueError as exc:
        print(f"error: {exc}\n{USAGE}", file=sys.stderr)
        return 2
    name = args.get("task", "all")
    names = TASK_NAMES if name == "all" else (name,)
    if any(n not in TASK_NAMES for n in names):
        print(f"error: task={name!r}: the oracle covers all, {', '.join(TASK_NAMES)}", file=sys.stderr)
        return 2
    rows = []
    print("| task | successes | rate | mean steps to finish the plan | wall time (s) |\n|---|---|---|---|---|")
    for n in names:
        start = time.perf_counter()
        row = run_oracle(n, int(args.get("goals", 50)), int(args.get("horizon", 400)))
        row["wall_s"] = round(time.perf_counter() - start, 1)
        rows.append(row)
        print(f"| {n} | {row['successes']}/{row['goals']} | {row['success_rate']:.2f} | "
              f"{row['mean_plan_steps']:.0f} | {row['wall_s']} |", flush=True)
    if "out" in args:
        Path(args["out"]).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    assert tasks  # imported first: it selects the EGL backend before mujoco loads
    sys.exit(main())
