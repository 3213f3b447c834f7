"""A kernel that does not build never takes the process down, and ``backend="auto"`` goes on.

* a build error, a program that builds but holds no kernels, a missing kernel and a compiler
  that aborts (in the check process) each give a :class:`~defocus_cl.KernelBuildError` that
  names the kernel file, the options and the device;
* ``backend="auto"`` then renders on the next device of its order, or on NumPy, and says on
  stderr what it skipped and why;
* the check process's verdict is kept on disk and read back by the next process.
"""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl.backends import cl_devices, cl_runtime, registry

from conftest import IN_CI, rel_l2

BAD_SOURCE = "__kernel void add(__global float4 *dst) { this is not OpenCL C; }\n"
EMPTY_SOURCE = "/* nothing but a helper */\ninline float twice(float x) { return 2.0f * x; }\n"


def _opencl_or_fail():
    reason = registry.unavailable_reason("opencl")
    if reason is not None:
        if IN_CI:
            pytest.fail(f"CI=true and no OpenCL device: {reason}")
        pytest.skip(reason)


@pytest.fixture
def fresh(tmp_path, monkeypatch):
    """An empty verdict cache, no device skipped yet, and no backend instance made before."""
    _opencl_or_fail()
    monkeypatch.setenv("DEFOCUS_CL_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv(cl_devices.DEVICE_ENV, raising=False)
    monkeypatch.delenv("PYOPENCL_CTX", raising=False)
    cl_devices.forget_failures()
    registry.unregister_backend("opencl")
    yield tmp_path
    cl_devices.forget_failures()
    registry.unregister_backend("opencl")


def _scene():
    rng = np.random.default_rng(3)
    fg = rng.random((24, 32, 4)) * 0.5
    fg[..., 3] = (rng.random((24, 32)) > 0.5).astype(float)
    bg = rng.random((24, 32, 4))
    bg[..., 3] = 1.0
    return dc.Scene([dc.Layer(fg, coc=-2.0), dc.Layer(bg, coc=3.0)])


def _bad_source(monkeypatch, text, only=None):
    real = cl_runtime.kernel_source
    monkeypatch.setattr(cl_runtime, "kernel_source",
                        lambda name: text if only in (None, name) else real(name))


@pytest.mark.parametrize("text, words", [(BAD_SOURCE, "build"), (EMPTY_SOURCE, "no kernels")])
def test_a_kernel_that_does_not_build_is_a_kernel_build_error(fresh, monkeypatch, text, words):
    _bad_source(monkeypatch, text)
    be = dc.get_backend("opencl")
    with pytest.raises(dc.KernelBuildError) as info:
        dc.render(_scene(), model="coombs", backend=be)
    err = info.value
    assert err.filename.endswith(".cl") and err.device == be.rt.device.name.strip()
    assert err.filename in str(err) and err.device in str(err)
    if text is EMPTY_SOURCE:
        assert "no kernels" in err.log
    # the same without the check process: the in-process build says the same
    monkeypatch.setenv(cl_devices.CHECK_ENV, "0")
    registry.unregister_backend("opencl")
    with pytest.raises(dc.KernelBuildError) as info2:
        dc.render(_scene(), model="coombs", backend="opencl")
    assert info2.value.filename == err.filename
    if text is EMPTY_SOURCE:
        assert "no kernels" in info2.value.log


def test_a_missing_kernel_is_a_kernel_build_error(fresh):
    be = dc.get_backend("opencl")
    with pytest.raises(dc.KernelBuildError, match="no kernel 'not_there'"):
        be.rt.kernel("add.cl", "not_there")


@pytest.mark.parametrize("text", [BAD_SOURCE, EMPTY_SOURCE])
def test_auto_falls_back_to_numpy_when_no_device_builds(fresh, monkeypatch, capfd, text):
    _bad_source(monkeypatch, text)
    scene = _scene()
    out = dc.render(scene, model="coombs", backend="auto")
    assert out.dtype == np.float64  # NumPy's
    ref = dc.render(scene, model="coombs", backend="numpy")
    assert np.array_equal(out, ref)
    err = capfd.readouterr().err
    assert "skipping OpenCL device" in err and "falls back to NumPy (float64, slower)" in err
    n_devices = len(cl_devices.devices())
    assert err.count("skipping OpenCL device") == n_devices, err
    # blur falls back the same way (the failed devices stay skipped: no second notice each)
    img = np.random.default_rng(0).random((16, 16))
    b = dc.blur(img, 2.0, backend="auto")
    assert b.dtype == np.float64


def test_auto_goes_on_with_the_next_device(fresh, monkeypatch, capfd):
    order = cl_devices.auto_order()
    if len(order) < 2:
        if IN_CI:
            pytest.fail(f"CI=true runs with three CPU OpenCL implementations, found {len(order)} device(s)")
        pytest.skip("one OpenCL device")
    first = order[0]
    real = cl_devices.build_verdict

    def verdict(info, source, options, filename="<source>"):
        if info.key == first.key:
            return "forced failure on the first device"
        return real(info, source, options, filename)
    monkeypatch.setattr(cl_devices, "build_verdict", verdict)
    scene = _scene()
    out = dc.render(scene, model="coombs", backend="auto")
    assert out.dtype == np.float32
    assert rel_l2(out, dc.render(scene, model="coombs", backend="numpy")) < 1e-6
    err = capfd.readouterr().err
    assert "forced failure on the first device" in err and "goes on with" in err
    assert dc.get_backend("auto").rt.info.key == order[1].key
    # an explicit backend does not fall back
    registry.unregister_backend("opencl")
    cl_devices.forget_failures()
    with pytest.raises(dc.KernelBuildError, match="forced failure"):
        dc.render(scene, model="coombs", backend="opencl")


def test_a_compiler_that_aborts_kills_only_the_check_process(fresh, monkeypatch):
    monkeypatch.setenv("DEFOCUS_CL_CHECK_SELFTEST", "abort")
    be = dc.get_backend("opencl")
    with pytest.raises(dc.KernelBuildError, match="SIGABRT"):
        be.rt.program("add.cl")
    # the verdict is kept: the next process reads it and starts no child
    monkeypatch.delenv("DEFOCUS_CL_CHECK_SELFTEST")
    files = list(fresh.rglob("*.json"))
    assert len(files) == 1
    code = ("import defocus_cl as dc\n"
            "try:\n    dc.get_backend('opencl').rt.program('add.cl')\n"
            "except dc.KernelBuildError as e:\n    print('KBE', 'SIGABRT' in str(e))\n")
    env = dict(os.environ, DEFOCUS_CL_CACHE_DIR=str(fresh), DEFOCUS_CL_DEVICE=be.rt.info.spec)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert res.stdout.strip() == "KBE True", res.stderr


def test_verdicts_are_per_device_source_and_options(fresh):
    info = dc.get_backend("opencl").rt.info
    src = cl_runtime.kernel_source("add.cl")
    assert cl_devices.build_verdict(info, src, ()) is None
    assert cl_devices.build_verdict(info, src, ("-DUNUSED=1",)) is None
    assert len(list(fresh.rglob("*.json"))) == 2
    assert "error" in cl_devices.build_verdict(info, BAD_SOURCE, ()).lower()
    assert len(list(fresh.rglob("*.json"))) == 3


def test_select_by_words_indices_and_errors():
    found = [cl_devices.DeviceInfo(0, 0, "Portable Computing Language", "OpenCL 3.0 PoCL 3.1 LLVM 15.0.6", "cpu-a",
                                   "OpenCL 3.0", "3.1", False, True, True, 2),
             cl_devices.DeviceInfo(1, 0, "Portable Computing Language", "OpenCL 3.0 PoCL 3.0-rc2 LLVM 14.0.6",
                                   "cpu-b", "OpenCL 3.0", "3.0", False, True, True, 2),
             cl_devices.DeviceInfo(2, 0, "Intel(R) OpenCL", "OpenCL 3.0 LINUX", "cpu-c", "OpenCL 3.0", "2026.2",
                                   False, True, True, 2),
             cl_devices.DeviceInfo(3, 0, "NVIDIA CUDA", "OpenCL 3.0 CUDA 12", "H100", "OpenCL 3.0", "560", True,
                                   False, False, 132)]
    assert cl_devices.select("1:0", found).name == "cpu-b"
    assert cl_devices.select(2, found).name == "cpu-c"
    assert cl_devices.select("pocl 3.1", found).name == "cpu-a"
    assert cl_devices.select("LLVM 14", found).name == "cpu-b"
    assert cl_devices.select("intel", found).name == "cpu-c"
    with pytest.raises(ValueError, match="'amd' matches no OpenCL device"):
        cl_devices.select("amd", found)
    with pytest.raises(ValueError, match="no OpenCL device 5:0"):
        cl_devices.select("5:0", found)
    # auto: the GPU, then Intel, then PoCL by newest LLVM
    assert [d.name for d in sorted(found, key=cl_devices.rank_key)] == ["H100", "cpu-c", "cpu-a", "cpu-b"]


def test_device_keyword_picks_a_device():
    _opencl_or_fail()
    found = cl_devices.devices()
    for info in found:
        be = dc.get_backend("opencl", device=info.spec)
        assert be.rt.info.key == info.key
        assert dc.get_backend(device=info.spec) is be
    with pytest.raises(ValueError, match="matches no OpenCL device"):
        dc.get_backend("opencl", device="no such device anywhere")
    with pytest.raises(ValueError, match="goes with backend='opencl'"):
        dc.get_backend("numpy", device=found[0].spec)


def test_render_to_file_falls_back_too(fresh, monkeypatch, capfd):
    _bad_source(monkeypatch, BAD_SOURCE)
    path = fresh / "out.exr"
    dc.render_to_file(_scene(), str(path), model="coombs", backend="auto", max_pass=16)
    got = dc.io.read_image(str(path))
    ref = dc.render(_scene(), model="coombs", backend="numpy")
    assert got.shape == ref.shape and rel_l2(got, ref) < 1e-6
    assert "falls back to NumPy" in capfd.readouterr().err
    assert [p.name for p in fresh.iterdir() if p.suffix == ".exr"] == ["out.exr"]  # no partial file left


def test_cli_device_option_names_the_devices_when_none_matches(capsys):
    _opencl_or_fail()
    from defocus_cl.cli import main
    assert main(["info", "--no-check", "--device", "no such device anywhere"]) == 1
    err = capsys.readouterr().err
    assert "--device 'no such device anywhere' matches no OpenCL device (devices: 0:0 " in err


def test_every_variant_the_package_builds_builds_here(fresh):
    """Every (kernel file, options) program of ``benchmarks/results/kernel_variants.json`` (both
    profiles; ``tests/test_gpu_compile.py`` keeps that list up to date) builds on this device and
    its kernels launch (the check process), and builds in this process with its kernels found."""
    import json
    from pathlib import Path
    variants = json.loads((Path(__file__).resolve().parents[1] / "benchmarks" / "results"
                           / "kernel_variants.json").read_text())
    programs = sorted({(v["file"], tuple(v["options"])) for v in variants})
    assert {f for f, _ in programs} == set(cl_runtime.kernel_files())
    rt = dc.get_backend("opencl").rt
    reasons = cl_devices.build_verdicts(rt.info, [(f, cl_runtime.kernel_source(f), o) for f, o in programs])
    bad = [f"{f} {' '.join(o)}: {r}" for (f, o), r in zip(programs, reasons) if r is not None]
    assert not bad, f"on {rt.describe()}:\n" + "\n".join(bad)
    for v in variants:
        for name in v["kernels"]:
            rt.kernel(v["file"], name, tuple(v["options"]))
