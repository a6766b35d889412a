"""The warning a run prints when its critic ends training at chance (crl.callbacks.CriticAtChance)."""

from types import SimpleNamespace

import pytest
import torch

from crl.callbacks import CriticAtChance


def ended(accuracy: float | None, world_size: int = 1, rank_zero: bool = True, step: int = 9000) -> SimpleNamespace:
    """A trainer at the end of a 9000-step training whose last validation logged `accuracy` (None: the method logs
    none), stopped at `step`."""
    metrics = {} if accuracy is None else {CriticAtChance.KEY: torch.tensor(accuracy)}
    return SimpleNamespace(callback_metrics=metrics, world_size=world_size, is_global_zero=rank_zero,
                           global_step=step, max_steps=9000)


@pytest.mark.parametrize(("accuracy", "world_size", "warns"), [
    (0.0039, 1, True),  # 1/B for B = 256: a critic that ranks nothing
    (0.0074, 1, True),  # just under 2/B = 0.0078
    (0.0080, 1, False),  # just over it
    (0.0410, 1, False),  # a (1024, 4) critic that learned: about 10/B
    (0.0150, 2, True),  # two processes contrast 128 each: chance 1/128, twice that 0.0156
    (None, 1, False),  # GCBC logs no categorical accuracy
])
def test_a_critic_under_twice_chance_gets_one_warning_line(capsys, accuracy, world_size, warns):
    CriticAtChance(batch_size=256).on_train_end(ended(accuracy, world_size), None)
    out = capsys.readouterr().out
    assert out.startswith("warning: training ended (step 9000) with the critic at chance") == warns
    assert out.count("\n") == int(warns)
    if warns:
        assert f"categorical accuracy is {accuracy:.4f}, against 1/B = {world_size / 256:.4f}" in out


def test_only_the_first_process_warns(capsys):
    CriticAtChance(batch_size=256).on_train_end(ended(0.0039, world_size=2, rank_zero=False), None)
    assert capsys.readouterr().out == ""


def test_an_interrupted_run_gets_no_warning_since_its_critic_may_still_learn(capsys):
    CriticAtChance(batch_size=256).on_train_end(ended(0.0039, step=1000), None)
    assert capsys.readouterr().out == ""
