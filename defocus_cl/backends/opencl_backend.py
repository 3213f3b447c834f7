"""OpenCL backend (placeholder registration until the kernels land)."""
from __future__ import annotations

from .base import register


def _probe():
    return "the OpenCL backend is not built yet"


def _factory(**kw):
    raise RuntimeError("not yet")


register("opencl", _factory, _probe)
