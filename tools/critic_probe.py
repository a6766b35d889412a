"""Offline probe of a stable-CRL run's critic and actor on one fixed batch of a dataset's transitions: how often the
critic scores the data's action above another sample's (same state and goal), and the true future goal above
another sample's (same state and action); the mean Q (the twins' minimum logit) of the data's action, of the
actor's mean action and of another sample's action; and the actor's squared distance to the data's action, in
standardised action units. `--split N` reports episodes [0, N) and [N, end) apart (the paper-sized dataset's first
806 episodes are the 60K-transition dataset). Used for the paper-sized-dataset diagnosis in docs/results.md:

    python tools/critic_probe.py runs/a runs/b --data ~/.cache/crl/datasets/<key> --split 806
"""
import argparse

import numpy as np
import torch

from crl.algorithms import module_from_checkpoint
from crl.data.datamodule import gather_batch
from crl.data.format import open_dataset
from crl.data.sampling import TransitionSampler


@torch.no_grad()
def probe(module, batch: dict[str, torch.Tensor]) -> str:
    obs, action, goal, critic = batch["observation"], batch["action"], batch["goal"], module.critic
    obs_features, psi = critic.encode(obs), critic.psi_from_features(critic.encode(goal))  # encoded once

    def q(actions: torch.Tensor, goal_psi: torch.Tensor = psi) -> torch.Tensor:
        return critic.paired_logits(critic.phi_from_features(obs_features, actions), goal_psi).min(-1).values

    q_data, q_other_action, q_other_goal = q(action), q(action.roll(1, 0)), q(action, psi.roll(1, 0))
    mean = module.policy_actor(obs, goal)
    return (f"P[Q(a) > Q(a_other)] {(q_data > q_other_action).float().mean():.3f}, "
            f"P[Q(g) > Q(g_other)] {(q_data > q_other_goal).float().mean():.3f}; mean Q: data {q_data.mean():.2f}, "
            f"actor {q(mean).mean():.2f}, other action {q_other_action.mean():.2f}; "
            f"|actor mean - a|^2 {((mean - action) ** 2).sum(-1).mean():.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run folders of state-based stable CRL trainings")
    parser.add_argument("--data", required=True, help="dataset folder")
    parser.add_argument("--split", type=int, default=None, help="report episodes [0, N) and [N, end) apart")
    parser.add_argument("--batch", type=int, default=4096)
    args = parser.parse_args()
    torch.set_num_threads(1)
    data = open_dataset(args.data)
    n = data.num_episodes
    sets = {"all episodes": np.arange(n)} if args.split is None else {
        f"episodes [0, {args.split})": np.arange(args.split), f"episodes [{args.split}, {n})": np.arange(args.split, n)}
    for run in args.runs:
        module = module_from_checkpoint(f"{run}/checkpoints/last.ckpt")
        data_cfg, obs = module.hparams["config"]["data"], module.hparams["config"]["task"]["obs"]
        for label, episodes in sets.items():
            # the relabelling and observations the run trained on
            sampler = TransitionSampler(data.episode_bounds, episodes,
                                        data_cfg["goal_sampling"], data_cfg["goal_discount"])
            indices = sampler.sample(np.random.default_rng(0), args.batch)
            batch = module.prepare_batch(gather_batch(data, indices, obs, module.batch_fields))
            print(f"{run} {label}: {probe(module, batch)}", flush=True)


if __name__ == "__main__":
    main()
