"""Deep EXR input: reading and slicing time against the render, and the slicing's error.

Run:  python benchmarks/bench_deep.py [--size 512] [--repeat 3] [--model coombs] [--backend opencl]

One deep image of ``size x size`` pixels, three samples each: an opaque textured square in
front (point samples at 1.2 m), a fog slab (volume samples, 2.5 m to 4 m, a smooth density
bump) and a textured plane at 6 m; thin-lens camera 50 mm f/2 focused at 2 m, pixel pitch
20 um (radii -6.4 to +10.7 px).  Timed, in one run on the same data: writing the file
(``deep.write_deep_exr``), reading its samples (``deep.read_deep_exr``), slicing them
(``deep.load_deep`` on the samples read) at each ``coc_tolerance``, and rendering the sliced
scene (``dc.render``, host to host).  Medians over ``--repeat`` runs.  The error is the
largest absolute pixel difference against the same model rendered from a slicing at
``--ref-tolerance`` (0.02 px).  Prints a markdown table and writes it to
``benchmarks/results/bench_deep.md``.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import platform
import statistics
import tempfile
import time

import numpy as np

import defocus_cl as dc
from defocus_cl import deep


def deep_image(n, seed=0):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:n, 0:n]
    a = 0.8 * np.exp(-((xx - n / 2) ** 2 + (yy - n / 2) ** 2) / (0.05 * n * n))
    fog = np.concatenate([a[..., None] * np.array([0.9, 0.6, 0.3]), a[..., None]], -1).reshape(-1, 4)
    bg = np.ones((n * n, 4))
    bg[:, :3] = rng.uniform(0, 1, (n * n, 3))
    fg = np.zeros((n * n, 4))
    sq = ((yy > n // 4) & (yy < n // 2) & (xx > n // 4) & (xx < n // 2)).reshape(-1)
    fg[sq] = 1.0
    fg[sq, :3] = rng.uniform(0, 1, (int(sq.sum()), 3))
    has_fg = sq
    counts = 2 + has_fg.astype(np.int64)
    rows, z, zb = [], [], []
    for p in range(n * n):          # pixel by pixel, front to back (the layout deep files use)
        if has_fg[p]:
            rows.append(fg[p]), z.append(1.2), zb.append(1.2)
        rows.append(fog[p]), z.append(2.5), zb.append(4.0)
        rows.append(bg[p]), z.append(6.0), zb.append(6.0)
    return deep.DeepImage(n, n, counts, np.array(rows, np.float32), np.array(z), np.array(zb))


def timed(fn, repeat):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--model", default="coombs", choices=dc.MODELS)
    ap.add_argument("--backend", default="opencl")
    ap.add_argument("--tolerances", default="1,0.5,0.25,0.1")
    ap.add_argument("--ref-tolerance", type=float, default=0.02)
    ap.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results" / "bench_deep.md"))
    args = ap.parse_args(argv)
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    cam = dc.ThinLens(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=2e-5)
    be = dc.get_backend(args.backend)
    opts = {"samples": 64} if args.model in dc.options.RAY_MODELS else {}
    img = deep_image(args.size)
    n_samples = int(img.counts.sum())
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "shot.exr")
        t_write, _ = timed(lambda: deep.write_deep_exr(path, img), 1)
        t_read, samples = timed(lambda: deep.read_deep_exr(path), args.repeat)
    ref_scene = deep.load_deep(samples, camera=cam, coc_tolerance=args.ref_tolerance)
    dc.render(deep.load_deep(samples, camera=cam, coc_tolerance=1.0), model=args.model, backend=be, **opts)  # warm
    t_ref, ref = timed(lambda: dc.render(ref_scene, model=args.model, backend=be, **opts), 1)
    rows = []
    for tol in [float(t) for t in args.tolerances.split(",")]:
        t_slice, scene = timed(lambda: deep.load_deep(samples, camera=cam, coc_tolerance=tol), args.repeat)
        t_render, out = timed(lambda: dc.render(scene, model=args.model, backend=be, **opts), args.repeat)
        err = float(np.abs(np.asarray(out, np.float64) - ref).max())
        rows.append((tol, len(scene), scene.coc_error, t_slice, t_render, (t_read + t_slice) / t_render, err))
    lines = [
        "# Deep EXR input: read and slice against render",
        "",
        f"`python benchmarks/bench_deep.py --size {args.size} --repeat {args.repeat} --model {args.model} "
        f"--backend {args.backend}`, {time.strftime('%Y-%m-%d %H:%M')} UTC",
        "",
        f"* machine: {platform.processor() or platform.machine()}, {os.cpu_count()} logical cores; "
        f"backend: {be.describe()}; load average before the run: {load} (shared machine)",
        f"* {args.size} x {args.size} px, {n_samples} samples ({args.size * args.size} of them volumes); "
        f"write {t_write:.2f} s (once), read {t_read:.2f} s (median)",
        f"* error: largest absolute pixel difference against `{args.model}` from a slicing at "
        f"{args.ref_tolerance} px ({len(ref_scene)} layers, rendered in {t_ref:.2f} s)",
        "",
        "| coc_tolerance (px) | layers | largest radius moved (px) | slice (s) | render (s) | "
        "(read + slice) / render | max abs error |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for tol, n, e, ts, tr, ratio, err in rows:
        lines.append(f"| {tol:g} | {n} | {e:.3f} | {ts:.2f} | {tr:.2f} | {ratio:.2f} | {err:.2e} |")
    text = "\n".join(lines) + "\n"
    print(text)
    pathlib.Path(args.out).write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
