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
from crl.cli import Arg, Tool
from tasks.tabletop import TASK_NAMES
from tasks.tabletop.env import TabletopEnv
from tasks.tabletop.policies import Oracle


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


CLI = Tool("python -m tasks.oracle", "A state-access scripted oracle on each task's evaluation goals: shows every "
           "goal is reachable with the task's controls and horizon.", {
    "task": Arg(str, "all", choices=("all", *TASK_NAMES), help="one task, or all five"),
    "goals": Arg(int, 50, min=1, help="the first this many evaluation goals"),
    "horizon": Arg(int, 400, min=1, help="steps per episode"),
    "out": Arg(Path, None, help="write the rows there as JSON"),
})


def main(argv: list[str] | None = None) -> int:
    def run(args: dict) -> int:
        names = TASK_NAMES if args["task"] == "all" else (args["task"],)
        rows = []
        print("| task | successes | rate | mean steps to finish the plan | wall time (s) |\n|---|---|---|---|---|")
        for n in names:
            start = time.perf_counter()
            row = run_oracle(n, args["goals"], args["horizon"])
            row["wall_s"] = round(time.perf_counter() - start, 1)
            rows.append(row)
            print(f"| {n} | {row['successes']}/{row['goals']} | {row['success_rate']:.2f} | "
                  f"{row['mean_plan_steps']:.0f} | {row['wall_s']} |", flush=True)
        if args["out"]:
            args["out"].write_text(json.dumps(rows, indent=2))
        return 0

    return CLI.main(argv, run)


if __name__ == "__main__":
    assert tasks  # imported first: it selects the EGL backend before mujoco loads
    sys.exit(main())
