"""Fitting the blur to photographs (dc.fit) and image apertures (dc.ImageAperture).

Run:  python benchmarks/bench_fit.py [--size 1024] [--thesis 480x320] [--samples 2048] [--repeat 3]
      (``--quick``: tiny inputs, a check that the script runs; its numbers mean nothing)

Sections, all in one run on the same machine:

1. **The thesis' §4.1 situation, synthetic** (its photographs are not available): a dark
   background board with two white stripes, in focus; an opaque dark foreground board with a
   printed pattern, defocused by a pillbox of radius 21.8 px, its edge 14 px from the second
   stripe.  The "photograph" is the ray-traced reference (``rpb``, ``--samples`` samples) plus
   noise sigma 0.01 and 8-bit quantisation.  Fitted in the foreground region from a start of
   r = 8 with a disk and a Gaussian (``auto``, the default model) and with the thesis' own
   area-coverage kernel (``coombs``): radius (sigma for the Gaussian), PSNR in the region.
2. **The area-coverage bias**: one plane, true radius r, photographed by the ray reference
   (no noise); fitted radius with ``auto`` and ``coombs`` against sqrt(r^2 + 1/3), for white-
   noise texture and for smooth content (a blurred step pattern).
3. **ImageAperture accuracy**: a 513^2 area-antialiased disk / hexagon image against ``disk``
   / ``polygon:6`` (relative L2 of the kernels).
4. **ImageAperture cost**: OpenCL convolution of a ``--size``^2 RGBA image (device to device,
   median of ``--repeat``) with ``disk``, the disk image, the hexagon image and a soft image (a
   Gaussian blob: no equal-weight runs, the direct path), at r = 8, 32, 96, timed round robin.
5. **Time to fit two radii** on a ``--size``^2 two-layer scene (a textured disk in front at
   c = -5, a textured background at c = +3, start -2 / +1), on each backend: what a user waits
   for, renders, radii.

Writes ``benchmarks/results/bench_fit.md`` (``--out``).
"""
from __future__ import annotations

import argparse
import math
import os
import pathlib
import platform
import time

import numpy as np
from defocus_cl.bench.report import cpu_name

import defocus_cl as dc
from defocus_cl.geometry import Box
from defocus_cl.aperture import Disk, ImageAperture, Polygon, polygon_ray_coverage


def _load():
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _photo(scene, rng, samples, **kw):
    ref = dc.render(scene, model="rpb", samples=samples, backend="opencl", **kw)[..., :3]
    return np.round(np.clip(ref + rng.normal(0.0, 0.01, ref.shape), 0.0, 1.0) * 255.0) / 255.0


