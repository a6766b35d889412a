"""Offline probe of a mixture policy (`algo.actor_components` > 1) on state-based `drawer`: does its fit keep
distinct behaviours apart where the evaluation starts, and does a one-Gaussian actor's mean sit between them?

A fixed-std Gaussian fitted by maximum likelihood puts its mean at the data's average action for (s, g): where the
data does two different things from one state, that average may be neither. A mixture can give each its own
component. For each mixture actor and each set of points the probe prints the mean of: the number of components
in use, 1 / sum_k w_k^2; the largest weight, and the second's; the distance between the two likeliest components'
means, in units of the policy's std; and how far the mixture's average action sum_k w_k mu_k lies from its likeliest
mean (in std). With `--reference` (a one-Gaussian run) it adds that actor's mean's distance from the mixture's
likeliest mean and from its average action (in std): near the average and far from the likeliest is "between the
behaviours".

Points: the data's episodes that move the drawer by `--moved` m or more, at their first frame with their last as
the goal; the evaluation's starts, open and close goals apart. Used in docs/dataset-size.md:

    python tools/mixture_probe.py runs/mix-a runs/mix-b --reference runs/gcbc --data <dataset folder>
"""
import argparse

import torch

from crl.algorithms import module_from_checkpoint
from crl.config import from_container
from crl.data.datamodule import gather_batch
from crl.data.format import open_dataset
from tasks.tabletop.analysis import drawer_episode_starts, evaluation_starts_by_direction


def mixture_summary(actor, params: torch.Tensor, reference: torch.Tensor | None = None) -> dict[str, float]:
    """The probe's numbers for one set of points: `params` (N, K * A + K) from the mixture `actor`, `reference`
    (N, A) a one-Gaussian actor's means at the same points. Distances are in units of the policy's std."""
    means, log_weights = actor.components_of(params)
    weights = log_weights.exp()
    top = weights.topk(2, dim=-1)
    ranked = torch.gather(means, 1, top.indices[..., None].expand(-1, -1, means.shape[-1]))  # (N, 2, A)
    likeliest, second = ranked[:, 0], ranked[:, 1]
    average = (weights[..., None] * means).sum(1)
    std = actor.std
    summary = {"components in use": (1 / (weights**2).sum(-1)).mean().item(),
               "top weight": top.values[:, 0].mean().item(), "second weight": top.values[:, 1].mean().item(),
               "top-two distance": ((likeliest - second).norm(dim=-1) / std).mean().item(),
               "average off likeliest": ((average - likeliest).norm(dim=-1) / std).mean().item()}
    if reference is not None:
        summary["reference off likeliest"] = ((reference - likeliest).norm(dim=-1) / std).mean().item()
        summary["reference off average"] = ((reference - average).norm(dim=-1) / std).mean().item()
    return summary


def summary_line(summary: dict[str, float]) -> str:
    return "; ".join(f"{name} {value:.2f}" for name, value in summary.items())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run folders of state-based drawer trainings with a mixture policy")
    parser.add_argument("--reference", default=None, help="a run folder with a one-Gaussian policy to compare")
    parser.add_argument("--data", required=True, help="dataset folder")
    parser.add_argument("--moved", type=float, default=0.02, help="m of drawer travel a data episode makes")
    args = parser.parse_args()
    torch.set_num_threads(1)
    reference = (module_from_checkpoint(f"{args.reference}/checkpoints/last.ckpt").policy_actor if args.reference
                 else None)
    if reference is not None and reference.components != 1:
        raise SystemExit(f"{args.reference}: --reference needs a one-Gaussian policy (algo.actor_components=1), got "
                         f"{reference.components} components")
    data = open_dataset(args.data)
    points = None
    for run in args.runs:
        module = module_from_checkpoint(f"{run}/checkpoints/last.ckpt")
        cfg = from_container(module.hparams["config"])
        actor = module.policy_actor
        if cfg.task.obs.value != "state" or actor.components < 2:
            raise SystemExit(f"{run}: needs a state-based run with a mixture policy (task.obs {cfg.task.obs.value!r}, "
                             f"algo.actor_components {actor.components})")
        if points is None:  # the first run's task sets the evaluation's starts for all
            starts = module.prepare_batch(gather_batch(data, drawer_episode_starts(data, args.moved)[1], "state"))
            points = {f"data episode starts moving the drawer >= {args.moved} m, goal its last frame":
                      (starts["observation"], starts["goal"]),
                      **{label: tuple(map(torch.from_numpy, pair))
                         for label, pair in evaluation_starts_by_direction(cfg.task).items()}}
        print(f"{run}: {actor.components} components, std {actor.std}", flush=True)
        for label, (obs, goal) in points.items():
            if len(obs) == 0:
                print(f"  [{label}]: n 0")
                continue
            with torch.no_grad():
                ref = reference.mode(reference(obs, goal)) if reference is not None else None
                print(f"  [{label}]: n {len(obs)}; {summary_line(mixture_summary(actor, actor(obs, goal), ref))}",
                      flush=True)


if __name__ == "__main__":
    main()
