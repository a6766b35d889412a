"""Typed configuration schema and loading.

The schema below is the single source of truth for every setting and its default; the YAML files in `conf/`
hold only differences. A run is composed as

    schema defaults  <-  algo/<name>.yaml  <-  task/<name>.yaml  <-  perf/<name>.yaml  <-  experiment/<name>.yaml
                     <-  key=value overrides

where the experiment file may choose the algo, task and perf options (its `defaults:` entry) and the command line
may choose all four groups (`algo=mc_crl task=reach perf=fast experiment=smoke`). algo/ and task/ files hold the
keys of their node; a perf/ file holds top-level keys (`perf:` and `trainer.precision`), since the fast path spans
nodes. Every paper design decision (D1-D5) is a value here.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field, fields, is_dataclass
from enum import Enum
from importlib import resources
from pathlib import Path
from typing import Any

from omegaconf import II, DictConfig, ListConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

GROUPS = ("experiment", "algo", "task", "perf")
DEFAULT_EXPERIMENT = "default"


def doc(default: Any, help: str, *, factory: bool = False):
    """A dataclass field whose help text `python -m crl.train --help` prints."""
    if factory:
        return field(default_factory=default, metadata={"help": help})
    return field(default=default, metadata={"help": help})


class CriticObjective(str, Enum):
    td = "td"  # C-learning TD variant (paper App. B, Eq. 4): the authors' default
    mc = "mc"  # Monte-Carlo NCE-binary on relabelled future goals (paper Eq. 2)


class GoalSampling(str, Enum):
    geometric = "geometric"  # truncated geometric over the episode's future (simulation code)
    uniform = "uniform"  # uniform over the episode's future (real-robot code)


class CriticLayerNorm(str, Enum):
    rlkit = "rlkit"  # the authors' critic MLPs: (x - mean) / (std + 1e-6) + bias, none after the last hidden layer
    torch = "torch"  # nn.LayerNorm (gain and bias) after every hidden layer


class HiddenInit(str, Enum):
    xavier_relu = "xavier_relu"  # xavier-uniform with ReLU gain, bias 0 (the authors' critic)
    torch = "torch"  # PyTorch's default Linear init


class MCReduction(str, Enum):
    mean = "mean"  # the authors': the weighted B x B BCE matrix averaged over all B^2 entries
    row_sum = "row_sum"  # summed over each row, averaged over rows: B times larger


class Observation(str, Enum):
    image = "image"  # pixels (the paper)
    state = "state"  # the simulator's low-dimensional state: small MLP encoders instead of the CNN


class EvalActions(str, Enum):
    sample = "sample"  # actions sampled from the Gaussian policy (the authors' evaluation)
    mean = "mean"  # the policy's mean action
    both = "both"  # both, one after the other; sampled is the headline number


class AdamImpl(str, Enum):
    default = "default"  # torch's choice for the device
    foreach = "foreach"  # one kernel per group of tensors
    fused = "fused"  # one fused kernel


class Method(str, Enum):
    stable_crl = "stable_crl"  # contrastive critic + BC-regularised actor (the paper; also mc_crl and prior_crl)
    gcbc = "gcbc"  # goal-conditioned behaviour cloning on relabelled goals: no critic
    gciql = "gciql"  # goal-conditioned IQL: expectile V, Q with a target, advantage-weighted regression
    wgcsl = "wgcsl"  # weighted goal-conditioned supervised learning: GCBC x discount x advantage weights
    gofar = "gofar"  # f-advantage regression: GCBC weighted by the optimal-ratio weights of an f-divergence value


class Encoder(str, Enum):
    cnn = "cnn"  # D1: the 3-layer CNN of the paper
    resnet18 = "resnet18"  # torchvision ResNet-18, random init (the paper's ablation; the real-robot version)


@dataclass
class AlgoConfig:
    name: str = doc("stable_crl", "name recorded with the run")
    method: Method = doc(Method.stable_crl, "the learning algorithm: stable_crl or a baseline (docs/baselines.md)")
    critic_objective: CriticObjective = doc(CriticObjective.td, "critic loss: td (Eq. 4) or mc (Eq. 2)")
    discount: float = doc(0.99, "gamma of the TD critic")
    bc_coef: float = doc(0.05, "lambda of Eq. 5: weight of the behaviour-cloning term in the actor loss")
    repr_dim: int = doc(16, "dimension of phi(s,a) and psi(g)")
    twin_critics: bool = doc(True, "two independent (phi, psi) heads; min over twins where a value is used")
    encoder: Encoder = doc(Encoder.cnn, "D1: image encoder")
    encoder_weights: str | None = doc(None, "encoder=resnet18: a local file of torchvision's ImageNet ResNet-18 "
                                      "weights (resnet18-f37072fd.pth) to start the encoders from, inputs "
                                      "standardised as ImageNet's; null = random init (nothing is downloaded)")
    critic_weights: str | None = doc(None, "stable_crl: a run's checkpoint (.ckpt) whose critic and target critic "
                                     "start this run's (diagnosis: with algo.critic_lr=0 the actor trains against "
                                     "that fixed critic); null = fresh critic")
    cnn_channels: list[int] = doc(lambda: [32, 64, 64], "D1: channels of the conv layers", factory=True)
    cnn_kernels: list[int] = doc(lambda: [8, 4, 3], "D1: kernel sizes", factory=True)
    cnn_strides: list[int] = doc(lambda: [4, 2, 1], "D1: strides", factory=True)
    cnn_paddings: list[int] = doc(lambda: [2, 1, 1], "D1: paddings", factory=True)
    mlp_width: int = doc(1024, "D1: hidden units per MLP layer (critic and actor)")
    mlp_depth: int = doc(4, "D1: hidden layers per MLP")
    actor_mlp_width: int | None = doc(None, "the actor MLP's hidden units where they differ from the critic's "
                                      "(a larger actor against a fixed critic); null = mlp_width")
    actor_mlp_depth: int | None = doc(None, "the actor MLP's hidden layers where they differ; null = mlp_depth")
    layernorm: bool = doc(True, "D3: LayerNorm in the CNN (over C, H, W, after each conv) and the MLPs")
    critic_layernorm: CriticLayerNorm = doc(CriticLayerNorm.rlkit, "D3 in the critic MLPs: rlkit (the authors': "
                                            "no gain, eps on the std, none after the last hidden layer) or torch")
    critic_hidden_init: HiddenInit = doc(HiddenInit.xavier_relu, "critic MLP hidden layers: xavier_relu (the "
                                         "authors') or torch (PyTorch's default)")
    critic_final_init: float | None = doc(1e-12, "D4: final phi/psi weights ~ Unif[-r, r]; null = default init")
    actor_hidden_init: float | None = doc(1e-3, "actor MLP hidden weights and biases ~ Unif[-r, r] (the authors'); "
                                          "null = PyTorch's default")
    actor_final_init: float | None = doc(1e-3, "final actor-mean weights and biases ~ Unif[-r, r]; null = default")
    state_encoder: list[int] = doc(lambda: [256, 256], "task.obs=state: hidden widths of the MLP encoders that "
                                   "replace the CNN", factory=True)
    mc_reduction: MCReduction = doc(MCReduction.mean, "Eq. 2's loss over the B x B pairs: mean (the authors') or "
                                    "row_sum")
    augment_prob: float = doc(0.5, "D5: probability (one coin per batch) of random-crop on the BC inputs")
    augment_pad: int = doc(4, "D5: replicate padding of the random crop, in pixels")
    policy_std: float = doc(0.15, "fixed standard deviation of the Gaussian policy")
    actor_components: int = doc(1, "Gaussians in the policy: 1 = the paper's; K > 1 = a mixture of K of the same "
                                "std with learned weights (a multimodal head)")
    target_tau: float = doc(0.005, "Polyak rate of the target critic (TD objective)")
    max_importance_weight: float = doc(20.0, "clamp of the TD importance weight w = q/(1-q)")
    actor_ema: float = doc(0.0, "decay of a moving average of the actor's weights that evaluation, the checkpoint's "
                           "policy and export act with (e.g. 0.999); 0 = off, the authors' code: the last weights")
    actor_lr: float = doc(3e-4, "Adam learning rate of the actor")
    critic_lr: float = doc(3e-4, "Adam learning rate of the critic (of the value networks for the baselines); "
                           "stable_crl: 0 = a fixed critic, frozen (no gradient computed)")
    # -- baselines (method != stable_crl); docs/baselines.md gives each value's source
    positive_goal_prob: float = doc(0.2, "gciql/wgcsl/gofar: share of each batch whose goal is replaced by s', the "
                                    "transitions that reach their goal (reward 1)")
    iql_expectile: float = doc(0.9, "gciql: expectile tau of the value loss")
    iql_temperature: float = doc(0.1, "gciql: beta of the AWR weights exp(A / beta)")
    iql_max_weight: float = doc(100.0, "gciql: clip of the AWR weights")
    wgcsl_adv_clip: float = doc(10.0, "wgcsl: clip of the exponential advantage weight exp(A)")
    wgcsl_baw_max: float = doc(80.0, "wgcsl: final percentile of the best-advantage threshold")
    wgcsl_baw_delta: float = doc(0.01, "wgcsl: percentile points the threshold rises per step, from 0")
    wgcsl_baw_floor: float = doc(0.05, "wgcsl: weight of samples below the best-advantage threshold")


@dataclass
class CollectConfig:
    episodes: int = doc(400, "scripted episodes to collect when the dataset is missing")
    transitions: int | None = doc(None, "collect episodes until this many transitions instead (overrides episodes)")
    episode_length: int = doc(50, "frames per collected episode (the minimum if episode_length_max is set)")
    episode_length_max: int | None = doc(None, "episode lengths uniform in [episode_length, this]; null = fixed")
    action_noise: float = doc(0.1, "std of the Gaussian noise added to the scripted actions")
    seed: int = doc(0, "seed of the scripted collection")
    workers: int = doc(2, "processes used for collection")


@dataclass
class TaskConfig:
    name: str = doc("reach", "task name (also names the cached dataset)")
    module: str = doc("tasks.reach", "importable module implementing the crl.tasks protocol")
    obs: Observation = doc(Observation.image, "what the agent observes: image or state (tasks that offer it)")
    image_size: int = doc(48, "height = width of observation and goal images")
    horizon: int = doc(50, "steps per evaluation episode")
    num_eval_goals: int = doc(50, "size of the task's fixed evaluation-goal set")
    collect: CollectConfig = doc(CollectConfig, "scripted offline data collection", factory=True)
    options: dict[str, Any] = doc(dict, "task-specific settings passed to the task module", factory=True)


@dataclass
class DataConfig:
    path: str | None = doc(None, "dataset folder; null = <cache_dir>/<task>-<settings hash>, collected if missing")
    cache_dir: str = doc("~/.cache/crl/datasets", "where collected datasets are cached")
    batch_size: int = doc(2048, "D2: transitions per gradient step")
    goal_sampling: GoalSampling = doc(GoalSampling.geometric, "future-goal relabelling distribution")
    goal_discount: float = doc(II("algo.discount"), "gamma of the truncated-geometric goal offsets")
    normalize_actions: bool = doc(False, "standardise actions by the training split's mean/std (the policy and "
                                  "exported artifacts un-normalise); sim actions are already in [-1, 1]")
    val_fraction: float = doc(0.05, "fraction of episodes held out for validation")
    fraction: float = doc(1.0, "share of the training episodes to train on (a seeded subset; the dataset-size "
                          "sweep); validation keeps its episodes")
    val_batches: int = doc(10, "validation batches per validation run")
    num_workers: int = doc(0, "DataLoader worker processes that assemble batches")


@dataclass
class TrainerConfig:
    max_steps: int = doc(300_000, "gradient steps (one actor + one critic update each)")
    max_time: str | None = doc(None, "also stop after this much training time, DD:HH:MM:SS (searches at a fixed "
                               "wall time); null = steps only")
    val_every: int = doc(1000, "validate every this many steps")
    log_every: int = doc(50, "log training metrics every this many steps")
    accelerator: str = doc("auto", "Lightning accelerator: auto, cpu, gpu, ...")
    devices: Any = doc(1, "Lightning devices (data.batch_size is the global batch: each device draws its share)")
    strategy: str = doc("auto", "Lightning strategy: auto, ddp (one process per device; gloo on CPUs), ...")
    precision: str = doc("32-true", "Lightning precision, e.g. 32-true or bf16-mixed")
    progress_bar: bool = doc(True, "rich progress bar; false prints a line at each validation instead (step, s/step, "
                                   "training time left)")


@dataclass
class EvalConfig:
    every: int = doc(0, "evaluate in the environment every this many steps (0 = only at the end)")
    num_goals: int | None = doc(None, "evaluation goals to use (null = all of the task's)")
    actions: EvalActions = doc(EvalActions.both, "sample (the authors' evaluation), mean, or both: sampled is "
                               "the headline success_rate, mean is reported beside it")
    videos: int = doc(3, "rollout videos written at the end")
    batch_envs: int = doc(10, "environments stepped in lockstep, so the policy runs on batches")
    workers: int = doc(2, "processes that share the evaluation goals (1 = in the training process); outcomes do not "
                          "depend on it while each process's batches keep 4 rows or more (crl/evaluate.py)")
    component_temperature: float = doc(1.0, "a mixture policy (algo.actor_components > 1) draws its component from "
                                       "its weights softened to w^(1/T), renormalised: 1 = the learnt weights, > 1 "
                                       "flatter, inf = uniform; sampled actions only, training unchanged "
                                       "(docs/dataset-size.md)")
    random_baseline: bool = doc(True, "also evaluate a uniform-random policy on the same goals")
    seed: int = doc(0, "seed of evaluation resets and action sampling")


@dataclass
class PerfConfig:
    share_encodings: bool = doc(False, "the critic encodes s (and g for mc) once for both losses (exact)")
    bf16_images: bool = doc(False, "under bf16 autocast, scale uint8 images straight to bf16, the dtype the first "
                            "convolution casts them to: half the bytes through stacking and cropping (exact)")
    channels_last: bool = doc(False, "NHWC memory format for the convolutions")
    compile: bool = doc(False, "torch.compile each encoder and MLP head")
    adam: AdamImpl = doc(AdamImpl.default, "Adam implementation: default, foreach or fused")
    threads: int | None = doc(None, "torch intra-op threads; null = torch's default (one per core)")
    bf16_fallback: bool = doc(False, "train in 32-true instead of a bf16 trainer.precision on a device without "
                              "a fast bf16 path (a CPU without AVX512/AMX, a GPU before Ampere), where bf16 "
                              "is emulated and several times slower than fp32")


@dataclass
class Config:
    experiment: str = doc(DEFAULT_EXPERIMENT, "experiment preset (conf/experiment/)")
    seed: int = doc(0, "seed of initialisation, sampling and augmentation")
    run_dir: str | None = doc(None, "run folder; null = runs/<experiment>-<task>-<algo>-<time>")
    ckpt_path: str | None = doc(None, "resume from this Lightning checkpoint")
    logger: str = doc("tensorboard", "extra logger besides CSV: tensorboard, wandb or none")
    wandb_project: str = doc("stable-crl", "wandb project (logger=wandb runs offline unless WANDB_MODE is set)")
    algo: AlgoConfig = doc(AlgoConfig, "algorithm (conf/algo/)", factory=True)
    task: TaskConfig = doc(TaskConfig, "task (conf/task/)", factory=True)
    data: DataConfig = doc(DataConfig, "offline data and sampling", factory=True)
    trainer: TrainerConfig = doc(TrainerConfig, "training loop", factory=True)
    eval: EvalConfig = doc(EvalConfig, "evaluation rollouts", factory=True)
    perf: PerfConfig = doc(PerfConfig, "how fast a step runs (conf/perf/)", factory=True)


class ConfigError(ValueError):
    """A configuration problem, with a one-line message naming the key and what was expected."""


def conf_dir() -> Path:
    """`conf/` of a source checkout when crl runs from one (the files a user edits), else the copy installed
    with the package as `crl.conf`."""
    source = Path(__file__).resolve().parent.parent / "conf"
    if (source / "experiment").is_dir():
        return source
    return Path(str(resources.files("crl.conf")))


def group_options(group: str) -> list[str]:
    return sorted(p.stem for p in (conf_dir() / group).glob("*.yaml"))


def _group_file(group: str, option: str) -> Path:
    """conf/<group>/<option>.yaml, or, when the option is a path (it names a .yaml file or holds a /), that file:
    a user's own experiment or group file, e.g. experiment=./my.yaml."""
    if option.endswith((".yaml", ".yml")) or "/" in option:
        path = Path(option).expanduser()
        if not path.is_file():
            raise ConfigError(f"{group}: {path} is not a file (a {group} is one of {', '.join(group_options(group))} "
                              "or a path to a YAML file)")
        return path
    path = conf_dir() / group / f"{option}.yaml"
    if not path.is_file():
        raise ConfigError(f"unknown {group} '{option}'; choose one of: {', '.join(group_options(group))}")
    return path


