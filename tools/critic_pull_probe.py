"""Offline probe of what the critic's term of the actor's loss asks of state-based `drawer` actors, under one
fixed critic: where the critic scores each actor's mean action against a target action, and which way its action
gradient points.

Stable CRL's actor minimises lambda * (-log pi(a_data | s, g)) - (1 - lambda) * Q(s, a_pi, g) (paper App. B, Eq. 5).
With a fixed-std Gaussian the first term pulls the mean mu toward the data's action a with force lambda |a - mu| /
std^2; the second pushes it along dQ/da. For each actor, at its mean action, the probe prints: Q(mu) - Q(target)
and how often the critic scores mu higher; the cosine between dQ/da at mu and the step toward the target (+1: the
critic agrees with behaviour cloning there, -1: it pulls away); |dQ/da|; and, where the target is the data's
action, the ratio of the two pulls at the critic's run's lambda and std. Q is the twins' minimum logit.

Points (the critic's run's relabelling and evaluation): the data's transitions whose goal moves the drawer by
`--moved` m or more; the first frame of each data episode that moves the drawer, its goal the episode's last frame
(target: the script's action); the evaluation's starts, open and close goals apart, where the target is a
reference actor's mean action (`--reference`, say the GCBC run that succeeds where stable CRL fails), or none.
Used for the paper-sized-dataset diagnosis in docs/dataset-size.md:

    python tools/critic_pull_probe.py runs/a runs/b --critic runs/a --reference runs/gcbc --data <dataset folder>
"""
import argparse

import numpy as np
import torch
import torch.nn.functional as F

from crl.algorithms import module_from_checkpoint
from crl.config import from_container
from crl.data.datamodule import gather_batch
from crl.data.format import open_dataset
from crl.data.sampling import TransitionSampler
from tasks.tabletop.analysis import drawer_episode_starts, evaluation_starts_by_direction
from tasks.tabletop.scene import STATE_PARTS

DRAWER = STATE_PARTS["drawer"].start


def min_q(critic, obs: torch.Tensor, goal: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """min_k f_k(s, a, g) per row, (B,): the value the actor's Q term climbs."""
    return critic(obs, action, goal).min(dim=-1).values


def q_and_gradient(critic, obs: torch.Tensor, goal: torch.Tensor, action: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """`min_q` per row, (B,), and its gradient in the action, (B, A): the direction the actor's Q term moves a
    reparameterised action (rows are independent, so the gradient of the sum is each row's own)."""
    action = action.detach().requires_grad_(True)
    with torch.enable_grad():
        q = min_q(critic, obs, goal, action)
        (grad,) = torch.autograd.grad(q.sum(), action)
    return q.detach(), grad


def pull_line(critic, obs: torch.Tensor, goal: torch.Tensor, mean: torch.Tensor, target: torch.Tensor | None,
              bc_coef: float | None = None, std: float | None = None) -> str:
    """One line for one actor's mean actions `mean` on one set of points; `bc_coef` and `std` (with a data
    `target`) add the ratio of the Q term's pull, (1 - lambda) |dQ/da|, to the BC term's, lambda |a - mu| / std^2."""
    if len(obs) == 0:
        return "n 0"
    q, grad = q_and_gradient(critic, obs, goal, mean)
    line = f"n {len(obs)}; Q(mu) {q.mean():.2f}, |dQ/da| {grad.norm(dim=-1).mean():.2f}"
    if target is None:
        return line
    with torch.no_grad():  # the target's score only: its gradient is not asked for
        q_target = min_q(critic, obs, goal, target)
    cosine = F.cosine_similarity(grad, target - mean, dim=-1)
    line += (f"; Q(mu) - Q(target) {(q - q_target).mean():+.2f}, mu higher {(q > q_target).float().mean():.2f}; "
             f"cos(dQ/da, target - mu) {cosine.mean():+.2f} (median {cosine.median():+.2f}), "
             f"|target - mu| {(target - mean).norm(dim=-1).mean():.2f}")
    if bc_coef is not None:
        q_pull = (1 - bc_coef) * grad.norm(dim=-1)
        bc_pull = bc_coef * (target - mean).norm(dim=-1) / std ** 2
        line += f"; Q pull / BC pull {(q_pull / bc_pull).median():.2f} (median)"
    return line


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run folders of state-based drawer trainings (any method): the actors")
    parser.add_argument("--critic", required=True, help="a stable-CRL run folder whose critic judges every actor")
    parser.add_argument("--reference", default=None, help="a run folder whose actor's mean action is the target at "
                                                          "the evaluation's starts")
    parser.add_argument("--data", required=True, help="dataset folder")
    parser.add_argument("--batch", type=int, default=8192)
    parser.add_argument("--moved", type=float, default=0.02, help="m of drawer travel the goal asks for")
    args = parser.parse_args()
    torch.set_num_threads(1)
    judge = module_from_checkpoint(f"{args.critic}/checkpoints/last.ckpt")
    cfg = from_container(judge.hparams["config"])
    if cfg.task.obs.value != "state" or not hasattr(judge, "critic"):
        raise SystemExit(f"{args.critic}: needs a state-based run with a contrastive critic "
                         f"(task.obs {cfg.task.obs.value!r}, method {cfg.algo.method.value!r})")
    critic, bc_coef, std = judge.critic, cfg.algo.bc_coef, judge.actor.std
    data = open_dataset(args.data)

    # the same points for every actor: the critic's run's relabelling, the data's episode starts, its evaluation
    sampler = TransitionSampler(data.episode_bounds, np.arange(data.num_episodes), cfg.data.goal_sampling,
                                cfg.data.goal_discount)
    batch = judge.prepare_batch(gather_batch(data, sampler.sample(np.random.default_rng(0), args.batch), "state",
                                             judge.batch_fields))
    rows = (batch["goal"][:, DRAWER] - batch["observation"][:, DRAWER]).abs() >= args.moved
    starts = judge.prepare_batch(gather_batch(data, drawer_episode_starts(data, args.moved)[1], "state"))
    evaluation = {label: (*map(torch.from_numpy, pair), None)
                  for label, pair in evaluation_starts_by_direction(cfg.task).items()}
    points = {  # label: observations, goals, the data's actions (None: the reference's mean action, if any)
        f"data, drawer to move >= {args.moved} m": (batch["observation"][rows], batch["goal"][rows],
                                                   batch["action"][rows]),
        "data episode starts, goal its last frame": (starts["observation"], starts["goal"], starts["action"]),
        **evaluation}
    reference = (module_from_checkpoint(f"{args.reference}/checkpoints/last.ckpt").policy_actor if args.reference
                 else None)

    target_note = f"{args.reference}'s mean action" if reference is not None else "none"
    print(f"critic of {args.critic} (lambda {bc_coef}, std {std}); target at the evaluation's starts: {target_note}",
          flush=True)
    for run in args.runs:
        actor = module_from_checkpoint(f"{run}/checkpoints/last.ckpt").policy_actor
        for label, (obs, goal, action) in points.items():
            with torch.no_grad():
                mean = actor.mode(actor(obs, goal))
                target = (action if action is not None else reference.mode(reference(obs, goal))
                          if reference is not None else None)
            ratio = (bc_coef, std) if action is not None else (None, None)
            print(f"{run} [{label}]: {pull_line(critic, obs, goal, mean, target, *ratio)}", flush=True)


if __name__ == "__main__":
    main()
