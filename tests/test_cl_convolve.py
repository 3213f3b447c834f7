"""OpenCL convolution engine against a brute-force float64 reference.

``DEFOCUS_CL_TINY=1`` keeps every image tiny (for Oclgrind runs); without it
the suite also covers larger images and radii.  With ``CI=true`` a missing
OpenCL device fails.

Under Oclgrind (Debian package ``oclgrind``, 21.10; it installs no ICD file,
so point pyopencl's ICD loader at one)::

    mkdir -p /tmp/oclgrind-icd
    echo /usr/lib/oclgrind/liboclgrind-rt-icd.so > /tmp/oclgrind-icd/oclgrind.icd
    OCL_ICD_VENDORS=/tmp/oclgrind-icd PYOPENCL_CTX=0 \
    OCLGRIND_MAX_WGSIZE=256 OCLGRIND_LOCAL_MEM_SIZE=49152 \
    OCLGRIND_CHECK_API=1 OCLGRIND_DATA_RACES=1 DEFOCUS_CL_TINY=1 \
    python -m pytest -q -s tests/test_cl_convolve.py 2>&1 | tee oclgrind.log
    ! grep -E "Invalid (read|write)|data race|Uninitialized" oclgrind.log

(``-s`` lets Oclgrind's reports reach the log; ``PYOPENCL_CTX=0`` picks the
Oclgrind platform, listed first with that ICD directory.  The 8
``clGetDeviceInfo CL_INVALID_VALUE`` API notes come from pyopencl probing
parameters Oclgrind 21.10 does not know; ``OCLGRIND_UNINITIALIZED=1``
crashes Oclgrind 21.10 itself.)  ~12 s, 148 tests.
"""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

from defocus_cl.aperture import Disk, Gaussian, Polygon

from conftest import HDR_REL as _HDR, REL_L2, brute_convolve, rel_l2, require_opencl

TINY = os.environ.get("DEFOCUS_CL_TINY", "") not in ("", "0")
REL = REL_L2["opencl"]       # relative L2, float32 vs float64, [0, 1] data
HDR_REL = _HDR["opencl"]     # per pixel, dark HDR pixels


# --------------------------------------------------------------------- helpers
@pytest.fixture(scope="module")
def engine():
    require_opencl()  # fails under CI=true, skips elsewhere
    from defocus_cl.backends.cl_convolve import ConvolutionEngine
    from defocus_cl.backends.cl_runtime import CLRuntime
    return ConvolutionEngine(CLRuntime())


def run(engine, img, fp, path=None):
    import pyopencl as cl
    rt = engine.runtime
    img = np.ascontiguousarray(img, dtype=np.float32)
    H, W = img.shape[:2]
    mf = cl.mem_flags
    src = cl.Buffer(rt.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=img)
    dst = cl.Buffer(rt.context, mf.READ_WRITE, H * W * 16)
    engine.convolve(src, dst, H, W, fp, path=path).wait()
    out = np.empty((H, W, 4), np.float32)
    cl.enqueue_copy(rt.queue, out, dst).wait()
    return out


def rng_img(H, W, seed=0):
    return np.random.default_rng(seed).random((H, W, 4))


SIZES = [(1, 1), (1, 9), (9, 1), (2, 2), (3, 7), (5, 8)]
if not TINY:
    SIZES += [(1, 65), (65, 1), (17, 63), (20, 64), (11, 65), (8, 1023), (6, 1025), (70, 90)]
RADII = [0.3, 0.5, 0.999, 1.0, 1.001, math.sqrt(2) - 1e-6, math.sqrt(2) + 1e-6, 2.0, 8.0]
if not TINY:
    RADII += [32.0, 96.0]
PATHS = [None, "direct", "spans"]


# ----------------------------------------------------------------------- cases
@pytest.mark.parametrize("r", RADII)
@pytest.mark.parametrize("path", PATHS)
def test_disk_radii(engine, r, path):
    if path == "direct" and r > 40:
        # a 29 000-tap float32 direct sum drifts past 1e-6: the planner must never pick it
        from defocus_cl.backends.cl_convolve import MAX_DIRECT
        fp = Disk().footprint(r)
        assert np.count_nonzero(fp.weights) > MAX_DIRECT
        assert engine.plan(fp).path != "direct"
        return
    H, W = (13, 21) if TINY else (40, 230)
    img = rng_img(H, W, 1)
    fp = Disk().footprint(r)
    out = run(engine, img, fp, path)
    assert rel_l2(out, brute_convolve(img, fp)) <= REL