def _read_yaml(path: Path) -> DictConfig:
    try:
        node = OmegaConf.load(path)
    except Exception as exc:  # yaml errors carry line numbers; keep them in the one line
        raise ConfigError(f"{path}: not valid YAML ({' '.join(str(exc).split())})") from exc
    if not isinstance(node, DictConfig):
        raise ConfigError(f"{path}: expected a mapping of keys to values")
    return node


def _check_key(dotted: str) -> None:
    """Walk the schema so an unknown key is reported with the valid keys at the level where it fails."""
    node: Any = Config
    parts = dotted.split(".")
    for depth, part in enumerate(parts):
        if not is_dataclass(node):
            if depth and isinstance(node, type) and node is dict:
                return  # free-form mapping (task.options)
            raise ConfigError(f"unknown key '{dotted}': '{'.'.join(parts[:depth])}' has no sub-keys")
        by_name = {f.name: f for f in fields(node)}
        if part not in by_name:
            where = ".".join(parts[:depth]) or "the top level"
            close = difflib.get_close_matches(part, by_name, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ConfigError(
                f"unknown key '{dotted}'{hint}; valid keys at {where}: {', '.join(sorted(by_name))}"
            )
        node = _field_type(node, part)


def _field_type(cls: type, name: str) -> Any:
    import typing

    hint = typing.get_type_hints(cls)[name]
    origin = typing.get_origin(hint)
    if origin is dict:
        return dict
    return hint


def _merge(base: DictConfig, update: DictConfig | dict, source: str) -> DictConfig:
    try:
        return OmegaConf.merge(base, update)
    except OmegaConfBaseException as exc:
        raise ConfigError(f"{source}: {_one_line(exc)}") from exc


def _one_line(exc: OmegaConfBaseException) -> str:
    key = getattr(exc, "full_key", None)
    msg = str(exc).split("\n")[0]
    return f"{key}: {msg}" if key else msg


def parse_overrides(argv: list[str]) -> tuple[dict[str, str], list[tuple[str, str]]]:
    """Split `group=option` and `dotted.key=value` arguments."""
    groups: dict[str, str] = {}
    dotted: list[tuple[str, str]] = []
    for arg in argv:
        if "=" not in arg:
            raise ConfigError(f"argument '{arg}' is not of the form key=value (see --help)")
        key, value = arg.split("=", 1)
        key = key.lstrip("+")
        if not key:
            raise ConfigError(f"argument '{arg}' has an empty key")
        if key in GROUPS:
            _group_file(key, value)
            groups[key] = value
        else:
            _check_key(key)
            dotted.append((key, value))
    return groups, dotted


def load_config(argv: list[str] | None = None) -> DictConfig:
    """Compose, override and validate a run configuration. Raises ConfigError with one line."""
    groups, dotted = parse_overrides(list(argv or []))
    experiment_name = groups.get("experiment", DEFAULT_EXPERIMENT)
    experiment = _read_yaml(_group_file("experiment", experiment_name))
    chosen = dict(OmegaConf.to_container(experiment.pop("defaults", OmegaConf.create({}))))
    unknown = set(chosen) - {"algo", "task", "perf"}
    if unknown:
        raise ConfigError(f"experiment '{experiment_name}': defaults may choose algo, task and perf, not "
                          f"{sorted(unknown)}")
    chosen.update({k: v for k, v in groups.items() if k != "experiment"})

    cfg = OmegaConf.structured(Config)
    for group in ("algo", "task", "perf"):
        if group in chosen:
            path = _group_file(group, chosen[group])
            node = _read_yaml(path)
            cfg = _merge(cfg, node if group == "perf" else {group: node}, str(path))
    cfg = _merge(cfg, experiment, str(_group_file("experiment", experiment_name)))
    cfg.experiment = Path(experiment_name).stem if experiment_name.endswith((".yaml", ".yml")) else experiment_name
    return apply_overrides(cfg, dotted)


def apply_overrides(cfg: DictConfig, dotted: list[tuple[str, str]]) -> DictConfig:
    """Set `dotted.key=value` pairs (already checked against the schema) and validate the result."""
    for key, value in dotted:
        try:
            OmegaConf.update(cfg, key, _parse_value(value), merge=True)
        except OmegaConfBaseException as exc:
            raise ConfigError(f"{key}={value}: {_one_line(exc).split(': ', 1)[-1]}") from exc
    validate(cfg)
    return cfg


def _parse_value(value: str) -> Any:
    """YAML-parse a command-line value so lists, null and numbers work (`algo.cnn_channels=[16,32,32]`)."""
    import yaml

    try:
        return yaml.safe_load(value) if value != "" else ""
    except yaml.YAMLError:
        return value


def validate(cfg: DictConfig) -> None:
    """Range checks that types alone cannot express."""
    try:
        OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)
    except OmegaConfBaseException as exc:
        raise ConfigError(_one_line(exc)) from exc
    a, d, t = cfg.algo, cfg.data, cfg.trainer
    checks = [
        (0.0 < a.discount < 1.0, "algo.discount", "a number in (0, 1)"),
        (0.0 < d.goal_discount < 1.0, "data.goal_discount", "a number in (0, 1)"),
        (0.0 <= a.bc_coef <= 1.0, "algo.bc_coef", "a number in [0, 1]"),
        (0.0 <= a.augment_prob <= 1.0, "algo.augment_prob", "a probability in [0, 1]"),
        (a.augment_pad >= 0, "algo.augment_pad", "a non-negative number of pixels"),
        (a.repr_dim >= 1, "algo.repr_dim", "a positive integer"),
        (a.mlp_width >= 1 and a.mlp_depth >= 1, "algo.mlp_width/mlp_depth", "positive integers"),
        (all(n is None or n >= 1 for n in (a.actor_mlp_width, a.actor_mlp_depth)),
         "algo.actor_mlp_width/actor_mlp_depth", "positive integers or null"),
        (a.policy_std > 0, "algo.policy_std", "a positive number"),
        (a.actor_components >= 1, "algo.actor_components", "a positive number of Gaussians"),
        (0.0 <= a.actor_ema < 1.0, "algo.actor_ema", "a decay in [0, 1) (0 = no moving average)"),
        (0.0 < a.target_tau <= 1.0, "algo.target_tau", "a number in (0, 1]"),
        (
            len(a.cnn_channels) == len(a.cnn_kernels) == len(a.cnn_strides) == len(a.cnn_paddings) >= 1,
            "algo.cnn_*",
            "channels, kernels, strides and paddings lists of one common, non-zero length",
        ),
        (d.batch_size >= 2, "data.batch_size", "at least 2 (negatives come from other samples)"),
        (0.0 <= d.val_fraction < 1.0, "data.val_fraction", "a fraction in [0, 1)"),
        (0.0 < d.fraction <= 1.0, "data.fraction", "a share in (0, 1]"),
        (d.num_workers >= 0, "data.num_workers", "a non-negative integer"),
        (t.max_steps >= 1, "trainer.max_steps", "a positive integer"),
        (t.val_every >= 1 and t.log_every >= 1, "trainer.val_every/log_every", "positive integers"),
        (cfg.eval.every >= 0, "eval.every", "a non-negative integer"),
        (cfg.eval.batch_envs >= 1, "eval.batch_envs", "a positive integer"),
        (cfg.eval.workers >= 1, "eval.workers", "a positive integer"),
        (cfg.eval.component_temperature > 0, "eval.component_temperature", "a positive number (inf: uniform)"),
        (cfg.task.image_size >= 8, "task.image_size", "at least 8 pixels"),
        (cfg.perf.threads is None or cfg.perf.threads >= 1, "perf.threads", "a positive integer or null"),
        (all(w >= 1 for w in a.state_encoder), "algo.state_encoder", "a list of positive layer widths"),
        (a.encoder_weights is None or a.encoder == Encoder.resnet18, "algo.encoder_weights",
         "null unless algo.encoder=resnet18 (the file holds a ResNet-18's weights)"),
        (a.critic_weights is None or a.method == Method.stable_crl, "algo.critic_weights",
         "null unless algo.method=stable_crl (the baselines have no contrastive critic)"),
        (a.actor_lr >= 0 and a.critic_lr >= 0, "algo.actor_lr/critic_lr", "non-negative numbers"),
        (cfg.logger in ("tensorboard", "wandb", "none"), "logger", "one of tensorboard, wandb, none"),
    ]
    for ok, key, expected in checks:
        if not ok:
            raise ConfigError(f"{key}: expected {expected}")


