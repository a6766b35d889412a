"""The five tabletop tasks: construction, determinism, success rules, primitives, oracle, data and bad input."""

import functools
import itertools
import json

import numpy as np
import pytest

import tasks
from crl.data.format import DatasetWriter, open_dataset
from tasks.collect import main as collect_main
from tasks.oracle import run_oracle
from tasks.tabletop import TASK_NAMES, specs
from tasks.tabletop.analysis import (
    dataset_report,
    drawer_episode_starts,
    evaluation_start_states,
    evaluation_starts_by_direction,
)
from tasks.tabletop.env import DEFAULTS, TabletopEnv
from tasks.tabletop.primitives import CloseDrawer, OpenDrawer, Pick, PlanPolicy, PushBlock, Reach, random_arm
from tasks.tabletop.scene import STATE_DIM, STATE_PARTS, SceneState

STEPS = np.array([[1, 0, -1, 0, 1], [0, 1, 0, 0.5, -1], [-1, -1, 1, -0.5, -1], [0.3, 0.2, -0.4, 0, 1]], np.float32)


def test_the_state_parts_tile_the_vector_in_order_and_name_each_field_there():
    scene = SceneState(ee=np.array([0.1, 0.2, 0.3]), yaw=0.4, gripper=0.5, drawer=0.06,
                       block=np.array([0.7, 0.8, 0.9]), cube=np.array([1.0, 1.1, 1.2]))
    v = scene.vector()
    parts = list(STATE_PARTS.values())
    assert parts[0].start == 0 and parts[-1].stop == STATE_DIM == len(v)
    assert all(a.stop == b.start for a, b in itertools.pairwise(parts))  # no gap, no overlap
    for name, where in STATE_PARTS.items():
        np.testing.assert_allclose(v[where], np.atleast_1d(getattr(scene, name)), rtol=1e-6)
    np.testing.assert_array_equal(SceneState.from_vector(v).vector(), v)


def _rollout(task):
    env = tasks.make(task, obs="image", image_size=48)
    try:
        obs, info = env.reset(seed=7, options={"goal_index": 3})
        frames, states = [obs["image"]], [obs["state"]]
        for action in STEPS:
            obs, _, terminated, truncated, info = env.step(action)
            frames.append(obs["image"])
            states.append(obs["state"])
        return obs, np.stack(frames), np.stack(states), info
    finally:
        env.close()


@pytest.mark.parametrize("task", TASK_NAMES)
def test_task_constructs_renders_and_steps_deterministically(task):
    obs, frames, states, info = _rollout(task)
    assert obs["image"].shape == obs["goal_image"].shape == (48, 48, 3) and obs["image"].dtype == np.uint8
    assert obs["state"].shape == obs["goal_state"].shape == (STATE_DIM,)
    assert frames.std() > 10  # a scene, not a blank frame
    assert not np.array_equal(obs["image"], obs["goal_image"])
    assert isinstance(info["success"], bool)
    _, frames2, states2, _ = _rollout(task)
    np.testing.assert_array_equal(frames, frames2)
    np.testing.assert_array_equal(states, states2)


def _bridge_sim(obs, image_size):
    from real_eval.bridge_task import BridgeSimEnv

    return BridgeSimEnv(obs, image_size, num_eval_goals=1)


@pytest.mark.parametrize("make", [functools.partial(tasks.make, "reach"), functools.partial(tasks.make, "drawer"),
                                  _bridge_sim], ids=["reach", "drawer", "bridge_sim"])
@pytest.mark.parametrize("obs_kind", ["image", "state"])
def test_observations_fit_the_space_and_a_kept_one_is_not_changed_by_later_steps(make, obs_kind):
    env = make(obs=obs_kind, image_size=24)
    try:
        kept, _ = env.reset(seed=0, options={"goal_index": 0})
        before = {k: v.copy() for k, v in kept.items()}
        assert env.observation_space.contains(kept)
        assert set(kept) == ({"state", "goal_state", "image", "goal_image"} if obs_kind == "image"
                             else {"state", "goal_state"})
        for _ in range(3):
            obs, *_ = env.step(env.action_space.high)
            assert all(obs[k] is not kept[k] for k in ("image", "goal_image") if k in obs)
        for k, v in before.items():
            np.testing.assert_array_equal(kept[k], v, err_msg=k)
    finally:
        env.close()


