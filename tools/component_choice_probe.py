"""Closed-loop probe of a mixture policy (`algo.actor_components` > 1): does it fail because it picks a new
component at every step?

The evaluation samples a mixture's action afresh at each step: a component by its weight (an inverse CDF over the
weights sorted in decreasing order, at a uniform u from the noise's last column, `GaussianActor.act`), then that
component's mean plus Gaussian noise. Where the weights spread over distinct behaviours, consecutive steps may then
follow different ones and the arm dithers between them. The probe replays the run's evaluation
(`crl.evaluate.replay_evaluation`: its seeds, per-goal noise streams and batches of goals) three ways:

- `fresh`: the evaluation itself (u drawn at every step); it reproduces the run's `eval.json` sampled success;
- `sticky`: u drawn once per episode, so the episode keeps the same rank of component throughout (the k-th
  likeliest at every step), the action noise still fresh at each step;
- `likeliest`: u = 0, the most probable component at every step, with fresh action noise (the evaluation's "mean"
  action is this without the noise);
- `nucleus P` (`--nucleus P ...`): u drawn at every step but scaled into [0, P), so the component is sampled from
  the likeliest components that hold a share P of the weight, renormalised (top-p sampling); the others, each
  rare but drawn on some steps of every episode, are never taken;
- `temperature T` (`--temperature T ...`): u drawn at every step from the weights softened to w^(1/T), renormalised
  (T > 1 flatter, `inf` uniform over the components; T < 1 sharper, toward `likeliest`), the means unchanged.

It prints success per way, open and close goals apart, and the share of steps whose component rank differs from the
step before (`fresh` and `nucleus`; 0 for `sticky` and `likeliest` by construction). If `sticky` or `likeliest`
succeed where `fresh` fails, switching between behaviours is the failure; if `nucleus` succeeds where `fresh`
fails, the rare components are; if a flatter `temperature` does, the learnt weights are. Used in
docs/dataset-size.md:

    python tools/component_choice_probe.py runs/mix-a runs/mix-b [--nucleus 0.5 0.8 0.95] [--temperature 2 inf]

`--eval-seed S` rolls the ways out on another fixed goal set (`task.options.eval_seed=S`), not the run's
`eval.json`'s: for checking on other goals what the run's own goals showed.
"""
import argparse
import math

import numpy as np
import torch
from scipy.special import erfinv

from crl.config import from_container
from crl.evaluate import num_eval_goals, replay_evaluation, success_by_group, task_goal_groups
from crl.policy import load_policy


class ComponentNoise:
    """A goal's noise stream (`crl.evaluate.goal_rng`) whose draws keep the Gaussian action noise and set the last
    column, the one that picks a mixture's component, by `way`. It draws as many numbers from the goal's stream as
    the evaluation does, so the action noise is the evaluation's own, step for step."""

    def __init__(self, rng: np.random.Generator, way: str, mass: float = 1.0):
        self.rng, self.way, self.mass, self.first, self.last = rng, way, mass, None, None

    def standard_normal(self, size: int) -> np.ndarray:
        draw = self.rng.standard_normal(size)
        if self.first is None:
            self.first = draw[-1]
        if self.way == "sticky":
            draw[-1] = self.first
        elif self.way == "likeliest":
            draw[-1] = 0.0
        elif self.way == "nucleus":
            draw[-1] = nucleus_column(draw[-1], self.mass)
        self.last = draw[-1]
        return draw


class ComponentChoice:
    """The policy, with each goal's noise stream wrapped by `ComponentNoise` and its mixture's component drawn at
    `temperature` (the evaluation's `eval.component_temperature`); counts how often the chosen component's rank
    changes from one step to the next."""

    observation = "state"

    def __init__(self, policy, way: str, mass: float = 1.0, temperature: float = 1.0):
        self.policy, self.way, self.mass, self.temperature = policy, way, mass, temperature
        self.noise: dict[int, ComponentNoise] = {}  # by the goal stream's id; each keeps its stream, so ids stay unique
        self.rank: dict[int, int] = {}
        self.changes = self.steps = 0

    def reset(self, seed: int | None = None) -> None:
        self.noise.clear()
        self.rank.clear()
        self.policy.reset(seed)
        self.policy.component_temperature = self.temperature  # the policy is shared by the ways, one after another

    def select_action(self, obs: np.ndarray, goal: np.ndarray, rngs: list) -> np.ndarray:
        wrapped = [self.noise.setdefault(id(rng), ComponentNoise(rng, self.way, self.mass)) for rng in rngs]
        actor = self.policy.head.actor
        params = []  # the actor's output for this step (no second forward pass)
        handle = actor.register_forward_hook(lambda module, inputs, output: params.append(output))
        try:
            actions = self.policy.select_action(obs, goal, rngs=wrapped)
        finally:
            handle.remove()
        z = torch.tensor([noise.last for noise in wrapped], dtype=torch.float32)
        ranks = component_ranks(actor.components_of(params[0], self.temperature)[1], z).tolist()
        for rng, rank in zip(rngs, ranks, strict=True):
            if id(rng) in self.rank:
                self.steps += 1
                self.changes += rank != self.rank[id(rng)]
            self.rank[id(rng)] = rank
        return actions


