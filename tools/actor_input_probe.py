"""Offline probe of what a state-based `drawer` actor reads: how far its mean action moves when one part of its
input is replaced by another sample's.

On one fixed batch of a dataset's transitions, relabelled as the run trained (its goal sampling and discount), each
of the 12-D state's parts (end effector, yaw, gripper, drawer, block, cube) is permuted across the batch, in the
observation or in the goal, the others kept, and the probe prints the mean distance of the actor's mean action from
its unpermuted one (raw action units, [-1, 1] per dimension), beside the mean action's length, the spread of the
data's actions (the mean distance between two samples' actions) and how far the actor is from the data's action. An
actor that ignores the goal's drawer opening cannot tell an open goal from a close one at the same state. The batch
is reported whole and on its transitions whose goal asks the drawer to move (`--moved` m or more between the
state's opening and the goal's), where the goal's drawer is what the action should follow; then on the run's own
evaluation pairs (the scene at each episode's start and its goal; no data action there), the open goals and the
close goals apart, where the permutation mixes the two directions' goals, beside the data's own version of them: the
first frame of each data episode that moves the drawer, its goal the episode's last frame (all of them, then those
of the run's own training episodes and the rest apart). Used for the paper-sized-dataset diagnosis in
docs/dataset-size.md:

    python tools/actor_input_probe.py runs/a runs/b --data ~/.cache/crl/datasets/<key>
"""
import argparse

import numpy as np
import torch

from crl.algorithms import module_from_checkpoint
from crl.config import from_container
from crl.data.datamodule import gather_batch
from crl.data.format import open_dataset
from crl.data.sampling import TransitionSampler, split_episodes
from crl.tasks import load_task
from tasks.tabletop.analysis import drawer_episode_starts, evaluation_start_states
from tasks.tabletop.scene import STATE_PARTS

DRAWER = STATE_PARTS["drawer"].start


def permuted(x: torch.Tensor, part: slice, order: torch.Tensor) -> torch.Tensor:
    """x with the columns of `part` taken from the rows `order`: that part from another sample, the rest its own."""
    out = x.clone()
    out[:, part] = x[order, part]
    return out


@torch.no_grad()
def probe(actor, obs: torch.Tensor, goal: torch.Tensor, order: torch.Tensor, rows: torch.Tensor,
          action: torch.Tensor | None = None) -> str:
    """One line: for each part, in the observation (s.) and the goal (g.), the mean |mu(permuted) - mu| over `rows`;
    the mean action's length first, and with the data's actions their spread and the actor's distance from them."""
    mean = actor.mode(actor(obs, goal))
    shift = lambda o, g: (actor.mode(actor(o, g)) - mean)[rows].norm(dim=-1).mean().item()  # noqa: E731
    moves = [f"s.{name} {shift(permuted(obs, part, order), goal):.3f}" for name, part in STATE_PARTS.items()]
    moves += [f"g.{name} {shift(obs, permuted(goal, part, order)):.3f}" for name, part in STATE_PARTS.items()]
    head = f"n {int(rows.sum())}; |mu| {mean[rows].norm(dim=-1).mean().item():.3f}; "
    if action is not None:
        spread = (action - action[order])[rows].norm(dim=-1).mean().item()
        head += f"data action spread {spread:.3f}, |mu - a| {(mean - action)[rows].norm(dim=-1).mean().item():.3f}; "
    return head + "moves: " + ", ".join(moves)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run folders of state-based drawer trainings (any method)")
    parser.add_argument("--data", required=True, help="dataset folder")
    parser.add_argument("--batch", type=int, default=8192)
    parser.add_argument("--moved", type=float, default=0.02, help="m of drawer travel the goal asks for")
    args = parser.parse_args()
    torch.set_num_threads(1)
    data = open_dataset(args.data)
    episodes, starts = drawer_episode_starts(data, args.moved)
    start_frames = gather_batch(data, starts, "state")
    start_order = torch.from_numpy(np.random.default_rng(1).permutation(len(episodes)))
    for run in args.runs:
        module = module_from_checkpoint(f"{run}/checkpoints/last.ckpt")
        cfg = from_container(module.hparams["config"])
        if cfg.task.obs.value != "state":
            raise SystemExit(f"{run}: task.obs is {cfg.task.obs.value!r}; this probe reads state observations")
        # the same transitions and permutation for every run of one relabelling: its differences are the actors'
        sampler = TransitionSampler(data.episode_bounds, np.arange(data.num_episodes), cfg.data.goal_sampling,
                                    cfg.data.goal_discount)
        indices = sampler.sample(np.random.default_rng(0), args.batch)
        batch = module.prepare_batch(gather_batch(data, indices, "state", module.batch_fields))
        obs, goal, action = batch["observation"], batch["goal"], batch["action"]
        order = torch.from_numpy(np.random.default_rng(1).permutation(len(obs)))
        travel = (goal[:, DRAWER] - obs[:, DRAWER]).abs()
        for label, rows in (("all", torch.ones(len(obs), dtype=torch.bool)),
                            (f"drawer to move >= {args.moved} m", travel >= args.moved)):
            print(f"{run} [{label}]: {probe(module.policy_actor, obs, goal, order, rows, action)}", flush=True)
        # the run's own training episodes (its seed's split and data.fraction), to tell recall from generalisation
        train, _ = split_episodes(data.num_episodes, cfg.data.val_fraction, cfg.seed, cfg.data.fraction)
        trained = torch.from_numpy(np.isin(episodes, train))
        batch = module.prepare_batch(start_frames)
        for label, rows in (("data episode starts, goal its last frame", torch.ones_like(trained)),
                            ("data episode starts, episodes it trained on", trained),
                            ("data episode starts, episodes it did not train on", ~trained)):
            line = probe(module.policy_actor, batch["observation"], batch["goal"], start_order, rows, batch["action"])
            print(f"{run} [{label}]: {line}", flush=True)
        pairs = load_task(cfg.task).make_env(cfg.task).eval_set  # the run's own evaluation (start, goal) pairs
        scenes, goals, opening = map(torch.from_numpy, evaluation_start_states(pairs))
        order = torch.from_numpy(np.random.default_rng(1).permutation(len(pairs)))
        for label, rows in (("evaluation, open goals", opening), ("evaluation, close goals", ~opening)):
            print(f"{run} [{label}]: {probe(module.policy_actor, scenes, goals, order, rows)}", flush=True)


if __name__ == "__main__":
    main()
