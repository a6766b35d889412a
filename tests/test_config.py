"""Config composition and the CLI's errors: one line naming the key, valid choices, exit code 2, nothing written."""

import pytest

from crl.config import ConfigError, help_text, load_config
from crl.train import main


def test_defaults_are_the_papers_choices():
    cfg = load_config(["experiment=paper"])
    a = cfg.algo
    assert (a.critic_objective.value, a.discount, a.bc_coef, a.repr_dim, a.twin_critics) == ("td", 0.99, 0.05, 16, True)
    assert (a.mlp_width, a.mlp_depth, a.layernorm, a.critic_final_init) == (1024, 4, True, 1e-12)
    assert (a.augment_prob, a.augment_pad, a.policy_std, a.target_tau) == (0.5, 4, 0.15, 0.005)
    assert (cfg.data.batch_size, cfg.data.goal_discount, cfg.data.val_fraction) == (2048, 0.99, 0.05)


def test_composition_order_group_then_experiment_then_overrides():
    cfg = load_config(["algo=prior_crl", "experiment=default", "algo.mlp_depth=3", "data.goal_sampling=uniform"])
    assert cfg.algo.name == "prior_crl" and cfg.algo.layernorm is False
    assert cfg.algo.mlp_width == 256  # from the experiment
    assert cfg.algo.mlp_depth == 3  # command line wins
    assert cfg.data.goal_sampling.value == "uniform"
    assert load_config(["algo.discount=0.9"]).data.goal_discount == 0.9  # interpolated


def test_values_are_parsed_as_yaml():
    cfg = load_config(["algo.cnn_channels=[16,32,32]", "algo.critic_final_init=null", "run_dir=runs/x"])
    assert list(cfg.algo.cnn_channels) == [16, 32, 32]
    assert cfg.algo.critic_final_init is None


