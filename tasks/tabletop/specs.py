"""The five tasks of the paper on the tabletop scene: start/goal samplers, success rules and oracle plans; and the
scene and plan distributions of the mixed offline dataset that serves all five.

Success is judged on object state at the final step, with the paper's thresholds: the drawer handle within
`drawer_threshold` (0.065 m) of its goal; a moved object within `object_threshold` (0.08 m) of its goal with a
height error under `height_threshold` (0.01 m). The arm's pose in the goal image is irrelevant to success.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tasks.tabletop.primitives import (
    TABLE_REGION,
    CloseDrawer,
    OpenDrawer,
    Pick,
    Place,
    Primitive,
    PushBlock,
    Reach,
    cube_in_drawer,
    drawer_fully,
    random_arm,
)
from tasks.tabletop.scene import BLOCK_HALF, CUBE_HALF, DRAWER_TRAVEL, DRAWER_X, SceneState, handle_position

TASK_NAMES = ("drawer", "pick_place_table", "pick_place_drawer", "push_block_open_drawer", "push_block_close_drawer")
BLOCK_BLOCKS_OPENING = np.array([DRAWER_X, 0.045])  # just in front of the closed drawer's handle
BLOCK_BLOCKS_CLOSING = np.array([DRAWER_X, -0.058])  # against the open drawer's handle, hiding it
# Evaluation goals move the block or cube farther than twice its success threshold (2 x 0.08 m), so no object can
# be near enough to both its start and its goal for a trajectory that leaves it alone to count as solving the task.
# The drawer cannot: its travel (0.12 m) is under twice its threshold (0.065 m); its goals move it 0.094-0.118 m.
MIN_GOAL_DISPLACEMENT = 0.165
BLOCK_PUSH_ASIDE = (MIN_GOAL_DISPLACEMENT, 0.18)  # the multi-stage goals push the block this far along -x
BLOCK_PARKED = np.array([[0.16, -0.22], [0.22, -0.16]])  # out of the way in tasks that do not use it
CUBE_PARKED = np.array([[0.38, -0.24], [0.44, -0.18]])


def clear_of_drawer(xy: np.ndarray, half: float, drawer: float) -> bool:
    """Whether an object of half-size `half` at `xy` on the table stays out of the drawer's footprint."""
    handle_front = handle_position(drawer)[1] - 0.006
    return bool(abs(xy[0] - DRAWER_X) > 0.09 + half or xy[1] < handle_front - half - 0.004)


def _first(rng: np.random.Generator, draw: Callable, ok: Callable, tries: int = 1000, required: str = ""):
    """Rejection sampling with a bound: the first of `tries` draws that is `ok`, else None (or, when the draw is
    `required`, an error naming it: the regions are sized so that this never happens)."""
    for _ in range(tries):
        x = draw()
        if ok(x):
            return x
    if required:
        raise RuntimeError(f"no valid {required} in {tries} draws")
    return None


def _on_table(xy: np.ndarray, half: float) -> np.ndarray:
    return np.array([xy[0], xy[1], half])


def _uniform(rng: np.random.Generator, box: np.ndarray) -> np.ndarray:
    return rng.uniform(box[0], box[1])