@pytest.mark.parametrize("HW", SIZES)
@pytest.mark.parametrize("r", [1.0, 2.0, 8.0] if TINY else [1.0, 2.0, 8.0, 32.0])
@pytest.mark.parametrize("path", PATHS)
def test_sizes_and_tails(engine, HW, r, path):
    """Odd sizes, widths around the 16-pixel strip, radius larger than the image."""
    img = rng_img(*HW, seed=HW[0] * 1000 + HW[1])
    fp = Disk().footprint(r)
    out = run(engine, img, fp, path)
    assert rel_l2(out, brute_convolve(img, fp)) <= REL


@pytest.mark.parametrize("aperture,r", [
    (Gaussian(), 1.0), (Gaussian(), 4.0), (Polygon(5, 0.3), 3.0), (Polygon(6), 3.0),
    (Polygon(5, 0.3), -3.0),
] + ([] if TINY else [(Gaussian(), 16.0), (Polygon(5, 0.3), 20.0), (Polygon(6), 20.0)]))
@pytest.mark.parametrize("path", PATHS)
def test_other_apertures(engine, aperture, r, path):
    img = rng_img(12, 19, 3) if TINY else rng_img(50, 77, 3)
    fp = aperture.footprint(r)
    out = run(engine, img, fp, path)
    assert rel_l2(out, brute_convolve(img, fp)) <= REL


def test_identity_is_bit_exact(engine):
    img = rng_img(5, 7, 4).astype(np.float32)
    img[0, 0] = [np.inf, -0.0, 1e-40, 3.0]
    out = run(engine, img, Disk().footprint(0.0))
    assert out.tobytes() == img.tobytes()
    out = run(engine, img, Gaussian().footprint(0.0))
    assert out.tobytes() == img.tobytes()


@pytest.mark.parametrize("r,path", [(2.0, "direct"), (8.0, "direct"), (12.0, "direct"),
                                    (2.0, "spans"), (8.0, "spans"), (12.0, None)]
                         + ([] if TINY else [(32.0, "spans"), (96.0, None)]))
