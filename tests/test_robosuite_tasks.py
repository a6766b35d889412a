"""robosuite-backed goal tasks (`tox -e robosuite`: robosuite 1.5.2 pins numpy < 2, which the onnx extra cannot
share, so these run in their own environment)."""

import json

import numpy as np
import pytest

pytest.importorskip("robosuite")
pytestmark = pytest.mark.robosuite

import tasks  # noqa: E402
from crl.data.format import open_dataset  # noqa: E402
from tasks.collect import main as collect_main  # noqa: E402
from tasks.robosuite_tasks import SUITE_ENVS, RobosuiteGoalEnv, ScriptedSolver  # noqa: E402


@pytest.mark.parametrize("task", SUITE_ENVS)
def test_task_constructs_steps_deterministically_and_its_goal_is_reachable(task):
    runs = []
    for _ in range(2):
        env = tasks.make(task, obs="image", image_size=48, num_eval_goals=2)
        obs, info = env.reset(options={"goal_index": 1})
        assert obs["image"].shape == obs["goal_image"].shape == (48, 48, 3)
        assert not info["success"]  # the start is not the goal
        solver, states = ScriptedSolver(task), [obs["state"]]
        for _ in range(env.options["oracle_steps"]):
            obs, _, _, _, info = env.step(solver.action(env))
            states.append(obs["state"])
        runs.append((np.stack(states), info["success"], obs["image"]))
        env.close()
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1] and runs[1][1]  # the solver reaches the goal it made
    assert runs[0][2].std() > 5


def test_bad_input_lists_the_valid_choices():
    with pytest.raises(ValueError, match="valid tasks: robosuite_lift"):
        RobosuiteGoalEnv("robosuite_wipe")
    with pytest.raises(ValueError, match="valid: .*position_threshold"):
        RobosuiteGoalEnv("robosuite_lift", obs="state", position_treshold=1)


def test_collection_writes_the_core_format_and_training_runs(tmp_path):
    out = tmp_path / "lift"
    assert collect_main(["task=robosuite_lift", "episodes=3", f"out={out}", "workers=1"]) == 0
    ds = open_dataset(out)
    assert ds.num_episodes == 3 and ds.action_dim == 7 and ds.image_shape == (48, 48, 3)
    from crl.train import main

    run = tmp_path / "run"
    assert main(["experiment=smoke", "task=robosuite_lift", f"data.path={out}", f"run_dir={run}", "logger=none",
                 "task.horizon=5", "task.num_eval_goals=2", "eval.batch_envs=2", "eval.videos=0",
                 "eval.random_baseline=false", "trainer.max_steps=5", "trainer.val_every=5"]) == 0
    assert json.loads((run / "eval.json").read_text())["num_goals"] == 2
