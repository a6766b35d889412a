"""A trained policy as a small callable: `policy.reset(); policy.select_action(obs, goal)`.

Numpy observations and goals in — uint8 (H, W, 3) images, or float (S,) states for `task.obs=state` policies, or a
batch of either — numpy actions out: un-normalised where the training data were normalised, clipped to the action
space. The same interface serves a Lightning checkpoint (`.ckpt`),
an exported TorchScript program (`.pt`) and an ONNX model (`.onnx`), so the same object drives evaluation
rollouts, replay and a robot. Nothing here imports Lightning, and nothing unpickles arbitrary objects:
checkpoints are read with `torch.load(weights_only=True)`, exported artifacts with their own loaders.
"""

from __future__ import annotations

import json
import warnings
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from crl.networks import GaussianActor, to_float_image

CHECKPOINT_KIND = "stable_crl"
ARTIFACT_KIND = "stable_crl_policy"


class CheckpointError(ValueError):
    """A checkpoint or exported policy that cannot be used; the message names the file."""


class PolicyHead(nn.Module):
    """The whole policy as one graph: uint8 images (or float states) -> actor mean -> (+ std * noise) ->
    un-normalise -> clip.

    `noise` is standard normal (B, N), N = `GaussianActor.noise_dim` (A, or A + 1 for a mixture policy, whose last
    column picks the component): zeros give the mean action. `component_temperature` T draws a mixture's component
    from its weights softened to w^(1/T) (`eval.component_temperature`); a buffer, so an export bakes it in. Eager
    evaluation and the exported TorchScript and ONNX programs all run this module, so they agree by construction.
    """

    def __init__(self, actor: GaussianActor, action_low, action_high, action_mean=None, action_std=None,
                 images: bool = True, component_temperature: float = 1.0):
        super().__init__()
        dim = len(action_low)
        self.actor = actor
        self.images = images
        self.std = float(actor.std)
        self.register_buffer("component_temperature", torch.tensor(float(component_temperature)))
        as_tensor = lambda x, fill: torch.as_tensor(np.full(dim, fill) if x is None else x, dtype=torch.float32)  # noqa: E731
        self.register_buffer("action_low", as_tensor(action_low, 0.0))
        self.register_buffer("action_high", as_tensor(action_high, 0.0))
        self.register_buffer("action_mean", as_tensor(action_mean, 0.0))
        self.register_buffer("action_std", as_tensor(action_std, 1.0))

    def forward(self, obs: torch.Tensor, goal: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        if self.images:
            obs, goal = to_float_image(obs), to_float_image(goal)
        action = self.actor.act(self.actor(obs.float(), goal.float()).float(), noise, self.component_temperature)
        action = action * self.action_std + self.action_mean
        return torch.maximum(torch.minimum(action, self.action_high), self.action_low)


class BasePolicy(ABC):
    """Input checks, seeded action noise and single/batch handling shared by every runtime.

    `obs_shape` is (H, W, 3) for image policies (uint8 inputs) and (S,) for state policies (float inputs);
    `noise_dim` is the standard-normal noise per action (`GaussianActor.noise_dim`; the action's size by default)."""

    def __init__(self, obs_shape: tuple[int, ...], action_dim: int, sample: bool, seed: int,
                 config: dict | None = None, noise_dim: int | None = None):
        self.obs_shape, self.action_dim, self.sample, self.seed = tuple(obs_shape), action_dim, sample, seed
        self.noise_dim = action_dim if noise_dim is None else noise_dim
        self.images = len(self.obs_shape) == 3
        self.config = config or {}
        self.reset()

    @property
    def image_size(self) -> tuple[int, int]:
        if not self.images:
            raise AttributeError("a state-observation policy has no image size")
        return self.obs_shape[:2]

    @property
    def observation(self) -> str:
        """What the policy observes: "image" or "state" (the observation keys of a task: image/goal_image or
        state/goal_state)."""
        return "image" if self.images else "state"

    def example_input(self, rng: np.random.Generator) -> np.ndarray:
        """One random input of the right shape and dtype (for benchmarks and export tracing)."""
        if self.images:
            return rng.integers(0, 256, self.obs_shape, dtype=np.uint8)
        return rng.standard_normal(self.obs_shape).astype(np.float32)

    @property
    def can_sample(self) -> bool:
        """Whether this runtime can sample actions (an artifact exported for mean actions cannot)."""
        return True

    baked_temperature = 1.0  # an exported program's T, fixed when it was traced
    source = "this policy"  # the file, for errors

    @property
    def component_temperature(self) -> float:
        """T of `eval.component_temperature`: a mixture policy draws its component from its weights softened to
        w^(1/T); no effect on a one-Gaussian policy or on mean actions. An exported program keeps the T it was
        exported with."""
        return self.baked_temperature

    @component_temperature.setter
    def component_temperature(self, value: float) -> None:
        if value != self.baked_temperature:
            raise CheckpointError(f"{self.source}: exported with component_temperature={self.baked_temperature:g}, "
                                  f"asked for {value:g}; re-export with component_temperature={value:g}")

    def reset(self, seed: int | None = None) -> None:
        """Start an episode; re-seeds action sampling when `seed` is given."""
        if seed is not None:
            self.seed = seed
        self.rng = np.random.default_rng(self.seed)

    def select_action(self, obs: np.ndarray, goal: np.ndarray, rngs: list | None = None) -> np.ndarray:
        """Actions for one observation/goal pair or a batch. `rngs`, one numpy generator per row, draws each row's
        action noise from its own stream (evaluation uses this so the noise does not depend on batching); without
        it the noise comes from the policy's own generator (`reset(seed)`)."""
        obs, goal = np.asarray(obs), np.asarray(goal)
        single = obs.ndim == len(self.obs_shape)
        if single:
            obs, goal = obs[None], goal[None]
        for name, x in (("obs", obs), ("goal", goal)):
            if self.images and (x.dtype != np.uint8 or x.shape[1:] != self.obs_shape):
                raise ValueError(f"{name}: expected uint8 images of shape {self.obs_shape}, got {x.dtype} "
                                 f"{x.shape[1:]}")
            if not self.images and (x.dtype.kind not in "fiu" or x.shape[1:] != self.obs_shape):
                raise ValueError(f"{name}: expected states of shape {self.obs_shape}, got {x.dtype} {x.shape[1:]}")
        if not self.images:
            obs, goal = obs.astype(np.float32), goal.astype(np.float32)
        n = obs.shape[0]
        if not self.sample:
            noise = np.zeros((n, self.noise_dim), np.float32)
        elif rngs is not None:
            noise = np.stack([rng.standard_normal(self.noise_dim) for rng in rngs]).astype(np.float32)
        else:
            noise = self.rng.standard_normal((n, self.noise_dim)).astype(np.float32)
        action = self._run(np.ascontiguousarray(obs), np.ascontiguousarray(goal), noise)
        return action[0] if single else action

    @abstractmethod
    def _run(self, obs: np.ndarray, goal: np.ndarray, noise: np.ndarray) -> np.ndarray:
        """Actions (N, A) for inputs (N, *obs_shape) and standard-normal noise (N, noise_dim)."""


class Policy(BasePolicy):
    """Eager PyTorch policy, from a training module or a Lightning checkpoint."""

    def __init__(self, head: PolicyHead, obs_shape: tuple[int, ...], sample: bool = True, seed: int = 0,
                 config: dict | None = None):
        self.head = head
        super().__init__(obs_shape, len(head.action_low), sample, seed, config, head.actor.noise_dim)

    @property
    def device(self) -> torch.device:
        return self.head.action_low.device

    @property
    def component_temperature(self) -> float:
        return float(self.head.component_temperature)

    @component_temperature.setter
    def component_temperature(self, value: float) -> None:
        if not value > 0:
            raise ValueError(f"component_temperature: expected a positive number (inf: uniform), got {value}")
        self.head.component_temperature.fill_(float(value))

    def portable(self) -> Policy:
        """A copy on the CPU that pickles into another process (parallel evaluation)."""
        import copy

        head = copy.deepcopy(self.head).cpu().eval()
        return Policy(head, self.obs_shape, self.sample, self.seed, self.config)

    @torch.no_grad()
    def _run(self, obs, goal, noise):
        as_t = lambda x: torch.tensor(x, device=self.device)  # noqa: E731  (a copy: inputs may be read-only)
        was_training = self.head.training
        self.head.eval()
        action = self.head(as_t(obs), as_t(goal), as_t(noise))
        self.head.train(was_training)
        return action.cpu().numpy()

    @classmethod
    def from_module(cls, module, sample: bool, seed: int) -> Policy:
        hp = module.hparams
        head = PolicyHead(module.policy_actor, hp.action_low, hp.action_high, module.action_mean.cpu(),
                          module.action_std.cpu(), images=len(hp.obs_shape) == 3,
                          component_temperature=configured_temperature(hp.config)).to(module.device)  # shares the actor
        return cls(head, tuple(hp.obs_shape), sample, seed, hp.config)

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu", sample: bool | None = None,
                        seed: int = 0) -> Policy:
        return cls.from_checkpoint_dict(load_checkpoint(path, device), path, device, sample, seed)

    @classmethod
    def from_checkpoint_dict(cls, ckpt: dict, path: str | Path, device: str | torch.device = "cpu",
                             sample: bool | None = None, seed: int = 0) -> Policy:
        """From an already loaded and validated checkpoint (`load_checkpoint`); `path` names it in errors."""
        from crl.config import ConfigError, from_container
        from crl.networks import build_actor

        hparams, state = _checked_hyperparameters(ckpt, path), ckpt["state_dict"]
        try:
            cfg = from_container(hparams["config"])
        except ConfigError as exc:
            raise CheckpointError(f"{path}: field 'hyper_parameters.config' is not a valid config ({exc})") from exc
        obs_shape = tuple(hparams["obs_shape"])
        try:
            actor = build_actor(cfg.algo, obs_shape, hparams["action_dim"], hparams.get("state_stats"))
            # with algo.actor_ema the policy is the actor's moving average (GoalConditionedModule.policy_actor)
            actor.load_state_dict(submodule_state(state, "actor_average.module" if cfg.algo.actor_ema else "actor"))
        except (RuntimeError, ValueError, TypeError) as exc:
            first_line = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise CheckpointError(f"{path}: actor weights do not match its config ({first_line})") from exc
        head = PolicyHead(actor, hparams["action_low"], hparams["action_high"], state.get("action_mean"),
                          state.get("action_std"), images=len(obs_shape) == 3,
                          component_temperature=cfg.eval.component_temperature).to(device)
        default = getattr(cfg.eval.actions, "value", cfg.eval.actions) != "mean"
        return cls(head, obs_shape, default if sample is None else sample, seed, hparams["config"])


