"""The API's default backend is ``"auto"`` (as the command line's): OpenCL where a device
exists, else NumPy with the one-line notice (docs/design.md §4)."""
from __future__ import annotations

import inspect
import os
import tempfile

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl.backends.numpy_backend import NumpyBackend

from conftest import require_module


def _scene():
    fg = np.zeros((12, 14, 4))
    fg[:, :7] = [0.5, 0.4, 0.3, 1.0]
    return dc.Scene([dc.Layer(fg, coc=-1.5, name="fg"), dc.Layer(np.ones((12, 14, 4)), coc=2.0, name="bg")])


@pytest.mark.parametrize("fn", [dc.render, dc.blur, dc.plan, dc.render_to_file])
def test_every_entry_point_defaults_to_auto(fn):
    params = inspect.signature(fn).parameters
    if "backend" in params:
        assert params["backend"].default == "auto"
    else:  # render_to_file passes render's options on; its body decides the default
        assert "options" in params and "auto" in inspect.getsource(fn)


class StandIn(NumpyBackend):
    """Where "opencl" is this, ``auto`` picks it: a device that exists."""

    name = "opencl"
    used = 0

    def upload(self, rgba):
        StandIn.used += 1
        return super().upload(rgba)


@pytest.fixture
def stand_in_device():
    StandIn.used = 0
    dc.register_backend("opencl", lambda **kw: StandIn())
    yield StandIn
    dc.unregister_backend("opencl")


def test_without_a_backend_argument_the_device_is_used(stand_in_device, capsys):
    sc = _scene()
    dc.render(sc)
    assert stand_in_device.used > 0
    assert dc.plan(sc).backend == "opencl"
    n = stand_in_device.used
    dc.blur(np.ones((8, 8)), 1.0)
    assert stand_in_device.used > n
    require_module("OpenImageIO")
    n = stand_in_device.used
    dc.render_to_file(sc, os.path.join(tempfile.mkdtemp(), "o.exr"))
    assert stand_in_device.used > n
    assert "fell back" not in capsys.readouterr().err


def test_without_a_device_numpy_with_one_notice(no_opencl_platform, capsys):
    out = dc.render(_scene())
    assert out.dtype == np.float64
    assert dc.blur(np.ones((8, 8)), 1.0).dtype == np.float64
    err = capsys.readouterr().err
    assert err.count("backend='auto' fell back to NumPy") == 1


def test_with_opencl_the_default_render_is_float32():
    from conftest import require_opencl
    require_opencl()
    assert dc.render(_scene()).dtype == np.float32
    assert dc.render(_scene(), backend="numpy").dtype == np.float64
