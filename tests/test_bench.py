"""crl.bench: the speed grid's cells, its argument errors, and one timed step end to end on the smoke networks."""

import json

import pytest

from crl.bench import main
from crl.bench.speed import grid
from crl.config import ConfigError


def test_speed_grids():
    full = grid("full")
    assert len(full) == 8 and set(full) == {(n, b, p) for n in ("default", "paper") for b in (256, 2048)
                                            for p in (48, 128)}
    assert set(grid("cpu")) == set(full) - {("paper", 2048, 128)}  # the cell that needs more than 24 GiB
    assert grid("small") == [("default", 256, 48), ("paper", 256, 48)]
    with pytest.raises(ConfigError, match="bench.grid: expected full, cpu or small"):
        grid("huge")


@pytest.mark.parametrize("args, message", [
    (["suite=fastest"], "suite: expected one of step, speed, pieces, precision, profile, comparison, ablation, "
                        "batch_size, repr_dim, init_range, dataset_size, policy_components, bc_coef, got "
                        "'fastest'"),
    (["bench.steps=many"], "bench.steps: expected an integer"),
    (["bench.steps="], "bench.steps: expected bench.steps=<value>"),
])
def test_bad_arguments_exit_2_with_one_line(args, message, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_one_configuration_prints_and_writes_its_timings(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["experiment=smoke", "bench.steps=2", "bench.warmup=1", f"bench.out={out}"]) == 0
    printed = capsys.readouterr().out
    assert "full loop" in printed and "bare eager reference" in printed and "machine: matmul" in printed
    result = json.loads(out.read_text())["result"]
    assert result["full_ms"] > 0 and result["reference_ms"] > 0 and 0 <= result["outside_share"] < 1
    # the smoke batch: 16 x (observation, next observation, goal) 48 px uint8 frames, and the rest
    assert result["data_ms"] > 0 and result["batch_megabytes"] >= 16 * 3 * 48 * 48 * 3 / 1e6
    assert "ms in one process" in printed


def test_a_baselines_configuration_times_the_baselines_own_step(monkeypatch, tmp_path, capsys):
    from crl.baselines.gcbc import GCBC

    steps = []
    original = GCBC.training_step
    monkeypatch.setattr(GCBC, "training_step", lambda self, *a: (steps.append(1), original(self, *a))[1])
    out = tmp_path / "bench.json"
    assert main(["experiment=smoke", "algo=gcbc", "bench.steps=2", "bench.warmup=1", f"bench.out={out}"]) == 0
    printed = capsys.readouterr().out
    assert len(steps) >= 3 and "method=gcbc" in printed and "no bare eager reference" in printed
    result = json.loads(out.read_text())["result"]
    assert result["full_ms"] > 0 and result["reference_ms"] is None  # the bare reference is stable CRL's step


@pytest.mark.parametrize("suite", ["speed", "pieces", "precision"])
def test_stable_crl_suites_refuse_a_baseline_in_one_line(suite, capsys):
    assert main([f"suite={suite}", "experiment=smoke", "algo=gcbc"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"error: algo.method: suite={suite} measures stable CRL's step, got 'gcbc'; time a baseline's "
                   "training loop with python -m crl.bench algo=gcbc (no suite=)")


def test_a_mixture_policys_configuration_times_its_loop_without_the_papers_bare_reference(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["experiment=smoke", "algo.actor_components=3", "bench.steps=2", "bench.warmup=1",
                 f"bench.out={out}"]) == 0
    assert "no bare eager reference (it is the paper's stable CRL step)" in capsys.readouterr().out
    result = json.loads(out.read_text())["result"]
    assert result["full_ms"] > 0 and result["reference_ms"] is None


@pytest.mark.parametrize("suite", ["speed", "pieces", "precision"])
def test_stable_crl_suites_refuse_a_mixture_policy_in_one_line(suite, capsys):
    assert main([f"suite={suite}", "experiment=smoke", "algo.actor_components=3"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"error: algo.actor_components: suite={suite} measures the paper's one-Gaussian policy, got 3; time a "
        "mixture policy's training loop with python -m crl.bench algo.actor_components=3 (no suite=)")


def test_out_of_range_counts_and_a_missing_latency_file_are_one_line_errors(tmp_path, capsys):
    assert main(["bench.steps=0"]) == 2
    assert capsys.readouterr().err.strip() == "error: bench.steps: expected int >= 1, got 0"
    assert main([f"latency={tmp_path / 'none.onnx'}"]) == 2
    assert "is not a file (expected a .ckpt, .pt or .onnx policy)" in capsys.readouterr().err


def test_the_precision_check_compares_fp32_and_bf16_critic_gradients_per_tensor(reach_dataset, tmp_path, capsys):
    out = tmp_path / "precision.json"
    assert main(["suite=precision", "experiment=smoke", f"data.path={reach_dataset}", "bench.steps=1",
                 f"bench.out={out}"]) == 0
    assert "device: cpu" in capsys.readouterr().out
    result = json.loads(out.read_text())["result"]
    assert result["config"]["device"] == "cpu"
    for stage in ("init", "after_1_fp32_steps"):
        report = result[stage]
        # the critic loss is computed in fp32 under autocast too, from logits of fp32 heads: bf16 rounds only inside
        assert report["loss_bf16"] == pytest.approx(report["loss_fp32"], rel=1e-3)
        names = [row["tensor"] for row in report["params"]]
        assert "encoder.net.0.weight" in names and all(-1 <= row["cos"] <= 1 for row in report["params"])
        assert all(0 <= row["grad_common"] <= 1 + 1e-9 for row in report["activations"])