@pytest.mark.parametrize("size", [64, 128])
def test_larger_renders_are_selectable(size):
    env = tasks.make("drawer", image_size=size)
    obs, _ = env.reset(options={"goal_index": 0})
    assert obs["image"].shape == obs["goal_image"].shape == (size, size, 3)
    env.close()


def test_supersampled_renders_are_the_block_means_of_a_larger_render():
    small = TabletopEnv("drawer", image_size=24, supersample=2)
    large = TabletopEnv("drawer", image_size=48)
    a, _ = small.reset(options={"goal_index": 3})
    b, _ = large.reset(options={"goal_index": 3})
    blocks = b["image"].reshape(24, 2, 24, 2, 3).astype(np.float32).mean(axis=(1, 3))
    assert a["image"].shape == a["goal_image"].shape == (24, 24, 3) and a["image"].dtype == np.uint8
    np.testing.assert_array_equal(a["image"], np.rint(blocks).astype(np.uint8))
    # an antialiased edge: some pixels hold values a 24 px render without supersampling never shows there
    plain, _ = TabletopEnv("drawer", image_size=24).reset(options={"goal_index": 3})
    assert not np.array_equal(a["image"], plain["image"])
    for env in (small, large):
        env.close()


def test_supersampling_is_part_of_the_datasets_key():
    from omegaconf import OmegaConf

    from crl.tasks import collection_key

    cfg = OmegaConf.create({"name": "drawer", "module": "tasks.tabletop", "image_size": 48, "horizon": 400,
                            "num_eval_goals": 50, "collect": {"transitions": 100, "episode_length": 50,
                                                              "episode_length_max": 100, "action_noise": 0.05},
                            "options": {}})
    plain = collection_key(cfg)
    cfg.options = {"supersample": 1}
    assert collection_key(cfg) == plain  # the default keeps the key of data collected before the option
    cfg.options = {"supersample": 2}
    assert collection_key(cfg) != plain


def test_evaluation_sets_are_fixed_by_the_seed():
    a = specs.evaluation_set("push_block_open_drawer", 50, 2024)
    b = specs.evaluation_set("push_block_open_drawer", 50, 2024)
    c = specs.evaluation_set("push_block_open_drawer", 50, 2025)
    assert len(a) == 50
    np.testing.assert_array_equal([g.vector() for _, g in a], [g.vector() for _, g in b])
    assert not np.array_equal([g.vector() for _, g in a], [g.vector() for _, g in c])


def _perturbations(task, goal):
    """States that differ from the goal in one judged object by more than its threshold."""
    out = []
    for obj in specs.TASKS[task].moves:
        if obj == "drawer":
            out.append(goal.with_(drawer=goal.drawer + (0.07 if goal.drawer < 0.05 else -0.07)))
        else:
            pos = getattr(goal, obj)
            out.append(goal.with_(**{obj: pos + [0.085, 0, 0]}))
            out.append(goal.with_(**{obj: pos + [0, 0, 0.012]}))  # held above its goal: height error 0.012
    return out


@pytest.mark.parametrize("task", TASK_NAMES)
def test_goal_state_is_success_and_perturbed_states_are_not(task):
    for start, goal in specs.evaluation_set(task, 10, DEFAULTS["eval_seed"]):
        assert specs.success(task, goal, goal, DEFAULTS)
        assert specs.success(task, goal.with_(ee=goal.ee + 0.1), goal, DEFAULTS)  # the arm is not judged
        assert not specs.success(task, start, goal, DEFAULTS)  # every task asks for something to change
        for state in _perturbations(task, goal):
            assert not specs.success(task, state, goal, DEFAULTS)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_the_simulated_goal_scene_is_judged_a_success(task):
    env = TabletopEnv(task, obs="state", num_eval_goals=3)
    for k in range(3):
        env.reset(options={"goal_index": k})
        env.scene.set_state(env.eval_set[k][1], settle_steps=50)  # physics, not the stored numbers
        assert env._success()
    env.close()


