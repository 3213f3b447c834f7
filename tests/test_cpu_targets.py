"""PyPI's PoCL where its kernel library and its compiler's target disagree on AVX-512.

PoCL 3.0 (``pocl-binary-distribution``, LLVM 14) picks its prebuilt kernel library by the
host's features (AVX-512 on a Zen 4 EPYC) but compiles kernels for the core LLVM 14 names
(``znver3`` there: no AVX-512).  A 16-wide vector passed to or from a library builtin then
crosses two calling conventions: the process aborted in LLVM ("Do not know how to scalarize
this operator's operand"), or the vector's upper half came back as garbage.

``tests/_support/abi_probe.py`` says whether this host has the fault (``garbled``) or not (``intact``:
an Intel core LLVM 14 knows, or a host without AVX-512, where library and target agree).
Either way every model x aperture kind x boundary x profile must render within 1e-6 of NumPy
in two fresh processes, the second from PoCL's kernel cache (``tests/_support/render_every_model.py``);
the test says which case it ran.  The fault cannot be made on a host that lacks it: QEMU's
TCG has no AVX-512 (PoCL then loads its AVX2 library), PoCL 3.0 takes no CPU name and refuses
target flags, and swapping its AVX-512 library for the AVX2 one on this host removes the
disagreement instead (on an AVX-512 Xeon such a library may simply be inlined: not checked).  ``tests/test_kernel_sources.py`` keeps the rule on every host.

Time budget: about 30 s per render run here (2 cores), about a minute for the test.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import IN_CI

HERE = Path(__file__).resolve().parent
RUN_TIMEOUT = 600


def _pypi_pocl() -> bool:
    """Whether PyPI's PoCL (pyopencl's ``pocl`` extra) is installed."""
    try:
        import pyopencl
        import pocl_binary_distribution  # noqa: F401
    except ImportError:
        return False
    return bool(list((Path(pyopencl.__file__).parent / ".libs").glob("libpocl*.so*")))


def _device_spec():
    """``--device`` words that name PyPI's PoCL: its platform version."""
    from defocus_cl.backends import cl_devices
    for d in cl_devices.devices():
        if "PoCL 3.0" in d.platform_version:
            return "pocl " + d.platform_version.split("PoCL", 1)[1].split()[0]
    return None


def _run(args, env, timeout=RUN_TIMEOUT):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env, timeout=timeout,
                          cwd=HERE.parent)


def test_every_model_renders_on_pypi_pocl_whatever_the_cpu(tmp_path):
    spec = _device_spec() if _pypi_pocl() else None
    if spec is None:
        msg = "PyPI's PoCL 3.0 (pyopencl[pocl]) is not installed, or lists no device"
        if IN_CI:
            pytest.fail(msg)
        pytest.skip(msg)
    env = dict(os.environ, DEFOCUS_CL_CACHE_DIR=str(tmp_path / "verdicts"))
    env.pop("PYOPENCL_CTX", None)
    env.pop("DEFOCUS_CL_DEVICE", None)
    probe = _run([str(HERE / "_support" / "abi_probe.py"), spec], dict(env, POCL_KERNEL_CACHE="0"))
    # (its verdict is what counts: PoCL 3.0 may abort at interpreter exit after printing it)
    assert probe.stdout.split()[:1] in (["garbled"], ["intact"]), \
        f"the probe died: {probe.returncode} {probe.stdout!r} {probe.stderr[-500:]!r}"
    how = "with the fault (library and target disagree)" if probe.stdout.startswith("garbled") else \
        "without the fault here (library and target agree)"
    print(f"{spec}: {how}: {probe.stdout.strip()}")
    env["POCL_CACHE_DIR"] = str(tmp_path / "pocl-cache")
    for run in ("empty kernel cache", "PoCL's kernel cache"):
        res = _run([str(HERE / "_support" / "render_every_model.py"), spec], env)
        tail = res.stdout[-1500:] + res.stderr[-1500:]
        assert res.returncode == 0, f"{run} ({how}): exit {res.returncode}\n{tail}"
        assert re.search(r"^80 passed, 0 failed", res.stdout, re.M), tail
    assert any(Path(env["POCL_CACHE_DIR"]).rglob("*.so")), "the second run had no PoCL kernel cache to read"
