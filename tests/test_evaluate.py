"""Evaluation rollouts: several environments in lockstep, each goal judged at its own final step."""

import numpy as np
import pytest

from crl.config import load_config
from crl.evaluate import RandomPolicy, evaluate, make_eval_envs, replay_evaluation, rollout, worker_shares

HORIZON, SIZE = 8, 4


class LineEnv:
    """A point on a line, starting at 0; evaluation goal k sits at position k and is drawn into the goal image.

    The observation image shows the position, the goal image the goal; success means being at the goal at the
    current step (so only the final step's success counts for an episode)."""

    def __init__(self):
        self.x, self.goal, self.t = 0, None, 0

    def _obs(self):
        return {"image": np.full((SIZE, SIZE, 3), self.x + 100, np.uint8),
                "goal_image": np.full((SIZE, SIZE, 3), self.goal + 100, np.uint8)}

    def reset(self, seed=None, options=None):
        self.x, self.goal, self.t = 0, options["goal_index"], 0
        return self._obs(), {}

    def step(self, action):
        self.x += int(np.sign(action[0]))
        self.t += 1
        info = {"success": self.x == self.goal, "distance": float(abs(self.x - self.goal))}
        return self._obs(), 0.0, False, self.t >= HORIZON, info


class ScriptedPolicy:
    """Walks to even goals and stops there; walks past odd goals to the end of the line (passing them midway)."""

    def __init__(self):
        self.calls = []

    def reset(self, seed=None):
        self.seed = seed

    def select_action(self, obs, goal):
        assert obs.ndim == 4  # a batch: one row per environment
        x, g = obs[:, 0, 0, 0].astype(int) - 100, goal[:, 0, 0, 0].astype(int) - 100
        self.calls.append(len(obs))
        step = np.where(g % 2 == 0, np.sign(g - x), 1)
        return np.stack([step, np.zeros_like(step)], axis=1).astype(np.float32)


@pytest.mark.parametrize("num_envs", [1, 3, 7])
def test_each_goal_gets_its_own_outcome_whatever_the_number_of_lockstep_envs(num_envs):
    goals = list(range(7))  # 7 goals over 3 envs: chunks of 3, 3 and 1
    policy = ScriptedPolicy()
    result = rollout(policy, [LineEnv() for _ in range(num_envs)], goals, seed=5, record={1, 4})
    assert result.success == [k % 2 == 0 for k in goals]
    # odd goals: the walk passed them and ended at the horizon, |HORIZON - k| away
    assert result.final_distance == [0.0 if k % 2 == 0 else float(HORIZON - k) for k in goals]
    assert policy.seed == 5
    assert max(policy.calls) == min(num_envs, len(goals))
    assert sorted(result.videos) == [1, 4]
    video = result.videos[4]
    assert video.shape == (HORIZON, SIZE, 2 * SIZE, 3)  # observation | goal, one frame per step
    assert video[0, 0, 0, 0] == 100 and video[-1, 0, 0, 0] == 100 + 4 and (video[:, :, SIZE:] == 104).all()


def test_random_policy_is_uniform_in_the_box_and_reseedable():
    policy = RandomPolicy(np.array([-1.0, 0.0]), np.array([1.0, 2.0]), seed=3)
    batch = policy.select_action(np.zeros((500, SIZE, SIZE, 3), np.uint8), None)
    assert batch.shape == (500, 2) and batch[:, 0].min() >= -1 and batch[:, 1].max() <= 2
    assert abs(batch[:, 1].mean() - 1.0) < 0.1
    single = policy.select_action(np.zeros((SIZE, SIZE, 3), np.uint8), None)
    assert single.shape == (2,)
    policy.reset(seed=3)
    np.testing.assert_array_equal(policy.select_action(np.zeros((500, SIZE, SIZE, 3), np.uint8), None), batch)


def test_outcomes_do_not_depend_on_batching_or_on_the_number_of_worker_processes():
    """Sampled actions draw from one stream per goal, so any split of goals over environments gives the same."""

    class NoisyWalker(ScriptedPolicy):
        def __init__(self):
            super().__init__()
            self.sample = True

        def select_action(self, obs, goal, rngs=None):
            base = super().select_action(obs, goal)
            noise = np.stack([rng.standard_normal(2) for rng in rngs])
            return base + 2.5 * noise  # noise large enough to change outcomes

    goals = list(range(7))
    results = [rollout(NoisyWalker(), [LineEnv() for _ in range(n)], goals, seed=3).success for n in (1, 2, 7)]
    assert results[0] == results[1] == results[2]
    assert 0 < sum(results[0]) < len(goals)  # the noise matters, so the equality is informative


