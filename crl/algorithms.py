"""Which LightningModule trains each `algo.method`: stable CRL, or one of the baselines."""

from __future__ import annotations

import importlib
from pathlib import Path

from crl.config import Method

_MODULES = {
    Method.stable_crl: "crl.module:StableCRL",
    Method.gcbc: "crl.baselines.gcbc:GCBC",
    Method.gciql: "crl.baselines.gciql:GCIQL",
    Method.wgcsl: "crl.baselines.wgcsl:WGCSL",
    Method.gofar: "crl.baselines.gofar:GoFAR",
}


def module_class(method: Method | str) -> type:
    """The module class of `method` (a `Method` or its name); every one is built by `for_data(cfg, datamodule)`
    and keeps its policy in `.actor`."""
    module, name = _MODULES[Method(method)].split(":")
    return getattr(importlib.import_module(module), name)


def module_from_checkpoint(path: str | Path):
    """The whole trained module of a crl checkpoint (critic and actor, not only the policy that `crl.policy` loads),
    in eval mode on the CPU: for offline probes of what a run learned."""
    from crl.policy import load_checkpoint  # crl.policy imports the networks, not the modules: no cycle either way

    ckpt = load_checkpoint(path)
    hparams = ckpt["hyper_parameters"]
    module = module_class(hparams["config"]["algo"]["method"])(**hparams).eval()
    module.load_state_dict(ckpt["state_dict"])
    return module