def test_hdr_dark_pixels(engine, r, path):
    """1e-3 background with 1e4 highlights: dark pixels within 1e-5 relative.

    Bright pixels: float32 accumulation of many small terms onto a large
    partial sum drifts a few 1e-6 (measured 2.5e-6 at r=32), hence the 1e-5
    relative L2 bound here (the [0, 1] data tests hold 1e-6).
    """
    H, W = (24, 60) if TINY else ((260, 300) if r > 40 else (96, 400))
    img = np.full((H, W, 4), 1e-3)
    rng = np.random.default_rng(5)
    ys, xs = rng.integers(0, H, 6), rng.integers(0, W // 3, 6)
    img[ys, xs] = 1e4
    fp = Disk().footprint(r)
    ref = brute_convolve(img, fp)
    out = run(engine, img, fp, path).astype(np.float64)
    yy, xx = np.mgrid[:H, :W]
    d = np.full((H, W), np.inf)
    for y, x in zip(ys, xs):
        d = np.minimum(d, np.hypot(yy - y, xx - x))
    dark = d > fp.half * math.sqrt(2) + 1
    assert dark.sum() > 0
    rel = np.abs(out - ref)[dark] / ref[dark]
    assert rel.max() <= HDR_REL, rel.max()
    assert rel_l2(out, ref) <= 1e-5


@pytest.mark.parametrize("path", ["direct", "spans"])
def test_exact_zero_far_from_support(engine, path):
    H, W = (20, 40) if TINY else (60, 200)
    img = np.zeros((H, W, 4))
    img[:4, :6] = np.random.default_rng(6).random((4, 6, 4)) * 1e4
    fp = Disk().footprint(5.0)
    out = run(engine, img, fp, path)
    yy, xx = np.mgrid[:H, :W]
    far = (yy > 3 + fp.half) | (xx > 5 + fp.half)
    assert np.all(out[far] == 0.0)
    assert rel_l2(out, brute_convolve(img, fp)) <= REL


def test_constant_stays_constant_inside(engine):
    img = np.full((30, 40, 4), 0.7)
    fp = Disk().footprint(6.0)
    out = run(engine, img, fp)
    h = fp.half
    assert np.allclose(out[h:-h, h:-h], 0.7, rtol=2e-6, atol=0)


# ------------------------------------------------------------------------ beta
@pytest.mark.parametrize("HW", [(1, 1), (2, 2), (7, 9)] + ([] if TINY else [(40, 65)]))
@pytest.mark.parametrize("fp_factory", [lambda: Disk().footprint(3.0), lambda: Disk().footprint(0.0),
                                        lambda: Gaussian().footprint(2.0), lambda: Polygon(5, 0.3).footprint(4.0)])
def test_beta(engine, HW, fp_factory):
    import pyopencl as cl
    fp = fp_factory()
    H, W = HW
    rt = engine.runtime
    dst = cl.Buffer(rt.context, cl.mem_flags.READ_WRITE, H * W * 4)
    engine.beta(dst, H, W, fp).wait()
    out = np.empty((H, W), np.float32)
    cl.enqueue_copy(rt.queue, out, dst).wait()
    ref = brute_convolve(np.ones((H, W)), fp)
    assert np.max(np.abs(out - ref) / ref) <= 1e-6
    h = fp.half
    if H > 2 * h and W > 2 * h:
        assert np.all(out[h:H - h, h:W - h] == 1.0)


# ------------------------------------------------------------------- contracts
def test_rejects_bad_buffers(engine):
    import pyopencl as cl
    rt = engine.runtime
    a = cl.Buffer(rt.context, cl.mem_flags.READ_WRITE, 4 * 4 * 16)
    b = cl.Buffer(rt.context, cl.mem_flags.READ_WRITE, 4 * 4 * 16)
    fp = Disk().footprint(1.0)
    with pytest.raises(ValueError, match="different buffer"):
        engine.convolve(a, a, 4, 4, fp)
    with pytest.raises(ValueError, match="needs"):
        engine.convolve(a, b, 5, 4, fp)
    with pytest.raises(ValueError, match="at least 1x1"):
        engine.convolve(a, b, 0, 4, fp)
    with pytest.raises(ValueError, match="path"):
        engine.convolve(a, b, 4, 4, fp, path="fft")


def test_plan_and_tables_are_cached(engine):
    fp = Disk().footprint(8.0)
    p1 = engine.plan(fp)
    p2 = engine.plan(Disk().footprint(8.0))
    assert p1 is p2
    run(engine, rng_img(20, 20), fp)
    bufs = dict(p1.buffers)
    run(engine, rng_img(20, 20), fp)
    assert all(p1.buffers[k] is v for k, v in bufs.items())
    assert p1.path in ("spans", "direct")
    assert engine.plan(Disk().footprint(0.0)).path == "identity"
    assert engine.plan(Gaussian().footprint(3.0)).path == "separable"


def test_register_block_switches_are_read_and_checked(engine):
    """convolve_spans.cl reads its register-block switches: a block it has no code for fails
    the build with the kernel's own message, as KernelBuildError (a switch the kernel did not
    read would build).  The shapes the engine uses build and run in test_tilings and, with the
    GPU profile's 2 x 1 block, in test_gpu_paths."""
    from defocus_cl.errors import KernelBuildError
    for opts, msg in ((("-DDC_BJ=3",), "DC_BJ must be 1, 2 or 4"), (("-DDC_BR=3", "-DDC_WIDE=1"), "DC_BR must be 2 or 4")):
        with pytest.raises(KernelBuildError, match=msg) as info:
            engine.runtime.program("convolve_spans.cl", opts)
        assert info.value.options == opts


@pytest.mark.parametrize("tiling", [(4, 4, 1 << 30), (4, 4, 3), (8, 8, 1), (16, 12, 5), (32, 64, 4),
                                    (4, 8, 2, 1), (12, 8, 3, 1), (32, 64, 8, 1), (64, 64, 16, 1),
                                    (64, 32, 16, 1), (64, 16, 16, 1)])
@pytest.mark.parametrize("r,path", [(2.0, "direct"), (5.0, "spans"), (8.0, None)])
def test_tilings(engine, tiling, r, path):
    """Every work-item tile / kernel-row chunk shape gives the same answer: the
    GPU default (4, 4, one chunk), partial sums read back from dst between
    chunks (tile 4, and every chunk-outer order), private partial sums (wider
    band-outer tiles), ragged tiles and chunks."""
    from defocus_cl.backends.cl_convolve import ConvolutionEngine
    eng = ConvolutionEngine(engine.runtime, tiling=tiling)
    H, W = (13, 37) if TINY else (45, 203)
    img = rng_img(H, W, 7)
    fp = Disk().footprint(r)
    out = run(eng, img, fp, path)
    assert rel_l2(out, brute_convolve(img, fp)) <= REL
    g = Gaussian().footprint(2.0)
    assert rel_l2(run(eng, img, g), brute_convolve(img, g)) <= REL


@pytest.mark.parametrize("r", [8.0] if TINY else [8.0, 32.0])
def test_cpu_tile_rows_change_only_the_work_order(engine, r):
    """The CPU tilings (tiles 64 j x 32 / 16 rows) sum every pixel in the same order as
    64 j x 64 rows: bit for bit the same result, ragged tiles included."""
    from defocus_cl.backends.cl_convolve import ConvolutionEngine
    H, W = (21, 37) if TINY else (83, 1025)
    img = rng_img(H, W, 11)
    fp = Disk().footprint(r)
    ref = run(ConvolutionEngine(engine.runtime, tiling=(64, 64, 16, 1)), img, fp, "spans")
    for t in ((64, 32, 16, 1), (64, 16, 16, 1)):
        out = run(ConvolutionEngine(engine.runtime, tiling=t), img, fp, "spans")
        assert out.tobytes() == ref.tobytes(), t


# ------------------------------------------------------------- accumulation
def _hdr_points(n, seed=0):
    """The benchmark's HDR case: 1e-3 (+ up to 1e-4 noise), 1e4 points every 64 px, four channels alike."""
    rng = np.random.default_rng(seed)
    x = np.repeat(1e-3 + 1e-4 * rng.random((n, n, 1)), 4, axis=2)
    x[32::64, 32::64, :] = 1e4
    return x.astype(np.float32).astype(np.float64)


@pytest.mark.parametrize("r", [2.0, 8.0] if TINY else [2.0, 8.0, 32.0])
def test_hdr_points_dark_pixels_within_3e7(engine, r):
    """benchmarks/bench_blur.py's HDR case: short per-chunk sums keep the dark pixels (float64
    result < 1e-2) within 3e-7 relative (one running float32 sum gave 9.8e-7 at r=8 and
    1.4e-6 at r=32, cv2.filter2D 3.4e-7 / 9.5e-8 / 9.6e-8 at r=2 / 8 / 32)."""
    n = 128 if TINY else 256
    img = _hdr_points(n)
    fp = Disk().footprint(r)
    ref = brute_convolve(img, fp)
    dark = ref < 1e-2
    assert dark.sum() > 1000
    out = run(engine, img, fp).astype(np.float64)
    rel = np.abs(out - ref)[dark] / ref[dark]
    assert rel.max() <= 3e-7, rel.max()


@pytest.mark.parametrize("fp_factory", [lambda: Disk().footprint(8.0), lambda: Disk().footprint(32.5),
                                        lambda: Polygon(5, 0.3).footprint(9.0), lambda: Gaussian().footprint(3.0)])
@pytest.mark.parametrize("chunk", [1, 3, 8])
def test_grouped_tables_rebuild_the_kernel(engine, fp_factory, chunk):
    """The grouped tables (span pairs, equal-weight tap groups, chunks by |dy|) hold every
    kernel weight once, in float32; the disk's taps come in groups of four."""
    from defocus_cl.backends.cl_convolve import _grouped_tables
    fp = fp_factory()
    p = engine.plan(fp)
    h = fp.half
    for name in [n for n in ("taps", "direct") if n in p.host]:
        spans = p.host["spans"] if name == "taps" else np.zeros((0, 4), np.int32)
        sp, tp, tw, ch, n = _grouped_tables(spans, *p.host[name], chunk)
        k = np.zeros((2 * h + 1, 2 * h + 1))
        assert n == len(ch) - 1 and ch[-1][0] == len(sp) and ch[-1][2] == len(tp)
        for c in range(n):
            e, f = ch[c], ch[c + 1]
            for i in range(e[0], f[0]):
                rows = (sp[i][0], sp[i][3]) if i < e[1] else (sp[i][0],)
                assert i >= e[1] or sp[i][3] == -sp[i][0] != 0
                for y in rows:
                    assert abs(y) // chunk == abs(sp[e[0]][0]) // chunk if e[1] > e[0] else True
                    k[y + h, sp[i][1] + h:sp[i][2] + h + 1] += np.float32(p.host["wspan"])
            for size, (a, b) in zip((4, 2, 1), ((e[2], e[3]), (e[3], e[4]), (e[4], f[2]))):
                for i in range(a, b):
                    for m in range(size):
                        y, x = tp[i][2 * m], tp[i][2 * m + 1]
                        k[y + h, x + h] += tw[i]
        assert np.array_equal(k, fp.weights.astype(np.float32).astype(np.float64))
        if fp.aperture == "disk" and name == "taps":
            assert (ch[:-1, 3] - ch[:-1, 2]).sum() * 4 >= 0.9 * p.n_taps   # most taps in quads
            assert (ch[:-1, 1] - ch[:-1, 0]).sum() * 2 + 1 == p.n_spans    # every row but dy=0 paired