def test_the_policy_runs_on_one_torch_thread_during_a_rollout_and_the_setting_comes_back():
    """Two threads round a batch's matmuls differently from one, and a rollout turns that into other outcomes, so
    every rollout runs its policy on one thread, whatever `perf.threads` the process has."""
    import torch

    class ThreadWatcher(ScriptedPolicy):
        def select_action(self, obs, goal):
            self.calls.append(torch.get_num_threads())
            return super().select_action(obs, goal)[:, :2]

    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        policy = ThreadWatcher()
        rollout(policy, [LineEnv(), LineEnv()], [0, 1, 2], seed=0)
        assert set(policy.calls[0::2]) == {1}  # ScriptedPolicy appends the batch size after each thread count
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


class BatchSized:
    """Moves by 0.1 per row of its batch: like a network's rounding, its actions depend on how the goals are batched."""

    observation, sample = "state", True

    def reset(self, seed=None):
        pass

    def select_action(self, obs, goal, rngs=None):
        return np.full((len(obs), 2), 0.1 * len(obs), np.float32)


def reach_config(workers: int, batch_envs: int):
    return load_config(["experiment=smoke", "task.obs=state", "task.num_eval_goals=7", f"eval.workers={workers}",
                        f"eval.batch_envs={batch_envs}", "eval.videos=0", "eval.random_baseline=false"])


def test_worker_shares_deal_goals_round_robin_and_share_out_the_environments():
    goals = list(range(7))
    assert worker_shares(goals, 2, 3) == [([0, 2, 4, 6], 1), ([1, 3, 5], 1)]
    assert worker_shares(goals, 2, 8) == [([0, 2, 4, 6], 4), ([1, 3, 5], 3)]
    assert worker_shares([0, 1], 4, 8) == [([0], 1), ([1], 1)]  # no worker without goals


@pytest.mark.parametrize(("workers", "batch_envs"), [(1, 3), (2, 4)])
def test_a_replayed_evaluation_steps_the_goals_in_the_evaluations_own_batches(workers, batch_envs):
    """Probes replay a run's evaluation to record more of it: goal by goal they get the evaluation's outcomes, where
    another batching of the same goals does not."""
    cfg = reach_config(workers, batch_envs)
    report = evaluate(BatchSized(), cfg.task, cfg.eval)["sampled"]
    replay = replay_evaluation(BatchSized(), cfg.task, cfg.eval)
    assert replay.final_distance == report["final_distance"] and replay.success == report["success"]
    envs = make_eval_envs(cfg.task, reach_config(1, 7).eval)
    try:
        assert rollout(BatchSized(), envs, list(range(7)), cfg.eval.seed).final_distance != replay.final_distance
    finally:
        for env in envs:
            env.close()
    for k in range(7):  # one goal alone: its batch is stepped whole, so its outcome is still the evaluation's
        assert replay_evaluation(BatchSized(), cfg.task, cfg.eval, [k]).final_distance == [replay.final_distance[k]]
    assert replay_evaluation(BatchSized(), cfg.task, cfg.eval, [5, 1]).final_distance == [
        replay.final_distance[1], replay.final_distance[5]]  # in goal order
    with pytest.raises(ValueError, match=r"goals \[7\]: the evaluation has goals 0 to 6"):
        replay_evaluation(BatchSized(), cfg.task, cfg.eval, [7])


def test_a_probes_success_line_splits_the_replay_by_the_tasks_goal_groups():
    from crl.evaluate import success_by_group, task_goal_groups
    from crl.tasks import load_task

    task_cfg = load_config(["task=drawer", "task.obs=state"]).task
    env = load_task(task_cfg).make_env(task_cfg)
    assert [env.goal_label(k) for k in (5, 0, 3, 6)] == ["close", "open", "open", "open"]
    env.close()
    groups = task_goal_groups(task_cfg, [5, 0, 3, 6])  # positions in a replay of these goals, in this order
    assert {name: ks.tolist() for name, ks in groups.items()} == {"close": [0], "open": [1, 2, 3]}
    assert success_by_group("fresh", [True, False, True, False], groups) == "fresh 0.50 (close 1.00, open 0.33)"
    assert task_goal_groups(load_config(["task=reach"]).task, [0, 1]) == {}  # a task without labels: no groups


def test_an_evaluation_and_its_replay_draw_a_mixture_at_the_configured_temperature():
    class Tempered(BatchSized):
        component_temperature = 1.0

    cfg = reach_config(1, 7)
    cfg.eval.component_temperature = 3.0
    for run in (lambda p: evaluate(p, cfg.task, cfg.eval), lambda p: replay_evaluation(p, cfg.task, cfg.eval, [0])):
        policy = Tempered()
        run(policy)
        assert policy.component_temperature == 3.0
    assert "component_temperature" not in evaluate(BatchSized(), reach_config(1, 7).task, reach_config(1, 7).eval)