class TorchScriptPolicy(BasePolicy):
    def __init__(self, path: Path, meta: dict, device: str, sample: bool, seed: int):
        with warnings.catch_warnings():  # TorchScript is in maintenance mode; it still loads without Python code
            warnings.simplefilter("ignore", FutureWarning)
            self.program = torch.jit.load(str(path), map_location=device)
        self.device = device
        self.takes_noise = meta["sample"]
        self.baked_temperature, self.source = float(meta.get("component_temperature", 1.0)), str(path)
        super().__init__(artifact_obs_shape(meta), meta["action_dim"], sample, seed, meta["config"],
                         meta.get("noise_dim"))

    @property
    def can_sample(self) -> bool:
        return self.takes_noise

    def portable(self) -> None:
        return None  # a TorchScript program stays in the process that loaded it

    @torch.no_grad()
    def _run(self, obs, goal, noise):
        args = [torch.tensor(x, device=self.device) for x in (obs, goal)]
        if self.takes_noise:
            args.append(torch.tensor(noise, device=self.device))
        return self.program(*args).cpu().numpy()


class OnnxPolicy(BasePolicy):
    def __init__(self, path: Path, meta: dict, sample: bool, seed: int):
        try:
            import onnxruntime
        except ImportError as exc:
            raise CheckpointError(f"{path}: ONNX policies need onnxruntime (pip install 'stable-crl[onnx]')") from exc
        self.session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        self.input_names = [i.name for i in self.session.get_inputs()]
        self.baked_temperature, self.source = float(meta.get("component_temperature", 1.0)), str(path)
        super().__init__(artifact_obs_shape(meta), meta["action_dim"], sample, seed, meta["config"],
                         meta.get("noise_dim"))

    @property
    def can_sample(self) -> bool:
        return "noise" in self.input_names

    def portable(self) -> None:
        return None  # an onnxruntime session stays in the process that made it

    def _run(self, obs, goal, noise):
        feeds = dict(zip(self.input_names, (obs, goal, noise), strict=False))
        return self.session.run(None, feeds)[0]


