"""Write docs/tasks.md: per task an initial observation and its goal, the success rule, the oracle's success on the
50 evaluation goals and the mixed dataset's statistics.

    python -m tasks.report data=<mixed dataset> oracle=<tasks.oracle out json> [out=docs]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np

import tasks  # noqa: F401  (EGL before mujoco)
from crl.cli import Arg, Tool
from tasks.tabletop import TASK_NAMES, specs
from tasks.tabletop.analysis import dataset_report
from tasks.tabletop.env import DEFAULTS, TabletopEnv

RULES = {
    "drawer": "drawer handle within {drawer_threshold} m of its goal position",
    "pick_place_table": "cube within {object_threshold} m of its goal, height error < {height_threshold} m",
    "pick_place_drawer": "cube within {object_threshold} m of its goal inside the drawer, height error "
                         "< {height_threshold} m",
    "push_block_open_drawer": "block within {object_threshold} m of its goal (height error < {height_threshold} m) "
                              "and drawer handle within {drawer_threshold} m of its goal",
    "push_block_close_drawer": "block within {object_threshold} m of its goal (height error < {height_threshold} m) "
                               "and drawer handle within {drawer_threshold} m of its goal",
}


HEIGHT = 144  # 48x48 frames are shown 3x enlarged; 128x128 ones are padded to this height


def _panel(image: np.ndarray) -> np.ndarray:
    k = max(1, HEIGHT // image.shape[0])
    image = image.repeat(k, 0).repeat(k, 1)
    pad = HEIGHT - image.shape[0]
    return np.pad(image, ((pad // 2, pad - pad // 2), (0, 0), (0, 0)), constant_values=255)


def task_figure(task: str, path: Path, goal_index: int = 0) -> None:
    """[start | goal] at 128x128, then the same pair at the 48x48 the policy sees (pixels enlarged 3x)."""
    panels = []
    for size in (128, 48):
        env = TabletopEnv(task, image_size=size, num_eval_goals=goal_index + 1)
        obs, _ = env.reset(options={"goal_index": goal_index})
        panels += [_panel(obs["image"]), _panel(obs["goal_image"])]
        env.close()
    gap, wide = np.full((HEIGHT, 4, 3), 255, np.uint8), np.full((HEIGHT, 16, 3), 255, np.uint8)
    iio.imwrite(path, np.concatenate([panels[0], gap, panels[1], wide, panels[2], gap, panels[3]], 1))


def write_report(data: Path, oracle_rows: list[dict], out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    (out / "tasks").mkdir(exist_ok=True)
    stats = dataset_report(data)
    oracle = {row["task"]: row for row in oracle_rows}
    lines = ["# Simulated tasks", "",
             "The paper's five image-based manipulation tasks on a simulated WidowX 250 (`tasks/tabletop`). "
             "Images come from the `front` camera at 48x48 (64 and 128 selectable with `task.image_size`). "
             "Actions are 5-D `[dx, dy, dz, dyaw, gripper]` in [-1, 1] (the authors' simulated action space), scaled "
             f"by {DEFAULTS['max_translation']} m and {DEFAULTS['max_yaw']} rad per step and executed at "
             f"{1 / DEFAULTS['control_dt']:.0f} Hz as Bridge actions by the arm's controller (`tasks/widowx.py`). "
             "Episodes last 400 steps; success is judged on object state at the final step.", "",
             "Each figure: the start observation and the goal image of evaluation goal 0 at 128x128, then the same "
             "pair at 48x48.", ""]
    for task in TASK_NAMES:
        figure = out / "tasks" / f"{task}.png"
        task_figure(task, figure)
        row = oracle.get(task)
        result = (f"{row['successes']}/{row['goals']} ({row['success_rate']:.2f}), plan finished after "
                  f"{row['mean_plan_steps']:.0f} steps on average" if row else "not measured")
        lines += [f"## `{task}`", "", specs.TASKS[task].description.capitalize() + ".", "",
                  f"![{task}: start and goal](tasks/{task}.png)", "",
                  f"- Success: {RULES[task].format(**DEFAULTS)}.",
                  f"- Oracle (`tasks/tabletop/policies.py:Oracle`, state access, no noise): {result}.",
                  f"- Trajectories of the dataset below that solve one of its 50 evaluation pairs from the pair's "
                  f"start: {stats['completions'][task]} of {stats['episodes']}; that end inside some goal's success "
                  f"region from outside it: {stats['goal_reaches'][task]}.", ""]
    n = stats["episodes"]
    drawer_moves = [abs(g.drawer - s.drawer) for s, g in specs.evaluation_set("drawer", 50, DEFAULTS["eval_seed"])]
    drawer_lo, drawer_hi = min(drawer_moves), max(drawer_moves)
    lines += ["## The mixed offline dataset", "",
              f"`python -m tasks.collect task=all transitions={stats['collect']['transitions']} "
              f"seed={stats['collect']['seed']} out={stats['path']}`: {stats['transitions']} transitions in {n} "
              "trajectories of "
              f"{stats['episode_length']['min']}-{stats['episode_length']['max']} frames (mean "
              f"{stats['episode_length']['mean']:.1f}). Each trajectory starts from a randomised scene (a quarter with "
              "the block obstructing the drawer, 15% with the cube already in the gripper) and runs one or two "
              "primitives with Gaussian action noise; reaching moves fill the rest. No trajectory holds a pick with "
              "its place, or a block push with a drawer motion, so the multi-stage tasks must be stitched.", "",
              "| plan | trajectories | share |", "|---|---|---|"]
    lines += [f"| {plan} | {count} | {count / n:.3f} |" for plan, count in sorted(stats["plans"].items())]
    lines += ["", "| primitive | runs |", "|---|---|"]
    lines += [f"| {p} | {c} |" for p, c in sorted(stats["primitives"].items())]
    lines += ["", "*Completions* counts trajectories whose first frame matches an evaluation pair's start and whose "
              "last frame satisfies its goal under the success rule (`tasks/tabletop/analysis.py`). For `drawer`, "
              "one open or close primitive from a closed or open drawer *is* the whole task, so this dataset, like "
              "any with those primitives, contains solutions of it; the paper states that none of its trajectories "
              "complete a task. So `drawer` tests no stitching: one primitive of the data solves it. Evaluation goals "
              "move the block and the cube by more than twice their 0.08 m threshold, so an object left alone cannot "
              f"count as moved; the drawer's goals are {drawer_lo:.3f}-{drawer_hi:.3f} m from their start, 1.4-1.8 "
              "times its 0.065 m threshold and not twice it, which is why random actions that push the drawer shut "
              "solve a good share of the `close` goals. The few completions of the other tasks come from two "
              "sources found by inspecting them: the drawer's 0.12 m travel is less than twice the 0.065 m "
              "threshold, so a half-open drawer is within the threshold of both `open` and `closed` and a lone "
              "block push then satisfies a push-block task; and a push or a drawer motion that drags the cube along "
              "the table.", "",
              "How this differs from the authors' simulation: theirs is a Sawyer arm in PyBullet (from the PTP "
              "benchmark) whose grasp attaches an object when the gripper closes near it, with 0.05 m and 5 degree "
              "steps; here a WidowX 250 in MuJoCo grasps by friction, with 0.03 m and 0.1 rad steps at 5 Hz.", "",
              "Regenerate this page:", "", "```",
              "python -m tasks.collect task=all transitions=250000 out=<mixed>",
              "python -m tasks.oracle task=all goals=50 out=oracle.json",
              f"python -m tasks.report data=<mixed> oracle=oracle.json out={out}", "```", ""]
    page = out / "tasks.md"
    page.write_text("\n".join(lines))
    return page


CLI = Tool("python -m tasks.report", "The tasks page (docs/tasks.md): task images, success rules, the mixed "
           "dataset's statistics and, if given, the oracle's results.", {
    "data": Arg(Path, help="the mixed tabletop dataset folder"),
    "oracle": Arg(Path, None, help="the oracle's JSON rows (python -m tasks.oracle out=...)"),
    "out": Arg(Path, Path("docs"), help="the folder the page and images go to"),
})


def main(argv: list[str] | None = None) -> int:
    def run(args: dict) -> int:
        rows = json.loads(args["oracle"].read_text()) if args["oracle"] else []
        print(write_report(args["data"], rows, args["out"]))
        return 0

    return CLI.main(argv, run, errors=(FileNotFoundError, json.JSONDecodeError))


if __name__ == "__main__":
    sys.exit(main())
