"""The seam between the algorithm and the environments.

`crl` never imports `tasks/` or `real_eval/`: a task config names an importable module (`task.module`) that
provides two functions, and `load_task` imports it at run time:

    make_env(task_cfg) -> gymnasium.Env
        reset(seed=..., options={"goal_index": k}) starts evaluation goal k (0 <= k < task_cfg.num_eval_goals);
        observations are dicts with float "state"/"goal_state" and, when task_cfg.obs is "image", uint8 "image"
        and "goal_image" (H, W, 3);
        step(action) returns info["success"] (judged on state); the action space is a gymnasium Box.
    collect(task_cfg, out, overwrite=False) -> Path
        writes the task's scripted offline dataset to `out` in the crl.data format.

and optionally `task_options(task_cfg) -> dict` (its options, checked: a ValueError names what is wrong),
`OBSERVATIONS` (the observations it offers, default ("image", "state")), `COLLECTION_VERSION` (an
integer in the cache key, raised when the collected data would change) and
`collection_settings(task_cfg) -> dict`: everything the collected data depend on (tasks that
return the same settings share one cached dataset); without it, the task's name, image size, collect and
options settings are used.
"""

from __future__ import annotations

import hashlib
import importlib
import json
from pathlib import Path
from types import ModuleType
from typing import Any

from omegaconf import DictConfig, OmegaConf

from crl.config import ConfigError

REQUIRED = ("make_env", "collect")


def load_task(task_cfg: DictConfig) -> ModuleType:
    try:
        module = importlib.import_module(task_cfg.module)
    except ModuleNotFoundError as exc:
        raise ConfigError(f"task.module: cannot import '{task_cfg.module}' ({exc})") from exc
    missing = [name for name in REQUIRED if not callable(getattr(module, name, None))]
    if missing:
        raise ConfigError(f"task.module: '{task_cfg.module}' does not define {', '.join(missing)} (see crl/tasks.py)")
    return module


def observation_kind(task_cfg: DictConfig) -> str:
    """`task.obs` as a plain string: "image" or "state"."""
    return str(getattr(task_cfg.obs, "value", task_cfg.obs))


def check_task(task_cfg: DictConfig) -> None:
    """Check `task.obs` and `task.options` before anything runs: a task module may declare the observations it
    offers (`OBSERVATIONS`, default image and state) and validate its options (`task_options(task_cfg)`)."""
    module = load_task(task_cfg)
    if callable(getattr(module, "task_options", None)):
        try:
            module.task_options(task_cfg)
        except ValueError as exc:
            raise ConfigError(" ".join(str(exc).split())) from exc
    check_observation(task_cfg)


def check_observation(task_cfg: DictConfig) -> None:
    """A task module may declare the observations it offers (`OBSERVATIONS`, default image and state)."""
    offered = tuple(getattr(load_task(task_cfg), "OBSERVATIONS", ("image", "state")))
    if observation_kind(task_cfg) not in offered:
        raise ConfigError(f"task.obs: task '{task_cfg.name}' offers {', '.join(offered)}, "
                          f"not '{observation_kind(task_cfg)}'")


def goal_index(options: dict | None, num_goals: int) -> int | None:
    """The evaluation goal a `reset(options=...)` asks for, or None (a random scene); errors say what is valid."""
    options = options or {}
    unknown = set(options) - {"goal_index"}
    if unknown:
        raise ValueError(f"reset options: unknown {sorted(unknown)}; valid: ['goal_index']")
    if "goal_index" not in options:
        return None
    k = int(options["goal_index"])
    if not 0 <= k < num_goals:
        raise ValueError(f"goal_index {k} out of range [0, {num_goals})")
    return k


def collection_key(task_cfg: DictConfig) -> str:
    """A short hash of every setting that changes the collected data, naming its cache folder. It includes the
    task module's `COLLECTION_VERSION` (raised whenever its scenes, primitives or policies change), so data
    collected by older code is never silently reused."""
    module = load_task(task_cfg)
    version = getattr(module, "COLLECTION_VERSION", 0)
    if callable(getattr(module, "collection_settings", None)):
        settings = {"module": task_cfg.module, **module.collection_settings(task_cfg)}
        if version:
            settings["version"] = version
        return hashlib.sha1(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:10]
    settings: dict[str, Any] = {
        "name": task_cfg.name,
        "module": task_cfg.module,
        "image_size": task_cfg.image_size,
        "collect": OmegaConf.to_container(task_cfg.collect, resolve=True),
        "options": OmegaConf.to_container(task_cfg.options, resolve=True),
    }
    settings["collect"].pop("workers", None)  # changes speed, not data
    if version:
        settings["version"] = version
    return hashlib.sha1(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:10]


def dataset_path(cfg: DictConfig) -> Path:
    try:
        return _dataset_path(cfg)
    except ValueError as exc:  # a task module's own check of its options, e.g. an unknown task.options key
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(" ".join(str(exc).split())) from exc


def _dataset_path(cfg: DictConfig) -> Path:
    if cfg.data.path:
        return Path(cfg.data.path).expanduser()
    module = load_task(cfg.task)
    stem = (module.collection_settings(cfg.task).get("dataset", cfg.task.name)
            if callable(getattr(module, "collection_settings", None)) else cfg.task.name)
    return Path(cfg.data.cache_dir).expanduser() / f"{stem}-{collection_key(cfg.task)}"


def ensure_dataset(cfg: DictConfig, log=print) -> Path:
    """The run's dataset; collected into the cache when `data.path` is unset and the cache has none."""
    path = dataset_path(cfg)
    if path.exists():
        return path
    if cfg.data.path:
        raise ConfigError(f"data.path: {path} does not exist (unset data.path to collect the task's dataset)")
    log(f"collecting the '{cfg.task.name}' dataset into {path} ...")
    try:
        return Path(load_task(cfg.task).collect(cfg.task, path))
    except FileExistsError:
        if not path.exists():
            raise
        # another run collected the same cached dataset (same settings, same seed) and published it first
        log(f"another process published {path} first; using it")
        return path
