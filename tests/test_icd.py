"""ICDs from pip extras (``defocus_cl.backends.icd``): the loader's variables are composed so that
every other ICD stays visible; with Intel's runtime installed, its platform appears beside the
others in a fresh process.

The composition tests use a fake ``lib/libintelocl.so`` in a temporary root and never start an
OpenCL loader.  The Intel test runs where ``intel-opencl-rt`` is installed (``pip install
".[intel]"``), fails under ``CI=true`` where it is not, and skips elsewhere.
"""
from __future__ import annotations

import importlib.metadata
import json
import os
import subprocess
import sys

import pytest

from defocus_cl.backends import icd

from conftest import IN_CI

LOADER_VARS = (icd.FILENAMES_ENV, icd.VENDORS_ENV, icd.VENDOR_PATH_ENV, icd.OFF_ENV)


@pytest.fixture
def env(monkeypatch, tmp_path):
    """No loader variable set, an empty folder as the system's vendors folder, and a fake
    Intel runtime under ``tmp_path/env``; yields the fake library's path."""
    for name in LOADER_VARS:   # set first: monkeypatch undoes only what it saw, and the tests write them
        monkeypatch.setenv(name, "unset by the fixture")
        monkeypatch.delenv(name)
    vendors = tmp_path / "vendors"
    vendors.mkdir()
    monkeypatch.setenv(icd.VENDOR_PATH_ENV, str(vendors))
    lib = tmp_path / "env" / "lib" / "libintelocl.so"
    lib.parent.mkdir(parents=True)
    lib.write_bytes(b"\x7fELF not really")
    return str(lib)


def roots_of(lib):
    return [os.path.dirname(os.path.dirname(lib))]


def test_nothing_installed_changes_nothing(env, tmp_path):
    assert icd.register_bundled_icds(roots=[str(tmp_path / "empty")]) == []
    assert icd.FILENAMES_ENV not in os.environ


def test_registers_through_filenames_not_vendors(env, tmp_path):
    assert icd.register_bundled_icds(roots=roots_of(env)) == [env]
    assert os.environ[icd.FILENAMES_ENV] == env
    assert icd.VENDORS_ENV not in os.environ                 # the vendors folder stays in use
    assert os.environ[icd.VENDOR_PATH_ENV] == str(tmp_path / "vendors")


def test_keeps_the_users_filenames_and_vendors(env, tmp_path, monkeypatch):
    user_vendors = tmp_path / "my_vendors"
    user_vendors.mkdir()
    (user_vendors / "gpu.icd").write_text("/opt/gpu/libgpu-ocl.so\n")
    monkeypatch.setenv(icd.VENDORS_ENV, str(user_vendors))
    monkeypatch.setenv(icd.FILENAMES_ENV, "/opt/a/liba.so:/opt/b/libb.so:")
    assert icd.register_bundled_icds(roots=roots_of(env)) == [env]
    assert os.environ[icd.FILENAMES_ENV] == f"/opt/a/liba.so:/opt/b/libb.so:{env}"   # appended, no empty entry
    assert os.environ[icd.VENDORS_ENV] == str(user_vendors)


def test_an_empty_filenames_is_unset(env, tmp_path, monkeypatch):
    monkeypatch.setenv(icd.FILENAMES_ENV, "")
    assert icd.register_bundled_icds(roots=[str(tmp_path / "empty")]) == []
    assert icd.FILENAMES_ENV not in os.environ
    monkeypatch.setenv(icd.FILENAMES_ENV, "")
    assert icd.register_bundled_icds(roots=roots_of(env)) == [env]
    assert os.environ[icd.FILENAMES_ENV] == env


def test_idempotent(env):
    first = icd.register_bundled_icds(roots=roots_of(env))
    value = os.environ[icd.FILENAMES_ENV]
    assert icd.register_bundled_icds(roots=roots_of(env)) == first == [env]
    assert os.environ[icd.FILENAMES_ENV] == value


def test_already_listed_by_a_parent_process(env, monkeypatch):
    monkeypatch.setenv(icd.FILENAMES_ENV, f"/opt/a/liba.so:{env}")
    assert icd.register_bundled_icds(roots=roots_of(env)) == [env]
    assert os.environ[icd.FILENAMES_ENV] == f"/opt/a/liba.so:{env}"


