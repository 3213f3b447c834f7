"""Disk blur speed against error: the OpenCL engine vs cv2.filter2D vs scipy FFT.

Run:  python benchmarks/bench_blur.py [--size 2048] [--repeat 5] [--radii 2,8,32,96]

Same 2048x2048 RGBA float32 data, same float32 kernel (the float64
area-coverage disk rounded after normalisation), zero padding everywhere:
* ``opencl``: ``ConvolutionEngine.convolve`` (path chosen by its plan),
  timed with ``queue.finish()`` inside, buffers already on the device;
* ``dc.blur``: host to host, ``dc.blur(img, r, backend="opencl")`` (upload,
  convolution, download), a fresh input array per timed call, with the engine ``auto``
  picks (the spatial kernels or the host FFT, defocus_cl.planner.engine), and each engine
  forced (``engine="spatial"``, ``engine="fft"``);
* ``cv2``: ``cv2.filter2D(img, -1, k32, borderType=BORDER_CONSTANT)``
  (default threads), a fresh input array per timed call;
* ``fft``: ``scipy.signal.fftconvolve(img, k32[::-1, ::-1, None], "same")``.
Medians over ``--repeat`` runs after one warm-up; relative L2 error of each
against a float64 FFT reference of the float32 input.

HDR case (``--hdr-size``, 512): a plane of 1e-3 (+ up to 1e-4 noise) with
points of 1e4 every 64 px, all four channels alike; the largest relative
error over the pixels whose float64 result is < 1e-2, for each method.
Sparse HDR case (``--sparse-size``, 768; at r = 32 and 96): the same plane with points of 1e4
at (128 + 256 i, 128 + 256 j): dark pixels inside the reach of large radii.

``--sweep R1,R2,...``: also time ``dc.blur`` per engine and cv2.filter2D at those radii and
plot time against radius (``benchmarks/results/bench_blur_radius.png``, or beside ``--out``).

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


def hdr_reference(img, k):
    """Exact float64 result of an HDR case (a dim plane with bright points): the plane by a float64
    FFT (its error scales with the plane, ~1e-16 of 1e-3), plus each point's kernel placed
    exactly.  Points: the pixels above 1 (all four channels alike)."""
    from scipy.signal import fftconvolve
    h = k.shape[0] // 2
    pts = img[..., 0] > 1.0
    plane = np.where(pts[..., None], 0.0, img.astype(np.float64))
    out = fftconvolve(plane, k[::-1, ::-1, None], mode="same", axes=(0, 1))
    H, W = pts.shape
    big = np.zeros((H + 2 * h, W + 2 * h, img.shape[2]))
    flipped = k[::-1, ::-1, None]
    for y, x in zip(*np.nonzero(pts)):
        big[y:y + 2 * h + 1, x:x + 2 * h + 1] += flipped * img[y, x].astype(np.float64)
    return out + big[h:h + H, h:h + W]


def dark_error(out, ref):
    dark = ref < 1e-2
    if not dark.any():
        return float("nan")
    return float((np.abs(np.asarray(out, np.float64) - ref)[dark] / ref[dark]).max())


def rel_l2(a, b):
    a = np.asarray(a, np.float64)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def sparse_hdr_image(n, seed=0):
    """Issue 22's sparse HDR case: 1e-3 (+ up to 1e-4 noise), points of 1e4 at
    (128 + 256 i, 128 + 256 j), all four channels alike."""
    rng = np.random.default_rng(seed)
    x = np.repeat(1e-3 + 1e-4 * rng.random((n, n, 1)), 4, axis=2)
    x[128::256, 128::256, :] = 1e4
    return x.astype(np.float32)


def sparse_rows(args, dc):
    import cv2
    from defocus_cl.aperture import Disk
    from defocus_cl.planner.engine import choose as choose_engine
    x = sparse_hdr_image(args.sparse_size)
    rows = []
    for r in (32.0, 96.0):
        fp = Disk().footprint(r)
        ref = hdr_reference(x, fp.weights)
        d = dict(r=r, dark=float((ref < 1e-2).mean()),
                 picked=choose_engine(dc.get_backend("opencl"), fp, x.shape[:2], lambda: x),
                 auto=dark_error(dc.blur(x, r, backend="opencl"), ref),
                 cv2=dark_error(cv2.filter2D(x, -1, fp.weights.astype(np.float32), borderType=cv2.BORDER_CONSTANT), ref))
        for engine in ("spatial", "fft"):
            d[engine] = dark_error(dc.blur(x, r, backend="opencl", engine=engine), ref)
        rows.append(d)
        print(f"sparse HDR r={r:g}: {d}", flush=True)
    return rows


def sweep(args, dc, img, fresh):
    """Time against radius per engine and cv2.filter2D; writes a CSV and a PNG beside --out."""
    import cv2
    from defocus_cl.aperture import Disk
    from defocus_cl.options import ENGINES
    radii = [float(v) for v in args.sweep.split(",")]
    out = pathlib.Path(args.out)
    rows = []
    for r in radii:
        k32 = Disk().footprint(r).weights.astype(np.float32)
        row = {"r": r}
        nxt = fresh()
        row["cv2"] = median_time(lambda: cv2.filter2D(nxt(), -1, k32, borderType=cv2.BORDER_CONSTANT), args.repeat)
        for engine in ENGINES:
            nxt = fresh()
            row[engine] = median_time(lambda: dc.blur(nxt(), r, backend="opencl", engine=engine), args.repeat)
        rows.append(row)
        print(f"sweep r={r:g}: " + ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in row.items() if k != "r"), flush=True)
    csv = out.with_name(out.stem + "_radius.csv")
    csv.write_text("r," + ",".join(f"{k}_ms" for k in ("cv2",) + ENGINES) + "\n" + "".join(
        f"{d['r']:g}," + ",".join(f"{d[k] * 1e3:.2f}" for k in ("cv2",) + ENGINES) + "\n" for d in rows))
    png = out.with_name(out.stem + "_radius.png")
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return f"Time against radius: {csv.name} (matplotlib missing: no plot)."
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for k, style in (("cv2", "k--"), ("spatial", "o-"), ("fft", "s-"), ("auto", "^:")):
        ax.plot([d["r"] for d in rows], [d[k] * 1e3 for d in rows], style, label="cv2.filter2D" if k == "cv2" else f"dc.blur {k}")
    ax.set_xlabel("disk radius (px)")
    ax.set_ylabel("ms, host to host (2048^2 RGBA float32)")
    ax.set_title(dc.get_backend("opencl").describe()[:70], fontsize=8)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    return f"Time against radius: [{png.name}]({png.name}), data in {csv.name}."


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=2048)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--radii", default="2,8,32,96")
    ap.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results" / "bench_blur.md"))
    ap.add_argument("--no-fft", action="store_true", help="skip scipy.signal.fftconvolve")
    ap.add_argument("--hdr-size", type=int, default=512, help="HDR case size (0: skip)")
    ap.add_argument("--sparse-size", type=int, default=768, help="sparse HDR case size (0: skip)")
    ap.add_argument("--sweep", default="", help="radii of the time-against-radius plot (empty: none)")
    args = ap.parse_args(argv)

    import cv2
    import pyopencl as cl
    from scipy.signal import fftconvolve

    import defocus_cl as dc
    from defocus_cl.backends import fft_engine
    from defocus_cl.options import ENGINES
    from defocus_cl.planner.engine import choose as choose_engine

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
        picked = choose_engine(dc.get_backend("opencl"), fp, (N, N), lambda: img)
        by_engine = {}
        for engine in ENGINES[1:]:
            nxt = fresh()
            t = median_time(lambda: dc.blur(nxt(), r, backend="opencl", engine=engine), args.repeat)
            by_engine[engine] = (t, rel_l2(dc.blur(img, r, backend="opencl", engine=engine), ref))
        # floors: passes over memory, the plan's flops at the measured peak
        flops = N * N * 4 * (4 * plan.n_spans + 2 * plan.n_taps)
        t_floor = max(3 * t_mem, flops / (peak * 1e9))
        h_cl = h_blur = h_cv = float("nan")
        if hdr is not None:
            href = hdr_reference(hdr, k64)
            n = hdr.shape[0]
            hs = cl.Buffer(rt.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=hdr)
            hd = cl.Buffer(rt.context, mf.READ_WRITE, hdr.nbytes)
            eng.convolve(hs, hd, n, n, fp).wait()
            ho = np.empty_like(hdr)
            cl.enqueue_copy(q, ho, hd).wait()
            h_cl = dark_error(ho, href)
            h_blur = dark_error(dc.blur(hdr, r, backend="opencl"), href)
            for engine in ENGINES[1:]:
                by_engine[engine] += (dark_error(dc.blur(hdr, r, backend="opencl", engine=engine), href),)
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
                         h_cl=h_cl, h_blur=h_blur, h_cv=h_cv, picked=picked, engines=by_engine))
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
    lines += ["", "## Engines: dc.blur host to host", "",
              f"The host FFT engine: {fft_engine.library()} in float64. *auto*: what `dc.blur` picks, and why.", "",
              "| r | auto picks | spatial ms | rel L2 | HDR dark | vs cv2 | fft ms | rel L2 | HDR dark | vs cv2 | why |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for d in rows:
        (ts, es, *hs), (tf, ef, *hf) = d["engines"]["spatial"], d["engines"]["fft"]
        hs, hf = (hs or [float("nan")])[0], (hf or [float("nan")])[0]
        lines.append(f"| {d['r']:g} | {d['picked'][0]} | {ts * 1e3:.1f} | {es:.2e} | {hs:.2e} | {d['t_cv'] / ts:.2f}x | "
                     f"{tf * 1e3:.1f} | {ef:.2e} | {hf:.2e} | {d['t_cv'] / tf:.2f}x | {d['picked'][1]} |")
    sparse = sparse_rows(args, dc) if args.sparse_size else []
    if sparse:
        lines += ["", f"## Sparse HDR: {args.sparse_size}^2, 1e-3 (+ up to 1e-4) with points of 1e4 at "
                  "(128 + 256 i, 128 + 256 j)", "",
                  "Largest relative error over the pixels whose float64 result is < 1e-2, per engine "
                  "(`dc.blur`, OpenCL float32 results).", "",
                  "| r | dark pixels | auto picks | auto | spatial | fft | cv2.filter2D | why |", "|---|---|---|---|---|---|---|---|"]
        for d in sparse:
            lines.append(f"| {d['r']:g} | {d['dark']:.0%} | {d['picked'][0]} | {d['auto']:.2e} | {d['spatial']:.2e} | "
                         f"{d['fft']:.2e} | {d['cv2']:.2e} | {d['picked'][1]} |")
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    lines += ["", "CPU ms = process CPU time (all threads); wall = what a user waits for.",
              f"Load average after the run: {' '.join(f'{x:.2f}' for x in load)}."]
    by_r = {d["r"]: d for d in rows}
    lines += ["", "## Targets (issue 22): `dc.blur` host to host with the engine auto picks", "",
              "| target | measured | met |", "|---|---|---|"]
    for r, want in {2.0: 1.0, 8.0: 2.0, 32.0: 1.0, 96.0: 1.0}.items():
        if r in by_r:
            d = by_r[r]
            got = d["t_cv"] / d["t_blur"]
            lines.append(f"| r={r:g}: >= {want:g}x cv2.filter2D | {got:.2f}x ({d['picked'][0]}) | {'yes' if got >= want else 'no'} |")
    for d in rows:
        ok = d["e_blur"] <= 1e-6 and not d["h_blur"] > 3e-7
        lines.append(f"| r={d['r']:g}: rel L2 <= 1e-6, HDR dark <= 3e-7 | {d['e_blur']:.1e}, {d['h_blur']:.1e} | "
                     f"{'yes' if ok else 'no'} |")
    for d in sparse:
        ok = d["auto"] <= d["spatial"] * 1.0 or d["auto"] <= 2.0 ** -24 * 2
        lines.append(f"| sparse HDR r={d['r']:g}: auto no worse than spatial | {d['auto']:.2e} vs {d['spatial']:.2e} | "
                     f"{'yes' if ok else 'no'} |")
    if args.sweep:
        lines += ["", sweep(args, dc, img, fresh)]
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