def thesis(W, H, samples, rng):
    """Section 1."""
    yy, xx = np.mgrid[:H, :W]
    edge = W // 2
    bg = np.ones((H, W, 4))
    bg[..., :3] = 0.06
    for x0 in (W // 8, edge + 14):             # the focusing aid, and the stripe behind the board
        bg[:, x0:x0 + 12, :3] = 0.9
    fg = np.zeros((H, W, 4))
    board = xx >= edge
    pattern = ((xx // 24 + yy // 24) % 2 == 0) & (((xx + 7) % 24) < 16)
    fg[board] = [0.1, 0.1, 0.1, 1.0]
    fg[board & pattern, :3] = 0.55
    truth = dc.Scene([dc.Layer(fg, coc=-21.8, name="foreground"), dc.Layer(bg, coc=0.0, name="background")])
    t0 = time.perf_counter()
    photo = _photo(truth, rng, samples)
    t_ref = time.perf_counter() - t0
    start = dc.Scene([dc.Layer(fg, coc=-8.0, name="foreground"), dc.Layer(bg, coc=0.0, name="background")])
    region = (edge, 0, W, H)
    rows = []
    for model in ("auto", "coombs"):
        t0 = time.perf_counter()
        r = dc.fit(start, photo, model=model, aperture=("disk", "gaussian"), region=Box.from_xyxy(*region), backend="opencl",
                   max_radius=40.0)
        secs = time.perf_counter() - t0
        for name, c in r.candidates.items():
            rows.append((model, name, c.radii[0], c.radii[1], c.psnr, c.mse, c.evaluations, secs,
                         c.ray_radii[0] if c.ray_radii else None, name == r.aperture))
    return rows, t_ref, region


def bias(rng, samples, radii=(1.0, 2.0, 4.0, 8.0), N=96):
    """Section 2."""
    noise = np.ones((N, N, 4))
    noise[..., :3] = rng.random((N, N, 3))
    yy, xx = np.mgrid[:N, :N]
    steps = np.ones((N, N, 4))
    steps[..., :3] = (((xx // 24) + (yy // 24)) % 2 == 0)[..., None] * 0.8 + 0.1
    steps = dc.render(dc.Scene([dc.Layer(steps, coc=3.0)]), model="coombs", backend="numpy")  # smooth edges
    rows = []
    for label, plane in (("white noise", noise), ("smooth steps", steps)):
        for r in radii:
            ref = dc.render(dc.Scene([dc.Layer(plane, coc=r)]), model="rpb", samples=samples, backend="opencl")
            s = dc.Scene([dc.Layer(plane, coc=0.5)])
            reg = Box.from_xyxy(12, 12, N - 12, N - 12)
            a = dc.fit(s, ref, backend="opencl", region=reg)
            c = dc.fit(s, ref, model="coombs", backend="opencl", region=reg)
            rows.append((label, r, a.radii[0], c.radii[0], math.sqrt(r * r + 1 / 3), a.psnr, c.psnr))
    return rows


def _rel(a, b):
    n = max(a.shape[0], b.shape[0])
    pa, pb = np.pad(a, (n - a.shape[0]) // 2), np.pad(b, (n - b.shape[0]) // 2)
    return float(np.linalg.norm(pa - pb) / np.linalg.norm(pb))


def accuracy():
    """Section 3."""
    disk_img = Disk().footprint(256.5).weights
    hex_img = Polygon(6).footprint(256.5).weights
    A, P = ImageAperture(disk_img / disk_img.max()), ImageAperture(hex_img / hex_img.max())
    rows = []
    for r in (2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 96.0):
        hex_ray = polygon_ray_coverage(Polygon(6).vertices(r))
        rows.append((r, _rel(A.footprint(r).weights, Disk().footprint(r).weights),
                     _rel(A.ray_footprint(r).weights, Disk().ray_footprint(r).weights),
                     _rel(P.footprint(r).weights, Polygon(6).footprint(r).weights),
                     _rel(P.ray_footprint(r).weights, hex_ray / hex_ray.sum())))
    return rows, A, P


def cost(size, repeat, A, P):
    """Section 4."""
    be = dc.get_backend("opencl")
    rng = np.random.default_rng(0)
    x = rng.random((size, size, 4)).astype(np.float32)
    img = be.upload(x)
    yy, xx = np.mgrid[:65, :65]
    soft = ImageAperture(np.exp(-((xx - 32.0) ** 2 + (yy - 32.0) ** 2) / (2 * 12.0 ** 2)), radius=32.0)
    rows = []
    apertures = (("disk", Disk()), ("disk image", A), ("hexagon image", P), ("soft image", soft))
    for r in (8.0, 32.0, 96.0):
        fps = [ap.footprint(r) for _, ap in apertures]
        for fp in fps:
            be.download(be.convolve(img, fp))  # warm-up: tables, kernels
        ts = [[] for _ in fps]
        for _ in range(repeat):  # round robin: a load change on the shared machine hits every aperture
            for i, fp in enumerate(fps):
                t0 = time.perf_counter()
                out = be.convolve(img, fp)
                be.rt.queue.finish()
                ts[i].append(time.perf_counter() - t0)
                del out
        base = float(np.median(ts[0]))
        for (label, _), fp, t in zip(apertures, fps, ts):
            plan = be.conv.plan(fp)
            t = float(np.median(t))
            rows.append((r, label, plan.path, plan.n_spans, plan.n_taps, t * 1e3, t / base))
    return rows


def fit_time(size, rng, backends=("opencl", "numpy")):
    """Section 5."""
    N = size
    yy, xx = np.mgrid[:N, :N]
    bg = np.ones((N, N, 4))
    bg[..., :3] = rng.random((N, N, 3))
    fg = np.ones((N, N, 4))
    fg[..., :3] = rng.random((N, N, 3))
    fg *= (((xx - 0.4 * N) ** 2 + (yy - 0.5 * N) ** 2) < (0.3 * N) ** 2)[..., None]
    truth = dc.Scene([dc.Layer(fg, coc=-5.0, name="fg"), dc.Layer(bg, coc=3.0, name="bg")])
    photo = dc.render(truth, model="auto", backend="opencl")[..., :3]
    photo = np.round(np.clip(photo + rng.normal(0, 0.01, photo.shape), 0, 1) * 255) / 255
    start = dc.Scene([dc.Layer(fg, coc=-2.0, name="fg"), dc.Layer(bg, coc=1.0, name="bg")])
    rows = []
    for be in backends:
        t0 = time.perf_counter()
        r = dc.fit(start, photo, backend=be)
        secs = time.perf_counter() - t0
        rows.append((be, secs, r.evaluations, secs / r.evaluations, r.cocs[0], r.cocs[1], r.psnr))
    return rows


def fit_time_only(a):
    """Section 5 on OpenCL alone: the time a user waits for a fit of two radii (issue 22's target)."""
    be = dc.get_backend("opencl")
    load0 = _load()
    ft = fit_time(a.size, np.random.default_rng(2007), backends=("opencl",))
    L = [f"# Time to fit two radii, {a.size}^2, two defocused layers (c = -5, +3; start -2, +1), model auto", "",
         f"- **date**: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}",
         f"- **CPU**: {cpu_name()}, {os.cpu_count()} logical cores",
         f"- **OpenCL**: {be.describe()}",
         f"- **load average before / after**: {load0} / {_load()}",
         f"- command: `python benchmarks/bench_fit.py --fit-time-only --size {a.size}` (section 5 of "
         "bench_fit.md, without its NumPy row)", "",
         "| backend | fit s | renders | s per render | fitted c (fg, bg) | PSNR dB |", "|---|---|---|---|---|---|"]
    for be_name, secs, ev, per, c0, c1, ps in ft:
        L.append(f"| {be_name} | {secs:.1f} | {ev} | {per:.3f} | {c0:+.3f}, {c1:+.3f} | {ps:.2f} |")
    text = "\n".join(L) + "\n"
    out = pathlib.Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--size", type=int, default=1024)
    p.add_argument("--thesis", default="480x320")
    p.add_argument("--samples", type=int, default=2048)
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--quick", action="store_true", help="tiny inputs (a test that the script runs)")
    p.add_argument("--out", help="default benchmarks/results/bench_fit.md (bench_fit_time.md with --fit-time-only)")
    p.add_argument("--fit-time-only", action="store_true", help="section 5 alone, on the OpenCL device")
    a = p.parse_args(argv)
    if a.out is None:
        a.out = str(pathlib.Path(__file__).parent / "results" / ("bench_fit_time.md" if a.fit_time_only else "bench_fit.md"))
    if a.fit_time_only:
        return fit_time_only(a)
    if a.quick:
        a.size, a.thesis, a.samples, a.repeat = 48, "96x64", 128, 1
    W, H = (int(v) for v in a.thesis.lower().split("x"))
    rng = np.random.default_rng(2007)
    be = dc.get_backend("opencl")
    load0 = _load()
    t_all = time.perf_counter()
    th, t_ref, region = thesis(W, H, a.samples, rng)
    bi = bias(rng, a.samples, (2.0,), 48) if a.quick else bias(rng, a.samples)
    acc, A, P = accuracy()
    co = cost(a.size, a.repeat, A, P)
    ft = fit_time(a.size, rng)
    L = ["# Fitting the blur to photographs; image apertures" + (" (QUICK: tiny inputs, not benchmarks)"
                                                                 if a.quick else ""),
         "",
         f"- **date**: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}",
         f"- **CPU**: {cpu_name()}, {os.cpu_count()} logical cores",
         f"- **OpenCL**: {be.describe()}",
         f"- **versions**: defocus_cl {dc.__version__}, numpy {np.__version__}, Python {platform.python_version()}",
         f"- **load average before the run**: {load0} (a machine shared with other jobs: compare ratios)",
         f"- command: `python benchmarks/bench_fit.py --size {a.size} --thesis {a.thesis} --samples {a.samples} "
         f"--repeat {a.repeat}`",
         "",
         f"## 1. The thesis' §4.1 situation, synthetic ({W}x{H})",
         "",
         "Background in focus (c = 0: two white stripes on a dark board), opaque foreground board with a printed "
         f"pattern, pillbox r = 21.8 px; photograph = ray-traced reference ({a.samples} samples, "
         f"{t_ref:.1f} s on OpenCL) + noise sigma 0.01 + 8-bit. Fitted over the foreground region x {region[0]}.."
         f"{region[2]}, from r = 8 (max 40). The thesis found r = 21.8 for the pillbox and a worse Gaussian "
         "(sigma = 11.8) on its photograph.",
         "",
         "| model | aperture | fitted foreground radius px | sigma px | background radius px | PSNR dB (region) "
         "| MSE | renders | fit s (both apertures) | best |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for model, name, rf, rb, ps, mse, ev, secs, ray, best in th:
        sig = f"{rf / 2:.2f}" if name == "gaussian" else "-"
        extra = f" (sqrt(r^2 - 1/3) = {ray:.2f})" if ray is not None else ""
        L.append(f"| {model} | {name} | {rf:.3f}{extra} | {sig} | {rb:.3f} | {ps:.2f} | {mse:.3g} | {ev} | "
                 f"{secs:.1f} | {'yes' if best else ''} |")
    L += ["",
          "## 2. The area-coverage bias (one plane, ray-traced photograph, no noise)",
          "",
          "| content | true r | fitted r, auto | fitted r, coombs | sqrt(r^2 + 1/3) | PSNR auto dB | PSNR coombs dB |",
          "|---|---|---|---|---|---|---|"]
    for label, r, fa, fc, pred, pa, pc in bi:
        L.append(f"| {label} | {r:g} | {fa:.3f} | {fc:.3f} | {pred:.3f} | {pa:.1f} | {pc:.1f} |")
    L += ["",
          "`auto` (the ray kernel) recovers r; `coombs`' area-coverage disk is sharper than the photograph's kernel, "
          "so its radius comes out larger on smooth content, towards the second-moment prediction "
          "sqrt(r^2 + 1/3); on white-noise texture the fine detail dominates the error and the bias is smaller.",
          "",
          "## 3. ImageAperture of a rasterised shape (513^2, exact area coverage) against the built-in aperture",
          "",
          "| r | disk image vs disk (rel L2) | ray kernel vs disk's | hexagon image vs polygon:6 "
          "| ray kernel vs polygon:6's (exact, tent) |",
          "|---|---|---|---|---|"]
    for r, d, dr, h, hr in acc:
        L.append(f"| {r:g} | {d:.2e} | {dr:.2e} | {h:.2e} | {hr:.2e} |")
    L += ["",
          "Both kernels cut each rim pixel of a two-level image (a uniform, antialiased shape) by a straight edge "
          "across the local gradient; the area footprint takes each kernel pixel's share of the cut parts, the ray "
          "kernel integrates them against the bilinear tent (the ray samples weigh the same cut parts). "
          "`polygon:6`'s own `ray_footprint` is its area coverage; the last column compares with the exact "
          "tent-smoothed hexagon (`aperture.polygon_ray_coverage`). The error grows as the kernel approaches "
          "the image's resolution (513 px across 2r + 1).",
          "",
          f"## 4. Convolution cost, OpenCL, {a.size}^2 RGBA float32, device to device (median of {a.repeat}, "
          "the apertures timed round robin)",
          "",
          "| r | aperture | path | spans | taps | ms | vs disk |",
          "|---|---|---|---|---|---|---|"]
    for r, label, path, ns, nt, ms, ratio in co:
        L.append(f"| {r:g} | {label} | {path} | {ns} | {nt} | {ms:.1f} | {ratio:.2f}x |")
    L += ["",
          "A uniform image (disk, hexagon) keeps single spans per kernel row: O(r) per pixel, as `disk`. A soft image "
          "(a Gaussian blob, no two weights equal) has no spans: every non-zero weight is a tap, O(r^2) per pixel.",
          "",
          f"## 5. Time to fit two radii, {a.size}^2, two defocused layers (c = -5, +3; start -2, +1), model auto",
          "",
          "| backend | fit s | renders | s per render | fitted c (fg, bg) | PSNR dB |",
          "|---|---|---|---|---|---|"]
    for be_name, secs, ev, per, c0, c1, ps in ft:
        L.append(f"| {be_name} | {secs:.1f} | {ev} | {per:.3f} | {c0:+.3f}, {c1:+.3f} | {ps:.2f} |")
    ratio = ft[1][1] / ft[0][1]
    L += ["", f"numpy / opencl: {ratio:.1f}x.", "",
          f"Total run {time.perf_counter() - t_all:.0f} s. Load average after the run: {_load()}."]
    text = "\n".join(L) + "\n"
    pathlib.Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    pathlib.Path(a.out).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