@pytest.mark.parametrize("value", ["1", "true", "yes"])
def test_off_switch(env, monkeypatch, value):
    monkeypatch.setenv(icd.OFF_ENV, value)
    assert icd.register_bundled_icds(roots=roots_of(env)) == []
    assert icd.FILENAMES_ENV not in os.environ


@pytest.mark.parametrize("value", ["", "0", "false"])
def test_off_switch_off(env, monkeypatch, value):
    monkeypatch.setenv(icd.OFF_ENV, value)
    assert icd.register_bundled_icds(roots=roots_of(env)) == [env]


def test_a_system_wide_copy_of_the_driver_wins(env, tmp_path):
    """An Intel runtime the vendors folder already names is not loaded a second time."""
    (tmp_path / "vendors" / "pocl.icd").write_text("libpocl.so.2\n")
    (tmp_path / "vendors" / "intel64.icd").write_text("/opt/intel/oneapi/lib/libintelocl.so.2024.1.0\n")
    assert icd.register_bundled_icds(roots=roots_of(env)) == []
    assert icd.FILENAMES_ENV not in os.environ


def test_other_vendors_do_not_block_it(env, tmp_path):
    (tmp_path / "vendors" / "pocl.icd").write_text("libpocl.so.2.10.0\n")
    (tmp_path / "vendors" / "intel-fpga.icd").write_text("/opt/intel/lib/libintelocl_emu.so\n")
    assert icd.register_bundled_icds(roots=roots_of(env)) == [env]


def test_finds_the_wheel_layout(env):
    """pip puts wheel data in the root that holds ``lib/pythonX.Y/site-packages``."""
    root = roots_of(env)[0]
    site = os.path.join(root, "lib", "python3.11", "site-packages")
    saved = sys.path[:]
    try:
        sys.path.append(site)
        assert root in icd.environment_roots()
    finally:
        sys.path[:] = saved
    assert icd.bundled_icds([root, root]) == [env]


def test_does_not_import_pyopencl():
    code = ("import sys; from defocus_cl.backends import icd; icd.register_bundled_icds(); "
            "print('pyopencl' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


_LIST = """
import json, sys
from defocus_cl.backends import icd
registered = icd.register_bundled_icds()
import pyopencl as cl
print(json.dumps({"registered": registered,
                  "platforms": sorted(p.name.strip() + " | " + p.version.strip() for p in cl.get_platforms())}))
"""


def _platforms(environ):
    r = subprocess.run([sys.executable, "-c", _LIST], capture_output=True, text=True, timeout=300, env=environ)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_intel_runtime_appears_beside_the_others():
    """In a fresh process, registration adds Intel's platform and hides none of the others."""
    try:
        importlib.metadata.distribution("intel-opencl-rt")
    except importlib.metadata.PackageNotFoundError:
        msg = "intel-opencl-rt is not installed (pip install '.[intel]')"
        if IN_CI:
            pytest.fail(f"CI=true: {msg}")
        pytest.skip(msg)
    bundled = {os.path.realpath(p) for p in icd.bundled_icds()}
    assert bundled, "intel-opencl-rt is installed but libintelocl.so is not under any environment root"
    # the baseline: this environment without what registration adds (here or in a parent process)
    base = dict(os.environ)
    kept = [p for p in base.get(icd.FILENAMES_ENV, "").split(":") if p and os.path.realpath(p) not in bundled]
    base[icd.FILENAMES_ENV] = ":".join(kept)
    if not kept:   # never "": ocl-icd 2.3 overflows its table on an empty OCL_ICD_FILENAMES
        del base[icd.FILENAMES_ENV]
    without = _platforms({**base, icd.OFF_ENV: "1"})
    base.pop(icd.OFF_ENV, None)
    with_ = _platforms(base)
    intel = [p for p in with_["platforms"] if p.startswith("Intel(R) OpenCL")]
    assert intel, with_
    if any(p.startswith("Intel(R) OpenCL") for p in without["platforms"]):
        # a system-wide Intel runtime is already registered: the bundled one is not added twice
        assert with_ == {"registered": [], "platforms": without["platforms"]}
        return
    assert len(with_["registered"]) == 1 and os.path.realpath(with_["registered"][0]) in bundled
    assert sorted(without["platforms"] + intel) == with_["platforms"]
    assert any("Portable Computing Language" in p for p in with_["platforms"]), with_