def _parked(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    return _on_table(_uniform(rng, BLOCK_PARKED), BLOCK_HALF), _on_table(_uniform(rng, CUBE_PARKED), CUBE_HALF)


def _scene(rng: np.random.Generator, drawer: float, block: np.ndarray, cube: np.ndarray) -> SceneState:
    return SceneState(random_arm(rng), 0.0, 1.0, drawer, block, cube)


# --------------------------------------------------------------------------------------------- task samplers
def _drawer(rng):
    opened = bool(rng.integers(2))
    block, cube = _parked(rng)
    start = _scene(rng, drawer_fully(rng, opened), block, cube)
    return start, _scene(rng, drawer_fully(rng, not opened), block, cube)


def _pick_place_table(rng):
    block, _ = _parked(rng)
    a, b = _first(rng, lambda: (_uniform(rng, TABLE_REGION), _uniform(rng, TABLE_REGION)),
                  lambda ab: np.linalg.norm(ab[0] - ab[1]) > MIN_GOAL_DISPLACEMENT
                  and min(np.linalg.norm(ab[0] - block[:2]), np.linalg.norm(ab[1] - block[:2])) > 0.07,
                  required="cube start and goal")
    start = _scene(rng, 0.0, block, _on_table(a, CUBE_HALF))
    return start, _scene(rng, 0.0, block, _on_table(b, CUBE_HALF))


def _pick_place_drawer(rng):
    block, _ = _parked(rng)
    drawer = drawer_fully(rng, True)
    a = _first(rng, lambda: rng.uniform([0.24, -0.22], [0.43, -0.1]), lambda a: np.linalg.norm(a - block[:2]) > 0.07,
               required="cube start")
    start = _scene(rng, drawer, block, _on_table(a, CUBE_HALF))
    return start, _scene(rng, drawer, block, cube_in_drawer(drawer, rng))


def _push_block_drawer(opening: bool):
    def sample(rng):
        _, cube = _parked(rng)
        spot = BLOCK_BLOCKS_OPENING if opening else BLOCK_BLOCKS_CLOSING
        block = _on_table(spot + rng.uniform([-0.02, -0.004], [0.02, 0.004]), BLOCK_HALF)
        aside = _on_table(np.array([block[0] - rng.uniform(*BLOCK_PUSH_ASIDE), block[1]]), BLOCK_HALF)
        start = _scene(rng, drawer_fully(rng, not opening), block, cube)
        return start, _scene(rng, drawer_fully(rng, opening), aside, cube)
    return sample


@dataclass(frozen=True)
class TaskSpec:
    name: str
    sample: Callable[[np.random.Generator], tuple[SceneState, SceneState]]  # (start, goal) scene states
    moves: tuple[str, ...]  # objects judged by the success rule: "drawer", "block", "cube"
    description: str


TASKS: dict[str, TaskSpec] = {
    "drawer": TaskSpec("drawer", _drawer, ("drawer",), "open the closed drawer or close the open one"),
    "pick_place_table": TaskSpec("pick_place_table", _pick_place_table, ("cube",),
                                 "pick the red cube up and place it elsewhere on the table"),
    "pick_place_drawer": TaskSpec("pick_place_drawer", _pick_place_drawer, ("cube",),
                                  "pick the red cube up from the table and place it in the open drawer"),
    "push_block_open_drawer": TaskSpec("push_block_open_drawer", _push_block_drawer(True), ("block", "drawer"),
                                       "push the green block out of the way, then open the drawer it obstructs"),
    "push_block_close_drawer": TaskSpec("push_block_close_drawer", _push_block_drawer(False), ("block", "drawer"),
                                        "push the green block away from the open drawer's handle, then close it"),
}


def evaluation_set(task: str, num_goals: int, seed: int) -> list[tuple[SceneState, SceneState]]:
    """The task's fixed (start, goal) pairs: a function of (task, seed) only."""
    rng = np.random.default_rng([seed, TASK_NAMES.index(task)])
    return [TASKS[task].sample(rng) for _ in range(num_goals)]


def success(task: str, state: SceneState, goal: SceneState, thresholds: dict[str, float]) -> bool:
    """The paper's state-based success rule for `task` (see the module docstring)."""
    ok = True
    for obj in TASKS[task].moves:
        if obj == "drawer":  # the handle moves along y only, so its distance is the opening's difference
            ok &= abs(state.drawer - goal.drawer) < thresholds["drawer_threshold"]
        else:
            now, want = getattr(state, obj), getattr(goal, obj)
            ok &= bool(np.linalg.norm(now - want) < thresholds["object_threshold"])
            ok &= bool(abs(now[2] - want[2]) < thresholds["height_threshold"])
    return bool(ok)


def oracle_plan(task: str, start: SceneState, goal: SceneState) -> list[Primitive]:
    """All stages of the task, in order, towards the goal's object state."""
    plans = {
        "drawer": lambda: [OpenDrawer(goal.drawer) if goal.drawer > start.drawer else CloseDrawer(goal.drawer)],
        "pick_place_table": lambda: [Pick(), Place(goal.cube)],
        "pick_place_drawer": lambda: [Pick(), Place(goal.cube)],
        "push_block_open_drawer": lambda: [PushBlock(goal.block), OpenDrawer(goal.drawer)],
        "push_block_close_drawer": lambda: [PushBlock(goal.block), CloseDrawer(goal.drawer)],
    }
    return plans[task]()


# ------------------------------------------------------------------------------------------- offline data
PRIMITIVE_NAMES = ("reach", "pick", "place", "push_block", "open_drawer", "close_drawer")


def sample_data_scene(rng: np.random.Generator) -> tuple[SceneState, bool]:
    """A randomised scene for one offline trajectory, and whether it starts with the cube in the gripper.

    A quarter of scenes put the block where it obstructs the drawer, as in the two multi-stage tasks.
    """
    drawer = float(rng.choice([rng.uniform(0, 0.01), rng.uniform(0.1, DRAWER_TRAVEL), rng.uniform(0, DRAWER_TRAVEL)]))
    mode = rng.random()
    if mode < 0.125:
        drawer = drawer_fully(rng, False)
        block = _on_table(BLOCK_BLOCKS_OPENING + rng.uniform([-0.02, -0.004], [0.02, 0.004]), BLOCK_HALF)
    elif mode < 0.25:
        drawer = drawer_fully(rng, True)
        block = _on_table(BLOCK_BLOCKS_CLOSING + rng.uniform([-0.02, -0.004], [0.02, 0.004]), BLOCK_HALF)
    else:
        block = _first(rng, lambda: _on_table(_uniform(rng, TABLE_REGION), BLOCK_HALF),
                       lambda b: clear_of_drawer(b, BLOCK_HALF, drawer), required="block placement")
    if drawer > 0.09 and rng.random() < 0.25:
        cube = cube_in_drawer(drawer, rng)
    else:  # on the table, clear of the block and the drawer (the table region always has room for both)
        cube = _first(rng, lambda: _on_table(_uniform(rng, TABLE_REGION), CUBE_HALF),
                      lambda c: np.linalg.norm(c[:2] - block[:2]) > 0.06 and clear_of_drawer(c, CUBE_HALF, drawer),
                      required="cube placement")
    in_hand = bool(rng.random() < 0.15)
    return SceneState(random_arm(rng), 0.0, 1.0, drawer, block, cube), in_hand


def _cube_target(rng: np.random.Generator, state: SceneState) -> np.ndarray:
    if state.drawer > 0.09 and rng.random() < 0.4:
        return cube_in_drawer(state.drawer, rng)
    return _first(rng, lambda: _on_table(_uniform(rng, TABLE_REGION), CUBE_HALF),
                  lambda c: np.linalg.norm(c[:2] - state.block[:2]) > 0.06
                  and clear_of_drawer(c, CUBE_HALF, state.drawer))


def _push_target(rng: np.random.Generator, state: SceneState) -> np.ndarray | None:
    """A straight push of 0.05-0.15 m along x or y that keeps the block on the table and clear of cube and
    drawer; None when the block is boxed in (then the plan does not push)."""
    def ok(xy):
        in_bounds = np.all(xy >= TABLE_REGION[0] - [0.02, 0.0]) and np.all(xy <= TABLE_REGION[1] + [0.02, 0.04])
        return bool(in_bounds and np.linalg.norm(xy - state.cube[:2]) > 0.06
                    and clear_of_drawer(xy, BLOCK_HALF, state.drawer))

    steps = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]])
    return _first(rng, lambda: state.block[:2] + steps[rng.integers(4)] * rng.uniform(0.05, 0.15), ok, tries=200)


def data_plan(rng: np.random.Generator, state: SceneState, in_hand: bool) -> list[Primitive]:
    """One or two primitives for a trajectory, never a whole evaluation task: no pick with its place, no block
    push with a drawer motion. Reaching moves to random points fill the rest of the trajectory."""
    reach = Reach(random_arm(rng))
    if in_hand:
        target = _cube_target(rng, state)
        options = [[Place(target)], [reach, Place(target)]] if target is not None else [[reach]]
    else:
        opening = state.drawer < 0.05 or (state.drawer < DRAWER_TRAVEL - 0.04 and rng.random() < 0.5)
        drawer = OpenDrawer(drawer_fully(rng, True)) if opening else CloseDrawer(drawer_fully(rng, False))
        options = [[reach], [Pick()], [reach, Pick()], [drawer], [reach, drawer]]
        push = _push_target(rng, state)
        if push is not None:
            options += [[PushBlock(push)], [reach, PushBlock(push)]]
    return options[rng.integers(len(options))]
