"""Exported policies (TorchScript, ONNX) reproduce the trained module's actions and load without Lightning."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from crl.data.format import open_dataset
from crl.export import export_policy
from crl.export import main as export_main
from crl.policy import CheckpointError, load_policy
from crl.train import main as train_main


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, reach_dataset):
    """A 5-step run trained on normalised actions, so un-normalisation is part of what is checked."""
    run = tmp_path_factory.mktemp("export") / "run"
    assert train_main(["experiment=smoke", f"data.path={reach_dataset}", f"run_dir={run}", "logger=none",
                       "trainer.max_steps=5", "data.normalize_actions=true", "algo.actor_final_init=0.5"]) == 0
    return run / "checkpoints/last.ckpt"


def expected_actions(ckpt, obs, goal, noise):
    """The Lightning module's own computation, written out: clip((mu + std * noise) * sigma_a + mu_a)."""
    from crl.module import StableCRL

    module = StableCRL.load_from_checkpoint(ckpt, map_location="cpu", weights_only=True).eval()
    with torch.no_grad():
        to_img = lambda x: torch.from_numpy(x).permute(0, 3, 1, 2).float() / 255  # noqa: E731
        mean = module.actor(to_img(obs), to_img(goal))
        action = (mean + module.algo.policy_std * torch.from_numpy(noise)) * module.action_std + module.action_mean
        low, high = torch.tensor(module.hparams.action_low), torch.tensor(module.hparams.action_high)
        return torch.clamp(action, low, high).numpy()


def inputs(kind, n, reach_dataset):
    if kind == "random":
        rng = np.random.default_rng(n)
        return [rng.integers(0, 256, (n, 48, 48, 3), dtype=np.uint8) for _ in range(2)]
    ds = open_dataset(reach_dataset)  # real task frames: observations and later frames as goals
    return [np.array(ds.image[:n]), np.array(ds.image[5:5 + n])]


@pytest.mark.parametrize("fmt, suffix", [("torchscript", ".pt"), ("onnx", ".onnx")])
def test_exported_mean_policy_matches_the_module(checkpoint, reach_dataset, tmp_path, fmt, suffix):
    out = export_policy(checkpoint, fmt, tmp_path / f"policy{suffix}")
    policy = load_policy(out)
    assert not policy.sample
    for kind in ("random", "real"):
        for n in (1, 7):
            obs, goal = inputs(kind, n, reach_dataset)
            expected = expected_actions(checkpoint, obs, goal, np.zeros((n, 2), np.float32))
            np.testing.assert_allclose(policy.select_action(obs, goal), expected, atol=1e-5, rtol=0)
    np.testing.assert_allclose(policy.select_action(obs[0], goal[0]), expected[0], atol=1e-5, rtol=0)


@pytest.mark.parametrize("fmt, suffix", [("torchscript", ".pt"), ("onnx", ".onnx")])
def test_exported_sampling_policy_uses_the_given_noise(checkpoint, reach_dataset, tmp_path, fmt, suffix):
    out = export_policy(checkpoint, fmt, tmp_path / f"policy{suffix}", sample=True)
    obs, goal = inputs("real", 4, reach_dataset)
    noise = np.random.default_rng(0).standard_normal((4, 2)).astype(np.float32)
    policy = load_policy(out)
    assert policy.sample
    np.testing.assert_allclose(policy._run(obs, goal, noise), expected_actions(checkpoint, obs, goal, noise),
                               atol=1e-5, rtol=0)
    a, b = policy.select_action(obs, goal), policy.select_action(obs, goal)
    assert not np.allclose(a, b)  # fresh noise each call
    policy.reset(seed=3)
    first = policy.select_action(obs, goal)
    policy.reset(seed=3)
    np.testing.assert_array_equal(first, policy.select_action(obs, goal))  # seeded


def test_checkpoint_policy_matches_the_module(checkpoint, reach_dataset):
    obs, goal = inputs("real", 3, reach_dataset)
    policy = load_policy(checkpoint, sample=False)
    np.testing.assert_allclose(policy.select_action(obs, goal),
                               expected_actions(checkpoint, obs, goal, np.zeros((3, 2), np.float32)), atol=1e-6)


