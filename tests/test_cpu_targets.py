"""PyPI's PoCL where its kernel library and its compiler's target disagree on AVX-512.

PoCL 3.0 (``pocl-binary-distribution``, LLVM 14) picks its prebuilt kernel library by the
host's features (AVX-512 on a Zen 4 EPYC) but compiles kernels for the core LLVM 14 names
(``znver3`` there: no AVX-512).  A 16-wide vector passed to or from a library builtin then
crosses two calling conventions: the process aborted in LLVM ("Do not know how to scalarize
this operator's operand"), or the vector's upper half came back as garbage.

The fault is reproduced wherever the suite runs:
* where it happens by itself (``tests/abi_probe.py`` says ``garbled``), as it is;
* else, on a host whose PoCL library variant is the AVX-512 one, in a copy of the install
  (symbolic links, in a temporary folder) whose AVX-512 library is the AVX2 one: the same
  disagreement the other way round, which ``abi_probe`` must then show.
Then every model x aperture kind x boundary x profile renders within 1e-6 of NumPy in two
fresh processes, the second from PoCL's kernel cache (``tests/render_every_model.py``).

Time budget: about 40 s per render run here (2 cores), 2-3 minutes for the test in all.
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


def _pypi_pocl():
    """(pyopencl package dir, pocl_binary_distribution dir) of PyPI's PoCL, or None."""
    try:
        import pyopencl
        import pocl_binary_distribution
    except ImportError:
        return None
    pkg = Path(pyopencl.__file__).parent
    if not list((pkg / ".libs").glob("libpocl*.so*")):
        return None
    return pkg, Path(pocl_binary_distribution.__file__).parent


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


def _library_in_use(env, spec):
    """The kernel library file PoCL loads (from its debug log)."""
    res = _run([str(HERE / "abi_probe.py"), spec], dict(env, POCL_DEBUG="all", POCL_KERNEL_CACHE="0"))
    m = re.search(r"Using (\S+\.bc) as the built-in lib", res.stdout + res.stderr)
    return m.group(1) if m else None


def _swapped_install(tmp, pkg, pocl, library):
    """A copy of pyopencl and PyPI's PoCL made of links, its AVX-512 library the AVX2 one."""
    (tmp / "pyopencl" / ".libs").mkdir(parents=True)
    for f in pkg.iterdir():
        if f.name not in (".libs", "__init__.py"):
            (tmp / "pyopencl" / f.name).symlink_to(f)
    (tmp / "pyopencl" / "__init__.py").write_text((pkg / "__init__.py").read_text())  # PYOPENCL_HOME: here
    for f in (pkg / ".libs").iterdir():
        (tmp / "pyopencl" / ".libs" / f.name).symlink_to(f)
    share = pocl / ".libs" / "share" / "pocl"
    (tmp / "pocl_binary_distribution" / ".libs" / "share" / "pocl").mkdir(parents=True)
    for f in pocl.iterdir():
        if f.name != ".libs":
            (tmp / "pocl_binary_distribution" / f.name).symlink_to(f)
    for f in (pocl / ".libs").iterdir():
        if f.name != "share":
            (tmp / "pocl_binary_distribution" / ".libs" / f.name).symlink_to(f)
    for f in share.iterdir():
        target = f
        if f.name == Path(library).name:
            target = share / f.name.replace("avx512", "avx2")
        (tmp / "pocl_binary_distribution" / ".libs" / "share" / "pocl" / f.name).symlink_to(target)
    return tmp


def test_every_model_renders_where_pocl_library_and_target_disagree(tmp_path):
    found = _pypi_pocl()
    spec = _device_spec() if found else None
    if spec is None:
        msg = "PyPI's PoCL 3.0 (pyopencl[pocl]) is not installed, or lists no device"
        if IN_CI:
            pytest.fail(msg)
        pytest.skip(msg)
    env = dict(os.environ, DEFOCUS_CL_CACHE_DIR=str(tmp_path / "verdicts"))
    env.pop("PYOPENCL_CTX", None)
    env.pop("DEFOCUS_CL_DEVICE", None)
    probe = _run([str(HERE / "abi_probe.py"), spec], dict(env, POCL_KERNEL_CACHE="0"))
    how = "by itself"
    if "garbled" not in probe.stdout:
        library = _library_in_use(env, spec)
        if library is None or "avx512" not in Path(library).name:
            msg = (f"cannot reproduce here: PoCL's kernel library is {library} (the disagreement needs an "
                   f"AVX-512 host); the probe said {probe.stdout.strip()!r} {probe.stderr[-300:]!r}")
            if IN_CI:
                pytest.fail(msg)
            pytest.skip(msg)
        site = _swapped_install(tmp_path / "site", *found, library)
        env["PYTHONPATH"] = os.pathsep.join([str(site), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        probe = _run([str(HERE / "abi_probe.py"), spec], dict(env, POCL_KERNEL_CACHE="0"))
        how = f"with {Path(library).name} replaced by the AVX2 library"
    assert "garbled" in probe.stdout or probe.returncode < 0, \
        f"the reproduction ({how}) did not show the fault: {probe.stdout!r} {probe.stderr[-500:]!r}"
    env["POCL_CACHE_DIR"] = str(tmp_path / "pocl-cache")
    for run in ("empty kernel cache", "PoCL's kernel cache"):
        res = _run([str(HERE / "render_every_model.py"), spec], env)
        tail = res.stdout[-1500:] + res.stderr[-1500:]
        assert res.returncode == 0, f"{run} ({how}): exit {res.returncode}\n{tail}"
        assert re.search(r"^80 passed, 0 failed", res.stdout, re.M), tail
    assert any(Path(env["POCL_CACHE_DIR"]).rglob("*.so")), "the second run had no PoCL kernel cache to read"
