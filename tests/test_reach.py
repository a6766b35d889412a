"""The `reach` task: determinism under a seed, state-based success, the scripted data policy, collection."""

import numpy as np
import pytest

import tasks
from crl.data.format import open_dataset
from tasks.reach import ReachEnv, ScriptedReacher, evaluation_goals


@pytest.fixture
def env():
    e = ReachEnv(image_size=48, horizon=20, num_eval_goals=8)
    yield e
    e.close()


def test_observations_and_spaces(env):
    obs, info = env.reset(seed=0, options={"goal_index": 0})
    assert obs["image"].shape == obs["goal_image"].shape == (48, 48, 3) and obs["image"].dtype == np.uint8
    assert env.observation_space.contains(obs)
    assert not np.array_equal(obs["image"], obs["goal_image"])  # start and goal differ by >= 10 cm
    assert info["success"] is False


def test_steps_are_deterministic_under_a_seed():
    actions = np.random.default_rng(0).uniform(-1, 1, (15, 2))
    runs = []
    for _ in range(2):
        e = ReachEnv(horizon=15, num_eval_goals=4)
        obs, _ = e.reset(seed=3, options={"goal_index": 2})
        frames = [obs["image"]]
        for a in actions:
            obs, *_ = e.step(a)
            frames.append(obs["image"])
        runs.append((np.stack(frames), e.fingertip))
        e.close()
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


def test_goal_state_counts_as_success_and_perturbed_states_do_not(env):
    env.reset(seed=0, options={"goal_index": 1})
    goal = env.eval_goals[1]
    env._set_fingertip(goal)
    assert env._success()
    env._set_fingertip(goal + np.array([0.02, 0.0]))
    assert env._success()  # inside the 3 cm threshold
    for offset in ([0.04, 0.0], [0.0, -0.05], [0.03, 0.03]):
        env._set_fingertip(goal + np.array(offset))
        assert not env._success()


def test_goal_image_is_the_scene_at_the_goal_state(env):
    obs, _ = env.reset(seed=0, options={"goal_index": 3})
    env._set_fingertip(env.eval_goals[3])
    np.testing.assert_array_equal(env.render(), obs["goal_image"])


def test_action_shifts_the_commanded_target_by_at_most_max_delta(env):
    env.reset(seed=0, options={"goal_index": 0})
    start = env.data.ctrl[:2].copy()
    env.step(np.array([1.0, -0.5]))
    np.testing.assert_allclose(env.data.ctrl[:2] - start, [0.02, -0.01], atol=1e-9)
    env.step(np.array([5.0, 0.0]))  # clipped to the action space
    np.testing.assert_allclose(env.data.ctrl[:2] - start, [0.04, -0.01], atol=1e-9)
    for _ in range(10):
        env.step(np.zeros(2))
    np.testing.assert_allclose(env.fingertip, env.data.ctrl[:2], atol=2e-3)  # the servo tracks the target


def test_scripted_policy_reaches_its_waypoint(env):
    policy = ScriptedReacher(noise=0.0)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=1)
    policy.reset(env, rng)
    waypoint = policy.waypoint.copy()
    for _ in range(25):  # the workspace diagonal is 0.34 m: at most 17 steps of 2 cm
        action = policy.select_action(obs, env, rng)
        if not np.array_equal(policy.waypoint, waypoint):
            break  # a new waypoint is drawn only on arrival at the old one
        obs, *_ = env.step(action)
    else:
        pytest.fail("the scripted policy never arrived at its waypoint")
    assert np.linalg.norm(env.data.ctrl[:2] - waypoint) < 0.01
    assert np.linalg.norm(env.fingertip - waypoint) < 0.02  # and the servo follows the commanded target


def test_evaluation_goals_are_fixed_and_separated():
    from tasks.reach import DEFAULTS

    s1, g1 = evaluation_goals(50, DEFAULTS)
    s2, g2 = evaluation_goals(50, DEFAULTS)
    np.testing.assert_array_equal(g1, g2)
    assert np.all(np.linalg.norm(g1 - s1, axis=1) >= DEFAULTS["min_goal_distance"])
    assert np.all(np.abs(g1) <= DEFAULTS["workspace"])


def test_make_by_name_and_unknown_names():
    e = tasks.make("reach", obs="state")
    obs, _ = e.reset(seed=0, options={"goal_index": 0})
    assert set(obs) == {"state", "goal_state"}
    e.close()
    with pytest.raises(ValueError, match="unknown task 'nope'; valid tasks: drawer, .*reach"):
        tasks.make("nope")
    with pytest.raises(ValueError, match=r"unknown reach option\(s\) \['speed'\]"):
        ReachEnv(speed=2)
    with pytest.raises(ValueError, match="goal_index 99 out of range"):
        ReachEnv(num_eval_goals=3).reset(options={"goal_index": 99})


def test_collected_dataset_round_trips_through_the_loader(reach_dataset):
    ds = open_dataset(reach_dataset)
    assert ds.num_episodes == 12 and ds.num_frames == 12 * 12
    assert ds.image_shape == (48, 48, 3) and ds.action_dim == 2
    assert ds.meta["task"] == "reach" and ds.meta["collection"]["policy"] == "ScriptedReacher"
    assert np.all(np.abs(ds.action[:]) <= 1.0)
    ep = ds.episode(0)
    assert len({frame.tobytes() for frame in ep["image"]}) > 6  # the fingertip moves
    # consecutive states are consistent with the recorded actions: the target moves by <= max_delta
    assert np.all(np.abs(np.diff(ep["state"][:, :2], axis=0)) < 0.05)


def test_collection_does_not_depend_on_worker_count(tmp_path):
    from crl.config import load_config
    from tasks.reach import collect

    cfg = load_config(["experiment=smoke", "task.collect.episodes=4", "task.collect.episode_length=5"])
    one = open_dataset(collect(cfg.task, tmp_path / "one", progress=False))
    cfg.task.collect.workers = 2
    two = open_dataset(collect(cfg.task, tmp_path / "two", progress=False))
    np.testing.assert_array_equal(one.image[:], two.image[:])
    np.testing.assert_array_equal(one.action[:], two.action[:])
    with pytest.raises(FileExistsError):
        collect(cfg.task, tmp_path / "one", progress=False)
