"""The learning-curve figure shows what results note 2 says to read: categorical accuracy against its chance line,
success on [0, 1] with the random policy as a line, and losses of different scales on their own axes."""

import math

import matplotlib.pyplot as plt

from crl.plots import learning_curve, learning_curve_figure


def panels(fig) -> dict:
    return {ax.get_title(): ax for ax in fig.axes}


def test_success_is_on_0_1_with_random_as_a_line_and_groups_beside_it():
    fig = learning_curve_figure({"eval/success_rate": [(100, 0.3), (200, 0.6)],
                                 "eval/success_rate/open": [(100, 0.1), (200, 0.5)],
                                 "eval/random_policy_success_rate": [(200, 0.28)]})
    ax = panels(fig)["success rate"]
    assert ax.get_ylim() == (-0.02, 1.02)
    labels = {line.get_label(): line for line in ax.lines}
    assert list(labels["random policy"].get_ydata()) == [0.28, 0.28]
    assert list(labels["eval/success_rate/open"].get_ydata()) == [0.1, 0.5]
    plt.close(fig)


def test_categorical_accuracy_has_its_chance_line_and_actor_and_bc_losses_have_separate_axes():
    fig = learning_curve_figure({"val/critic/categorical_accuracy": [(10, 0.05)], "train/actor/loss": [(10, -1.0)],
                                 "train/actor/bc_loss": [(10, 15.0)]}, batch_size=256)
    p = panels(fig)
    chance = [line for line in p["categorical accuracy"].lines if line.get_label().startswith("chance")]
    assert list(chance[0].get_ydata()) == [1 / 256, 1 / 256]
    assert [line.get_label() for line in p["actor loss"].lines] == ["train/actor/loss"]
    assert [line.get_label() for line in p["BC negative log-likelihood"].lines] == ["train/actor/bc_loss"]
    plt.close(fig)


def test_the_png_is_written_from_metrics_csv(tmp_path):
    csv = tmp_path / "metrics.csv"
    csv.write_text("step,train/critic/loss,eval/success_rate\n9,1.38,\n19,,0.5\n")
    out = learning_curve(csv, tmp_path / "lc.png", "t", batch_size=8)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_rollout_gifs_reach_tensorboard_as_animated_images(tmp_path):
    import imageio.v2 as imageio
    import numpy as np
    from lightning.pytorch.loggers import TensorBoardLogger
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from crl.loggers import log_videos

    gif = tmp_path / "goal_00.gif"
    frames = [np.full((8, 16, 3), v, np.uint8) for v in (0, 128, 255)]
    imageio.mimsave(gif, frames, duration=200, loop=0)
    logger = TensorBoardLogger(tmp_path, name="tb", version="")
    log_videos([logger], [gif], step=7)
    events = EventAccumulator(str(tmp_path / "tb")).Reload()
    [image] = events.Images("eval/video/goal_00")
    assert (image.step, image.width, image.height) == (7, 16, 8)
    assert image.encoded_image_string == gif.read_bytes()  # the GIF itself: TensorBoard animates it


def test_rollout_gifs_reach_wandb_as_videos(tmp_path, monkeypatch):
    import imageio.v2 as imageio
    import numpy as np
    import wandb
    from lightning.pytorch.loggers import WandbLogger

    from crl.loggers import log_videos

    gif = tmp_path / "goal_03.gif"
    imageio.mimsave(gif, [np.zeros((8, 8, 3), np.uint8)] * 2, duration=200, loop=0)
    logged = []
    logger = WandbLogger.__new__(WandbLogger)
    monkeypatch.setattr(WandbLogger, "experiment", property(lambda self: type("Run", (), {
        "log": lambda _, data, step: logged.append((data, step))})()))
    log_videos([logger], [gif], step=11)
    [(data, step)] = logged
    assert step == 11 and isinstance(data["eval/video/goal_03"], wandb.Video)


def test_a_bar_on_one_seed_has_no_error_bar_rather_than_a_zero_one():
    from crl.plots import seed_error_bars

    bars = seed_error_bars([{"std": 0.15, "n": 3}, {"std": 0.0, "n": 1}, {"std": 0.0, "n": 2}])
    assert bars[0] == 0.15 and math.isnan(bars[1]) and bars[2] == 0.0  # two equal seeds: a real zero spread


def test_a_sweep_shows_random_as_a_line_and_dataset_sizes_accuracy_on_successs_0_1_scale():
    from crl.bench.suites import SUITES
    from crl.plots import sweep_figure

    table = [{"task": "drawer", "x": x, "mean": m, "std": 0.1, "n": 2, "random": 0.34, "binary_accuracy": a}
             for x, m, a in ((0.1, 0.26, 0.780), (0.5, 0.66, 0.772), (1.0, 0.78, 0.767))]
    fig = sweep_figure(SUITES["dataset_size"], table)
    success, accuracy = fig.axes
    lines = {line.get_label(): line for line in success.lines}
    assert list(lines["drawer: random policy"].get_ydata()) == [0.34, 0.34]
    assert accuracy.get_ylim() == success.get_ylim() == (0, 1.02)  # auto-scaled, 0.767-0.780 would look like a fall
    assert list(accuracy.lines[0].get_ydata()) == [0.780, 0.772, 0.767]
    plt.close(fig)


def test_a_suites_figure_names_the_preset_and_overrides_it_ran_with():
    from crl.bench.suites import SUITES
    from crl.plots import suite_title, sweep_figure

    suite = SUITES["policy_components"]
    setting = {"suite": "policy_components", "preset": "state",
               "overrides": ["algo=gcbc", "task.collect.transitions=250000"]}
    assert suite_title(suite, setting) == ("policy_components\nthe policy as a mixture of K Gaussians (not in the "
                                           "paper)\npreset=state algo=gcbc task.collect.transitions=250000")
    assert suite_title(suite) == "policy_components\nthe policy as a mixture of K Gaussians (not in the paper)"
    table = [{"task": "drawer", "x": 1.0, "mean": 0.4, "std": 0.1, "n": 3, "random": 0.34, "binary_accuracy": None}]
    fig = sweep_figure(suite, table, suite_title(suite, setting))
    assert fig.axes[0].get_title().endswith("preset=state algo=gcbc task.collect.transitions=250000")
    plt.close(fig)
