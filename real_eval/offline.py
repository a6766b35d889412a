"""Offline evaluation of a trained policy and critic on held-out episodes of a (converted Bridge) dataset.

    python -m real_eval.offline data=<dataset> ckpt=<run>/checkpoints/last.ckpt [out=<dir>] [episodes=val|all]
                                [negatives=255]

Held-out episodes are the validation split the run trained without (same seed and `data.val_fraction`). Writes
`offline.md`, `offline.json` and `q_along_episodes.png`:
  - action error per dimension (MAE of the policy's mean action against the recorded one, goal = the episode's last
    frame) and gripper open/close accuracy (both binarised at 0.5);
  - the critic's binary accuracy at telling a true future (a later frame of the same episode) from frames of other
    episodes (the paper's future-prediction metric);
  - Q along each episode towards its final frame, and its Spearman rank correlation with time (the paper's arm-
    matching analysis: a critic that tracks progress increases monotonically);
  - goal retrieval: the rank of the episode's own final frame among all held-out episodes' final frames, by Q.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

from crl.cli import Arg, Tool
from crl.config import from_container
from crl.data.format import DatasetError, open_dataset
from crl.data.sampling import split_episodes
from crl.networks import build_networks, to_float_image
from crl.policy import CheckpointError, Policy, load_checkpoint

CLI = Tool("python -m real_eval.offline", "Offline evaluation of a checkpoint on a dataset's episodes: action errors, "
           "gripper accuracy, critic accuracy, Q against time, goal retrieval.", {
    "data": Arg(Path, help="the dataset folder"),
    "ckpt": Arg(Path, help="the Lightning checkpoint"),
    "out": Arg(Path, None, help="report folder (default: <run>/offline next to the checkpoint's folder)"),
    "episodes": Arg(str, "val", choices=("val", "all"), help="the validation split, or every episode"),
    "negatives": Arg(int, 255, min=1, help="other episodes' goals per retrieval query"),
})


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Rank correlation (no ties expected in time; Q ties are broken by order)."""
    if len(x) < 2:
        return float("nan")
    rx, ry = np.argsort(np.argsort(x)), np.argsort(np.argsort(y))
    return float(np.corrcoef(rx, ry)[0, 1])


class Critic:
    """The checkpoint's critic as a function of uint8 images and raw (unnormalised) actions: min over twins."""

    def __init__(self, ckpt: dict, device: str = "cpu"):
        hparams, state = ckpt["hyper_parameters"], ckpt["state_dict"]
        cfg = from_container(hparams["config"])
        _, self.net = build_networks(cfg.algo, tuple(hparams["obs_shape"]), hparams["action_dim"])
        self.net.load_state_dict({k[len("critic."):]: v for k, v in state.items() if k.startswith("critic.")})
        self.net.eval().to(device)
        self.mean, self.std = state["action_mean"].to(device), state["action_std"].to(device)
        self.device = device

    def _img(self, images: np.ndarray) -> torch.Tensor:
        return to_float_image(torch.as_tensor(np.array(images), device=self.device))  # memmaps are read-only

    @torch.no_grad()
    def phi(self, images: np.ndarray, actions: np.ndarray) -> torch.Tensor:
        a = (torch.as_tensor(np.array(actions, np.float32), device=self.device) - self.mean) / self.std
        return self.net.phi_from_features(self.net.encode(self._img(images)), a)

    @torch.no_grad()
    def psi(self, images: np.ndarray) -> torch.Tensor:
        return self.net.psi_from_features(self.net.encode(self._img(images)))

    @staticmethod
    def q(phi: torch.Tensor, psi: torch.Tensor) -> np.ndarray:
        """(N, M) logits of every phi row against every psi row, min over twins."""
        return torch.einsum("ikd,jkd->ijk", phi, psi).amin(-1).cpu().numpy()


