"""Scripted policies over the primitives, in the `tasks.collect` interface (`reset(env, rng)`,
`select_action(obs, env, rng)`): the offline-data policy and the state-access oracle."""

from __future__ import annotations

import numpy as np

from tasks.tabletop import specs
from tasks.tabletop.primitives import PlanPolicy, Reach, random_arm


class MixedDataPolicy:
    """One or two primitives per trajectory (`specs.data_plan`) with Gaussian action noise; once they are done,
    reaching moves to random points fill the trajectory to its length."""

    def __init__(self, noise: float):
        self.noise = noise
        self.plan: PlanPolicy | None = None
        self.names: list[str] = []

    def reset(self, env, rng: np.random.Generator) -> None:
        primitives = specs.data_plan(rng, env.state(), env.cube_in_hand)
        self.names = [p.name for p in primitives]
        self.plan = PlanPolicy(primitives, env.options["max_translation"], env.options["max_yaw"], self.noise)

    def select_action(self, obs: dict, env, rng: np.random.Generator) -> np.ndarray:
        if self.plan.done:
            self.plan.primitives.append(Reach(random_arm(rng)))
        return self.plan.act(env.state(), env.scene.arm.target.pos, rng)

    def episode_info(self) -> dict[str, list[str]]:
        return {"primitive": self.names, "plan": ["+".join(self.names)]}


class Oracle:
    """All stages of the task towards the evaluation goal, noise-free, then holding still with the gripper open."""

    def __init__(self):
        self.plan: PlanPolicy | None = None

    def reset(self, env, rng: np.random.Generator | None = None) -> None:
        primitives = specs.oracle_plan(env.task, env.state(), env.goal)
        self.plan = PlanPolicy(primitives, env.options["max_translation"], env.options["max_yaw"])

    def select_action(self, obs: dict, env, rng: np.random.Generator | None = None) -> np.ndarray:
        if self.plan.done:
            return np.array([0, 0, 0, 0, 1], np.float32)
        return self.plan.act(env.state(), env.scene.arm.target.pos)