def _run(env, primitive, rng=None, noise=0.0, steps=120):
    policy = PlanPolicy([primitive], env.options["max_translation"], env.options["max_yaw"], noise)
    for _ in range(steps):
        env.step(policy.act(env.state(), env.scene.arm.target.pos, rng))
        if policy.done:
            break
    for _ in range(3):  # once done, the policy holds its last waypoint
        env.step(policy.act(env.state(), env.scene.arm.target.pos))
    return primitive.achieved(policy.starts[0], env.state())


def _scenes(n, seed=0):
    """Offline-data scenes (not holding the cube)."""
    env, found = TabletopEnv("drawer", obs="state"), 0
    rng = np.random.default_rng(seed)
    while found < n:
        env.reset(seed=int(rng.integers(1 << 30)))
        if not env.cube_in_hand:
            found += 1
            yield env, rng
    env.close()


PRIMITIVES = {
    "reach": lambda s, rng: Reach(random_arm(rng)),
    "pick": lambda s, rng: Pick(),
    "push_block": lambda s, rng: PushBlock(specs._push_target(rng, s)),
    "open_drawer": lambda s, rng: OpenDrawer(0.11) if s.drawer < 0.08 else None,
    "close_drawer": lambda s, rng: CloseDrawer(0.0) if s.drawer > 0.04 else None,
}


@pytest.mark.parametrize("name", PRIMITIVES)
def test_each_primitive_reaches_its_subgoal_from_sampled_scenes(name):
    results = []
    for env, rng in _scenes(30, seed=len(name)):
        if len(results) == 8:
            break
        state = env.state()
        primitive = PRIMITIVES[name](state, rng)
        if primitive is not None:
            results.append(_run(env, primitive))
    assert len(results) == 8 and sum(results) >= 7, results


def test_place_puts_a_held_cube_on_its_target():
    env, rng, results = TabletopEnv("drawer", obs="state"), np.random.default_rng(1), []
    while len(results) < 6:
        env.reset(seed=int(rng.integers(1 << 30)))
        if env.cube_in_hand:
            from tasks.tabletop.primitives import Place
            results.append(_run(env, Place(specs._cube_target(rng, env.state()))))
    env.close()
    assert sum(results) >= 5, results


@pytest.mark.parametrize("task", TASK_NAMES)
def test_oracle_solves_the_first_evaluation_goals(task):
    row = run_oracle(task, goals=2, horizon=120)
    assert row["successes"] == 2, row


def test_data_plans_never_hold_a_whole_multi_stage_task():
    rng = np.random.default_rng(0)
    for _ in range(300):
        state, in_hand = specs.sample_data_scene(rng)
        names = [p.name for p in specs.data_plan(rng, state, in_hand)]
        assert len(names) in (1, 2)
        assert len([n for n in names if n != "reach"]) <= 1  # one object primitive: pick and place never meet,
        # nor a block push and a drawer motion


def test_completion_check_counts_a_trajectory_that_solves_an_evaluation_pair(tmp_path):
    start, goal = specs.evaluation_set("push_block_open_drawer", 1, DEFAULTS["eval_seed"])[0]
    other = specs.evaluation_set("drawer", 1, DEFAULTS["eval_seed"])[0][0]
    with DatasetWriter(tmp_path / "d", task="t", image_size=4, state_dim=STATE_DIM,
                       action_low=-np.ones(5), action_high=np.ones(5)) as w:
        for first, last in [(start, goal), (other, other)]:
            w.add_episode(image=np.zeros((2, 4, 4, 3), np.uint8), state=np.stack([first.vector(), last.vector()]),
                          action=np.zeros((2, 5), np.float32))
    report = dataset_report(tmp_path / "d", num_goals=1)
    assert report["completions"]["push_block_open_drawer"] == 1
    assert report["episodes"] == 2 and report["transitions"] == 2