@pytest.mark.parametrize("args, message", [
    (["algo.mlp_widht=3"], "unknown key 'algo.mlp_widht' (did you mean 'mlp_width'?); valid keys at algo:"),
    (["bogus=1"], "unknown key 'bogus'; valid keys at the top level:"),
    (["algo=nope"], "unknown algo 'nope'; choose one of: gcbc, gciql, gofar, mc_crl, prior_crl, stable_crl, wgcsl"),
    (["task=nope"], "unknown task 'nope'; choose one of: bridge, drawer, "),
    (["data.batch_size=abc"], "data.batch_size=abc:"),
    (["algo.critic_objective=xy"], "expected one of [td, mc]"),
    (["algo.discount=1.5"], "algo.discount: expected a number in (0, 1)"),
    (["data.batch_size=1"], "data.batch_size: expected at least 2"),
    (["algo.actor_ema=1.0"], "algo.actor_ema: expected a decay in [0, 1) (0 = no moving average)"),
    (["algo.actor_components=0"], "algo.actor_components: expected a positive number of Gaussians"),
    (["no_equals_sign"], "not of the form key=value"),
])
def test_config_errors_name_the_key(args, message):
    with pytest.raises(ConfigError) as info:
        load_config(args)
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_cli_error_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys):
    run_dir = tmp_path / "run"
    assert main(["algo.mlp_widht=3", f"run_dir={run_dir}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: unknown key 'algo.mlp_widht'") and "\n" not in err
    assert not run_dir.exists()


def test_help_lists_groups_options_and_keys(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for fragment in ("experiment=  bridge | default | paper | smoke",
                     "algo=  gcbc | gciql | gofar | mc_crl | prior_crl | stable_crl | wgcsl",
                     "task=  bridge | drawer | ogbench | pick_place_drawer",
                     "algo.bc_coef: float = 0.05", "data.batch_size: int = 256", "trainer.max_steps: int = "):
        assert fragment in out
    assert help_text() in out


def test_the_tools_command_line_is_typed_strict_and_ranged():
    from pathlib import Path

    from crl.cli import Arg, Tool, UsageError

    tool = Tool("python -m t", "A tool.", {"out": Arg(Path, help="where"), "n": Arg(int, 3, min=1, help="how many"),
                                           "x": Arg(float, 0.5), "on": Arg(bool, False),
                                           "mode": Arg(str, "a", choices=("a", "b"))})
    assert tool.parse(["out=~/d", "n=7", "on=TRUE"]) == {"out": Path("~/d").expanduser(), "n": 7, "x": 0.5,
                                                         "on": True, "mode": "a"}
    for argv, message in [(["n=2"], r"^missing out= \(python -m t --help lists the keys\)$"),
                          (["out=d", "n=abc"], r"^n: expected an integer, got 'abc'$"),
                          (["out=d", "n=0"], r"^n: expected int >= 1, got 0$"),
                          (["out=d", "x=fast"], r"^x: expected a number, got 'fast'$"),
                          (["out=d", "on=ture"], r"^on: expected true or false, got 'ture'$"),
                          (["out=d", "mode=c"], r"^mode: expected one of a, b, got 'c'$"),
                          (["out=d", "bogus=1"], r"^bogus: unknown key; keys: out, n, x, on, mode$"),
                          (["out=d", "oops"], r"^'oops': expected key=value"),
                          (["out="], r"^out: expected a value after 'out='$")]:
        with pytest.raises(UsageError, match=message):
            tool.parse(argv)
    help_text = tool.help()
    assert help_text.startswith("usage: python -m t out=<path> [key=value ...]")
    assert "n=<int >= 1>" in help_text and "how many (default: 3)" in help_text and "where (required)" in help_text


def test_a_tools_passthrough_keys_are_handed_on_in_order_and_not_parsed():
    from crl.cli import OVERRIDES, Arg, Tool, UsageError

    tool = Tool("python -m t", "A tool.", {"task": Arg(str), "n": Arg(int, 3)}, passthrough="task.",
                passthrough_help="the task's config")
    assert tool.parse(["task=drawer", "task.options.k=2", "n=4", "task.obs=state"]) == {
        "task": "drawer", "n": 4, OVERRIDES: ["task.options.k=2", "task.obs=state"]}
    assert tool.parse(["task=drawer"])[OVERRIDES] == []
    with pytest.raises(UsageError, match=r"^task\.: unknown key; keys: task, n, task\.<key>$"):
        tool.parse(["task=drawer", "task.=1"])
    with pytest.raises(UsageError, match=r"^algo\.lr: unknown key"):
        tool.parse(["task=drawer", "algo.lr=1"])
    assert "task.<key>=<value>" in tool.help() and "the task's config" in tool.help()
    assert OVERRIDES not in Tool("python -m t", "A tool.", {"n": Arg(int, 3)}).parse(["n=1"])


@pytest.mark.parametrize("module", ["tasks.collect", "tasks.oracle", "tasks.report", "real_eval.synth",
                                    "real_eval.convert", "real_eval.offline", "real_eval.replay", "real_eval.run",
                                    "crl.export", "crl.data.verify"])
def test_every_tool_answers_help_and_gives_one_line_errors_with_exit_2(module, capsys):
    import importlib

    main = importlib.import_module(module).main
    assert main(["--help"]) == 0
    assert capsys.readouterr().out.startswith(f"usage: python -m {module}")
    assert main(["no_such_key=1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: no_such_key: unknown key") and len(err.strip().splitlines()) == 1


def test_an_experiment_can_be_a_users_own_file(tmp_path):
    mine = tmp_path / "my_run.yaml"
    mine.write_text("defaults:\n  task: reach\ndata:\n  batch_size: 64\n")
    cfg = load_config([f"experiment={mine}", "seed=3"])
    assert cfg.task.name == "reach" and cfg.data.batch_size == 64 and cfg.seed == 3
    assert cfg.experiment == "my_run"
    with pytest.raises(ConfigError, match=r"experiment: .*missing.yaml is not a file"):
        load_config([f"experiment={tmp_path / 'missing.yaml'}"])


def test_help_and_cfg_show_the_effective_config_and_write_nothing(tmp_path, capsys, monkeypatch):
    from crl.train import main

    monkeypatch.chdir(tmp_path)
    assert main(["--help"]) == 0
    text = capsys.readouterr().out
    assert "task.name: str = drawer" in text and "data.batch_size: int = 256" in text  # the default experiment
    assert main(["experiment=paper", "--help"]) == 0
    text = capsys.readouterr().out
    assert "data.batch_size: int = 2048" in text and "trainer.max_steps: int = 300000" in text
    assert main(["experiment=paper", "seed=4", "--cfg"]) == 0
    shown = capsys.readouterr().out
    import yaml

    composed = yaml.safe_load(shown)
    assert composed["seed"] == 4 and composed["data"]["batch_size"] == 2048 and composed["task"]["name"] == "drawer"
    assert list(tmp_path.iterdir()) == []  # nothing written
    assert main(["algo=nope", "--cfg"]) == 2
