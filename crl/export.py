"""Export a trained policy as a standalone artifact: TorchScript or ONNX, with its metadata beside it.

    python -m crl.export ckpt=runs/r1/checkpoints/last.ckpt format=torchscript|onnx out=policy.pt [sample=false]

The artifact takes uint8 (B, H, W, 3) observation and goal images and returns actions (B, A): scaling,
un-normalisation and clipping are inside it. With `sample=true` it takes a third input, standard-normal noise
(B, N), and returns clip(un-normalise(mean + std * noise)); by default it returns the mean action. N is the
action's size A, or A + 1 for a mixture policy (`algo.actor_components` > 1; the last column picks the component,
`GaussianActor.act`); the metadata's `noise_dim` says which. A mixture's sampled component is drawn at the
checkpoint's `eval.component_temperature`, or at `component_temperature=T`: the program keeps it, and the metadata's
`component_temperature` (and its config's) record it.
`<out>.json` records image size, action space, normalisation, config, training step and version.
`crl.policy.load_policy(out)` runs it without Lightning.
"""

from __future__ import annotations

import json
import os
import sys
import uuid
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

import crl
from crl.policy import ARTIFACT_KIND, CheckpointError, Policy, PolicyHead, load_checkpoint, metadata_path

FORMATS = {"torchscript": ".pt", "onnx": ".onnx"}


