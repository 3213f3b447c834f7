"""The GPU code paths, run on whatever OpenCL device CI has (PoCL, a CPU).

Every branch that depends on the device -- CPU or GPU code shapes, work-group sizes, aperture
samples in constant or global memory -- reads ``CLRuntime.limits``; the ``gpu`` profile takes
the GPU branches with a GPU's limits on any device.  Here: the profile really changes the
branches, and the OpenCL core of the suite (every model, every kernel) passes under it, in a
subprocess with ``DEFOCUS_CL_PROFILE`` set.  ``tests/test_oclgrind.py`` runs the same profile
under Oclgrind with GPU work-group and local-memory limits.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import defocus_cl as dc
from conftest import REL_L2, new_opencl_backend, rel_l2, require_opencl

TOP = Path(__file__).resolve().parents[1]
#: the GPU shapes, with a constant buffer small enough that ray samples go to global memory
PROFILE = "gpu,max_constant_buffer_size=4096"
#: the suite's OpenCL core: every model, both boundaries, every convolution path, tiling, rays
CORE = ["tests/test_models.py", "tests/test_cl_convolve.py", "tests/test_plan.py", "tests/test_ray_shortcut.py",
        "tests/test_properties.py", "tests/test_opencl_backend.py"]


@pytest.fixture
def gpu_backend():
    return new_opencl_backend(PROFILE)


def test_profile_takes_the_gpu_branches(gpu_backend):
    rt = gpu_backend.rt
    assert not rt.is_cpu and rt.limits.max_constant_buffer_size == 4096
    assert rt.limits.max_work_group_size <= 1024
    assert "GPU code paths forced" in gpu_backend.describe() or not dc.get_backend("opencl").rt.is_cpu
    assert "-DDC_WIDE=1" not in gpu_backend.conv._options()


def test_samples_go_to_global_memory_and_match_numpy(gpu_backend, rng):
    h, w = 24, 28
    fg = rng.random((h, w, 4))
    fg[..., 3] = (np.arange(w) < 14).astype(float)
    fg[..., :3] *= fg[..., 3:]
    bg = rng.random((h, w, 4))
    bg[..., 3] = 1.0
    sc = dc.Scene([dc.Layer(fg, coc=-3.0), dc.Layer(bg, coc=5.0)])
    ref = dc.render(sc, model="rpb", samples=1200, backend="numpy")
    out = dc.render(sc, model="rpb", samples=1200, backend=gpu_backend)
    built = [opts for (name, opts) in gpu_backend.rt._programs if name == "rpb_gather.cl"]
    assert built and all("-DSAMPLES_IN_CONSTANT=0" in opts for opts in built)
    assert rel_l2(out, ref) <= REL_L2["opencl"]


def test_profile_only_lowers_limits():
    require_opencl()
    from defocus_cl.backends.cl_runtime import CLRuntime
    real = dc.get_backend("opencl").rt
    rt = CLRuntime(context=real.context, profile={"max_constant_buffer_size": 1 << 60})
    assert rt.limits.max_constant_buffer_size == real.limits.max_constant_buffer_size
    with pytest.raises(ValueError, match="DEFOCUS_CL_PROFILE: expected 'gpu' or 'device'"):
        CLRuntime(profile="gpu,bogus=3")


def test_opencl_core_of_the_suite_passes_on_the_gpu_paths():
    require_opencl()
    env = dict(os.environ, DEFOCUS_CL_PROFILE=PROFILE)
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-k", "opencl", *CORE]
    r = subprocess.run(cmd, cwd=TOP, env=env, capture_output=True, text=True, timeout=900)
    tail = (r.stdout + r.stderr)[-4000:]
    assert r.returncode == 0, tail
    assert "GPU code paths forced" in r.stdout, tail   # the header names the profile in use
    assert " passed" in tail and " failed" not in tail, tail
