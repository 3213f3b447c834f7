"""The host FFT engine's numbers: its error bound's factor, its library, its cost model.

Run:  python benchmarks/bench_fft.py [--size 2048] [--repeat 5] [--out benchmarks/results/bench_fft.md]

1. **Error bound.**  ``fft_engine.convolve`` on adversarial single-channel inputs (uniform,
   sparse HDR, one impulse, half zero, checkerboard, log-normal) at several radii against a
   long-double brute-force convolution: the largest ``max |error| / (u log2(n) rms)`` is what
   ``FFT_ERROR_FACTOR`` stands above (``u = 2^-53``).
2. **Library.**  A float64 forward and inverse real 2-D transform of four 2160^2 planes by
   ducc0, scipy.fft and numpy.fft, on every core where the library threads.
3. **Cost model.**  ``dc.blur`` host to host on the OpenCL CPU device per engine at several
   radii and sizes, against the planner's predictions (``fft_engine.seconds`` and the
   backend's ``convolution_seconds``): the constants in ``fft_engine`` and ``cl_convolve``
   come from this table.
"""
from __future__ import annotations

import argparse
import math
import os
import pathlib
import platform
import time

import numpy as np


def median_time(fn, repeat):
    fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def exact(img, w):
    h = w.shape[0] // 2
    H, W = img.shape
    pad = np.zeros((H + 2 * h, W + 2 * h), np.longdouble)
    pad[h:h + H, h:h + W] = img
    out = np.zeros(img.shape, np.longdouble)
    wl = w.astype(np.longdouble)
    for i, j in zip(*np.nonzero(w)):
        out += wl[i, j] * pad[i:i + H, j:j + W]
    return out