def test_collect_cli_writes_a_dataset_the_core_loader_reads(tmp_path, capsys):
    out = tmp_path / "mixed"
    assert collect_main(["task=all", "transitions=150", f"out={out}", "workers=1"]) == 0
    ds = open_dataset(out)
    assert ds.num_frames - ds.num_episodes >= 150
    assert ds.image_shape == (48, 48, 3) and ds.state.shape[1] == STATE_DIM and ds.action_dim == 5
    lengths = np.diff(ds.episode_bounds)
    assert lengths.min() >= 50 and lengths.max() <= 100
    assert ds.meta["collection"]["episode_labels"]  # primitive mix recorded
    assert np.abs(ds.action).max() <= 1.0
    # the same command again: refused, the dataset untouched; resume keeps it; other settings are refused
    before = (out / "meta.json").read_text()
    assert collect_main(["task=all", "transitions=150", f"out={out}", "workers=1"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert collect_main(["task=all", "transitions=150", f"out={out}", "resume=true"]) == 0
    assert collect_main(["task=all", "transitions=999", f"out={out}", "resume=true"]) == 2
    assert "other settings" in capsys.readouterr().err
    assert (out / "meta.json").read_text() == before
    assert json.loads(before)["num_frames"] == ds.num_frames


def test_collect_takes_the_task_keys_training_takes_and_files_the_dataset_under_their_settings(tmp_path, capsys):
    """`task.options.supersample=2` must give the dataset `crl.train task.options.supersample=2` looks for: its
    collection key, antialiased frames; the same folder without the override is another dataset."""
    from crl.config import load_config
    from crl.tasks import collection_key

    out = tmp_path / "aa"
    assert collect_main(["task=all", "episodes=2", f"out={out}", "workers=1", "task.options.supersample=2"]) == 0
    key = open_dataset(out).meta["collection"]["key"]
    size = ["task.collect.episodes=2", "task.collect.transitions=null", "task.collect.workers=1"]
    assert key == collection_key(load_config(["task=drawer", *size, "task.options.supersample=2"]).task)
    assert key != collection_key(load_config(["task=drawer", *size]).task)
    assert collect_main(["task=all", "episodes=2", f"out={out}", "resume=true", "task.options.supersample=2"]) == 0
    assert collect_main(["task=all", "episodes=2", f"out={out}", "resume=true"]) == 2
    assert "other settings" in capsys.readouterr().err
    assert collect_main(["task=all", "episodes=2", f"out={tmp_path / 'x'}", "task.options.supersampel=2"]) == 2
    assert "supersampel" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_collecting_with_worker_processes_prints_nothing_but_its_summary(tmp_path):
    """Each worker renders through EGL; one that left its renderer to the interpreter's teardown printed four
    "Exception ignored" tracebacks at the end of every collection, the README's first command included."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "tasks.collect", "task=all", "transitions=120", "workers=2",
                           f"out={tmp_path / 'd'}"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "Exception ignored" not in done.stderr and "Traceback" not in done.stderr, done.stderr


def test_bad_task_names_and_options_list_the_valid_ones(tmp_path, capsys):
    assert collect_main(["task=drawr", f"out={tmp_path / 'x'}"]) == 2
    err = capsys.readouterr().err
    assert "drawr" in err and "pick_place_drawer" in err and "all" in err
    assert not (tmp_path / "x").exists()
    with pytest.raises(ValueError, match="valid tasks: .*drawer"):
        tasks.make("drawr")
    with pytest.raises(ValueError, match="valid: .*max_translation"):
        TabletopEnv("drawer", obs="state", max_translaton=0.01)
    with pytest.raises(ValueError, match="camera"):
        TabletopEnv("drawer", obs="state", camera="side")
    for bad in (0, 2.5, True, 9):
        with pytest.raises(ValueError, match="task.options.supersample: expected an integer from 1 to 8"):
            TabletopEnv("drawer", obs="state", supersample=bad)
    with pytest.raises(ValueError, match="supersample: 8 x image_size 128 = 1024 px exceeds"):
        TabletopEnv("drawer", image_size=128, supersample=8)
    env = TabletopEnv("drawer", obs="state")
    with pytest.raises(ValueError, match=r"goal_index 50 out of range \[0, 50\)"):
        env.reset(options={"goal_index": 50})
    with pytest.raises(ValueError, match="valid: \\['goal_index'\\]"):
        env.reset(options={"goal": 1})
    env.close()


def test_short_training_run_on_drawer_through_the_cli(tmp_path):
    from crl.train import main

    run = tmp_path / "run"
    args = ["experiment=smoke", "task=drawer", f"data.cache_dir={tmp_path / 'cache'}", f"run_dir={run}",
            "task.collect.transitions=200", "task.horizon=8", "task.num_eval_goals=2", "eval.batch_envs=2",
            "trainer.max_steps=10", "trainer.val_every=5", "logger=none"]
    assert main(args) == 0
    report = json.loads((run / "eval.json").read_text())
    assert report["num_goals"] == 2 and len(report["success"]) == 2
    assert (run / "checkpoints/last.ckpt").is_file()
    cached = list((tmp_path / "cache").iterdir())
    assert len(cached) == 1 and cached[0].name.startswith("tabletop-mixed-")  # shared by all five tasks


@pytest.mark.parametrize("name", ["reach", *TASK_NAMES])
def test_every_task_passes_gymnasiums_checker_and_is_registered(name):
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    env = gym.make(tasks.gym_id(name), obs="image", image_size=32)
    assert env.spec.id == tasks.gym_id(name) and env.spec.max_episode_steps == tasks.HORIZONS[name]
    assert env.unwrapped.render_mode == "rgb_array"
    check_env(env.unwrapped, skip_render_check=False)
    obs, _ = env.reset(seed=0)
    obs["goal_image"][:] = 0  # mutating an observation must not change the environment's next one
    nxt, *_ = env.step(env.action_space.sample())
    assert nxt["goal_image"].any()
    env.close()


def test_drawer_episode_starts_pick_the_episodes_that_move_the_drawer_far_enough(tmp_path):
    start = specs.evaluation_set("drawer", 1, DEFAULTS["eval_seed"])[0][0]
    openings = [0.0, 0.05, 0.0]  # each episode's drawer travel, first frame to last
    with DatasetWriter(tmp_path / "d", task="t", image_size=4, state_dim=STATE_DIM,
                       action_low=-np.ones(5), action_high=np.ones(5)) as w:
        for travel in openings:
            frames = [start, start, start.with_(drawer=start.drawer + travel)]
            w.add_episode(image=np.zeros((3, 4, 4, 3), np.uint8), state=np.stack([f.vector() for f in frames]),
                          action=np.zeros((3, 5), np.float32))
    data = open_dataset(tmp_path / "d")
    episodes, frames = drawer_episode_starts(data, moved=0.02)
    assert episodes.tolist() == [1]  # episode 1 alone moves the drawer 2 cm or more; its frames are 3, 4, 5
    assert {k: v.tolist() for k, v in frames.items()} == {"observation": [3], "next_observation": [4], "goal": [5]}
    assert drawer_episode_starts(data, moved=0.0)[0].tolist() == [0, 1, 2]


def test_evaluation_start_states_stack_the_pairs_and_mark_the_goals_that_open_the_drawer():
    start = specs.evaluation_set("drawer", 1, DEFAULTS["eval_seed"])[0][0]
    pairs = [(start, start.with_(drawer=start.drawer + 0.1)), (start.with_(drawer=0.1), start.with_(drawer=0.0))]
    scenes, goals, opening = evaluation_start_states(pairs)
    assert scenes.shape == goals.shape == (2, STATE_DIM) and scenes.dtype == goals.dtype == np.float32
    np.testing.assert_array_equal(goals[1], pairs[1][1].vector())
    assert opening.tolist() == [True, False]


def test_the_evaluation_split_by_direction_is_the_tasks_own_goals_open_then_close():
    from crl.config import load_config

    task = load_config(["task=drawer", "task.obs=state"]).task
    split = evaluation_starts_by_direction(task)
    assert list(split) == ["evaluation, open goals", "evaluation, close goals"]
    (open_starts, open_goals), (close_starts, close_goals) = split.values()
    assert (len(open_goals), len(close_goals)) == (30, 20)  # the 50 fixed goals: 30 open, 20 close
    drawer = STATE_PARTS["drawer"].start
    assert (open_goals[:, drawer] > open_starts[:, drawer]).all()
    assert (close_goals[:, drawer] <= close_starts[:, drawer]).all()