def load_policy(path: str | Path, device: str = "cpu", sample: bool | None = None, seed: int = 0) -> BasePolicy:
    """A policy from a Lightning checkpoint (`.ckpt`) or an exported artifact (`.pt`, `.onnx` + `.json`).

    `sample=None` keeps the artifact's choice (a checkpoint samples unless its `eval.actions` is mean; an export
    samples when it was exported with `sample=true`).
    """
    path = Path(path).expanduser()
    if path.suffix == ".ckpt":
        return Policy.from_checkpoint(path, device, sample, seed)
    meta = read_artifact_metadata(path)
    if sample and not meta["sample"]:
        raise CheckpointError(f"{path}: exported for mean actions; re-export with sample=true to sample")
    use_sample = meta["sample"] if sample is None else sample
    if meta["format"] == "torchscript":
        return TorchScriptPolicy(path, meta, device, use_sample, seed)
    return OnnxPolicy(path, meta, use_sample, seed)


def configured_temperature(config: dict) -> float:
    """`eval.component_temperature` of a run's config as saved in its checkpoint (1: configs from before the key)."""
    return float((config.get("eval") or {}).get("component_temperature", 1.0))


def artifact_obs_shape(meta: dict) -> tuple[int, ...]:
    """An exported policy's input shape: (H, W, 3) images, or (S,) states."""
    if "obs_shape" in meta:
        return tuple(meta["obs_shape"])
    return (*meta["image_size"], 3)