class _MeanGraph(nn.Module):
    def __init__(self, head: PolicyHead):
        super().__init__()
        self.head = head

    def forward(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        noise = torch.zeros(obs.shape[0], self.head.actor.noise_dim, device=obs.device)
        return self.head(obs, goal, noise)


class _SampledGraph(_MeanGraph):
    def forward(self, obs: torch.Tensor, goal: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        return self.head(obs, goal, noise)


def _example_inputs(policy: Policy, batch: int, sample: bool) -> tuple[torch.Tensor, ...]:
    rng = np.random.default_rng(0)
    inputs = [torch.from_numpy(np.stack([policy.example_input(rng) for _ in range(batch)])) for _ in range(2)]
    noise = torch.from_numpy(rng.standard_normal((batch, policy.noise_dim)).astype(np.float32))
    return (*inputs, noise) if sample else tuple(inputs)


def _write_torchscript(graph: nn.Module, inputs: tuple, path: Path) -> None:
    with warnings.catch_warnings():  # deprecated in favour of torch.export, but still the portable C++/Python format
        warnings.simplefilter("ignore", FutureWarning)
        program = torch.jit.trace(graph, inputs, check_trace=False)
    program.save(str(path))


def _write_onnx(graph: nn.Module, inputs: tuple, path: Path) -> None:
    names = ["obs", "goal", "noise"][: len(inputs)]
    batch = torch.export.Dim("batch", min=1, max=4096)
    warnings.filterwarnings("ignore", message=r".*The axis name: batch will not be used.*")
    torch.onnx.export(graph, inputs, str(path), input_names=names, output_names=["action"],
                      dynamic_shapes={name: {0: batch} for name in names}, dynamo=True, external_data=False,
                      optimize=True, verbose=False)


def export_policy(ckpt: str | Path, fmt: str, out: str | Path, sample: bool = False,
                  overwrite: bool = False, component_temperature: float | None = None) -> Path:
    """Write `out` and `out.json`; both appear only when complete, and existing files are kept unless asked.
    `component_temperature` (None: the checkpoint's `eval.component_temperature`) is traced into the program."""
    if fmt not in FORMATS:
        raise ValueError(f"format: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    out = Path(out).expanduser()
    meta_out = metadata_path(out)
    for existing in (out, meta_out):
        if existing.exists() and not overwrite:
            raise FileExistsError(f"{existing}: already exists; refusing to overwrite (pass overwrite=true)")
    checkpoint = load_checkpoint(ckpt)
    policy = Policy.from_checkpoint_dict(checkpoint, ckpt, "cpu", sample=sample)
    if component_temperature is not None:
        policy.component_temperature = component_temperature
    head = policy.head.eval()
    graph = (_SampledGraph if sample else _MeanGraph)(head).eval()
    inputs = _example_inputs(policy, 2, sample)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp-{uuid.uuid4().hex[:8]}")
    try:
        with torch.no_grad():
            (_write_torchscript if fmt == "torchscript" else _write_onnx)(graph, inputs, tmp)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    meta = artifact_metadata(fmt, sample, policy, checkpoint, ckpt)
    meta_out.write_text(json.dumps(meta, indent=2))
    return out


def artifact_metadata(fmt: str, sample: bool, policy: Policy, checkpoint: dict, ckpt: str | Path) -> dict[str, Any]:
    head = policy.head
    normalised = not (torch.all(head.action_mean == 0) and torch.all(head.action_std == 1))
    return {
        "kind": ARTIFACT_KIND,
        "format": fmt,
        "version": crl.__version__,
        "torch_version": torch.__version__,
        "observation": policy.observation,
        "obs_shape": list(policy.obs_shape),
        **({"image_size": list(policy.image_size), "image_dtype": "uint8"} if policy.images else {}),
        "inputs": ([f"obs (B, {', '.join(map(str, policy.obs_shape))}) {'uint8' if policy.images else 'float32'}",
                    f"goal (B, {', '.join(map(str, policy.obs_shape))}) {'uint8' if policy.images else 'float32'}"]
                   + ([f"noise (B, {policy.noise_dim}) float32"] if sample else [])),
        "output": "action (B, A) float32",
        "action_dim": policy.action_dim,
        "noise_dim": policy.noise_dim,
        "action_low": head.action_low.tolist(),
        "action_high": head.action_high.tolist(),
        "action_normalization": ({"mean": head.action_mean.tolist(), "std": head.action_std.tolist()}
                                 if normalised else None),
        "sample": sample,
        "policy_std": head.std,
        "policy_components": head.actor.components,
        "component_temperature": policy.component_temperature,
        "training_step": int(checkpoint.get("global_step", -1)),
        "source_checkpoint": str(Path(ckpt).resolve()),
        # the config the program runs under: its evaluation draws at the temperature traced into it
        "config": _with_temperature(checkpoint["hyper_parameters"]["config"], policy.component_temperature),
    }


def _with_temperature(config: dict, temperature: float) -> dict:
    return {**config, "eval": {**(config.get("eval") or {}), "component_temperature": temperature}}


def main(argv: list[str] | None = None) -> int:
    from crl.cli import Arg, Tool

    cli = Tool("python -m crl.export", "A trained policy as a self-contained TorchScript or ONNX file (+ a JSON "
               "metadata file beside it) that runs without this project.", {
        "ckpt": Arg(Path, help="the Lightning checkpoint"),
        "format": Arg(str, choices=tuple(FORMATS), help="the file format"),
        "out": Arg(Path, None, help="the output file (default: the checkpoint's path with .pt or .onnx)"),
        "sample": Arg(bool, False, help="export the sampling policy instead of its mean action"),
        "overwrite": Arg(bool, False, help="replace an existing output file"),
        "component_temperature": Arg(float, None, help="a mixture policy's sampled component drawn from its weights "
                                     "softened to w^(1/T) (default: the checkpoint's eval.component_temperature)"),
    })

    def run(args: dict) -> int:
        out = args["out"] or args["ckpt"].with_suffix(FORMATS[args["format"]])
        path = export_policy(args["ckpt"], args["format"], out, sample=args["sample"], overwrite=args["overwrite"],
                             component_temperature=args["component_temperature"])
        print(f"exported {path} (+ {metadata_path(path).name})")
        return 0

    return cli.main(argv, run, errors=(CheckpointError, ValueError, FileExistsError))


if __name__ == "__main__":
    sys.exit(main())
