"""Does this OpenCL device pass a 16-wide vector through a library builtin intact?

    python tests/_support/abi_probe.py DEVICE      (DEVICE as --device takes it)

Prints ``intact`` or ``garbled`` (and exits 0), or dies as the compiler does.  A kernel calls
``vload16`` from a helper and writes the vector back: where PoCL's prebuilt kernel library
and the compiler's target disagree on AVX-512 (PyPI's PoCL 3.0 on an AVX-512 host whose core
LLVM 14 does not know, such as AMD Zen 4: library built for AVX-512, code for znver3), the
upper half comes back as garbage.  The project's kernels never pass such a vector through a
builtin (tests/test_kernel_sources.py); this probe shows whether a device has the fault that
rule guards against (tests/test_cpu_targets.py).
"""
from __future__ import annotations

import sys

import numpy as np

SOURCE = """
inline float16 get(__global const float *p, int i) { return vload16(i, p); }
__kernel void twice(__global float4 *out, __global const float *in)
{
    const int i = get_global_id(0);
    const float16 v = get(in, i) * 2.0f;
    out[4 * i] = v.s0123; out[4 * i + 1] = v.s4567; out[4 * i + 2] = v.s89ab; out[4 * i + 3] = v.scdef;
}
"""


def main(argv):
    import pyopencl as cl
    from defocus_cl.backends import cl_devices
    info = cl_devices.select(argv[1])
    ctx = cl.Context([cl_devices.cl_device(info)])
    q = cl.CommandQueue(ctx)
    prg = cl.Program(ctx, SOURCE).build()
    a = np.arange(64, dtype=np.float32)
    out = np.zeros(64, np.float32)
    mf = cl.mem_flags
    src = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a)
    dst = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    prg.twice(q, (4,), (1,), dst, src)
    cl.enqueue_copy(q, out, dst)
    q.finish()
    print("intact" if np.array_equal(out, 2 * a) else "garbled", info.describe())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