def metadata_path(artifact: Path) -> Path:
    return artifact.with_name(artifact.name + ".json")


def read_artifact_metadata(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise CheckpointError(f"{path}: no such policy file")
    meta_file = metadata_path(path)
    if not meta_file.is_file():
        raise CheckpointError(f"{meta_file}: missing; an exported policy needs the metadata written beside it")
    try:
        meta = json.loads(meta_file.read_text())
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{meta_file}: not valid JSON ({exc})") from exc
    if meta.get("kind") != ARTIFACT_KIND or meta.get("format") not in ("torchscript", "onnx"):
        raise CheckpointError(f"{meta_file}: not a {ARTIFACT_KIND} metadata file (fields 'kind'/'format')")
    return meta


def _checked_hyperparameters(ckpt: dict, path: str | Path) -> dict:
    """The fields a policy is built from, each of the type it must have, else one error naming it."""
    hp = ckpt["hyper_parameters"]

    def numbers(value, length=None) -> bool:
        return (isinstance(value, list | tuple) and all(isinstance(v, int | float) and not isinstance(v, bool)
                                                        for v in value) and (length is None or len(value) == length))

    dim = hp.get("action_dim")
    stats = hp.get("state_stats")
    checks = [
        ("config", isinstance(hp.get("config"), dict), "a config mapping"),
        ("obs_shape", numbers(hp.get("obs_shape")) and len(hp["obs_shape"]) in (1, 3)
         and all(isinstance(v, int) and v > 0 for v in hp["obs_shape"]), "(H, W, C) or (S,), positive integers"),
        ("action_dim", isinstance(dim, int) and not isinstance(dim, bool) and dim > 0, "a positive integer"),
        ("action_low", numbers(hp.get("action_low"), dim), f"{dim} numbers"),
        ("action_high", numbers(hp.get("action_high"), dim), f"{dim} numbers"),
        ("state_stats", stats is None or isinstance(stats, dict) and all(
            numbers(stats.get(k)) for k in ("mean", "std")), "null or {mean, std} lists of numbers"),
    ]
    for field, ok, expected in checks:
        if not ok:
            raise CheckpointError(f"{path}: field 'hyper_parameters.{field}' is {hp.get(field)!r:.80}; expected "
                                  f"{expected}")
    if not isinstance(ckpt["state_dict"], dict):
        raise CheckpointError(f"{path}: field 'state_dict' is not a mapping of tensors")
    return hp


def submodule_state(state: dict[str, torch.Tensor], name: str) -> dict[str, torch.Tensor]:
    """The entries of a module's state_dict that belong to its submodule `name`, keyed as that submodule's own."""
    prefix = name + "."
    return {k.removeprefix(prefix): v for k, v in state.items() if k.startswith(prefix)}


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> dict:
    """A crl checkpoint (`hyper_parameters`, `state_dict`, `global_step`, ...), refusing anything else with a
    clear error."""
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
    return ckpt
