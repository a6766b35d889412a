"""Goal-reaching evaluation: roll a policy out on a task's fixed evaluation goals and judge success on state.

    python -m crl.evaluate ckpt=runs/r1/checkpoints/last.ckpt [eval.num_goals=10] [out=<dir>]

Rollouts run `eval.batch_envs` environments in lockstep so the policy is called on batches.

Reproducibility: a rollout amplifies a last-bit difference in one action into another trajectory, so an outcome is
only as reproducible as the policy's arithmetic. The policy runs on one torch thread during rollouts: with two, a
(256, 2) MLP on a batch of 10 states gave other actions in their last bits, and 1 of 50 goals another outcome (a
checkpoint evaluated on `push_block_open_drawer`: 0.04 on one thread, 0.02 on two). Batches of different sizes can
round differently too (on a 2-core AMD EPYC, batches of 1-3 rows against 4 or more); goals split over
`eval.workers` keep batches of `eval.batch_envs // workers` rows. `replay_evaluation` steps goals in the batches an
evaluation steps them in, for probes that must reproduce its outcomes goal by goal.
"""

from __future__ import annotations

import inspect
import json
import signal
import sys
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import imageio.v2 as imageio
import numpy as np
from omegaconf import DictConfig

from crl.tasks import load_task


class RandomPolicy:
    """Uniform actions over the action space: the floor a learned policy must clear."""

    def __init__(self, low: np.ndarray, high: np.ndarray, seed: int = 0, observation: str = "image"):
        self.low, self.high, self.seed, self.observation = np.asarray(low), np.asarray(high), seed, observation
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(self.seed if seed is None else seed)

    def select_action(self, obs: np.ndarray, goal: np.ndarray, rngs: list | None = None) -> np.ndarray:
        batched = np.ndim(obs) == (4 if self.observation == "image" else 2)
        if rngs is not None:  # one generator per row (see `rollout`)
            return np.stack([rng.uniform(self.low, self.high) for rng in rngs]).astype(np.float32)
        shape = (len(obs), len(self.low)) if batched else (len(self.low),)
        return self.rng.uniform(self.low, self.high, shape).astype(np.float32)


