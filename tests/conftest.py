"""Shared fixtures: one suite run against every backend, NumPy float64 as the oracle.

``backend`` is parametrised over ``"numpy"`` and ``"opencl"``.  With
``CI=true`` a missing OpenCL device is a failure, never a skip.  The OpenCL
platform and device are printed in the pytest header.
"""
from __future__ import annotations

import os

import numpy as np
import pytest

IN_CI = os.environ.get("CI", "").lower() == "true"

#: the one tolerance table: relative L2 against float64, by backend
REL_L2 = {"numpy": 1e-12, "opencl": 1e-6}
#: per-pixel relative error allowed in dark pixels of HDR data, by backend
HDR_REL = {"numpy": 1e-10, "opencl": 1e-5}


def rel_l2(a, b) -> float:
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    den = np.sqrt(np.sum(b * b))
    num = np.sqrt(np.sum((a - b) ** 2))
    return float(num / den) if den > 0 else float(num)


def brute_convolve(img, footprint_or_weights):
    """Float64 zero-padded gather convolution by brute force: the test oracle, independent of
    both backends' span/prefix machinery (``out[y, x] = sum w[dy, dx] img[y + dy, x + dx]``)."""
    w = np.asarray(getattr(footprint_or_weights, "weights", footprint_or_weights), np.float64)
    img = np.asarray(img, np.float64)
    h = w.shape[0] // 2
    H, W = img.shape[:2]
    pad = np.zeros((H + 2 * h, W + 2 * h) + img.shape[2:])
    pad[h:h + H, h:h + W] = img
    out = np.zeros_like(img)
    for i, j in zip(*np.nonzero(w)):
        out += w[i, j] * pad[i:i + H, j:j + W]
    return out


def assert_close(actual, expected, backend: str, *, factor: float = 1.0, what: str = ""):
    """``actual`` within the backend's relative L2 tolerance (times ``factor``) of ``expected``."""
    err = rel_l2(actual, expected)
    tol = REL_L2[backend] * factor
    assert np.all(np.isfinite(actual)), f"{what}: non-finite output on {backend}"
    assert err <= tol, f"{what}: relative L2 {err:.3g} > {tol:.3g} on {backend}"


def _opencl_status():
    from defocus_cl.backends.registry import get_backend, unavailable_reason
    from defocus_cl.errors import BackendUnavailableError
    reason = unavailable_reason("opencl")
    if reason is not None:
        return None, reason
    try:
        be = get_backend("opencl")
        return be.describe(), None
    except BackendUnavailableError as exc:  # no usable device: a skip (a failure under CI)
        return None, f"{type(exc).__name__}: {exc}"
    # any other exception is a bug in the backend's construction: it propagates and fails


def _device_line():
    desc, reason = _opencl_status()
    if desc:
        return f"defocus_cl OpenCL device: {desc}"
    return f"defocus_cl OpenCL device: NONE ({reason})" + ("  -- CI=true: OpenCL tests will FAIL" if IN_CI else "")


def pytest_report_header(config):
    return [_device_line()]


def pytest_terminal_summary(terminalreporter):
    """The device once more at the end: ``-q`` (the README's command) hides the header."""
    terminalreporter.write_line(_device_line())


def require_module(name):
    """``import name``; skip without it, except under CI=true, where a missing dependency
    the project's own files install is a failure, not a skip."""
    if IN_CI:
        import importlib
        return importlib.import_module(name)
    return pytest.importorskip(name)


def require_opencl():
    desc, reason = _opencl_status()
    if desc is None:
        if IN_CI:
            pytest.fail(f"CI=true but no OpenCL device is usable: {reason}")
        pytest.skip(f"no OpenCL device: {reason}")


@pytest.fixture(params=["numpy", "opencl"])
def backend(request):
    """Name of the backend under test; OpenCL is required under CI=true."""
    if request.param == "opencl":
        require_opencl()
    return request.param


def new_opencl_backend(profile=None):
    """A fresh OpenCL backend on the device under test (required under CI=true) with the
    launch shapes of ``profile``: None, the device's own; ``"gpu"`` (or ``"gpu,LIMIT=V"``),
    a GPU's, on whatever device runs the tests."""
    require_opencl()
    from defocus_cl.backends.opencl_backend import OpenCLBackend
    return OpenCLBackend(profile=profile)


@pytest.fixture
def opencl_backend():
    """The registry's OpenCL backend, the one ``render(backend="opencl")`` uses (required
    under CI=true)."""
    require_opencl()
    import defocus_cl as dc
    return dc.get_backend("opencl")


@pytest.fixture(params=["device", "gpu"])
def opencl_profiled(request):
    """A fresh OpenCL backend with the device's own launch shapes, then with a GPU's."""
    return new_opencl_backend(None if request.param == "device" else "gpu")


#: the camera and the two layers (``fg`` at 1 m over ``bg`` at 6 m) of the tests' scene files
TWO_LAYER_TOML = """
[camera]
focal_length = 0.05
f_number = 2.0
focus_distance = 2.0
pixel_pitch = 2e-4
{keys}
[defaults]
{defaults}

[[layers]]
name = "fg"
image = "{fg}"
depth = 1.0

[[layers]]
name = "bg"
image = "{bg}"
depth = 6.0
"""


def write_two_layer_scene(folder, fg, bg, *, fg_name="fg.png", bg_name="bg.exr", defaults='model = "coombs"',
                          keys="", name="scene.toml"):
    """Write ``fg`` and ``bg`` (premultiplied RGBA) as image files in ``folder`` and a scene
    file over them (:data:`TWO_LAYER_TOML`); returns the scene file's path."""
    from defocus_cl import io as dio
    dio.write_image(folder / fg_name, fg)
    dio.write_image(folder / bg_name, bg)
    path = folder / name
    path.write_text(TWO_LAYER_TOML.format(fg=fg_name, bg=bg_name, defaults=defaults, keys=keys))
    return path


@pytest.fixture
def rng():
    return np.random.default_rng(20070101)


@pytest.fixture
def no_opencl_platform():
    """The OpenCL backend as on a machine without a platform, through the public registry
    (the built-in comes back afterwards)."""
    import defocus_cl as dc

    def factory(**kw):
        raise AssertionError("the OpenCL factory must not run without a platform")
    dc.register_backend("opencl", factory, lambda: "no OpenCL platform found")
    yield
    dc.unregister_backend("opencl")
