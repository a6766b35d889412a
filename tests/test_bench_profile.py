"""`python -m crl.bench suite=profile`: a step's operators summed into the kinds of work they are."""

import json
from types import SimpleNamespace

import pytest

from crl.bench import main
from crl.bench.profile import breakdown, kind_of


@pytest.mark.parametrize("name, kind", [
    ("aten::mkldnn_convolution", "convolution forward"),
    ("aten::cudnn_convolution", "convolution forward"),
    ("aten::convolution_backward", "convolution backward"),
    ("autograd::engine::evaluate_function: ConvolutionBackward0", "convolution backward"),
    ("aten::addmm", "matrix products (MLPs, logits)"),
    ("aten::mm", "matrix products (MLPs, logits)"),
    ("aten::copy_", "copies and dtype casts"),
    ("aten::_to_copy", "copies and dtype casts"),
    ("aten::to", "copies and dtype casts"),
    ("aten::topk", "other"),  # not a copy: "to" must be the whole name
    ("aten::cat", "concatenate, pad, gather (stacking, random crop)"),
    ("aten::replication_pad2d", "concatenate, pad, gather (stacking, random crop)"),
    ("aten::index", "concatenate, pad, gather (stacking, random crop)"),
    ("aten::native_layer_norm_backward", "normalisation"),
    ("aten::_fused_adam_", "optimiser and Polyak update"),
    ("Optimizer.step#Adam.step", "optimiser and Polyak update"),
    ("aten::lerp_", "optimiser and Polyak update"),
    ("enumerate(DataLoader)#_SingleProcessDataLoaderIter.__next__", "data loading"),
    ("aten::clamp_min", "activations and other elementwise"),
    ("aten::threshold_backward", "activations and other elementwise"),
    ("aten::sqrt", "activations and other elementwise"),
    ("aten::randn", "other"),
])
def test_operators_are_sorted_into_kinds_of_work(name, kind):
    assert kind_of(name) == kind


def _event(key, cpu_us, device_us=0.0, count=1):
    return SimpleNamespace(key=key, self_cpu_time_total=cpu_us, self_device_time_total=device_us, count=count)


def test_the_breakdown_sums_self_time_per_kind_per_step():
    events = [_event("aten::mkldnn_convolution", 3000, count=6), _event("aten::convolution_backward", 5000, count=4),
              _event("aten::addmm", 1500, count=10), _event("aten::cudnn_convolution", 500, count=2),
              _event("aten::randn", 0, count=2)]
    result = breakdown(events, steps=2)
    assert result["ms"] == pytest.approx(5.0)  # 10 000 us over 2 steps
    kinds = {row["kind"]: row for row in result["kinds"]}
    assert kinds["convolution backward"]["ms"] == pytest.approx(2.5)
    assert kinds["convolution forward"]["ms"] == pytest.approx(1.75)  # mkldnn and cudnn together
    assert kinds["convolution forward"]["share"] == pytest.approx(0.35)
    assert [row["kind"] for row in result["kinds"]][:3] == ["convolution backward", "convolution forward",
                                                             "matrix products (MLPs, logits)"]
    assert sum(row["share"] for row in result["kinds"]) == pytest.approx(1.0)
    assert result["top"][0] == {"op": "aten::convolution_backward", "kind": "convolution backward", "ms": 2.5,
                                "calls": 2.0}
    on_device = breakdown([_event("aten::mm", 10, device_us=400), _event("aten::copy_", 90, device_us=100)], 1,
                          device=True)
    assert on_device["ms"] == pytest.approx(0.5) and on_device["kinds"][0]["kind"].startswith("matrix")


def test_the_profile_suite_runs_the_training_loop_and_prints_its_kinds(tmp_path, capsys):
    out = tmp_path / "profile.json"
    assert main(["suite=profile", "experiment=smoke", "bench.steps=2", "bench.warmup=1", f"bench.out={out}"]) == 0
    printed = capsys.readouterr().out
    assert "| kind of work | ms/step | share |" in printed and "| convolution forward |" in printed
    result = json.loads(out.read_text())["result"]
    kinds = {row["kind"]: row for row in result["kinds"]}
    # an image step: convolutions both ways, the MLPs, Adam, and the two batches fetched from the DataLoader
    for kind in ("convolution forward", "convolution backward", "matrix products (MLPs, logits)",
                 "optimiser and Polyak update", "data loading"):
        assert kinds[kind]["ms"] > 0, kind
    assert sum(row["share"] for row in result["kinds"]) == pytest.approx(1.0)
    assert result["step_ms"] > 0 and len(result["top"]) == 10