def cases(n, rng):
    sparse = np.full((n, n), 1e-3) + 1e-4 * rng.random((n, n))
    sparse[n // 4::n // 2, n // 4::n // 2] = 1e4
    impulse = np.zeros((n, n))
    impulse[n // 2, n // 2] = 1.0
    half = rng.random((n, n))
    half[:, : n // 2] = 0
    return {"uniform": rng.random((n, n)), "sparse HDR": sparse, "impulse": impulse, "half zero": half,
            "checkerboard": (np.indices((n, n)).sum(0) % 2).astype(float),
            "log-normal": np.exp(rng.normal(0, 4, (n, n)))}


def error_section(args):
    from defocus_cl.aperture import get_aperture
    from defocus_cl.backends import fft_engine
    rng = np.random.default_rng(1)
    rows = []
    for ap, r in (("disk", 4.0), ("disk", 16.0), ("polygon:6", 9.5), ("gaussian", 6.0), ("disk", 40.0)):
        fp = get_aperture(ap).footprint(r)
        for name, img in cases(args.error_size, rng).items():
            rep = {}
            out = fft_engine.convolve(img[..., None], fp, rel_tol=1.0, report=rep)[..., 0]
            L0, L1 = rep["grid"]
            rms = math.sqrt(float(np.sum(img ** 2)) / (L0 * L1))
            err = float(np.max(np.abs(out.astype(np.longdouble) - exact(img, fp.weights))))
            ratio = err / (2.0 ** -53 * math.log2(L0 * L1) * rms)
            rows.append((ap, r, name, err, ratio))
            print(f"error {ap} r={r:g} {name}: {err:.2e} ({ratio:.3f})", flush=True)
    worst = max(rows, key=lambda t: t[4])
    lines = ["## 1. The error bound", "",
             f"{args.error_size}^2 single-channel cases; error = the largest absolute difference from a long-double "
             "brute-force convolution; ratio = error / (2^-53 log2(grid points) rms).", "",
             "| aperture | r | case | max error | ratio |", "|---|---|---|---|---|"]
    lines += [f"| {a} | {r:g} | {c} | {e:.2e} | {q:.3f} |" for a, r, c, e, q in rows]
    lines += ["", f"Largest ratio: **{worst[4]:.3f}** ({worst[2]}, {worst[0]} r = {worst[1]:g}); "
              f"`FFT_ERROR_FACTOR` = {fft_engine.FFT_ERROR_FACTOR:g}, {fft_engine.FFT_ERROR_FACTOR / worst[4]:.1f}x above it."]
    return lines


def library_section(args):
    L = 2160
    x = np.random.default_rng(0).random((4, L, L))
    n = os.cpu_count() or 1
    libs = {}
    try:
        import ducc0.fft as d
        libs[f"ducc0 (nthreads={n})"] = lambda: d.c2r(d.r2c(x, axes=(1, 2), nthreads=n), axes=(1, 2), lastsize=L,
                                                     forward=False, inorm=2, nthreads=n, allow_overwriting_input=True)
    except ImportError:
        pass
    try:
        import scipy.fft as sf
        libs[f"scipy.fft (workers={n})"] = lambda: sf.irfft2(sf.rfft2(x, axes=(1, 2), workers=n), s=(L, L),
                                                               axes=(1, 2), workers=n)
    except ImportError:
        pass
    libs["numpy.fft"] = lambda: np.fft.irfft2(np.fft.rfft2(x, axes=(1, 2)), s=(L, L), axes=(1, 2))
    lines = ["## 2. The library", "", f"Forward and inverse float64 real 2-D transforms of 4 planes of {L}^2, "
             f"median of {args.repeat}.", "", "| library | ms |", "|---|---|"]
    for name, fn in libs.items():
        t = median_time(fn, args.repeat)
        lines.append(f"| {name} | {t * 1e3:.0f} |")
        print(f"library {name}: {t * 1e3:.0f} ms", flush=True)
    return lines


def cost_section(args):
    import defocus_cl as dc
    from defocus_cl.aperture import Disk
    from defocus_cl.backends import fft_engine
    be = dc.get_backend("opencl")
    lines = ["## 3. The cost model", "", f"`dc.blur` host to host on {be.describe()}, RGBA float32, median of "
             f"{args.repeat}; *predicted*: the planner's figures.", "",
             "| size | r | spatial ms | predicted | fft ms | predicted | ratio spatial / predicted | fft / predicted |",
             "|---|---|---|---|---|---|---|---|"]
    for n in (512, args.size):
        img = np.random.default_rng(0).random((n, n, 4), dtype=np.float32)
        for r in (4.0, 16.0, 32.0, 48.0, 96.0):
            fp = Disk().footprint(r)
            ts = median_time(lambda: dc.blur(img, r, backend="opencl", engine="spatial"), args.repeat)
            tf = median_time(lambda: dc.blur(img, r, backend="opencl", engine="fft"), args.repeat)
            ps = be.convolution_seconds((n, n), fp)
            pf = fft_engine.seconds(n, n, fp.half)
            lines.append(f"| {n} | {r:g} | {ts * 1e3:.1f} | {ps * 1e3:.1f} | {tf * 1e3:.1f} | {pf * 1e3:.1f} | "
                         f"{ts / ps:.2f} | {tf / pf:.2f} |")
            print(lines[-1], flush=True)
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=2048)
    ap.add_argument("--error-size", type=int, default=96)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--skip", default="", help="sections to skip: error,library,cost")
    ap.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results" / "bench_fft.md"))
    args = ap.parse_args(argv)
    from defocus_cl.bench.report import cpu_name
    from defocus_cl.backends import fft_engine
    skip = set(filter(None, args.skip.split(",")))
    load = os.getloadavg()
    lines = ["# The host FFT engine (`benchmarks/bench_fft.py`)", "",
             f"- **CPU**: {cpu_name()}, {os.cpu_count()} logical cores", f"- **library**: {fft_engine.library()}",
             f"- numpy {np.__version__}, Python {platform.python_version()}; "
             f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; load average before {load[0]:.2f}", ""]
    for name, section in (("error", error_section), ("library", library_section), ("cost", cost_section)):
        if name not in skip:
            lines += section(args) + [""]
    text = "\n".join(lines)
    print(text)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)


if __name__ == "__main__":
    main()
