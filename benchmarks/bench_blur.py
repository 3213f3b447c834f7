"""Disk blur speed against error: the OpenCL engine vs cv2.filter2D vs scipy FFT.

Run:  python benchmarks/bench_blur.py [--size 2048] [--repeat 5] [--radii 2,8,32,96]

Same 2048x2048 RGBA float32 data, same float32 kernel (the float64
area-coverage disk rounded after normalisation), zero padding everywhere:
* ``opencl``: ``ConvolutionEngine.convolve`` (path chosen by its plan),
  timed with ``queue.finish()`` inside, buffers already on the device;
* ``dc.blur``: host to host, ``dc.blur(img, r, backend="opencl")`` (upload,
  convolution, download), a fresh input array per timed call;
* ``cv2``: ``cv2.filter2D(img, -1, k32, borderType=BORDER_CONSTANT)``
  (default threads), a fresh input array per timed call;
* ``fft``: ``scipy.signal.fftconvolve(img, k32[::-1, ::-1, None], "same")``.
Medians over ``--repeat`` runs after one warm-up; relative L2 error of each
against a float64 FFT reference of the float32 input.

HDR case (``--hdr-size``, 512): a plane of 1e-3 (+ up to 1e-4 noise) with
points of 1e4 every 64 px, all four channels alike; the largest relative
error over the pixels whose float64 result is < 1e-2, for each method.

Floors: the memory pass (one device copy of the image: read + write) and a
float16 FMA micro-benchmark's peak (GFLOP/s, an FMA = 2 flops); each device
time is also given as a ratio to its floor, ``max(passes x memory pass,
flops / peak)`` with the plan's flops (span 4 and tap 2 flops per value)
and passes (layout + convolution: 3).  Prints a markdown table and writes it
to ``benchmarks/results/bench_blur.md``.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import platform
import time

import numpy as np
from defocus_cl.bench.report import cpu_name


def machine_info(rt):
    import cv2
    import pyopencl as cl
    import scipy
    cpu = cpu_name()
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return {
        "CPU": f"{cpu}, {os.cpu_count()} logical cores",
        "OpenCL": rt.describe(),
        "versions": (f"pyopencl {cl.VERSION_TEXT}, cv2 {cv2.__version__}, scipy {scipy.__version__}, "
                     f"numpy {np.__version__}, Python {platform.python_version()}"),
        "load average before the run": " ".join(f"{x:.2f}" for x in load),
    }


def median_time(fn, repeat, cpu=None):
    """Median wall time of ``fn`` after one warm-up; ``cpu`` (a list) gets the
    median process CPU time too (all threads: less sensitive to other jobs on
    a shared machine than the wall time)."""
    fn()  # warm-up (kernel build, table upload, allocation)
    ts, cs = [], []
    for _ in range(repeat):
        c0 = time.process_time()
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    if cpu is not None:
        cpu.append(float(np.median(cs)))
    return float(np.median(ts))


#: float16 FMA chains, 8 independent accumulators per work-item (explicit vector code is
#: what PoCL turns into full-width SIMD); a benchmark kernel, not part of the package
PEAK_SRC = r"""
#if DC_WIDE
#define DC_ATTR __attribute__((min_vector_width(512)))
#else
#define DC_ATTR
#endif
__kernel DC_ATTR void peak(__global float16 *out, float a, float b, int n)
{
    float16 x0 = (float16)(get_global_id(0) * 1e-9f), x1 = x0 + 1e-3f, x2 = x0 + 2e-3f, x3 = x0 + 3e-3f;
    float16 x4 = x0 + 4e-3f, x5 = x0 + 5e-3f, x6 = x0 + 6e-3f, x7 = x0 + 7e-3f;
    for (int i = 0; i < n; ++i) {
        x0 = x0 * a + b; x1 = x1 * a + b; x2 = x2 * a + b; x3 = x3 * a + b;
        x4 = x4 * a + b; x5 = x5 * a + b; x6 = x6 * a + b; x7 = x7 * a + b;
    }
    out[get_global_id(0)] = ((x0 + x1) + (x2 + x3)) + ((x4 + x5) + (x6 + x7));
}
"""


def flop_peak(rt, repeat=5):
    """GFLOP/s of PEAK_SRC (median), FMA = 2 flops."""
    import pyopencl as cl
    k = cl.Program(rt.context, PEAK_SRC).build(options=[f"-DDC_WIDE={1 if rt.is_cpu else 0}"]).peak
    items, n = 4096, 4096
    out = cl.Buffer(rt.context, cl.mem_flags.WRITE_ONLY, items * 64)
    a, b = np.float32(0.999999), np.float32(1e-7)

    def go():
        k(rt.queue, (items,), None, out, a, b, np.int32(n))
        rt.queue.finish()
    t = median_time(go, repeat)
    return items * n * 8 * 16 * 2 / t / 1e9


def memory_pass(rt, nbytes, repeat=5):
    """Seconds of one device copy of ``nbytes`` (one read and one write pass)."""
    import pyopencl as cl
    a = cl.Buffer(rt.context, cl.mem_flags.READ_WRITE, nbytes)
    b = cl.Buffer(rt.context, cl.mem_flags.READ_WRITE, nbytes)
    cl.enqueue_fill_buffer(rt.queue, a, np.float32(0.5), 0, nbytes)

    def go():
        cl.enqueue_copy(rt.queue, b, a)
        rt.queue.finish()
    return median_time(go, repeat)


def hdr_image(n, seed=0):
    """1e-3 (+ up to 1e-4 noise) with 1e4 points every 64 px, all four channels alike."""
    rng = np.random.default_rng(seed)
    x = np.repeat(1e-3 + 1e-4 * rng.random((n, n, 1)), 4, axis=2)
    x[32::64, 32::64, :] = 1e4
    return x.astype(np.float32)


def spatial_reference(img, k):
    """Exact float64 spatial convolution (zero padding; the FFT's absolute error would swamp
    1e-3 pixels next to 1e4 ones)."""
    h = k.shape[0] // 2
    H, W = img.shape[:2]
    pad = np.zeros((H + 2 * h, W + 2 * h, img.shape[2]))
    pad[h:h + H, h:h + W] = img
    out = np.zeros(img.shape)
    for dy, dx in zip(*np.nonzero(k)):
        out += k[dy, dx] * pad[dy:dy + H, dx:dx + W]
    return out


def dark_error(out, ref):
    dark = ref < 1e-2
    if not dark.any():
        return float("nan")
    return float((np.abs(np.asarray(out, np.float64) - ref)[dark] / ref[dark]).max())


def rel_l2(a, b):
    a = np.asarray(a, np.float64)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=2048)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--radii", default="2,8,32,96")
    ap.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results" / "bench_blur.md"))
    ap.add_argument("--no-fft", action="store_true", help="skip scipy.signal.fftconvolve")
    ap.add_argument("--hdr-size", type=int, default=512, help="HDR case size (0: skip)")
    args = ap.parse_args(argv)

    import cv2
    import pyopencl as cl
    from scipy.signal import fftconvolve

    import defocus_cl as dc

    from defocus_cl.aperture import Disk
    from defocus_cl.backends.cl_convolve import ConvolutionEngine
    from defocus_cl.backends.cl_runtime import CLRuntime

    rt = CLRuntime()
    eng = ConvolutionEngine(rt)
    info = machine_info(rt)
    N = args.size
    img = np.random.default_rng(0).random((N, N, 4), dtype=np.float32)
    img64 = img.astype(np.float64)
    mf = cl.mem_flags
    src = cl.Buffer(rt.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=img)
    dst = cl.Buffer(rt.context, mf.READ_WRITE, img.nbytes)
    q = rt.queue
    peak = flop_peak(rt, args.repeat)
    t_mem = memory_pass(rt, img.nbytes, args.repeat)
    info["float16 FMA peak (micro-benchmark)"] = f"{peak:.0f} GFLOP/s"
    info["memory pass (device copy of one image)"] = f"{t_mem * 1e3:.2f} ms"
    print(f"peak {peak:.0f} GFLOP/s, memory pass {t_mem * 1e3:.2f} ms", flush=True)
    hdr = hdr_image(args.hdr_size) if args.hdr_size else None

    def fresh():
        """A callable giving a fresh copy of the input per call (made before the timing: each
        timed call reads an array it has not seen, none reused, no copy inside the time)."""
        pool = [img.copy() for _ in range(args.repeat + 1)]
        return lambda: pool.pop()

    rows = []
    for r in [float(x) for x in args.radii.split(",")]:
        fp = Disk().footprint(r)
        k64 = fp.weights
        k32 = k64.astype(np.float32)
        ref = fftconvolve(img64, k64[::-1, ::-1, None], mode="same", axes=(0, 1))

        def run_cl():
            eng.convolve(src, dst, N, N, fp)
            q.finish()

        cpu = []
        t_cl = median_time(run_cl, args.repeat, cpu)
        out = np.empty_like(img)
        cl.enqueue_copy(q, out, dst).wait()
        e_cl = rel_l2(out, ref)
        plan = eng.plan(fp)

        o_cv = None

        def run_cv():
            nonlocal o_cv
            o_cv = cv2.filter2D(img, -1, k32, borderType=cv2.BORDER_CONSTANT)

        cpu_cv = []
        nxt = fresh()
        t_cv = median_time(lambda: cv2.filter2D(nxt(), -1, k32, borderType=cv2.BORDER_CONSTANT),
                           args.repeat, cpu_cv)
        run_cv()
        e_cv = rel_l2(o_cv, ref)
        nxt = fresh()
        t_blur = median_time(lambda: dc.blur(nxt(), r, backend="opencl"), args.repeat)
        e_blur = rel_l2(dc.blur(img, r, backend="opencl"), ref)
        # floors: passes over memory, the plan's flops at the measured peak
        flops = N * N * 4 * (4 * plan.n_spans + 2 * plan.n_taps)
        t_floor = max(3 * t_mem, flops / (peak * 1e9))
        h_cl = h_blur = h_cv = float("nan")
        if hdr is not None:
            href = spatial_reference(hdr, k64)
            n = hdr.shape[0]
            hs = cl.Buffer(rt.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=hdr)
            hd = cl.Buffer(rt.context, mf.READ_WRITE, hdr.nbytes)
            eng.convolve(hs, hd, n, n, fp).wait()
            ho = np.empty_like(hdr)
            cl.enqueue_copy(q, ho, hd).wait()
            h_cl = dark_error(ho, href)
            h_blur = dark_error(dc.blur(hdr, r, backend="opencl"), href)
            h_cv = dark_error(cv2.filter2D(hdr, -1, k32, borderType=cv2.BORDER_CONSTANT), href)

        t_fft = e_fft = float("nan")
        if not args.no_fft:
            o_fft = None

            def run_fft():
                nonlocal o_fft
                o_fft = fftconvolve(img, k32[::-1, ::-1, None], mode="same", axes=(0, 1))

            t_fft = median_time(run_fft, max(3, args.repeat // 2) if r > 32 else args.repeat)
            e_fft = rel_l2(o_fft, ref)
        rows.append(dict(r=r, path=plan.path, spans=plan.n_spans, taps=plan.n_taps,
                         t_cl=t_cl, e_cl=e_cl, c_cl=cpu[0], c_cv=cpu_cv[0], t_cv=t_cv, e_cv=e_cv, t_fft=t_fft, e_fft=e_fft,
                         t_blur=t_blur, e_blur=e_blur, t_floor=t_floor, flops=flops,
                         h_cl=h_cl, h_blur=h_blur, h_cv=h_cv))
        print(f"r={r:g}: opencl {t_cl * 1e3:.1f} ms ({plan.path}, {t_cl / t_floor:.1f}x its floor), "
              f"dc.blur {t_blur * 1e3:.1f} ms, cv2 {t_cv * 1e3:.1f} ms, fft {t_fft * 1e3:.1f} ms; "
              f"HDR dark max rel: opencl {h_cl:.2g}, dc.blur {h_blur:.2g}, cv2 {h_cv:.2g}", flush=True)

    lines = [f"# Disk blur, {N}x{N} RGBA float32, zero padding", ""]
    lines += [f"- **{k}**: {v}" for k, v in info.items()]
    lines += [f"- medians of {args.repeat} runs after a warm-up; error = relative L2 against a "
              "float64 FFT reference of the same float32 input", ""]
    lines.append("| r | opencl path (spans+taps) | opencl ms | opencl CPU ms | rel L2 | cv2.filter2D ms | "
                 "cv2 CPU ms | rel L2 | speed-up vs cv2 (wall) | scipy fftconvolve ms | rel L2 |")
    lines.append("|---|---|---|---|---|---|---|---|---|---|---|")
    for d in rows:
        lines.append(f"| {d['r']:g} | {d['path']} ({d['spans']}+{d['taps']}) | {d['t_cl'] * 1e3:.1f} | "
                     f"{d['c_cl'] * 1e3:.1f} | {d['e_cl']:.2e} | {d['t_cv'] * 1e3:.1f} | {d['c_cv'] * 1e3:.1f} | "
                     f"{d['e_cv']:.2e} | {d['t_cv'] / d['t_cl']:.2f}x | {d['t_fft'] * 1e3:.1f} | {d['e_fft']:.2e} |")
    lines += ["", "## Host to host, floors, HDR", "",
              "| r | dc.blur ms (host to host) | rel L2 | vs cv2 | opencl floor ms | opencl / floor | "
              "HDR dark max rel: opencl | dc.blur | cv2 |", "|---|---|---|---|---|---|---|---|---|"]
    for d in rows:
        lines.append(f"| {d['r']:g} | {d['t_blur'] * 1e3:.1f} | {d['e_blur']:.2e} | {d['t_cv'] / d['t_blur']:.2f}x | "
                     f"{d['t_floor'] * 1e3:.1f} | {d['t_cl'] / d['t_floor']:.1f} | {d['h_cl']:.2e} | "
                     f"{d['h_blur']:.2e} | {d['h_cv']:.2e} |")
    lines += ["", "floor = max(3 memory passes, the plan's flops at the float16 FMA peak); HDR: the "
              "largest relative error over pixels whose float64 result is < 1e-2 (nan: none)."]
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    lines += ["", "CPU ms = process CPU time (all threads); wall = what a user waits for.",
              f"Load average after the run: {' '.join(f'{x:.2f}' for x in load)}."]
    by_r = {d["r"]: d for d in rows}
    # issue 12's targets: speed-up vs cv2.filter2D at relative L2 <= 1e-6, HDR dark pixels <= 3e-7
    targets = {2.0: 1.0, 8.0: 5.0, 32.0: 2.0, 96.0: 1.0}
    lines += ["", "## Targets (issue 12)", "", "| target | measured | met |", "|---|---|---|"]
    for r, want in targets.items():
        if r in by_r:
            d = by_r[r]
            got = d["t_cv"] / d["t_cl"]
            ok = got >= want and d["e_cl"] <= 1e-6 and not d["h_cl"] > 3e-7
            lines.append(f"| r={r:g}: >= {want:g}x cv2.filter2D, rel L2 <= 1e-6, HDR dark <= 3e-7 | "
                         f"{got:.2f}x, {d['e_cl']:.1e}, {d['h_cl']:.1e} | "
                         f"{'yes' if ok else 'no'} |")
    if 8.0 in by_r and 96.0 in by_r:
        ratio = by_r[96.0]['t_cl'] / by_r[8.0]['t_cl']
        lines.append(f"| time(r=96) / time(r=8) <= 12 | {ratio:.2f} | {'yes' if ratio <= 12 else 'no'} |")
    text = "\n".join(lines) + "\n"
    print(text)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return rows


if __name__ == "__main__":
    main()