@dataclass
class EvalResult:
    success: list[bool]
    final_distance: list[float | None]
    videos: dict[int, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def success_rate(self) -> float:
        return float(np.mean(self.success)) if self.success else float("nan")

    def summary(self) -> dict[str, Any]:
        return {"success_rate": self.success_rate, "num_goals": len(self.success),
                "success": [bool(s) for s in self.success], "final_distance": self.final_distance}


def goal_rng(seed: int, k: int) -> np.random.Generator:
    """The random stream of evaluation goal k's episode (its action noise): a function of (seed, k) alone, so a
    goal's noise does not depend on how goals are batched over environments and worker processes."""
    return np.random.default_rng([seed, 104729, k])


def rollout(policy: Any, envs: list, goal_indices: list[int], seed: int, record: set[int] = frozenset(),
            observation: str | None = None) -> EvalResult:
    """Run one episode per goal index, `len(envs)` at a time; success is `info["success"]` at the final step.

    The policy sees `obs[observation]` and `obs["goal_" + observation]` ("image" unless the policy says otherwise);
    recorded goals keep their (observation image | goal image) frames when the environment renders images. Goal
    k's reset is seeded with seed + k and its action noise comes from `goal_rng(seed, k)`."""
    with one_torch_thread():
        return _rollout(policy, envs, goal_indices, seed, record, observation)


@contextmanager
def one_torch_thread():
    """torch on one intra-op thread for the block, then as before (see the module docstring: outcomes then do not
    depend on the machine's cores or `perf.threads`, and evaluations side by side do not oversubscribe them).
    Nothing to do where torch is not loaded, as for the random policy."""
    torch = sys.modules.get("torch")
    if torch is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _rollout(policy: Any, envs: list, goal_indices: list[int], seed: int, record: set[int],
             observation: str | None) -> EvalResult:
    key = observation or getattr(policy, "observation", "image")
    per_goal_noise = "rngs" in inspect.signature(policy.select_action).parameters  # else the policy's own stream
    success: list[bool] = []
    distance: list[float | None] = []
    videos: dict[int, np.ndarray] = {}
    policy.reset(seed)
    for lo in range(0, len(goal_indices), len(envs)):
        chunk = goal_indices[lo:lo + len(envs)]
        active = envs[:len(chunk)]
        rngs = [goal_rng(seed, k) for k in chunk]
        obs = [env.reset(seed=seed + k, options={"goal_index": k})[0] for env, k in zip(active, chunk, strict=True)]
        frames = {k: [] for k in chunk if k in record}
        done = [False] * len(chunk)
        infos: list[dict] = [{} for _ in chunk]
        while not all(done):
            for i, k in enumerate(chunk):
                if k in frames and "image" in obs[i]:
                    frames[k].append(np.concatenate([obs[i]["image"], obs[i]["goal_image"]], axis=1))
            batch = (np.stack([o[key] for o in obs]), np.stack([o[f"goal_{key}"] for o in obs]))
            actions = policy.select_action(*batch, rngs=rngs) if per_goal_noise else policy.select_action(*batch)
            for i, env in enumerate(active):
                if done[i]:
                    continue
                obs[i], _, terminated, truncated, infos[i] = env.step(actions[i])
                done[i] = terminated or truncated
        success += [bool(info["success"]) for info in infos]
        distance += [info.get("distance") for info in infos]
        videos |= {k: np.stack(v) for k, v in frames.items() if v}
    return EvalResult(success, distance, videos)


def _rollout_in_worker(task_cfg: DictConfig, num_envs: int, policy: Any, goals: list[int], seed: int,
                       record: set[int]) -> EvalResult:
    """One worker process's share of an evaluation: its own environments."""
    task = load_task(task_cfg)
    envs = [task.make_env(task_cfg) for _ in range(num_envs)]
    try:
        return rollout(policy, envs, goals, seed, record)
    finally:
        for env in envs:
            env.close()


@contextmanager
def _started_ignoring_ctrl_c():
    """Processes started inside ignore SIGINT from their first instruction (an ignored signal stays ignored across
    exec, and Python then installs no KeyboardInterrupt). A terminal's Ctrl-C signals the whole process group: a
    worker stopped by it would break the pool mid-evaluation, so the parent decides instead. Training finishes the
    step, this evaluation included; a second Ctrl-C, or crl.evaluate's first, stops the workers."""
    try:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # off the main thread: no handler can be set, nor need be restored
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def parallel_rollout(policy: Any, task_cfg: DictConfig, goals: list[int], seed: int, record: set[int],
                     workers: int, batch_envs: int) -> EvalResult:
    """`rollout` with the goals split over `workers` processes (spawned: no EGL or torch state is inherited).
    Outcomes equal a single-process rollout's, goal by goal."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    shares = worker_shares(goals, workers, batch_envs)
    with ProcessPoolExecutor(len(shares), mp_context=mp.get_context("spawn")) as pool:
        with _started_ignoring_ctrl_c():  # submitting starts the workers
            futures = [pool.submit(_rollout_in_worker, task_cfg, num_envs, policy, share, seed, record & set(share))
                       for share, num_envs in shares]
        try:
            parts = [f.result() for f in futures]
        except BaseException:  # Ctrl-C in the parent, a failed share: the other workers stop now, not when done
            for process in list(pool._processes.values()):  # public only from Python 3.14 (terminate_workers)
                process.terminate()
            raise
    return _in_goal_order(goals, [share for share, _ in shares], parts)


def worker_shares(goals: list[int], workers: int, batch_envs: int) -> list[tuple[list[int], int]]:
    """How `parallel_rollout` splits goals: each worker process's goals, and how many environments it steps in
    lockstep (`eval.batch_envs` shared out)."""
    shares = [share for share in (goals[w::workers] for w in range(workers)) if share]
    per_worker = max(1, batch_envs // len(shares))
    return [(share, min(per_worker, len(share))) for share in shares]


def _in_goal_order(goals: list[int], shares: list[list[int]], parts: list[EvalResult]) -> EvalResult:
    by_goal = {}
    videos: dict[int, np.ndarray] = {}
    for share, part in zip(shares, parts, strict=True):
        by_goal |= {k: (s, d) for k, s, d in zip(share, part.success, part.final_distance, strict=True)}
        videos |= part.videos
    return EvalResult([by_goal[k][0] for k in goals], [by_goal[k][1] for k in goals], videos)


def replay_evaluation(policy: Any, task_cfg: DictConfig, eval_cfg: DictConfig, goals: list[int] | None = None,
                      wrap: Callable[[Any], Any] = lambda env: env) -> EvalResult:
    """`evaluate`'s rollouts of `policy` (one action mode) in this process, for probes of a run's evaluation.

    A network's actions round differently with the number of rows it is given, and a closed loop turns that into
    other outcomes, so the goals are stepped in the batches `evaluate` steps them in (each of its worker processes'
    shares, `eval.batch_envs` at a time; a batch holding any of `goals` is stepped whole): every goal's outcome is
    the evaluation's. Each batch is one `rollout` call, so a policy that counts its calls counts steps from its
    episodes' start.
    `wrap` wraps each environment, for a probe that records what the evaluation does not."""
    use_component_temperature(policy, eval_cfg)
    all_goals = list(range(num_eval_goals(task_cfg, eval_cfg)))
    wanted = set(all_goals if goals is None else goals)
    if wanted - set(all_goals):
        raise ValueError(f"goals {sorted(wanted - set(all_goals))}: the evaluation has goals 0 to {len(all_goals) - 1}")
    shares = (worker_shares(all_goals, eval_cfg.workers, eval_cfg.batch_envs)
              if _portable_if_parallel(policy, eval_cfg, all_goals) is not None
              else [(all_goals, min(eval_cfg.batch_envs, len(all_goals)))])
    task = load_task(task_cfg)
    made = [task.make_env(task_cfg) for _ in range(max(num_envs for _, num_envs in shares))]
    envs = [wrap(env) for env in made]
    parts, kept = [], []
    try:
        for share, num_envs in shares:
            for lo in range(0, len(share), num_envs):
                chunk = share[lo:lo + num_envs]
                if wanted.intersection(chunk):
                    parts.append(rollout(policy, envs[:len(chunk)], chunk, eval_cfg.seed))
                    kept.append(chunk)
    finally:
        for env in made:
            env.close()
    return _in_goal_order(sorted(wanted), kept, parts)


def use_component_temperature(policy: Any, eval_cfg: DictConfig) -> None:
    """Have a mixture policy draw its component at `eval.component_temperature` (a policy without the setting, such
    as the random one or a probe's wrapper that sets its own, is left as it is)."""
    if hasattr(policy, "component_temperature"):
        policy.component_temperature = eval_cfg.component_temperature


def task_goal_groups(task_cfg: DictConfig, goals: list[int]) -> dict[str, np.ndarray]:
    """The task's goal groups (`drawer`: open and close goals, as an evaluation reports them) as positions in
    `goals`: how a probe splits the success of `replay_evaluation(..., goals)`, whose k-th outcome is `goals[k]`'s."""
    env = load_task(task_cfg).make_env(task_cfg)
    try:
        by_label = goal_groups([env], goals)
    finally:
        env.close()
    position = {k: i for i, k in enumerate(goals)}
    return {name: np.array([position[k] for k in ks], int) for name, ks in by_label.items()}


def success_by_group(label: str, success: list[bool], groups: dict[str, np.ndarray]) -> str:
    """One line: `label`, the success rate over all goals, and over each group's goals (indices into `success`)."""
    row = np.array(success)
    by_group = ", ".join(f"{name} {row[ks].mean():.2f}" for name, ks in groups.items())
    return f"{label} {row.mean():.2f} ({by_group})"


def num_eval_goals(task_cfg: DictConfig, eval_cfg: DictConfig) -> int:
    return min(eval_cfg.num_goals or task_cfg.num_eval_goals, task_cfg.num_eval_goals)


def make_eval_envs(task_cfg: DictConfig, eval_cfg: DictConfig) -> list:
    """The environments stepped in lockstep by `rollout` (one offscreen renderer each)."""
    task = load_task(task_cfg)
    return [task.make_env(task_cfg) for _ in range(min(eval_cfg.batch_envs, num_eval_goals(task_cfg, eval_cfg)))]


def action_modes(eval_cfg: DictConfig, policy: Any) -> list[str]:
    """"sampled" and/or "mean", as `eval.actions` asks and the policy can (a mean-only export cannot sample)."""
    asked = {"sample": ["sampled"], "mean": ["mean"], "both": ["sampled", "mean"]}[_value(eval_cfg.actions)]
    if not getattr(policy, "can_sample", True):
        asked = [m for m in asked if m != "sampled"] or ["mean"]
    return asked


def goal_groups(envs: list, goals: list[int]) -> dict[str, list[int]]:
    """Goals by the label the environment gives them (`env.goal_label(k)`, e.g. drawer "open"/"close"); empty when
    the task has no labels."""
    label = getattr(envs[0], "goal_label", None)
    groups: dict[str, list[int]] = {}
    for k in goals:
        name = label(k) if label else None
        if name is not None:
            groups.setdefault(name, []).append(k)
    return groups


def _by_group(success: list[bool], goals: list[int], groups: dict[str, list[int]]) -> dict[str, dict]:
    where = {k: i for i, k in enumerate(goals)}
    return {name: {"success_rate": float(np.mean([success[where[k]] for k in ks])), "num_goals": len(ks)}
            for name, ks in groups.items()}


def evaluate(policy: Any, task_cfg: DictConfig, eval_cfg: DictConfig, random_baseline: bool | None = None,
             envs: list | None = None) -> dict[str, Any]:
    """Success of `policy` (and optionally of a random policy) on the task's evaluation goals.

    With `eval.actions=both` the policy runs twice, sampling actions (the authors' evaluation, the headline
    `success_rate`) and taking the mean action; each result is under "sampled"/"mean". A mixture policy samples
    its component at `eval.component_temperature`. Goals the task labels (drawer: "open"/"close") also get their
    success rate per label. `envs` from `make_eval_envs` can be reused across calls; otherwise they are made and
    closed here."""
    use_component_temperature(policy, eval_cfg)
    num_goals = num_eval_goals(task_cfg, eval_cfg)
    own_envs = envs is None
    envs = envs or make_eval_envs(task_cfg, eval_cfg)
    try:
        goals = list(range(num_goals))
        groups = goal_groups(envs, goals)
        record = set(range(min(eval_cfg.videos, num_goals)))
        results: dict[str, EvalResult] = {}
        run = _runner(task_cfg, eval_cfg, envs, goals)
        for mode in action_modes(eval_cfg, policy):
            policy.sample = mode == "sampled"
            results[mode] = run(policy, record)
            record = set()  # videos of the first mode only
        primary = next(iter(results))
        report: dict[str, Any] = {"task": task_cfg.name, "horizon": task_cfg.horizon, "actions": primary,
                                  **results[primary].summary()}
        if getattr(policy, "component_temperature", 1.0) != 1.0:
            report["component_temperature"] = policy.component_temperature
        for mode, result in results.items():
            report[mode] = result.summary() | ({"by_group": _by_group(result.success, goals, groups)}
                                               if groups else {})
        baseline = eval_cfg.random_baseline if random_baseline is None else random_baseline
        if baseline:
            report["random_policy"] = _random_entry(run, envs, goals, groups, eval_cfg.seed,
                                                    getattr(policy, "observation", "image"))
        if groups:
            report["groups"] = groups
    finally:
        if own_envs:
            for env in envs:
                env.close()
    report["_videos"] = results[primary].videos
    return report


def _random_entry(run, envs: list, goals: list[int], groups: dict[str, list[int]], seed: int,
                  observation: str) -> dict[str, Any]:
    space = envs[0].action_space
    summary = run(RandomPolicy(space.low, space.high, seed, observation), set()).summary()
    return summary | ({"by_group": _by_group(summary["success"], goals, groups)} if groups else {})


def evaluate_random(task_cfg: DictConfig, eval_cfg: DictConfig) -> dict[str, Any]:
    """The uniform-random policy alone on the task's evaluation goals: the `random_policy` entry `evaluate` adds
    beside a policy, for runs that leave it out (a suite measures it once per task, not once per run)."""
    from crl.tasks import observation_kind

    envs = make_eval_envs(task_cfg, eval_cfg)
    try:
        goals = list(range(num_eval_goals(task_cfg, eval_cfg)))
        groups = goal_groups(envs, goals)
        entry = _random_entry(_runner(task_cfg, eval_cfg, envs, goals), envs, goals, groups, eval_cfg.seed,
                              observation_kind(task_cfg))
    finally:
        for env in envs:
            env.close()
    return {"task": task_cfg.name, "horizon": task_cfg.horizon, "policy": "random", **entry, "random_policy": entry,
            **({"groups": groups} if groups else {}), "_videos": {}}


def _portable_if_parallel(policy: Any, eval_cfg: DictConfig, goals: list[int]) -> Any:
    """The copy of `policy` that `eval.workers` processes run, or None where the evaluation runs in this process
    (one worker, one goal, or a policy that cannot leave the process: `portable()` returns None)."""
    portable = getattr(policy, "portable", lambda: policy)()
    return portable if eval_cfg.workers > 1 and portable is not None and len(goals) > 1 else None


def _runner(task_cfg: DictConfig, eval_cfg: DictConfig, envs: list, goals: list[int]):
    """How to roll a policy out: over `eval.workers` processes when there are several (and the policy can travel
    to them), else on `envs` here."""
    def run(policy: Any, record: set[int]) -> EvalResult:
        portable = _portable_if_parallel(policy, eval_cfg, goals)
        if portable is not None:
            return parallel_rollout(portable, task_cfg, goals, eval_cfg.seed, record, eval_cfg.workers,
                                    eval_cfg.batch_envs)
        return rollout(policy, envs, goals, eval_cfg.seed, record=record)
    return run


def _value(x: Any) -> Any:
    return getattr(x, "value", x)


def video_path(out_dir: Path, goal: int) -> Path:
    """Where `write_report` puts the rollout GIF of evaluation goal `goal`."""
    return out_dir / "videos" / f"goal_{goal:02d}.gif"


def write_report(report: dict[str, Any], out_dir: Path, step: int | None = None) -> Path:
    """eval.json and one GIF per recorded goal (observation | goal, upscaled 4x)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    videos = report.pop("_videos", {})
    if step is not None:
        report = {"step": step, **report}
    path = out_dir / "eval.json"
    path.write_text(json.dumps(report, indent=2))
    (out_dir / "videos").mkdir(exist_ok=True)
    for k, frames in videos.items():
        big = frames.repeat(4, axis=1).repeat(4, axis=2)
        # imageio's pillow plugin reads `duration` in milliseconds: 200 ms a frame, the tasks' 5 Hz control rate
        imageio.mimsave(video_path(out_dir, k), list(big), duration=200, loop=0)
    return path


def main(argv: list[str] | None = None) -> int:
    from crl.config import ConfigError, apply_overrides, from_container, parse_overrides
    from crl.policy import CheckpointError, load_policy

    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print("usage: python -m crl.evaluate ckpt=<file.ckpt|file.pt|file.onnx> [out=<dir>] [device=cpu] "
              "[eval.*=... task.*=...]\n"
              "       python -m crl.evaluate policy=random [group=option ...] [eval.*=... task.*=...] [out=<dir>]\n"
              "Rebuilds the task from the policy's config; overrides change it (e.g. eval.num_goals=10).\n"
              "policy=random evaluates a uniform-random policy on the task a training config would evaluate on.")
        return 0
    own = {"ckpt", "out", "device", "policy"}
    args = {a.split("=", 1)[0]: a.split("=", 1)[1] for a in argv if a.split("=", 1)[0] in own and "=" in a}
    rest = [a for a in argv if a.split("=", 1)[0] not in own]
    try:
        out = Path(args.get("out", "eval"))
        if (out / "eval.json").exists():
            raise ConfigError(f"out: {out / 'eval.json'} already exists; choose another out=<dir>")
        if "policy" in args:
            if args["policy"] != "random" or "ckpt" in args:
                raise ConfigError(f"policy={args['policy']}: expected policy=random, and no ckpt= beside it")
            from crl.config import load_config
            from crl.tasks import check_task

            cfg = load_config(rest)
            check_task(cfg.task)
            report = evaluate_random(cfg.task, cfg.eval)
            path = write_report(report, out)
            print(f"random policy: success rate {report['success_rate']:.3f} on {report['num_goals']} goals -> {path}")
            return 0
        groups, dotted = parse_overrides(rest)
        if groups:
            raise ConfigError(f"{', '.join(groups)}: the checkpoint fixes its groups; override dotted keys instead")
        if "ckpt" not in args:
            raise ConfigError("ckpt=<file> (or policy=random) is required")
        policy = load_policy(args["ckpt"], device=args.get("device", "cpu"))
        cfg = apply_overrides(from_container(policy.config), dotted)
        asked = any(key == "eval.actions" for key, _ in dotted)
        if asked and _value(cfg.eval.actions) != "mean" and not policy.can_sample:
            raise ConfigError(f"eval.actions={_value(cfg.eval.actions)}: {args['ckpt']} was exported for mean "
                              "actions only; use eval.actions=mean or re-export with sample=true")
        report = evaluate(policy, cfg.task, cfg.eval)
    except (ConfigError, CheckpointError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    path = write_report(report, out)
    print(f"success rate {report['success_rate']:.3f} on {report['num_goals']} goals -> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
