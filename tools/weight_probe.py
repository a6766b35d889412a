"""Offline probe of a value-weighted baseline (`algo=gciql | wgcsl | gofar`): how much of each batch does its
weighted behaviour cloning learn from, and with a mixture policy, are the heavily weighted samples the ones its
likeliest component fits?

The actor of these baselines maximises sum_i w_i log pi(a_i | s_i, g_i), the weights w_i from its value networks
(`crl.baselines.losses`). Where a few samples hold most of the weight, the actor fits a few samples per batch. For
each run the probe draws the run's held-out batches as training draws its batches (the share of goals replaced by
s', the run's own step for WGCSL's rising best-advantage threshold) and prints the means over them of:

- `ess`: Kish's effective sample size as a share of the batch, (sum w)^2 / (B sum w^2) (the training log's
  `actor/weight_ess`); 1 when all weigh the same;
- `top-10% mass`: the share of the total weight on the heaviest tenth of the batch (0.1 when all weigh the same);
- `goal offset`: the mean number of frames from s to g, weighted by w and unweighted: below the unweighted mean
  when the weights favour near goals;

and for a mixture policy (`algo.actor_components` > 1) the largest component weight at the batch's (s, g), on the
heaviest tenth and on the rest, and how often the component that best explains the data's action (the largest
responsibility w_k N(a | mu_k, sigma)) is the likeliest one, on the heaviest tenth and on the rest. A second line
gives, from the run's training log, the effective share its actor trained with, averaged over each quarter of its
steps: the held-out numbers describe the final values only, and the weights change as the values learn.

`--set algo.KEY=VALUE` recomputes the weights with another setting of a key that turns trained values into weights
and that no value network learns from (GC-IQL's temperature and clip, WGCSL's clip and best-advantage schedule):
what the run's values would weigh under that setting, to choose a setting by its weights before training it. The
mixture numbers still describe the run's own actor. Used in docs/dataset-size.md:

    python tools/weight_probe.py runs/wgcsl-k5 runs/gciql-k5 [--batches 4] [--set algo.iql_temperature=0.005]
"""
import argparse
from pathlib import Path
from unittest import mock

import torch

from crl.algorithms import module_from_checkpoint
from crl.baselines.losses import effective_sample_share
from crl.baselines.weighted import ValueWeightedBC, replace_goals_by_next
from crl.config import ConfigError, apply_overrides
from crl.data.datamodule import GoalDataModule
from crl.plots import read_metrics
from crl.policy import load_checkpoint
from crl.tasks import dataset_path

# the keys only the actor's weights read: the value losses learn the same with any setting of them
WEIGHT_KEYS = ("algo.iql_temperature", "algo.iql_max_weight", "algo.wgcsl_adv_clip", "algo.wgcsl_baw_max",
               "algo.wgcsl_baw_delta", "algo.wgcsl_baw_floor")