def test_metadata_describes_the_artifact(checkpoint, tmp_path):
    out = export_policy(checkpoint, "onnx", tmp_path / "policy.onnx")
    meta = json.loads((tmp_path / "policy.onnx.json").read_text())
    assert meta["kind"] == "stable_crl_policy" and meta["format"] == "onnx" and meta["sample"] is False
    assert meta["image_size"] == [48, 48] and meta["action_dim"] == 2 and meta["training_step"] == 5
    assert meta["action_low"] == [-1.0, -1.0] and meta["action_high"] == [1.0, 1.0]
    assert len(meta["action_normalization"]["mean"]) == 2 and meta["config"]["task"]["name"] == "reach"
    assert out.stat().st_size > 0


def test_loading_needs_no_lightning(checkpoint, tmp_path):
    exported = [export_policy(checkpoint, fmt, tmp_path / f"p{sfx}") for fmt, sfx in (("torchscript", ".pt"),
                                                                                         ("onnx", ".onnx"))]
    code = ("import sys, numpy as np; from crl.policy import load_policy; "
            f"paths = {[str(p) for p in [*exported, checkpoint]]!r}; "
            "x = np.zeros((48, 48, 3), np.uint8); "
            "[load_policy(p).select_action(x, x) for p in paths]; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('lightning', 'pytorch_lightning')]; "
            "print(bad); sys.exit(1 if bad else 0)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def test_bad_files_give_clear_errors(checkpoint, tmp_path):
    corrupt = tmp_path / "corrupt.ckpt"
    corrupt.write_bytes(b"\x00garbage")
    with pytest.raises(CheckpointError, match="not a loadable checkpoint"):
        load_policy(corrupt)
    other = tmp_path / "other.ckpt"
    torch.save({"state_dict": {}, "hyper_parameters": {"kind": "gc_iql"}}, other)
    with pytest.raises(CheckpointError, match="not a stable_crl checkpoint"):
        load_policy(other)
    hostile = tmp_path / "hostile.ckpt"
    torch.save({"state_dict": {}, "hyper_parameters": {"kind": "stable_crl"}, "x": Exploit()}, hostile)
    with pytest.raises(CheckpointError, match="not a loadable checkpoint"):
        load_policy(hostile)  # weights_only refuses the object; its __reduce__ never runs
    assert not (tmp_path / "pwned").exists()
    exported = export_policy(checkpoint, "torchscript", tmp_path / "p.pt")
    (tmp_path / "p.pt.json").unlink()
    with pytest.raises(CheckpointError, match=r"p\.pt\.json: missing"):
        load_policy(exported)


class Exploit:
    def __reduce__(self):
        import pathlib

        return (pathlib.Path.touch, (pathlib.Path(__file__).parent / "pwned",))


def test_export_cli_refuses_to_overwrite_and_bad_arguments(checkpoint, tmp_path, capsys):
    out = tmp_path / "p.onnx"
    assert export_main([f"ckpt={checkpoint}", "format=onnx", f"out={out}"]) == 0
    before = out.read_bytes()
    assert export_main([f"ckpt={checkpoint}", "format=onnx", f"out={out}"]) == 2
    assert "refusing to overwrite" in capsys.readouterr().err
    assert out.read_bytes() == before
    assert export_main([f"ckpt={checkpoint}", "format=tflite", f"out={tmp_path / 'x'}"]) == 2
    assert "format: expected one of torchscript, onnx" in capsys.readouterr().err
    assert export_main([f"ckpt={checkpoint}", "formt=onnx"]) == 2
    assert "formt: unknown key" in capsys.readouterr().err


def test_evaluate_accepts_exported_artifacts(checkpoint, tmp_path):
    from crl.evaluate import main as evaluate_main

    out = export_policy(checkpoint, "onnx", tmp_path / "p.onnx", sample=True)
    assert evaluate_main([f"ckpt={out}", f"out={tmp_path / 'eval'}", "eval.num_goals=2"]) == 0
    report = json.loads((tmp_path / "eval/eval.json").read_text())
    assert report["num_goals"] == 2


def test_sampling_from_a_mean_only_artifact_is_refused(checkpoint, tmp_path, capsys):
    from crl.evaluate import main as evaluate_main

    out = export_policy(checkpoint, "torchscript", tmp_path / "p.pt")
    with pytest.raises(CheckpointError, match="re-export with sample=true"):
        load_policy(out, sample=True)
    assert evaluate_main([f"ckpt={out}", "eval.actions=sample", f"out={tmp_path / 'e'}"]) == 2
    assert "re-export with sample=true" in capsys.readouterr().err


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
@pytest.mark.parametrize("perf", ["fp32", "fast"])  # fast: bf16 autocast where the GPU has it (Ampere on)
def test_a_run_trained_on_a_gpu_gives_the_same_actions_on_the_cpu_and_exported(reach_dataset, tmp_path, perf):
    """Train on a GPU, act on a robot's CPU: the checkpoint's tensors come back to the CPU, and the policy there,
    the policy on the GPU and the exported program agree with the module's own computation."""
    run = tmp_path / "run"
    assert train_main(["experiment=smoke", f"data.path={reach_dataset}", f"run_dir={run}", "logger=none",
                       "trainer.max_steps=5", "trainer.accelerator=gpu", f"perf={perf}", "eval.workers=1",
                       "algo.actor_final_init=0.5"]) == 0
    ckpt = run / "checkpoints/last.ckpt"
    obs, goal = inputs("real", 4, reach_dataset)
    expected = expected_actions(ckpt, obs, goal, np.zeros((4, 2), np.float32))
    np.testing.assert_allclose(load_policy(ckpt, sample=False).select_action(obs, goal), expected, atol=1e-6)
    on_gpu = load_policy(ckpt, device="cuda", sample=False)
    assert on_gpu.device.type == "cuda"
    np.testing.assert_allclose(on_gpu.select_action(obs, goal), expected, atol=1e-4)  # TF32 convolutions there
    exported = load_policy(export_policy(ckpt, "torchscript", tmp_path / "policy.pt"))
    np.testing.assert_allclose(exported.select_action(obs, goal), expected, atol=1e-5)


@pytest.fixture(scope="module")
def mixture_checkpoint(tmp_path_factory, reach_dataset):
    """GCBC with a three-Gaussian policy head; a wide final init, so that the components' means and weights differ."""
    run = tmp_path_factory.mktemp("export-mixture") / "run"
    assert train_main(["experiment=smoke", "algo=gcbc", "algo.actor_components=3", f"data.path={reach_dataset}",
                       f"run_dir={run}", "logger=none", "trainer.max_steps=5", "data.normalize_actions=true",
                       "algo.actor_final_init=0.5", "eval.random_baseline=false"]) == 0
    return run / "checkpoints/last.ckpt"


@pytest.mark.parametrize("fmt, suffix", [("torchscript", ".pt"), ("onnx", ".onnx")])
def test_an_exported_mixture_policy_takes_one_more_noise_column_and_picks_the_modules_component(
        mixture_checkpoint, reach_dataset, tmp_path, fmt, suffix):
    from crl.baselines.gcbc import GCBC

    module = GCBC.load_from_checkpoint(mixture_checkpoint, map_location="cpu", weights_only=True).eval()
    obs, goal = inputs("real", 6, reach_dataset)
    noise = np.random.default_rng(1).standard_normal((6, 3)).astype(np.float32)
    noise[:, 2] = [0.0, 0.2, 0.6, 1.0, 1.6, 2.5]  # a spread of component draws
    with torch.no_grad():
        to_img = lambda x: torch.from_numpy(x).permute(0, 3, 1, 2).float() / 255  # noqa: E731
        params = module.actor(to_img(obs), to_img(goal))
        low, high = torch.tensor(module.hparams.action_low), torch.tensor(module.hparams.action_high)
        expected = lambda z: torch.clamp(module.actor.act(params, torch.from_numpy(z)) * module.action_std  # noqa: E731
                                         + module.action_mean, low, high).numpy()
        assert len({tuple(a) for a in module.actor.act(params, torch.from_numpy(noise * [0, 0, 1])).tolist()}) > 1
    sampled = load_policy(export_policy(mixture_checkpoint, fmt, tmp_path / f"s{suffix}", sample=True))
    assert sampled.noise_dim == 3 and json.loads((tmp_path / f"s{suffix}.json").read_text())["policy_components"] == 3
    np.testing.assert_allclose(sampled._run(obs, goal, noise), expected(noise), atol=1e-5, rtol=0)
    mean_only = load_policy(export_policy(mixture_checkpoint, fmt, tmp_path / f"m{suffix}"))
    np.testing.assert_allclose(mean_only.select_action(obs, goal), expected(np.zeros_like(noise)), atol=1e-5, rtol=0)
    eager = load_policy(mixture_checkpoint, sample=True)
    np.testing.assert_allclose(eager._run(obs, goal, noise), expected(noise), atol=1e-5, rtol=0)
    assert eager.select_action(obs, goal).shape == (6, 2)


@pytest.mark.parametrize("fmt, suffix", [("torchscript", ".pt"), ("onnx", ".onnx")])
def test_an_export_keeps_the_component_temperature_it_was_given(mixture_checkpoint, reach_dataset, tmp_path, fmt,
                                                                 suffix, capsys):
    from crl.evaluate import main as evaluate_main

    obs, goal = inputs("real", 6, reach_dataset)
    noise = np.random.default_rng(1).standard_normal((6, 3)).astype(np.float32)
    noise[:, 2] = [0.0, 0.2, 0.6, 1.0, 1.6, 2.5]
    eager = load_policy(mixture_checkpoint, sample=True)
    learnt = eager._run(obs, goal, noise)
    eager.component_temperature = 3.0
    softened = eager._run(obs, goal, noise)
    assert not np.allclose(softened, learnt)  # some draw lands on another component
    np.testing.assert_array_equal(softened[0], learnt[0])  # zero noise: the likeliest component at any T
    out = export_policy(mixture_checkpoint, fmt, tmp_path / f"t{suffix}", sample=True, component_temperature=3.0)
    meta = json.loads((tmp_path / f"t{suffix}.json").read_text())
    assert meta["component_temperature"] == 3.0 and meta["config"]["eval"]["component_temperature"] == 3.0
    exported = load_policy(out)
    np.testing.assert_allclose(exported._run(obs, goal, noise), softened, atol=1e-5, rtol=0)
    assert evaluate_main([f"ckpt={out}", f"out={tmp_path / 'e'}", "eval.num_goals=2", "eval.workers=1"]) == 0
    assert json.loads((tmp_path / "e/eval.json").read_text())["component_temperature"] == 3.0
    # the program cannot draw at another temperature: one error naming the file, nothing written
    assert evaluate_main([f"ckpt={out}", f"out={tmp_path / 'f'}", "eval.component_temperature=2"]) == 2
    assert f"{out}: exported with component_temperature=3, asked for 2" in capsys.readouterr().err
    assert not (tmp_path / "f").exists()


def test_evaluate_draws_a_checkpoints_mixture_at_the_asked_temperature(mixture_checkpoint, tmp_path, capsys):
    from crl.evaluate import main as evaluate_main

    assert evaluate_main([f"ckpt={mixture_checkpoint}", f"out={tmp_path / 'e'}", "eval.num_goals=2",
                          "eval.workers=2", "eval.component_temperature=inf", "eval.random_baseline=false"]) == 0
    assert json.loads((tmp_path / "e/eval.json").read_text())["component_temperature"] == float("inf")
    assert evaluate_main([f"ckpt={mixture_checkpoint}", f"out={tmp_path / 'f'}",
                          "eval.component_temperature=0"]) == 2
    assert "eval.component_temperature" in capsys.readouterr().err
    assert export_main([f"ckpt={mixture_checkpoint}", "format=torchscript", f"out={tmp_path / 'p.pt'}",
                        "component_temperature=-1"]) == 2
    assert "component_temperature: expected a positive number" in capsys.readouterr().err
    assert not (tmp_path / "p.pt").exists()
