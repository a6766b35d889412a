"""Closed-loop probe of state-based `drawer` policies: where an evaluation says only that a goal failed, say how.

For each run folder, the policy of `checkpoints/last.ckpt` is rolled out on the evaluation's goals of the run's own
task config, with its evaluation seed and sampled actions, in the evaluation's own batches (so each goal's final
success is `eval.json`'s), and the probe prints: the share of goals whose success test holds at any
step and at the final step, the median step of the first success, the share of steps inside the threshold after it,
how far the drawer moved; the end effector's closest approach to the drawer handle and to the goal's end-effector
position, its distance from the latter at the final step and the length of its path (medians over goals); and, for
open and close goals apart and by outcome, on which side of the handle bar the arm waits before the drawer moves
(`bar_side`): behind it, where the scripted opening hooks the fingers, or in front, where the scripted closing
pushes. `--temperature T` rolls a mixture policy out with its component drawn at `eval.component_temperature=T`
in place of the run's own. Used for the paper-sized-dataset diagnosis in docs/dataset-size.md:

    python tools/drawer_probe.py runs/a runs/b --goals 50 [--temperature 2]
"""
import argparse

import numpy as np

from crl.config import from_container
from crl.evaluate import num_eval_goals, replay_evaluation
from crl.policy import load_policy
from tasks.tabletop.scene import SceneState

OVER_BAR = np.array([0.03, 0.06, 0.10])  # |x|, |y|, z of the end effector from the handle: low over the bar
DRAWER_MOVING = 0.02  # m of travel from the start: the drawer has begun to move


def bar_side(offsets: np.ndarray, opening: bool) -> str:
    """Where the arm spends most of its steps over the handle bar, from its offsets to the handle (T, 3) before the
    drawer moves: "needed" (behind the bar for an open goal, in front for a close goal), "other", or "never"
    (never over the bar)."""
    over = (np.abs(offsets[:, 0]) < OVER_BAR[0]) & (np.abs(offsets[:, 1]) < OVER_BAR[1]) & (offsets[:, 2] < OVER_BAR[2])
    if not over.any():
        return "never"
    behind = (offsets[over, 1] > 0).mean()  # +y is towards the drawer: behind the bar
    return "needed" if (behind if opening else 1 - behind) > 0.5 else "other"


class SceneRecorder:
    """An environment as the evaluation steps it, keeping each episode's goal index and goal, its scene after the
    reset and after every step, and each step's success in `episodes`, which the recorders of one evaluation share."""

    def __init__(self, env, episodes: list):
        self.env, self.episodes, self.current = env, episodes, None

    def reset(self, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.current = (options["goal_index"], SceneState.from_vector(obs["goal_state"]), [self.env.state()], [])
        self.episodes.append(self.current)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        _, _, scenes, hits = self.current
        scenes.append(self.env.state())
        hits.append(info["success"])
        return obs, reward, terminated, truncated, info


def probe(run_dir: str, goals: int | None, temperature: float | None = None) -> str:
    policy = load_policy(f"{run_dir}/checkpoints/last.ckpt", sample=True)
    cfg = from_container(policy.config)  # the task and seeds the run's own evaluation used
    if temperature is not None:
        cfg.eval.component_temperature = temperature
    goals = goals or num_eval_goals(cfg.task, cfg.eval)
    episodes: list = []
    replay_evaluation(policy, cfg.task, cfg.eval, list(range(goals)), wrap=lambda env: SceneRecorder(env, episodes))
    ever, final, first, held, moved, reach, arm_near, arm_final, path = [], [], [], [], [], [], [], [], []
    sides: dict[str, list[tuple[str, bool]]] = {"open": [], "close": []}
    asked = sorted((e for e in episodes if e[0] < goals), key=lambda e: e[0])  # whole batches ran: the asked goals
    for _, goal, scenes, hits in asked:
        hits = np.array(hits)
        ever.append(hits.any())
        final.append(hits[-1])
        if hits.any():
            first.append(np.argmax(hits))
            held.append(hits[first[-1]:].mean())
        ee = np.array([s.ee for s in scenes])  # (T + 1, 3): the start, then after each step
        to_handle = np.array([s.ee - s.handle for s in scenes])
        drawer_travel = np.abs(np.array([s.drawer for s in scenes]) - scenes[0].drawer)
        moved.append(drawer_travel[-1])
        reach.append(np.linalg.norm(to_handle[1:], axis=1).min())
        to_goal_arm = np.linalg.norm(ee[1:] - goal.ee, axis=1)
        arm_near.append(to_goal_arm.min())
        arm_final.append(to_goal_arm[-1])
        path.append(np.linalg.norm(np.diff(ee, axis=0), axis=1).sum())
        moving = drawer_travel >= DRAWER_MOVING
        before_move = to_handle[:np.argmax(moving) if moving.any() else len(scenes)]
        opening = goal.drawer > scenes[0].drawer
        sides["open" if opening else "close"].append((bar_side(before_move, opening), bool(hits[-1])))
    return (f"{run_dir}: {goals} goals; success at any step {np.mean(ever):.2f}, at the final step "
            f"{np.mean(final):.2f}; "
            f"first success at step {np.median(first) if first else float('nan'):.0f} (median), "
            f"{np.mean(held) if held else float('nan'):.2f} of the steps after it inside the threshold; drawer moved "
            f"{np.mean(moved):.3f} m (mean); end effector's closest approach to the handle {np.median(reach):.3f} m, "
            f"to the goal's end-effector position {np.median(arm_near):.3f} m, at the final step "
            f"{np.median(arm_final):.3f} m from it, path {np.median(path):.2f} m (medians); before the drawer moves, "
            f"over the bar on the side the goal needs / the other side / never: " + side_counts(sides))


def side_counts(sides: dict[str, list[tuple[str, bool]]]) -> str:
    parts = []
    for kind, rows in sides.items():
        for label, reached in (("reached", True), ("failed", False)):
            found = [side for side, ok in rows if ok == reached]
            parts.append(f"{kind} goals {label} {'/'.join(str(found.count(s)) for s in ('needed', 'other', 'never'))}")
    return ", ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run folders of state-based drawer trainings")
    parser.add_argument("--goals", type=int, default=None, help="default: as many as the run's evaluation")
    parser.add_argument("--temperature", type=float, default=None, metavar="T",
                        help="a mixture's eval.component_temperature (default: the run's own)")
    args = parser.parse_args()
    if args.temperature is not None and not args.temperature > 0:
        parser.error(f"--temperature: must be positive (inf: uniform), got {args.temperature}")
    for run in args.runs:
        print(probe(run, args.goals, args.temperature), flush=True)


if __name__ == "__main__":
    main()