def heaviest_tenth(weights: torch.Tensor) -> torch.Tensor:
    """(B,) bool: the tenth of the batch (at least one sample) that carries the largest weights."""
    heavy = torch.zeros_like(weights, dtype=torch.bool)
    heavy[weights.topk(max(1, len(weights) // 10)).indices] = True
    return heavy


def weight_summary(weights: torch.Tensor, goal_offset: torch.Tensor) -> dict[str, float]:
    """The probe's weight numbers for one batch: `weights` (B,) the actor's, `goal_offset` (B,) frames s to g."""
    offset = goal_offset.float()
    heavy_mass = weights[heaviest_tenth(weights)].sum() / weights.sum()
    return {"ess": effective_sample_share(weights).item(), "top-10% mass": heavy_mass.item(),
            "weighted goal offset": ((weights * offset).sum() / weights.sum()).item(),
            "goal offset": offset.mean().item()}


def mixture_fit_summary(actor, params: torch.Tensor, action: torch.Tensor, weights: torch.Tensor
                        ) -> dict[str, float]:
    """For a mixture actor's `params` at a batch's (s, g): its largest weight, and whether the component of largest
    responsibility for the data's `action` is the likeliest one, on the heaviest tenth of `weights` and the rest."""
    log_weights = actor.components_of(params)[1]
    owner_is_likeliest = (actor.component_log_joint(params, action).argmax(-1) == log_weights.argmax(-1)).float()
    top_weight = log_weights.exp().max(-1).values
    heavy = heaviest_tenth(weights)
    return {"top weight (heaviest 10%)": top_weight[heavy].mean().item(),
            "top weight (rest)": top_weight[~heavy].mean().item(),
            "action's component is the likeliest (heaviest 10%)": owner_is_likeliest[heavy].mean().item(),
            "action's component is the likeliest (rest)": owner_is_likeliest[~heavy].mean().item()}


def ess_by_quarter(series: dict[str, list[tuple[int, float]]], max_steps: int) -> list[float] | None:
    """The training log's `train/actor/weight_ess` averaged over each quarter of `max_steps` (NaN for a quarter
    with no entry); None where the log has none (runs from before it was logged)."""
    quarters: list[list[float]] = [[], [], [], []]
    for step, value in series.get("train/actor/weight_ess", []):
        quarters[min(4 * step // max_steps, 3)].append(value)
    if not any(quarters):
        return None
    return [sum(q) / len(q) if q else float("nan") for q in quarters]


def weight_overrides(pairs: list[str]) -> list[tuple[str, str]]:
    """`--set KEY=VALUE` pairs as (key, value), each key one of WEIGHT_KEYS."""
    dotted = []
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or key not in WEIGHT_KEYS:
            raise SystemExit(f"--set {pair}: expected KEY=VALUE with KEY one of {', '.join(WEIGHT_KEYS)}")
        dotted.append((key, value))
    return dotted


def probe_run(run: str, batches: int, overrides: list[tuple[str, str]] = ()) -> dict[str, float]:
    ckpt_path = f"{run}/checkpoints/last.ckpt"
    module = module_from_checkpoint(ckpt_path)
    if not isinstance(module, ValueWeightedBC):
        raise SystemExit(f"{ckpt_path}: algo.method {module.hparams['config']['algo']['method']!r} is not a "
                         "value-weighted baseline (valid: gciql, wgcsl, gofar)")
    cfg = module.cfg  # the module reads module.algo, a node of this config: overriding it here reweighs the batches
    try:
        apply_overrides(cfg, list(overrides))
    except ConfigError as exc:
        raise SystemExit(f"--set {exc}") from exc
    path = dataset_path(cfg)
    if not path.exists():
        raise SystemExit(f"{ckpt_path}: its dataset {path} does not exist (collect it with python -m tasks.collect)")
    step = load_checkpoint(ckpt_path)["global_step"]
    loader = GoalDataModule.from_config(path, cfg, num_workers=0, val_batches=batches).val_dataloader()
    if isinstance(loader, list):
        raise SystemExit(f"{ckpt_path}: the run holds out no episodes (data.val_fraction 0): nothing to probe")
    actor, totals = module.actor, {}
    # outside a trainer Lightning's global_step is 0; WGCSL's best-advantage threshold rises with it
    with torch.no_grad(), mock.patch.object(type(module), "global_step", new_callable=mock.PropertyMock,
                                            return_value=step):
        for index, batch in enumerate(loader):
            b = module.prepare_batch(batch)
            b = replace_goals_by_next(b, module.algo.positive_goal_prob, torch.Generator().manual_seed(index))
            weights = module.value_objective(b)[1].float()
            summary = weight_summary(weights, b["goal_offset"])
            if actor.components > 1:
                obs, goal = module.bc_inputs(b["observation"], b["goal"], torch.Generator().manual_seed(index))
                summary |= mixture_fit_summary(actor, actor(obs, goal), b["action"], weights)
            for name, value in summary.items():
                totals[name] = totals.get(name, 0.0) + value / batches
    weighted_by = f", weights with {', '.join(f'{key}={value}' for key, value in overrides)}" if overrides else ""
    print(f"{run}: {cfg.algo.method.value}, {actor.components} component(s), step {step}, {batches} held-out "
          f"batches of {cfg.data.batch_size}{weighted_by}", flush=True)
    print("  " + "; ".join(f"{name} {value:.3f}" for name, value in totals.items()), flush=True)
    log = Path(run) / "metrics.csv"
    quarters = ess_by_quarter(read_metrics(log), cfg.trainer.max_steps) if log.is_file() else None
    print("  training log's ess by quarter of its steps: "
          + (", ".join(f"{q:.3f}" for q in quarters) if quarters else "not logged"), flush=True)
    return totals


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run folders of value-weighted baselines (gciql, wgcsl, gofar)")
    parser.add_argument("--batches", type=int, default=4, help="held-out batches to average over")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help=f"weigh with another setting of one of {', '.join(WEIGHT_KEYS)} (repeatable)")
    args = parser.parse_args()
    if args.batches < 1:
        parser.error(f"--batches: expected a positive number of batches, got {args.batches}")
    overrides = weight_overrides(args.set)
    torch.set_num_threads(1)
    for run in args.runs:
        probe_run(run, args.batches, overrides)


if __name__ == "__main__":
    main()
