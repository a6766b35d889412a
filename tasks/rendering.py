"""Offscreen MuJoCo rendering on the CPU (EGL + Mesa llvmpipe), shared by every task.

Fast settings (`shadowsize=0`, `offsamples=0`) belong in each scene's `<visual>`; this module owns the GL side.
"""

from __future__ import annotations

import importlib.util

import mujoco  # tasks/__init__.py has chosen the EGL backend


def _load_triton_first() -> None:
    """Mesa's llvmpipe and triton each bring their own LLVM. Importing triton *after* an EGL context exists
    segfaults the process (seen with torch 2.14 / triton 3.8 / Mesa on these machines: a training run that
    renders before torch first imports torch._dynamo dies). Loading triton first is safe, so do it here."""
    if importlib.util.find_spec("triton") is not None:
        import triton  # noqa: F401


def offscreen_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    _load_triton_first()
    return mujoco.Renderer(model, height, width)