def to_yaml(cfg: DictConfig) -> str:
    return OmegaConf.to_yaml(cfg, resolve=True)


def to_container(cfg: DictConfig) -> dict:
    """Plain builtins only (enums as strings): safe for `torch.load(weights_only=True)` and JSON."""
    return OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)


def from_container(container: dict) -> DictConfig:
    """Rebuild a typed config from a plain dict (as stored in a checkpoint)."""
    return _merge(OmegaConf.structured(Config), container, "checkpoint config")


def help_text(argv: list[str] | None = None) -> str:
    """Every key with its type, its effective value under `argv` (the groups and overrides given with --help) and
    its meaning."""
    cfg = load_config(list(argv or []))
    chosen = " ".join(argv or []) or "no arguments: the default experiment"
    lines = [
        "usage: python -m crl.train [group=option ...] [dotted.key=value ...] [--help | --cfg]",
        "",
        "example: python -m crl.train task=reach algo=stable_crl trainer.max_steps=2000 data.batch_size=256 "
        "seed=1 run_dir=runs/r1",
        "  --cfg   print the composed config (YAML) and exit, writing nothing",
        "",
        "config groups (conf/<group>/<option>.yaml; experiment= also takes a path to a YAML file):",
    ]
    for group in GROUPS:
        lines.append(f"  {group}=  {' | '.join(group_options(group))}")
    lines += ["", f"keys, with their values for: {chosen}", "  key: type = value  meaning"]
    import typing

    def type_name(hint: Any) -> str:
        name = getattr(hint, "__name__", None) or str(hint).replace("typing.", "")
        if isinstance(hint, type) and issubclass(hint, Enum):
            return " | ".join(m.value for m in hint)
        return name

    def walk(cls: type, node: DictConfig, prefix: str) -> None:
        hints = typing.get_type_hints(cls)
        for f in fields(cls):
            value = node[f.name]
            if is_dataclass(hints[f.name]):
                walk(hints[f.name], value, f"{prefix}{f.name}.")
                continue
            shown = OmegaConf.to_container(value, resolve=True) if isinstance(value, DictConfig | ListConfig) \
                else (value.value if isinstance(value, Enum) else value)
            lines.append(f"  {prefix}{f.name}: {type_name(hints[f.name])} = {shown}  {f.metadata.get('help', '')}")

    walk(Config, cfg, "")
    return "\n".join(lines)
