"""Disk blur speed against error: the OpenCL engine vs cv2.filter2D vs scipy FFT.

Run:  python benchmarks/bench_blur.py [--size 2048] [--repeat 5] [--radii 2,8,32,96]

Same 2048x2048 RGBA float32 data, same float32 kernel (the float64
area-coverage disk rounded after normalisation), zero padding everywhere:
* ``opencl``: ``ConvolutionEngine.convolve`` (path chosen by its plan),
  timed with ``queue.finish()`` inside, buffers already on the device;
* ``cv2``: ``cv2.filter2D(img, -1, k32, borderType=BORDER_CONSTANT)``;
* ``fft``: ``scipy.signal.fftconvolve(img, k32[::-1, ::-1, None], "same")``.
Medians over ``--repeat`` runs after one warm-up; relative L2 error of each
against a float64 FFT reference of the float32 input.  Prints a markdown
table and writes it to ``benchmarks/results/bench_blur.md``.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import platform
import time

import numpy as np


def machine_info(rt):
    import cv2
    import pyopencl as cl
    import scipy
    cpu = "unknown"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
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
    args = ap.parse_args(argv)

    import cv2
    import pyopencl as cl
    from scipy.signal import fftconvolve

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
        t_cv = median_time(run_cv, args.repeat, cpu_cv)
        e_cv = rel_l2(o_cv, ref)

        t_fft = e_fft = float("nan")
        if not args.no_fft:
            o_fft = None

            def run_fft():
                nonlocal o_fft
                o_fft = fftconvolve(img, k32[::-1, ::-1, None], mode="same", axes=(0, 1))

            t_fft = median_time(run_fft, max(3, args.repeat // 2) if r > 32 else args.repeat)
            e_fft = rel_l2(o_fft, ref)
        rows.append(dict(r=r, path=plan.path, spans=plan.n_spans, taps=plan.n_taps,
                         t_cl=t_cl, e_cl=e_cl, c_cl=cpu[0], c_cv=cpu_cv[0], t_cv=t_cv, e_cv=e_cv, t_fft=t_fft, e_fft=e_fft))
        print(f"r={r:g}: opencl {t_cl * 1e3:.1f} ms ({plan.path}), cv2 {t_cv * 1e3:.1f} ms, "
              f"fft {t_fft * 1e3:.1f} ms", flush=True)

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
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    lines += ["", "CPU ms = process CPU time (all threads); wall = what a user waits for.",
              f"Load average after the run: {' '.join(f'{x:.2f}' for x in load)}."]
    by_r = {d["r"]: d for d in rows}
    # issue 3's targets: speed-up vs cv2.filter2D at relative L2 <= 1e-6
    targets = {2.0: 1.0, 8.0: 5.0, 32.0: 2.0, 96.0: 1.0}
    lines += ["", "## Targets (issue 3)", "", "| target | measured | met |", "|---|---|---|"]
    for r, want in targets.items():
        if r in by_r:
            d = by_r[r]
            got = d["t_cv"] / d["t_cl"]
            ok = got >= want and d["e_cl"] <= 1e-6
            lines.append(f"| r={r:g}: >= {want:g}x cv2.filter2D, rel L2 <= 1e-6 | {got:.2f}x, {d['e_cl']:.1e} | "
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
