"""A trained actor as a small callable: `policy.reset(); policy.select_action(obs_image, goal_image)`.

Numpy uint8 (H, W, 3) images in (or a batch (N, H, W, 3)), clipped numpy actions out. The same object drives
evaluation rollouts, replay and a robot. Loading a checkpoint needs neither Lightning nor unpickling of
arbitrary objects: checkpoints are read with `torch.load(weights_only=True)`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from crl.networks import GaussianActor, to_float_image

CHECKPOINT_KIND = "stable_crl"


class CheckpointError(ValueError):
    pass


class Policy:
    def __init__(self, actor: GaussianActor, action_low: np.ndarray, action_high: np.ndarray,
                 sample: bool = True, seed: int = 0):
        self.actor = actor
        self.action_low = np.asarray(action_low, np.float32)
        self.action_high = np.asarray(action_high, np.float32)
        self.sample = sample
        self.seed = seed
        self.reset()

    @property
    def device(self) -> torch.device:
        return next(self.actor.parameters()).device

    def reset(self, seed: int | None = None) -> None:
        """Start an episode; re-seeds action sampling when `seed` is given."""
        if seed is not None:
            self.seed = seed
        self.generator = torch.Generator(device=self.device).manual_seed(self.seed)

    @torch.no_grad()
    def select_action(self, obs_image: np.ndarray, goal_image: np.ndarray) -> np.ndarray:
        single = np.ndim(obs_image) == 3
        obs = torch.as_tensor(np.asarray(obs_image)[None] if single else np.asarray(obs_image), device=self.device)
        goal = torch.as_tensor(np.asarray(goal_image)[None] if single else np.asarray(goal_image), device=self.device)
        was_training = self.actor.training
        self.actor.eval()
        mean = self.actor(to_float_image(obs), to_float_image(goal)).float()
        self.actor.train(was_training)
        action = self.actor.sample(mean, self.generator) if self.sample else mean
        action = np.clip(action.cpu().numpy(), self.action_low, self.action_high)
        return action[0] if single else action

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu", sample: bool | None = None,
                        seed: int = 0) -> tuple[Policy, dict]:
        """(policy, config container) from a Lightning checkpoint written by `python -m crl.train`."""
        from crl.config import from_container
        from crl.module import build_networks

        hparams, state = load_checkpoint(path, device)
        cfg = from_container(hparams["config"])
        actor, _ = build_networks(cfg.algo, tuple(hparams["image_shape"]), hparams["action_dim"])
        prefix = "actor."
        actor_state = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
        try:
            actor.load_state_dict(actor_state)
        except RuntimeError as exc:
            first_line = str(exc).splitlines()[0]
            raise CheckpointError(f"{path}: actor weights do not match its config ({first_line})") from exc
        actor.to(device)
        policy = cls(actor, hparams["action_low"], hparams["action_high"],
                     cfg.eval.sample_actions if sample is None else sample, seed)
        return policy, hparams["config"]


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> tuple[dict, dict]:
    """(hyper_parameters, state_dict) of a crl checkpoint, refusing anything else with a clear error."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        ckpt = torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:  # a corrupt file or one holding arbitrary objects: both are refused
        raise CheckpointError(f"{path}: not a loadable checkpoint ({' '.join(str(exc).split())[:200]})") from exc
    hparams = ckpt.get("hyper_parameters") if isinstance(ckpt, dict) else None
    if not isinstance(hparams, dict) or hparams.get("kind") != CHECKPOINT_KIND or "state_dict" not in ckpt:
        raise CheckpointError(f"{path}: not a {CHECKPOINT_KIND} checkpoint (field 'hyper_parameters.kind' missing)")
    return hparams, ckpt["state_dict"]
