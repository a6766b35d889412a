"""Goal sampler properties: goals stay in the episode's strict future; offsets follow the truncated geometric."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from crl.data.sampling import TransitionSampler, split_episodes, truncated_geometric


@pytest.mark.parametrize("max_offset", [0, 1, 5, 40, 300])
@pytest.mark.parametrize("gamma", [0.5, 0.9, 0.99])
def test_truncated_geometric_matches_its_distribution(max_offset, gamma):
    rng = np.random.default_rng(0)
    n = 40_000
    k = truncated_geometric(rng, np.full(n, max_offset), gamma)
    assert k.min() >= 0 and k.max() <= max_offset
    support = np.arange(max_offset + 1)
    p = gamma**support * (1 - gamma) / (1 - gamma ** (max_offset + 1))
    if max_offset == 0:
        assert np.all(k == 0)
        return
    # pool tail bins so each expected count is >= 5 for the chi-square test
    expected = p * n
    keep = expected >= 5
    observed = np.bincount(k, minlength=max_offset + 1).astype(float)
    obs_binned = np.append(observed[keep], observed[~keep].sum())
    exp_binned = np.append(expected[keep], expected[~keep].sum())
    if exp_binned[-1] == 0:
        obs_binned, exp_binned = obs_binned[:-1], exp_binned[:-1]
    _, pvalue = stats.chisquare(obs_binned, exp_binned * obs_binned.sum() / exp_binned.sum())
    assert pvalue > 1e-3


def test_sampler_goal_distribution_for_one_position():
    # one episode of 6 frames; transitions at t = 0..4; from t = 1 the goal is frame 2 + k, k in [0, 3]
    bounds = np.array([0, 6])
    sampler = TransitionSampler(bounds, np.array([0]), "geometric", 0.5)
    out = sampler.sample(np.random.default_rng(0), 200_000)
    goals = out["goal"][out["observation"] == 1]
    freq = np.bincount(goals - 2, minlength=4) / len(goals)
    expected = 0.5 ** np.arange(4) * 0.5 / (1 - 0.5**4)
    assert freq == pytest.approx(expected, abs=0.01)


def test_uniform_option_is_uniform_over_the_future():
    sampler = TransitionSampler(np.array([0, 6]), np.array([0]), "uniform", 0.99)
    out = sampler.sample(np.random.default_rng(0), 100_000)
    goals = out["goal"][out["observation"] == 1]
    assert np.bincount(goals, minlength=6)[2:] / len(goals) == pytest.approx([0.25] * 4, abs=0.01)


@settings(max_examples=60, deadline=None)
@given(lengths=st.lists(st.integers(2, 30), min_size=1, max_size=8), seed=st.integers(0, 2**31),
       kind=st.sampled_from(["geometric", "uniform"]))
def test_goals_never_cross_an_episode_end(lengths, seed, kind):
    bounds = np.concatenate([[0], np.cumsum(lengths)])
    sampler = TransitionSampler(bounds, np.arange(len(lengths)), kind, 0.9)
    out = sampler.sample(np.random.default_rng(seed), 512)
    episode = np.searchsorted(bounds, out["observation"], side="right") - 1
    end = bounds[episode + 1]
    assert np.all(out["next_observation"] == out["observation"] + 1)
    assert np.all(out["goal"] > out["observation"])  # a strict future frame
    assert np.all(out["goal"] < end)  # of the same episode
    assert np.all(out["next_observation"] < end)


def test_sampler_uses_only_its_split_and_every_transition():
    bounds = np.array([0, 3, 7, 10])
    sampler = TransitionSampler(bounds, np.array([0, 2]), "geometric", 0.9)
    assert sorted(sampler.frames.tolist()) == [0, 1, 7, 8]
    out = sampler.sample(np.random.default_rng(0), 4000)
    assert set(out["observation"].tolist()) == {0, 1, 7, 8}


def test_split_is_by_episode_disjoint_and_reproducible():
    train, val = split_episodes(100, 0.05, seed=3)
    assert len(val) == 5 and len(train) == 95
    assert not set(train) & set(val)
    assert np.array_equal(split_episodes(100, 0.05, seed=3)[1], val)
    assert len(split_episodes(10, 0.05, seed=0)[1]) == 1  # at least one held-out episode
    assert len(split_episodes(10, 0.0, seed=0)[1]) == 0


def test_a_fraction_keeps_a_seeded_share_of_the_training_episodes_and_the_same_validation_ones():
    full_train, full_val = split_episodes(100, 0.05, seed=3)
    train, val = split_episodes(100, 0.05, seed=3, fraction=0.2)
    assert np.array_equal(val, full_val) and len(train) == 19  # round(0.2 * 95)
    assert set(train) <= set(full_train) and np.array_equal(train, np.sort(train))
    assert not np.array_equal(train, full_train[:19])  # a random share, not the first episodes
    assert np.array_equal(split_episodes(100, 0.05, seed=3, fraction=0.2)[0], train)
    assert len(split_episodes(100, 0.05, seed=3, fraction=0.001)[0]) == 1  # never no episode


def test_sampler_refuses_empty_splits_and_one_frame_episodes():
    with pytest.raises(ValueError, match="^TransitionSampler needs at least one episode$"):
        TransitionSampler(np.array([0, 5]), np.array([], dtype=np.int64), "geometric", 0.9)
    with pytest.raises(ValueError, match="^every sampled episode needs at least 2 frames$"):
        TransitionSampler(np.array([0, 5, 6]), np.array([0, 1]), "geometric", 0.9)


@pytest.mark.parametrize("episodes, fraction, expected_val", [(2, 0.05, 1), (3, 0.05, 1), (4, 0.99, 3), (10, 0.3, 3),
                                                              (1, 0.5, 0), (10, 0.0, 0)])
def test_split_keeps_at_least_one_episode_on_each_side_when_it_can(episodes, fraction, expected_val):
    train, val = split_episodes(episodes, fraction, seed=0)
    assert len(val) == expected_val and len(train) == episodes - expected_val
    assert sorted([*train, *val]) == list(range(episodes))


class _FixedUniform:
    """An rng whose uniform draws are given: the inverse CDF's edges (u = 0 and u just below 1)."""

    def __init__(self, u):
        self.u = u

    def random(self, shape):
        return np.full(shape, self.u)


def test_truncated_geometric_maps_the_ends_of_the_unit_interval_to_0_and_the_episode_end():
    max_offset = np.array([0, 1, 5, 40])
    assert truncated_geometric(_FixedUniform(0.0), max_offset, 0.9).tolist() == [0, 0, 0, 0]  # log1p(0) = 0 -> k = -1
    assert truncated_geometric(_FixedUniform(np.nextafter(1.0, 0.0)), max_offset, 0.9).tolist() == [0, 1, 5, 40]
