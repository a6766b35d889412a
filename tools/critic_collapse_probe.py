"""Offline probe of whether a contrastive critic has collapsed: on one fixed batch of a dataset's transitions, how
much the critic's encodings vary from one input to the next. A critic whose held-out categorical accuracy stays at
chance (1/B) can be in one of two states: its representations are still near their cold initialisation (tiny
phi and psi), or they have grown but map every input to almost the same vector, so that every logit is the same
constant. The probe tells them apart. For the shared encoder's features of s and g, phi(s, a) and psi(g) (head 0)
it prints:

- the mean over dimensions of the standard deviation across the batch, and the mean |value|: a collapsed
  representation has a spread orders of magnitude below its size;
- the effective rank of the centred batch (exp of the entropy of its normalised singular values);
- the mean cosine between the encodings of two different inputs (1.0 = identical);

then the logits' positive (diagonal) and negative means, their spread along a row, and the categorical accuracy
on the batch. Used for the (1024, 4) stall in docs/results.md:

    python tools/critic_collapse_probe.py runs/a runs/b --data ~/.cache/crl/datasets/<key>
"""
import argparse

import numpy as np
import torch

from crl.algorithms import module_from_checkpoint
from crl.data.datamodule import gather_batch
from crl.data.format import open_dataset
from crl.data.sampling import TransitionSampler
from crl.losses import contrastive_metrics


def effective_rank(x: torch.Tensor) -> float:
    """exp(H(p)) with p the singular values of the centred (B, D) batch, normalised to sum to one (Roy and
    Vetterli, 2007): 1 when the batch varies along one direction only, D when along all alike."""
    s = torch.linalg.svdvals(x - x.mean(0))
    p = s / s.sum().clamp_min(1e-30)
    return float(torch.exp(-(p * p.clamp_min(1e-30).log()).sum()))


def mean_cosine(x: torch.Tensor) -> float:
    """The mean cosine similarity between the encodings of two different rows of a (B, D) batch."""
    unit = torch.nn.functional.normalize(x, dim=1)
    n = len(x)
    return float(((unit @ unit.T).sum() - n) / (n * n - n))


def spread(name: str, x: torch.Tensor) -> str:
    x = x.float()
    return (f"  {name:14s} dim {x.shape[-1]:5d}  std over batch {x.std(0).mean():.3e}  mean |x| {x.abs().mean():.3e}"
            f"  effective rank {effective_rank(x):7.2f}  mean cosine {mean_cosine(x):.4f}")


@torch.no_grad()
def probe(module, batch: dict[str, torch.Tensor]) -> list[str]:
    critic = module.critic
    obs_features, goal_features = critic.encode(batch["observation"]), critic.encode(batch["goal"])
    phi = critic.phi_from_features(obs_features, batch["action"])[:, 0]
    psi = critic.psi_from_features(goal_features)[:, 0]
    logits = critic.pairwise_logits(phi[:, None], psi[:, None])  # (B, B, 1), diagonal = positives
    m = contrastive_metrics(logits)  # the training log's own diagnostics, here of head 0
    return [spread("s features", obs_features), spread("g features", goal_features), spread("phi(s, a)", phi),
            spread("psi(g)", psi),
            f"  logits: positive mean {m['critic/logits_pos']:.4f}, negative mean {m['critic/logits_neg']:.4f}, "
            f"spread along a row {logits[..., 0].std(1).mean():.3e}; categorical accuracy "
            f"{m['critic/categorical_accuracy']:.3f} (chance {1 / len(logits):.3f})"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run folders of stable CRL trainings (images or states)")
    parser.add_argument("--data", required=True, help="dataset folder")
    parser.add_argument("--batch", type=int, default=256, help="the batch size that chance, 1/B, refers to")
    parser.add_argument("--checkpoint", default="last.ckpt", help="checkpoint file name inside <run>/checkpoints")
    args = parser.parse_args()
    torch.set_num_threads(1)
    data = open_dataset(args.data)
    for run in args.runs:
        module = module_from_checkpoint(f"{run}/checkpoints/{args.checkpoint}")
        data_cfg, obs = module.hparams["config"]["data"], module.hparams["config"]["task"]["obs"]
        # the relabelling and observations the run trained on, the same transitions for every run
        sampler = TransitionSampler(data.episode_bounds, np.arange(data.num_episodes),
                                    data_cfg["goal_sampling"], data_cfg["goal_discount"])
        indices = sampler.sample(np.random.default_rng(0), args.batch)
        batch = module.prepare_batch(gather_batch(data, indices, obs, module.batch_fields))
        print(f"{run}:", *probe(module, batch), sep="\n", flush=True)


if __name__ == "__main__":
    main()
