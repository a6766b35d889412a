"""The diagnosis scripts under tools/ (docs/dataset-size.md): their pieces on hand-made cases, and each one end to end
on one tiny state-based `drawer` run, so that a change to the package they read cannot leave them broken unseen."""

import importlib.util
import json
import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from crl.data.format import open_dataset
from tasks.tabletop import specs
from tasks.tabletop.env import DEFAULTS
from tasks.tabletop.scene import SceneState

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def tool(name: str):
    """A script of tools/ as a module (tools/ is not a package)."""
    spec = importlib.util.spec_from_file_location(f"tools_{name}", TOOLS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run_tool(name: str, args: list, capsys, monkeypatch) -> str:
    """The script's `main` on `args`, as `python tools/<name>.py args` would run it; returns what it printed. The
    probes set torch to one thread: the count is put back for the tests that follow."""
    threads = torch.get_num_threads()
    monkeypatch.setattr(sys, "argv", [f"{name}.py", *map(str, args)])
    try:
        tool(name).main()
    finally:
        torch.set_num_threads(threads)
    return capsys.readouterr().out


# --- pieces on hand-made cases ---

@pytest.mark.parametrize(("offsets", "opening", "side"), [
    ([[0.0, 0.02, 0.05]] * 3, True, "needed"),  # behind the bar, where opening hooks
    ([[0.0, 0.02, 0.05]] * 3, False, "other"),
    ([[0.01, -0.02, 0.05]] * 3, False, "needed"),  # in front, where closing pushes
    ([[0.01, -0.02, 0.05]] * 3, True, "other"),
    ([[0.0, 0.02, 0.05], [0.0, 0.03, 0.05], [0.0, -0.02, 0.05]], True, "needed"),  # most steps decide
    ([[0.05, 0.02, 0.05], [0.0, 0.02, 0.12], [0.0, 0.07, 0.05]], True, "never"),  # beside, above, too far behind
])
def test_bar_side_says_on_which_side_of_the_handle_bar_the_arm_waits(offsets, opening, side):
    assert tool("drawer_probe").bar_side(np.array(offsets), opening) == side


def test_side_counts_reports_needed_other_never_per_direction_and_outcome():
    sides = {"open": [("needed", True), ("other", False), ("never", False), ("other", False)],
             "close": [("needed", True), ("needed", True)]}
    assert tool("drawer_probe").side_counts(sides) == (
        "open goals reached 1/0/0, open goals failed 0/2/1, close goals reached 2/0/0, close goals failed 0/0/0")


class Constant:
    def __init__(self, value: float):
        self.value, self.seeds = value, []

    def reset(self, seed=None):
        self.seeds.append(seed)

    def select_action(self, obs, goal, rngs=None):
        return np.full((len(obs), 2), self.value)


def test_a_hand_over_acts_as_the_first_policy_for_k_steps_then_as_the_second():
    first, then = Constant(1.0), Constant(-1.0)
    hand = tool("handover_probe").HandOver(first, then, k=2)
    obs = np.zeros((3, 4))
    for _ in range(2):  # a reset starts the count again
        hand.reset(seed=5)
        assert [hand.select_action(obs, obs)[0, 0] for _ in range(4)] == [1, 1, -1, -1]
    assert first.seeds == then.seeds == [5, 5]
    at_once = tool("handover_probe").HandOver(first, then, k=0)
    at_once.reset(seed=5)
    assert at_once.select_action(obs, obs).tolist() == [[-1, -1]] * 3


def test_reach_probe_places_the_arm_at_the_radius_and_points_back_at_the_goal_arm():
    pairs = specs.evaluation_set("drawer", 3, DEFAULTS["eval_seed"])
    states, goals, back = tool("reach_probe").displaced_arms(pairs, 0.02, 4, np.random.default_rng(0))
    assert states.shape == goals.shape == (12, len(pairs[0][0].vector())) and back.shape == (12, 3)
    for i, (start, goal) in enumerate(pairs[k // 4] for k in range(12)):
        state, target = SceneState.from_vector(states[i]), SceneState.from_vector(goals[i])
        np.testing.assert_allclose(np.linalg.norm(state.ee - goal.ee), 0.02, rtol=1e-6)
        np.testing.assert_allclose(state.ee + 0.02 * back[i], goal.ee, atol=1e-9)  # back: a unit vector home
        np.testing.assert_array_equal(target.vector(), start.with_(ee=goal.ee).vector())  # only the arm moves
        np.testing.assert_array_equal(state.with_(ee=start.ee).vector(), start.vector())


def test_permuting_one_part_takes_that_part_from_the_other_rows_and_keeps_the_rest():
    x = torch.arange(24.0).reshape(2, 12)  # two 12-D states
    out = tool("actor_input_probe").permuted(x, slice(5, 6), torch.tensor([1, 0]))  # the drawer column swapped
    assert out[0, 5] == x[1, 5] and out[1, 5] == x[0, 5]
    keep = [i for i in range(12) if i != 5]
    assert torch.equal(out[:, keep], x[:, keep]) and torch.equal(x[0], torch.arange(12.0))  # x itself untouched


class LinearTwins(torch.nn.Module):
    """A critic of two heads linear in the action: f_0 = a . w0, f_1 = a . w1 + 1 (obs and goal ignored)."""

    def forward(self, obs, action, goal):
        return torch.stack([action @ torch.tensor([1.0, 0.0]), action @ torch.tensor([0.0, 2.0]) + 1], dim=-1)


def test_the_critic_gradient_is_the_minimum_heads_own_gradient_per_row():
    action = torch.tensor([[0.0, 0.0], [3.0, 0.0]])  # row 0: head 0 is lower (0 < 1); row 1: head 1 (1 < 3)
    q, grad = tool("critic_pull_probe").q_and_gradient(LinearTwins(), None, None, action)
    assert torch.equal(q, torch.tensor([0.0, 1.0]))
    assert torch.equal(grad, torch.tensor([[1.0, 0.0], [0.0, 2.0]]))


def test_the_pull_line_scores_the_actor_against_its_target_and_weighs_the_two_terms():
    mean, target = torch.zeros(1, 2), torch.tensor([[-2.0, 0.0]])  # the data's action: 2 along -x
    line = tool("critic_pull_probe").pull_line(LinearTwins(), torch.zeros(1, 1), None, mean, target, 0.5, 1.0)
    # at mu = 0 head 0 is the minimum (0 < 1): Q(mu) 0, dQ/da = (1, 0), pointing away from the target (cos -1);
    # Q(target) = min(-2, 1) = -2; Q pull 0.5 * 1 against BC pull 0.5 * 2 / 1^2
    assert line == ("n 1; Q(mu) 0.00, |dQ/da| 1.00; Q(mu) - Q(target) +2.00, mu higher 1.00; "
                    "cos(dQ/da, target - mu) -1.00 (median -1.00), |target - mu| 2.00; Q pull / BC pull 0.50 (median)")
    assert tool("critic_pull_probe").pull_line(LinearTwins(), torch.zeros(1, 1), None, mean, None) == (
        "n 1; Q(mu) 0.00, |dQ/da| 1.00")


def test_fit_gap_averages_the_last_training_logs_against_the_last_validation(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.csv").write_text(
        "step,train/actor/bc_loss,train/critic/binary_accuracy,val/actor/bc_loss,val/critic/binary_accuracy\n"
        "10,5.0,0.50,,\n20,3.0,0.60,,\n20,,,4.5,0.70\n30,1.0,0.80,,\n30,,,2.5,0.75\n")
    (run / "eval.json").write_text(json.dumps({"step": 30, "success_rate": 0.42}))
    # the last two training logs: BC (3 + 1) / 2 = 2, accuracy 0.70; the last validation: 2.5 and 0.75
    assert tool("fit_gap").report(run, 2) == ("run: step 30; BC train 2.00, held-out 2.50, gap +0.50; "
                                              "binary acc. train 0.700, held-out 0.750; success 0.42")


def test_the_mixture_summary_reads_weights_distances_and_a_reference_in_units_of_the_std():
    from crl.networks import GaussianActor, StateEncoder

    actor = GaussianActor(StateEncoder(3, [8], False, stack=2), 2, 8, 1, False, 1e-3, std=0.5, components=3)
    # means (0, 0), (3, 4), (0, 4) with weights 0.2, 0.5, 0.3: average (1.5, 3.2), likeliest (3, 4), second (0, 4)
    params = torch.tensor([[0.0, 0.0, 3.0, 4.0, 0.0, 4.0, np.log(0.2), np.log(0.5), np.log(0.3)]])
    summary = tool("mixture_probe").mixture_summary(actor, params, reference=torch.tensor([[1.5, 3.2]]))
    assert summary == pytest.approx({
        "components in use": 1 / (0.2**2 + 0.5**2 + 0.3**2), "top weight": 0.5, "second weight": 0.3,
        "top-two distance": 3.0 / 0.5, "average off likeliest": np.hypot(1.5, 0.8) / 0.5,
        "reference off likeliest": np.hypot(1.5, 0.8) / 0.5, "reference off average": 0.0}, abs=1e-6)


def test_the_weight_summary_reads_the_share_the_heaviest_samples_hold_and_whose_goals_they_are():
    weights = torch.tensor([1.0] * 9 + [11.0])  # one sample of ten holds 11 of the weight's 20
    summary = tool("weight_probe").weight_summary(weights, torch.arange(1, 11))
    assert summary == pytest.approx({"ess": 20**2 / (10 * (9 + 121)), "top-10% mass": 11 / 20,
                                     "weighted goal offset": (45 + 11 * 10) / 20, "goal offset": 5.5})


def test_the_training_logs_effective_share_is_averaged_over_each_quarter_of_the_steps():
    ess_by_quarter = tool("weight_probe").ess_by_quarter
    # a 100-step run logged at steps 9, 19, ..., 99: quarters [0, 25), [25, 50), [50, 75), [75, 100]
    log = {"train/actor/weight_ess": [(step, step / 100) for step in range(9, 100, 10)], "train/actor/loss": [(9, 1.0)]}
    assert ess_by_quarter(log, 100) == pytest.approx([(0.09 + 0.19) / 2, (0.29 + 0.39 + 0.49) / 3,
                                                      (0.59 + 0.69) / 2, (0.79 + 0.89 + 0.99) / 3])
    # the last step counts in the fourth quarter
    quarters = ess_by_quarter({"train/actor/weight_ess": [(80, 0.5), (100, 0.7)]}, 100)
    assert np.isnan(quarters[:3]).all() and quarters[3] == pytest.approx(0.6)
    assert ess_by_quarter({"train/actor/loss": [(9, 1.0)]}, 100) is None  # a run from before the share was logged


def test_the_mixture_fit_summary_asks_whether_the_likeliest_component_explains_the_heavy_samples_actions():
    from crl.networks import GaussianActor, StateEncoder

    actor = GaussianActor(StateEncoder(3, [8], False, stack=2), 2, 8, 1, False, 1e-3, std=0.5, components=2)
    # means (0, 0) and (3, 0) with weights 0.8 and 0.2 at every point; the heaviest sample took (3, 0), the rest (0, 0)
    params = torch.tensor([[0.0, 0.0, 3.0, 0.0, np.log(0.8), np.log(0.2)]]).repeat(10, 1)
    action = torch.zeros(10, 2)
    action[9, 0] = 3.0
    weights = torch.tensor([1.0] * 9 + [11.0])
    summary = tool("weight_probe").mixture_fit_summary(actor, params, action, weights)
    assert summary == pytest.approx({"top weight (heaviest 10%)": 0.8, "top weight (rest)": 0.8,
                                     "action's component is the likeliest (heaviest 10%)": 0.0,
                                     "action's component is the likeliest (rest)": 1.0})


def test_component_noise_keeps_the_action_noise_and_sets_the_component_column_by_way():
    probe = tool("component_choice_probe")
    stream = np.random.default_rng(7).standard_normal((3, 4))  # the goal's own draws, three steps of 4
    for way, last in (("fresh", stream[:, -1]), ("sticky", [stream[0, -1]] * 3), ("likeliest", [0.0] * 3)):
        noise = probe.ComponentNoise(np.random.default_rng(7), way)
        draws = np.stack([noise.standard_normal(4) for _ in range(3)])
        np.testing.assert_array_equal(draws[:, :-1], stream[:, :-1])
        np.testing.assert_array_equal(draws[:, -1], last)
        assert noise.last == last[-1]


def test_nucleus_column_scales_the_component_quantile_into_the_likeliest_share():
    probe = tool("component_choice_probe")
    u = lambda z: math.erf(abs(z) / math.sqrt(2))  # noqa: E731  the quantile GaussianActor.act reads from z
    for z in (-2.0, -0.3, 0.0, 0.7, 1.5):
        assert u(probe.nucleus_column(z, 0.6)) == pytest.approx(0.6 * u(z))
        assert math.copysign(1, probe.nucleus_column(z, 0.6)) == math.copysign(1, z)
        assert probe.nucleus_column(z, 1.0) == pytest.approx(z)
    # weights 0.5, 0.3, 0.2 (cumulative 0.5, 0.8): within the likeliest 0.8 the last is never taken, within 0.5 only
    # the first, and the first two keep their odds (0.5 : 0.3) over every quantile
    z = torch.tensor(np.random.default_rng(0).standard_normal(4000), dtype=torch.float64)
    log_weights = torch.tensor([[np.log(0.2), np.log(0.5), np.log(0.3)]]).repeat(len(z), 1)
    for mass, shares in ((1.0, [0.5, 0.3, 0.2]), (0.8, [0.625, 0.375, 0.0]), (0.5, [1.0, 0.0, 0.0])):
        truncated = torch.tensor([probe.nucleus_column(float(v), mass) for v in z])
        ranks = probe.component_ranks(log_weights, truncated)
        np.testing.assert_allclose(torch.bincount(ranks, minlength=3).double() / len(z), shares, atol=0.025)
    noise = probe.ComponentNoise(np.random.default_rng(7), "nucleus", 0.8)
    stream = np.random.default_rng(7).standard_normal((2, 4))
    draws = np.stack([noise.standard_normal(4) for _ in range(2)])
    np.testing.assert_array_equal(draws[:, :-1], stream[:, :-1])
    np.testing.assert_allclose(draws[:, -1], [probe.nucleus_column(v, 0.8) for v in stream[:, -1]])


def test_temperature_softens_the_weights_the_policy_acts_on_and_leaves_the_means():
    from crl.networks import GaussianActor, StateEncoder
    from crl.policy import Policy, PolicyHead

    probe = tool("component_choice_probe")
    actor = GaussianActor(StateEncoder(3, [8], False, stack=2), 2, 8, 1, False, 1e-3, std=1e-3, components=3)
    last = [m for m in actor.mean_head.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():  # a constant output: means (0, 0), (1, 0), (2, 0); weights 0.8, 0.15, 0.05
        last.weight.zero_()
        last.bias.copy_(torch.tensor([0.0, 0.0, 1.0, 0.0, 2.0, 0.0, *np.log([0.8, 0.15, 0.05])]))
    policy = Policy(PolicyHead(actor, [-5.0, -5.0], [5.0, 5.0], images=False), (3,), sample=True)
    obs = np.zeros((1000, 3), np.float32)
    for temperature, shares in ((1.0, [0.8, 0.15, 0.05]), (float("inf"), [1 / 3] * 3), (0.5, [0.96, 0.034, 0.004])):
        choice = probe.ComponentChoice(policy, "fresh", temperature=temperature)
        choice.reset()  # as a rollout does before its first step
        rngs = [np.random.default_rng(i) for i in range(1000)]
        picked = np.rint(choice.select_action(obs, obs, rngs)[:, 0]).astype(int)  # std 1e-3: the mean's x, k
        np.testing.assert_allclose(np.bincount(picked, minlength=3) / 1000, shares, atol=0.04)
        assert policy.component_temperature == temperature  # the evaluation's own setting, not a patched output


def test_component_ranks_are_the_ranks_the_actor_samples_from():
    from crl.networks import GaussianActor, StateEncoder

    actor = GaussianActor(StateEncoder(3, [8], False, stack=2), 2, 8, 1, False, 1e-3, std=0.5, components=3)
    # weights 0.2, 0.5, 0.3: sorted 0.5, 0.3, 0.2, cumulative 0.5, 0.8; u = erf(|z| / sqrt 2) = 0, 0.683, 0.954, 0.683
    params = torch.tensor([[0.0, 0.0, 3.0, 4.0, 0.0, 4.0, np.log(0.2), np.log(0.5), np.log(0.3)]]).repeat(4, 1)
    z = torch.tensor([0.0, 1.0, 2.0, -1.0])
    ranks = tool("component_choice_probe").component_ranks(actor.components_of(params)[1], z)
    assert ranks.tolist() == [0, 1, 2, 1]
    chosen = actor.act(params, torch.cat([torch.zeros(4, 2), z[:, None]], dim=1))
    by_rank = torch.tensor([[3.0, 4.0], [0.0, 4.0], [0.0, 0.0]])  # the means, likeliest first
    torch.testing.assert_close(chosen, by_rank[ranks])


# --- each script end to end on one tiny run ---

def test_effective_rank_counts_the_directions_a_batch_varies_along():
    probe = tool("critic_collapse_probe")
    e = torch.eye(3)
    assert probe.effective_rank(torch.outer(torch.tensor([1.0, -2.0, 3.0, 0.5]), e[0])) == pytest.approx(1.0)
    assert probe.effective_rank(torch.stack([e[0], -e[0], e[1], -e[1]])) == pytest.approx(2.0)  # two, alike
    assert probe.effective_rank(torch.ones(4, 3)) == pytest.approx(1.0)  # no variation at all: not a nan


def test_mean_cosine_is_one_for_a_collapsed_batch_and_averages_distinct_pairs_only():
    probe = tool("critic_collapse_probe")
    assert probe.mean_cosine(torch.tensor([[2.0, 1.0]] * 5)) == pytest.approx(1.0)
    e = torch.eye(2)
    # each row has one opposite (cosine -1) and two orthogonal rows among the 4 * 3 ordered pairs
    assert probe.mean_cosine(torch.stack([e[0], -e[0], e[1], -e[1]])) == pytest.approx(-1 / 3)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A state-based stable-CRL run of 10 steps on a 400-transition tabletop dataset, evaluated on 2 drawer goals."""
    from crl.train import main

    root = tmp_path_factory.mktemp("tools")
    run, cache = root / "run", root / "cache"
    threads = torch.get_num_threads()
    assert main(["experiment=smoke", "task=drawer", "task.obs=state", "algo.state_encoder=[16]",
                 "task.collect.transitions=400", "task.horizon=8", "task.num_eval_goals=2", "eval.batch_envs=2",
                 "eval.videos=0", "eval.random_baseline=false", "trainer.max_steps=10", "trainer.val_every=5",
                 "logger=none", f"run_dir={run}", f"data.cache_dir={cache}"]) == 0
    torch.set_num_threads(threads)
    (data,) = cache.iterdir()
    return run, data, json.loads((run / "eval.json").read_text())


def test_drawer_probe_replays_the_runs_own_evaluation(tiny_run, capsys, monkeypatch):
    run, _, report = tiny_run
    out = run_tool("drawer_probe", [run, "--goals", 2], capsys, monkeypatch)
    assert f"{run}: 2 goals; success at any step" in out
    assert re.search(r"at the final step (\d\.\d\d);", out).group(1) == f"{report['success_rate']:.2f}"
    counts = re.findall(r"(open|close) goals (reached|failed) (\d+)/(\d+)/(\d+)", out)
    assert sum(int(n) for *_, a, b, c in counts for n in (a, b, c)) == 2  # every goal counted once
    with pytest.raises(SystemExit):
        run_tool("drawer_probe", [run, "--temperature", 0], capsys, monkeypatch)
    assert "--temperature: must be positive" in capsys.readouterr().err


def test_a_hand_over_between_a_policy_and_itself_is_that_policy_alone(tiny_run, capsys, monkeypatch):
    run, _, report = tiny_run
    out = run_tool("handover_probe", [run, run, "--steps", 0, 3, "--goals", 2], capsys, monkeypatch)
    finals = re.findall(r"final (\d\.\d\d)", out)
    assert len(finals) == 4 and set(finals) == {f"{report['sampled']['success_rate']:.2f}"}
    assert "k=3 A then B: final" in out and "A alone by step 3" in out


def test_reach_approach_critic_and_fit_gap_probes_run_on_a_run_folder(tiny_run, capsys, monkeypatch):
    run, data, report = tiny_run
    out = run_tool("reach_probe", [run, "--radii", 0.01, 0.04, "--per-pair", 2], capsys, monkeypatch)
    assert re.fullmatch(rf"{re.escape(str(run))}: 1 cm: cosine -?\d\.\d\d, length \d\.\d\d; 4 cm: .*\n", out)

    out = run_tool("approach_probe", [run, "--data", data, "--min-move", 0], capsys, monkeypatch)
    total = int(re.match(r"(\d+) frames of drawer episodes", out).group(1))
    assert total > 0 and sum(int(n) for n in re.findall(r"m, (\d+) frames", out)) == total  # the bands cover all
    with pytest.raises(SystemExit, match=r"no episode moves the drawer by more than 10\.0 m"):
        run_tool("approach_probe", [run, "--data", data, "--min-move", 10], capsys, monkeypatch)

    episodes = open_dataset(data).num_episodes
    out = run_tool("critic_probe", [run, "--data", data, "--batch", 32, "--split", 2], capsys, monkeypatch)
    assert "episodes [0, 2): P[Q(a) > Q(a_other)]" in out and f"episodes [2, {episodes}): P[Q(a)" in out

    out = run_tool("actor_input_probe", [run, "--data", data, "--batch", 64, "--moved", 0], capsys, monkeypatch)
    labels = re.findall(r"\[(.*?)\]: n (\d+);", out)
    assert [label for label, _ in labels] == [
        "all", "drawer to move >= 0.0 m", "data episode starts, goal its last frame",
        "data episode starts, episodes it trained on", "data episode starts, episodes it did not train on",
        "evaluation, open goals", "evaluation, close goals"]
    assert labels[0][1] == labels[1][1] == "64"  # --moved 0: every transition's goal asks for a move of at least 0 m
    # --moved 0: every episode's start, each of them a training or a held-out one
    assert int(labels[2][1]) == int(labels[3][1]) + int(labels[4][1]) == episodes and int(labels[4][1]) > 0
    assert int(labels[5][1]) + int(labels[6][1]) == 2  # the run's two evaluation goals, each in one direction

    out = run_tool("critic_collapse_probe", [run, "--data", data, "--batch", 32], capsys, monkeypatch)
    assert out.startswith(f"{run}:\n") and len(re.findall(r"std over batch \d\.\d{3}e[-+]\d\d  mean \|x\|", out)) == 4
    assert re.search(r"categorical accuracy \d\.\d{3} \(chance 0\.031\)", out)  # chance is 1/32

    out = run_tool("fit_gap", [run], capsys, monkeypatch)
    assert out.startswith("run: step 10; BC train") and out.rstrip().endswith(f"success {report['success_rate']:.2f}")


def test_critic_pull_probe_judges_each_actor_under_one_critic(tiny_run, capsys, monkeypatch):
    run, data, _ = tiny_run
    out = run_tool("critic_pull_probe", [run, "--critic", run, "--reference", run, "--data", data, "--batch", 64,
                                         "--moved", 0], capsys, monkeypatch)
    lines = out.splitlines()
    assert lines[0].startswith(f"critic of {run} (lambda ") and lines[0].endswith(f"{run}'s mean action")
    found = [re.match(rf"{re.escape(str(run))} \[(.*?)\]: n (\d+)", line).groups() for line in lines[1:]]
    assert [label for label, _ in found] == [
        "data, drawer to move >= 0.0 m", "data episode starts, goal its last frame", "evaluation, open goals",
        "evaluation, close goals"]
    assert "Q pull / BC pull" in lines[1] and "Q pull" not in lines[3] + lines[4]
    evaluated = [line for line, (_, n) in zip(lines[3:], found[2:], strict=True) if n != "0"]
    assert evaluated and all("|target - mu| 0.00" in line for line in evaluated)  # the actor is its own reference


def train_beside(tiny_run, name: str, *overrides: str) -> Path:
    """A run of `tiny_run`'s settings with `overrides`, on its dataset, into the folder `name` beside it."""
    from crl.train import main

    run, data, _ = tiny_run
    folder = run.parent / name
    threads = torch.get_num_threads()
    assert main(["experiment=smoke", "task=drawer", "task.obs=state", *overrides, "algo.state_encoder=[16]",
                 "task.collect.transitions=400", "task.horizon=8", "task.num_eval_goals=2", "eval.batch_envs=2",
                 "eval.videos=0", "eval.random_baseline=false", "trainer.max_steps=10", "trainer.val_every=5",
                 "logger=none", f"run_dir={folder}", f"data.path={data}"]) == 0
    torch.set_num_threads(threads)
    return folder


@pytest.fixture(scope="module")
def tiny_mixture(tiny_run):
    """The same run's GCBC with a mixture of three Gaussians, on its dataset."""
    return train_beside(tiny_run, "mixture", "algo=gcbc", "algo.actor_components=3")


def test_mixture_probe_reads_a_mixture_run_against_a_one_gaussian_reference(tiny_run, tiny_mixture, capsys,
                                                                            monkeypatch):
    run, data, _ = tiny_run
    mixture = tiny_mixture
    capsys.readouterr()  # the training's own lines
    out = run_tool("mixture_probe", [mixture, "--reference", run, "--data", data, "--moved", 0], capsys, monkeypatch)
    lines = out.splitlines()
    assert lines[0] == f"{mixture}: 3 components, std 0.15"
    found = [re.match(r"  \[(.*?)\]: n (\d+)", line).groups() for line in lines[1:]]
    assert [label for label, _ in found] == ["data episode starts moving the drawer >= 0.0 m, goal its last frame",
                                             "evaluation, open goals", "evaluation, close goals"]
    assert int(found[0][1]) == open_dataset(data).num_episodes and int(found[1][1]) + int(found[2][1]) == 2
    assert all("components in use" in line and "reference off average" in line
               for line, (_, n) in zip(lines[1:], found, strict=True) if n != "0")
    with pytest.raises(SystemExit, match="needs a state-based run with a mixture policy"):
        run_tool("mixture_probe", [run, "--data", data], capsys, monkeypatch)
    with pytest.raises(SystemExit, match="--reference needs a one-Gaussian policy"):
        run_tool("mixture_probe", [mixture, "--reference", mixture, "--data", data], capsys, monkeypatch)


def test_component_choice_probe_replays_the_evaluation_fresh_and_changes_only_the_component(tiny_run, tiny_mixture,
                                                                                           capsys, monkeypatch):
    run, _, _ = tiny_run
    report = json.loads((tiny_mixture / "eval.json").read_text())
    capsys.readouterr()
    out = run_tool("component_choice_probe", [tiny_mixture, "--goals", 2], capsys, monkeypatch)
    lines = out.splitlines()
    assert lines[0] == f"{tiny_mixture}: 3 components"
    fresh = re.fullmatch(r"  fresh (\d\.\d\d) \(.*\); rank changes (\d\.\d\d) of steps", lines[1])
    assert fresh and fresh.group(1) == f"{report['sampled']['success_rate']:.2f}"
    assert re.fullmatch(r"  sticky \d\.\d\d \(.*\)", lines[2])
    assert re.fullmatch(r"  likeliest \d\.\d\d \(.*\)", lines[3])
    out = run_tool("component_choice_probe", [tiny_mixture, "--goals", 2, "--ways", "fresh", "--nucleus", 1, 0.5,
                                              "--temperature", 1, "inf"], capsys, monkeypatch).splitlines()
    assert out[2] == lines[1].replace("fresh", "nucleus 1")  # the whole weight: the evaluation itself
    assert out[4] == lines[1].replace("fresh", "temperature 1")  # the weights as learnt: the evaluation too
    assert re.fullmatch(r"  temperature inf \d\.\d\d \(.*\); rank changes \d\.\d\d of steps", out[5])
    other = run_tool("component_choice_probe", [tiny_mixture, "--goals", 2, "--ways", "fresh", "--eval-seed", 7],
                     capsys, monkeypatch).splitlines()
    assert other[0] == f"{tiny_mixture}: 3 components, goals of eval_seed 7"
    for bad, message in ((["--nucleus", 1.5], "--nucleus: each share must be in (0, 1]"),
                         (["--temperature", 0], "--temperature: each must be positive")):
        with pytest.raises(SystemExit):
            run_tool("component_choice_probe", [tiny_mixture, *bad], capsys, monkeypatch)
        assert message in capsys.readouterr().err
    assert re.fullmatch(r"  fresh \d\.\d\d \((open|close) .*\); rank changes \d\.\d\d of steps", other[1])
    assert re.fullmatch(r"  nucleus 0.5 \d\.\d\d \(.*\); rank changes \d\.\d\d of steps", out[3])
    with pytest.raises(SystemExit, match="needs a state-based run with a mixture policy"):
        run_tool("component_choice_probe", [run], capsys, monkeypatch)


@pytest.fixture(scope="module")
def tiny_wgcsl_mixture(tiny_run):
    """The same run's WGCSL with a mixture of two Gaussians, on its dataset."""
    return train_beside(tiny_run, "wgcsl-mixture", "algo=wgcsl", "algo.actor_components=2")


def test_weight_probe_reads_a_weighted_baselines_held_out_batches_and_refuses_other_methods(
        tiny_run, tiny_wgcsl_mixture, capsys, monkeypatch):
    run, wgcsl = tiny_run[0], tiny_wgcsl_mixture
    capsys.readouterr()
    lines = run_tool("weight_probe", [wgcsl, "--batches", 2], capsys, monkeypatch).splitlines()
    assert lines[0] == f"{wgcsl}: wgcsl, 2 component(s), step 10, 2 held-out batches of 16"
    numbers = dict(re.findall(r"\s*([^;]+?) (-?[\d.]+)(?:;|$)", lines[1]))
    assert list(numbers) == ["ess", "top-10% mass", "weighted goal offset", "goal offset",
                             "top weight (heaviest 10%)", "top weight (rest)",
                             "action's component is the likeliest (heaviest 10%)",
                             "action's component is the likeliest (rest)"]
    assert 1 / 16 <= float(numbers["ess"]) <= 1 and 0.5 <= float(numbers["top weight (rest)"]) <= 1
    share = r"(\d\.\d{3}|nan)"
    assert re.fullmatch(rf"  training log's ess by quarter of its steps: {share}(, {share}){{3}}", lines[2])
    with pytest.raises(SystemExit, match="is not a value-weighted baseline"):
        run_tool("weight_probe", [run], capsys, monkeypatch)
    with pytest.raises(SystemExit):
        run_tool("weight_probe", [wgcsl, "--batches", 0], capsys, monkeypatch)
    assert "--batches: expected a positive number of batches, got 0" in capsys.readouterr().err


def test_weight_probe_reweighs_with_another_weight_setting(tiny_wgcsl_mixture, capsys, monkeypatch):
    wgcsl = tiny_wgcsl_mixture
    capsys.readouterr()
    # the threshold at the 90th percentile from step 1 on, zero weight below it: of a batch of 16 advantages
    # (torch.quantile interpolates between the 14th and 15th), the two largest keep a weight, so the effective
    # share lies in (1/16, 2/16] and the heaviest tenth (one sample) holds at least half the weight
    sharp = ["--set", "algo.wgcsl_baw_delta=100", "--set", "algo.wgcsl_baw_max=90", "--set", "algo.wgcsl_baw_floor=0"]
    lines = run_tool("weight_probe", [wgcsl, "--batches", 2, *sharp], capsys, monkeypatch).splitlines()
    assert lines[0].endswith("batches of 16, weights with algo.wgcsl_baw_delta=100, algo.wgcsl_baw_max=90, "
                             "algo.wgcsl_baw_floor=0")
    numbers = dict(re.findall(r"\s*([^;]+?) (-?[\d.]+)(?:;|$)", lines[1]))
    assert 1 / 16 < float(numbers["ess"]) <= 2 / 16 + 1e-3 and float(numbers["top-10% mass"]) >= 0.5
    for bad, message in ((["--set", "algo.discount=0.5"], "--set algo.discount=0.5: expected KEY=VALUE with KEY "
                                                           "one of algo.iql_temperature"),
                         (["--set", "algo.wgcsl_adv_clip=high"], "--set algo.wgcsl_adv_clip=high")):
        with pytest.raises(SystemExit, match=re.escape(message)):
            run_tool("weight_probe", [wgcsl, *bad], capsys, monkeypatch)
