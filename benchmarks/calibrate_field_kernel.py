"""Speed against error of the lens field's per-pixel disk kernel (defocus_cl/lens_kernel.py,
kernels/convolve_field.cl; docs/design.md §8): its sub-row rule ``m^1.5 r >= K`` for each ``K``,
for the area-coverage kernel (``coombs`` and the other convolution models) and the ray kernel
(``auto``'s) apart.

Run:  python benchmarks/calibrate_field_kernel.py [--samples 1000] [--size 1024] [--out FILE]

* **Error**: the L1 distance between the rule's normalised kernel and the converged one
  (``lens_kernel.kernel_error``), over ``--samples`` random geometries drawn with a fixed seed:
  radii log-uniform in [0.05, 60] of either sign (area kernels below 1/2 are the identity), shifts |o| uniform in [0, 1.95] (a fifth in
  [0, 1]) in a random direction, squeeze 1 (half the draws), 2 or 0.5, each draw the area or the
  ray kernel (half and half).  The largest, the 99th percentile and the median per kernel and ``K``.
* **Speed**: one layer of ``--size``^2 under vignetting 1 at c = 3, 10 and 30 px through the
  OpenCL kernel, host array in and out, against the plain disk convolution of the same layer
  (``Backend.convolve``) in the same run: the median of 3 after a warm-up.

The planner's ``PIXEL_K`` and ``PIXEL_K_RAY`` (defocus_cl/planner/field.py) are, per kernel, the
least ``K`` here whose largest error stays within ``FIELD_TOLERANCE``.  Writes
``benchmarks/results/field_kernel.md``.
"""
from __future__ import annotations

import argparse
import datetime
import os
import pathlib
import platform
import time

import numpy as np

import defocus_cl as dc
from defocus_cl.bench.report import cpu_name
from defocus_cl.lens import LensField, window_terms
from defocus_cl.lens_kernel import FieldDisk, kernel_error
from defocus_cl.planner.field import FIELD_TOLERANCE, PIXEL_K, PIXEL_K_RAY, PIXEL_M_MAX

from bench_blur import median_time  # noqa: E402  (benchmarks/ is on the path: the script's folder)

TOP = pathlib.Path(__file__).resolve().parents[1]
KS = (16.0, 24.0, 32.0, 48.0, 64.0, 96.0)


def geometries(n, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        r = float(np.exp(rng.uniform(np.log(0.05), np.log(60.0))))
        c = r if rng.random() < 0.5 else -r
        om = rng.uniform(0.0, 1.95) if rng.random() < 0.8 else rng.uniform(0.0, 1.0)
        th = rng.uniform(0.0, 2 * np.pi)
        s = (1.0, 1.0, 2.0, 0.5)[rng.integers(4)]
        out.append((c, (om * np.cos(th), om * np.sin(th)), max(1.0, s), s, bool(rng.random() < 0.5)))
    return out


def errors(samples, K, m_max):
    return np.array([kernel_error(c, o, R, s, ray, K, m_max) for c, o, R, s, ray in samples])


def speed(be, size, K, m_max, repeat, ray):
    rng = np.random.default_rng(1)
    img = rng.random((size, size, 4))
    f = LensField((size, size), vignetting=1.0)
    rows = []
    for c in (3.0, 10.0, 30.0):
        ramp0, gx, gy, o0x, o0y, kv = window_terms(f, (0, 0))
        spec = FieldDisk(c + ramp0, gx, gy, o0x, o0y, kv, 1.0, 1.0, True, K, m_max, ray, False)
        fp = dc.Disk().footprint(c)   # the plain area-coverage disk, the baseline of both
        t_field = median_time(lambda: be.download(be.convolve_field(be.upload(img), (0, size, 0, size), spec)), repeat)
        t_plain = median_time(lambda: be.download(be.convolve(be.upload(img), fp)), repeat)
        rows.append((c, t_field, t_plain))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--backend", default="opencl")
    ap.add_argument("--out", default=str(TOP / "benchmarks" / "results" / "field_kernel.md"))
    args = ap.parse_args(argv)
    be = dc.get_backend(args.backend)
    t0 = time.perf_counter()
    samples = geometries(args.samples)
    lines = ["# The lens field's per-pixel disk kernel: speed against error", "",
             f"Measured {datetime.date.today().isoformat()} by `python benchmarks/calibrate_field_kernel.py "
             f"--samples {args.samples} --size {args.size}`.", "",
             f"- CPU: {cpu_name()}, {os.cpu_count()} logical cores",
             f"- backend: {be.describe()}",
             f"- numpy {np.__version__}, Python {platform.python_version()}", "",
             f"Sub-rows per pixel row: the least power of two m with m^1.5 r >= K, at most {PIXEL_M_MAX} "
             "(r: the rule radius, the thin lens's half-width included).  Error: L1 distance of the rule's "
             f"normalised kernel from the converged one over the random geometries of each kernel ({args.samples} "
             f"drawn, see the script).  The planner's tolerance is {FIELD_TOLERANCE:.3g}; it uses K = {PIXEL_K:g} "
             f"for the area-coverage kernel and K = {PIXEL_K_RAY:g} for the ray kernel (`auto`'s), each the least "
             f"K whose largest error is within it.  Time: one {args.size}^2 layer under vignetting 1 through that "
             f"kernel, host array in and out, median of {args.repeat}; *plain*: the same layer's area-coverage disk "
             "convolution without the field, in the same run."]
    for ray, default in ((False, PIXEL_K), (True, PIXEL_K_RAY)):
        mine = [g for g in samples if g[4] == ray]
        lines += ["", f"## The {'ray' if ray else 'area-coverage'} kernel ({len(mine)} geometries)", "",
                  "| K | largest error | 99th percentile | median | within tolerance | c = 3: ms (plain) | "
                  "c = 10: ms (plain) | c = 30: ms (plain) |",
                  "|---:|---:|---:|---:|:-:|---:|---:|---:|"]
        for K in KS:
            e = errors(mine, K, PIXEL_M_MAX)
            sp = speed(be, args.size, K, PIXEL_M_MAX, args.repeat, ray)
            cells = " | ".join(f"{tf * 1e3:.0f} ({tp * 1e3:.0f})" for _, tf, tp in sp)
            mark = " (default)" if K == default else ""
            lines.append(f"| {K:g}{mark} | {e.max():.2e} | {np.quantile(e, 0.99):.2e} | {np.median(e):.2e} | "
                         f"{'yes' if e.max() <= FIELD_TOLERANCE else 'no'} | {cells} |")
            print(lines[-1], flush=True)
    lines += ["", f"Run time {time.perf_counter() - t0:.0f} s.", ""]
    pathlib.Path(args.out).write_text("\n".join(lines))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
