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
    (["algo=nope"], "unknown algo 'nope'; choose one of: mc_crl, prior_crl, stable_crl"),
    (["task=nope"], "unknown task 'nope'; choose one of: bridge, drawer, "),
    (["data.batch_size=abc"], "data.batch_size=abc:"),
    (["algo.critic_objective=xy"], "expected one of [td, mc]"),
    (["algo.discount=1.5"], "algo.discount: expected a number in (0, 1)"),
    (["data.batch_size=1"], "data.batch_size: expected at least 2"),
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
    for fragment in ("experiment=  bridge | default | paper | smoke", "algo=  mc_crl | prior_crl | stable_crl",
                     "task=  bridge | drawer | pick_place_drawer",
                     "algo.bc_coef: float = 0.05", "data.batch_size: int = 256", "trainer.max_steps: int = "):
        assert fragment in out
    assert help_text() in out


def test_key_value_command_lines_name_every_bad_argument():
    from crl.cli import flag, key_values

    assert key_values(["a=1", "b=x=y"], {"a", "b"}, required=["a"]) == {"a": "1", "b": "x=y"}
    with pytest.raises(ValueError, match=r"unknown or malformed \['c=2', 'oops'\]; missing \['a='\]"):
        key_values(["c=2", "oops"], {"a", "b"}, required=["a"])
    assert flag({"x": "True"}, "x") and not flag({}, "x")
    with pytest.raises(ValueError, match="x: expected true or false, got 'yes'"):
        flag({"x": "yes"}, "x")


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