def evaluate_offline(data: str | Path, ckpt_path: str | Path, which: str = "val", negatives: int = 255,
                     seed: int = 0) -> dict:
    ds = open_dataset(data)
    ckpt = load_checkpoint(ckpt_path)
    hparams = ckpt["hyper_parameters"]
    if tuple(hparams["obs_shape"]) != ds.image_shape or hparams["action_dim"] != ds.action_dim:
        raise CheckpointError(f"{ckpt_path}: trained on images {tuple(hparams['obs_shape'])} and "
                              f"{hparams['action_dim']}-D actions, but {data} has {ds.image_shape} and "
                              f"{ds.action_dim}-D")
    cfg = hparams["config"]
    if which == "val":
        _, episodes = split_episodes(ds.num_episodes, cfg["data"]["val_fraction"], cfg["seed"])
    else:
        episodes = np.arange(ds.num_episodes)
    if len(episodes) == 0:
        raise DatasetError(f"{data}: no held-out episodes (data.val_fraction=0); use episodes=all")
    policy = Policy.from_checkpoint_dict(ckpt, ckpt_path, sample=False)
    critic = Critic(ckpt)
    rng = np.random.default_rng(seed)
    bounds = ds.episode_bounds
    finals = np.array([bounds[e + 1] - 1 for e in episodes])
    final_psi = critic.psi(ds.image[finals])
    errors, grip_true, grip_pred, correlations, ranks, curves = [], [], [], [], [], []
    positives, negatives_ok = [], []
    for i, e in enumerate(episodes):
        lo, hi = int(bounds[e]), int(bounds[e + 1])
        frames, actions = ds.image[lo:hi - 1], ds.action[lo:hi - 1]  # the last frame has no action
        goal = np.repeat(ds.image[hi - 1][None], len(frames), 0)
        predicted = np.asarray(policy.select_action(frames, goal)).reshape(len(frames), -1)
        errors.append(np.abs(predicted - actions))
        grip_true.append(actions[:, -1] > 0.5)
        grip_pred.append(predicted[:, -1] > 0.5)
        phi = critic.phi(frames, actions)
        q_all = Critic.q(phi, final_psi)  # (T, held-out episodes)
        q_own = q_all[:, i]
        curves.append(q_own)
        correlations.append(spearman(np.arange(len(q_own)), q_own))
        ranks.append(1 + (q_all > q_own[:, None]).sum(1))  # 1 = the own final frame scores highest
        # future prediction: a uniformly later frame of the same episode vs frames of other episodes
        t = rng.integers(0, len(frames), len(frames))
        future = lo + t + rng.integers(1, hi - lo - t)
        others = np.flatnonzero((np.arange(ds.num_frames) < lo) | (np.arange(ds.num_frames) >= hi))
        if len(others):
            neg = rng.choice(others, size=min(negatives, len(others)), replace=False)
            q_pos = np.diag(Critic.q(critic.phi(ds.image[lo + t], ds.action[lo + t]), critic.psi(ds.image[future])))
            q_neg = Critic.q(phi, critic.psi(ds.image[np.sort(neg)]))
            positives.append(q_pos > 0)
            negatives_ok.append((q_neg < 0).ravel())
    err = np.concatenate(errors)
    all_ranks = np.concatenate(ranks)
    report = {
        "data": str(data), "ckpt": str(ckpt_path), "episodes": len(episodes), "split": which,
        "transitions": int(len(err)),
        "action_mae_per_dim": err.mean(0).round(6).tolist(),
        "gripper_accuracy": float(np.mean(np.concatenate(grip_true) == np.concatenate(grip_pred))),
        "binary_accuracy": float(np.mean(np.concatenate(positives + negatives_ok))) if positives else None,
        "binary_accuracy_positives": float(np.mean(np.concatenate(positives))) if positives else None,
        "binary_accuracy_negatives": float(np.mean(np.concatenate(negatives_ok))) if positives else None,
        "q_time_rank_correlation_mean": float(np.nanmean(correlations)),
        "q_time_rank_correlations": [round(c, 4) for c in correlations],
        "goal_retrieval_mean_rank": float(all_ranks.mean()),
        "goal_retrieval_top1": float(np.mean(all_ranks == 1)),
        "goal_retrieval_candidates": len(episodes),
    }
    report["_curves"] = curves
    return report


def write_report(report: dict, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    curves = report.pop("_curves")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for q in curves[:20]:
        ax.plot(np.linspace(0, 1, len(q)), q, alpha=0.6)
    ax.set_xlabel("time in episode (normalised)")
    ax.set_ylabel("Q(s_t, a_t, final frame)")
    ax.set_title(f"Q along held-out episodes (mean rank corr. {report['q_time_rank_correlation_mean']:.2f})")
    fig.tight_layout()
    fig.savefig(out / "q_along_episodes.png", dpi=120)
    plt.close(fig)
    (out / "offline.json").write_text(json.dumps(report, indent=2))
    dims = ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"][:len(report["action_mae_per_dim"])]
    lines = [f"# Offline evaluation of `{report['ckpt']}`", "",
             f"Data: `{report['data']}`, {report['episodes']} {report['split']} episodes, "
             f"{report['transitions']} transitions.", "",
             "| metric | value |", "|---|---|",
             *[f"| action MAE {d} | {v:.4f} |" for d, v in zip(dims, report["action_mae_per_dim"], strict=True)],
             f"| gripper open/close accuracy | {report['gripper_accuracy']:.3f} |",
             f"| critic binary accuracy (future vs other episodes) | {report['binary_accuracy']:.3f} "
             f"(positives {report['binary_accuracy_positives']:.3f}, negatives "
             f"{report['binary_accuracy_negatives']:.3f}) |",
             f"| Q-vs-time rank correlation (mean over episodes) | {report['q_time_rank_correlation_mean']:.3f} |",
             f"| goal retrieval: mean rank of the own final frame (of {report['goal_retrieval_candidates']}) | "
             f"{report['goal_retrieval_mean_rank']:.2f} |",
             f"| goal retrieval: top-1 | {report['goal_retrieval_top1']:.3f} |", "",
             "![Q along episodes](q_along_episodes.png)", ""]
    (out / "offline.md").write_text("\n".join(lines))
    return out / "offline.md"


def main(argv: list[str] | None = None) -> int:
    def run(args: dict) -> int:
        report = evaluate_offline(args["data"], args["ckpt"], args["episodes"], args["negatives"])
        page = write_report(report, args["out"] or Path(args["ckpt"]).parent.parent / "offline")
        print(page)
        print(json.dumps({k: v for k, v in report.items() if k != "q_time_rank_correlations"}, indent=2))
        return 0

    return CLI.main(argv, run, errors=(ValueError, DatasetError, CheckpointError))


if __name__ == "__main__":
    sys.exit(main())