def nucleus_column(z: float, mass: float) -> float:
    """The noise column whose u = erf(|z'| / sqrt 2) is `mass` times z's: the same quantile of the component choice,
    taken within the likeliest share `mass` of the weights (the sign, which the choice ignores, kept)."""
    return math.copysign(math.sqrt(2) * float(erfinv(mass * math.erf(abs(z) / math.sqrt(2)))), z)


def component_ranks(log_weights: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """The rank (0: the likeliest) of the component that noise column z (N,) picks from weights (N, K), as
    `GaussianActor.act` picks it: the first whose cumulative weight, sorted in decreasing order, exceeds
    u = erf(|z| / sqrt 2)."""
    below = torch.cumsum(log_weights.exp().sort(dim=-1, descending=True).values, dim=-1)[:, :-1]
    return (below <= torch.erf(z.abs() / 2**0.5)[:, None]).sum(-1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run folders of state-based trainings with a mixture policy")
    parser.add_argument("--ways", nargs="+", default=["fresh", "sticky", "likeliest"],
                        choices=["fresh", "sticky", "likeliest"])
    parser.add_argument("--nucleus", nargs="*", type=float, default=[], metavar="P",
                        help="also replay with the component drawn from the likeliest share P of the weights")
    parser.add_argument("--temperature", nargs="*", type=float, default=[], metavar="T",
                        help="also replay with the weights softened to w^(1/T) (inf: uniform)")
    parser.add_argument("--goals", type=int, default=None, help="default: as many as the run's evaluation")
    parser.add_argument("--eval-seed", type=int, default=None,
                        help="another goal set (task.options.eval_seed); default: the run's own evaluation goals")
    args = parser.parse_args()
    if any(not 0 < mass <= 1 for mass in args.nucleus):
        parser.error(f"--nucleus: each share must be in (0, 1], got {args.nucleus}")
    if any(not t > 0 for t in args.temperature):
        parser.error(f"--temperature: each must be positive (inf: uniform), got {args.temperature}")
    ways = ([(way, 1.0, 1.0, way) for way in args.ways]
            + [("nucleus", mass, 1.0, f"nucleus {mass:g}") for mass in args.nucleus]
            + [("fresh", 1.0, t, f"temperature {t:g}") for t in args.temperature])
    torch.set_num_threads(1)
    for run in args.runs:
        policy = load_policy(f"{run}/checkpoints/last.ckpt", sample=True)
        cfg = from_container(policy.config)
        components = cfg.algo.actor_components
        if cfg.task.obs.value != "state" or components < 2:
            raise SystemExit(f"{run}: needs a state-based run with a mixture policy (task.obs {cfg.task.obs.value!r}, "
                             f"algo.actor_components {components})")
        if args.eval_seed is not None:
            cfg.task.options["eval_seed"] = args.eval_seed
        goals = list(range(args.goals or num_eval_goals(cfg.task, cfg.eval)))
        groups = task_goal_groups(cfg.task, goals)
        where = "" if args.eval_seed is None else f", goals of eval_seed {args.eval_seed}"
        print(f"{run}: {components} components{where}", flush=True)
        for way, mass, temperature, label in ways:
            probe = ComponentChoice(policy, way, mass, temperature)
            result = replay_evaluation(probe, cfg.task, cfg.eval, goals)
            changes = (f"; rank changes {probe.changes / max(probe.steps, 1):.2f} of steps"
                       if way in ("fresh", "nucleus") else "")
            print("  " + success_by_group(label, result.success, groups) + changes, flush=True)


if __name__ == "__main__":
    main()
