"""Every OpenCL kernel under Oclgrind, on tiny and odd sizes, with GPU limits.

Runs ``tests/_support/oclgrind_driver.py`` (dc.blur for every aperture and engine
path including radius >> image, the EPC normaliser, dc.render for every
model and boundary, auto tiles and tiled passes; sizes 1x1, 1xN, Nx1, 2x2,
widths 7/9/65) under::

    oclgrind --max-wgsize 256 --local-mem-size 49152 --check-api --data-races \\
             --log LOG python tests/_support/oclgrind_driver.py

The ``oclgrind`` wrapper LD_PRELOADs ``liboclgrind-rt.so``, which takes the
OpenCL entry points ahead of the ICD loader inside pyopencl's wheel: the
Oclgrind simulator is then the only platform (no ``OCL_ICD_VENDORS`` or
``PYOPENCL_CTX`` needed).  Kernel reports (invalid accesses, data races,
work-group limits) go to LOG, API reports to stderr; any report fails the
test, except the one API report pyopencl's own ``Program.build`` makes on
this OpenCL 1.2 simulator (a ``clGetDeviceInfo`` query of a newer
``param_name``, raised with no defocus_cl code involved, which
:func:`test_known_pyopencl_probe_is_the_only_noise` proves).  A deliberately
out-of-bounds kernel (``--broken``) shows that the harness does fail.

``--uninitialized`` is not used: it crashes Oclgrind 21.10 (SIGSEGV at
start-up).  Under ``CI=true`` a missing ``oclgrind`` binary fails; locally
it skips.  The whole file runs in about 30 s.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
DRIVER = HERE / "_support" / "oclgrind_driver.py"
IN_CI = os.environ.get("CI", "").lower() == "true"
LIMITS = ["--max-wgsize", "256", "--local-mem-size", "49152"]
TIMEOUT = 240

#: the API report pyopencl's Program.build itself triggers on Oclgrind 21.10 (OpenCL 1.2)
PYOPENCL_PROBE = re.compile(r"Oclgrind - OpenCL runtime error detected\n\tFunction: clGetDeviceInfo\n"
                            r"\tError:    CL_INVALID_VALUE\n\tFor argument 'param_name'\n")


def oclgrind():
    exe = shutil.which("oclgrind")
    if exe is None:
        if IN_CI:
            pytest.fail("CI=true but the oclgrind binary is missing (apt-get install oclgrind)")
        pytest.skip("oclgrind is not installed (apt-get install oclgrind)")
    return exe


#: the GPU code paths with samples forced into global memory (a 4 KiB constant buffer)
GPU_PROFILE = "gpu,max_constant_buffer_size=4096"


def run(tmp_path, args, script=str(DRIVER), extra=("--check-api", "--data-races"), profile=""):
    log = tmp_path / "oclgrind.log"
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYOPENCL_CTX", "OCL_ICD_VENDORS", "DEFOCUS_CL_PROFILE", "DEFOCUS_CL_DEVICE")}
    # Oclgrind is a simulator, not a compiler that can crash: no check process per program
    env.update(OCLGRIND_MAX_WGSIZE="256", OCLGRIND_LOCAL_MEM_SIZE="49152", PYTHONUNBUFFERED="1",
               DEFOCUS_CL_BUILD_CHECK="0")
    if profile:
        env["DEFOCUS_CL_PROFILE"] = profile
    cmd = [oclgrind(), *LIMITS, *extra, "--log", str(log), sys.executable, script, *args]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT, env=env, cwd=str(HERE.parent))
    return r, (log.read_text() if log.exists() else "")


def reports(r, log):
    """Oclgrind's reports: the log (kernel errors) plus API errors on stderr, known noise removed."""
    api = PYOPENCL_PROBE.sub("", r.stdout + r.stderr)
    api_reports = re.findall(r"Oclgrind - [^\n]*\n(?:\t[^\n]*\n)*", api)
    return log.strip(), api_reports


@pytest.mark.parametrize("profile", ["", GPU_PROFILE], ids=["device-paths", "gpu-paths"])
def test_every_kernel_on_tiny_and_odd_sizes_under_gpu_limits(tmp_path, profile):
    """Oclgrind reports a CPU device, so its own profile takes the CPU code shapes; the GPU
    profile runs the GPU shapes (work-groups, no wide vectors, samples in global memory)."""
    r, log = run(tmp_path, [], profile=profile)
    out = r.stdout + r.stderr
    assert "platforms: ['Oclgrind']" in out, out[-3000:]
    assert "max work-group 256 local mem 49152" in out, out[-3000:]
    want = "code paths: gpu constant buffer 4096" if profile else "code paths: cpu"
    assert want in out, out[-3000:]
    kernel_reports, api_reports = reports(r, log)
    assert not kernel_reports, f"Oclgrind reported:\n{kernel_reports[:4000]}"
    assert not api_reports, "Oclgrind API reports:\n" + "".join(api_reports)[:4000]
    assert r.returncode == 0 and "done: 0 mismatch(es)" in out, out[-4000:]
    # and "every kernel" means every __kernel in kernels/*.cl
    from defocus_cl.backends.cl_runtime import kernel_files, kernel_source
    declared = {k for f in kernel_files() for k in re.findall(r"__kernel\s+(?:\w+\s+)*?void\s+(\w+)",
                                                             kernel_source(f))}
    launched = set(re.search(r"kernels launched: ([^\n]*)", out).group(1).split())
    assert len(declared) >= 11 and declared <= launched, f"never run under Oclgrind: {sorted(declared - launched)}"


def test_harness_fails_on_an_out_of_bounds_read(tmp_path):
    r, log = run(tmp_path, ["--broken", "--quick"])
    kernel_reports, _ = reports(r, log)
    assert "Invalid read of size 4 at global memory address" in kernel_reports
    assert "Kernel: oob" in kernel_reports


def test_known_pyopencl_probe_is_the_only_noise(tmp_path):
    """The whitelisted API report comes from pyopencl building a trivial
    program (no defocus_cl import), so whitelisting it hides nothing of ours."""
    script = tmp_path / "probe.py"
    script.write_text("import pyopencl as cl\n"
                      "ctx = cl.Context([cl.get_platforms()[0].get_devices()[0]])\n"
                      "cl.Program(ctx, '__kernel void k(__global float *x) { x[0] = 1.0f; }').build()\n"
                      "print('built')\n")
    r, log = run(tmp_path, [], script=str(script), extra=("--check-api",))
    assert r.returncode == 0 and "built" in r.stdout, r.stdout + r.stderr
    assert PYOPENCL_PROBE.search(r.stdout + r.stderr)
    assert reports(r, log) == ("", [])
