"""Scheduler benchmark: what `auto` buys, and tiling past a device budget.

Run:  python benchmarks/scheduler.py [-o benchmarks/results/scheduler.md] [--quick]

1. Two-layer 512^2 scenes from real photographs (scikit-image data images):
   a horse silhouette cut from `chelsea` over `astronaut`, both planes
   defocused, and the same scene with the occluder in focus.  For each:
   time and PSNR (against rpb with 4096 samples) of auto, rpb at the same
   samples, coombs; auto's tile counts.
2. Time per model (OpenCL) on those scenes and on a 3-layer scene.
3. A 4096^2 four-layer scene rendered untiled and with a small
   `max_device_bytes`: the same image within 1e-6, the passes, the plan's
   peak estimate and the measured peak device allocation, both under the
   budget.
4. Asynchronous transfers on and off on the same tiled renders (kept only
   because it measured faster).
5. Streaming: a tall scene of file layers rendered with `render_to_file`;
   the host's peak allocation (tracemalloc) against the layers' and one
   frame's size, and the image against the in-memory render.

Times are medians of 3 runs after a warm-up (section 1: of 5, the models
interleaved); `render` downloads its result, which waits for the device.
Needs the `bench` extra (scikit-image).
"""
from __future__ import annotations

import argparse
import gc
import os
import platform
import statistics
import sys
import time

import numpy as np

import defocus_cl as dc


def _machine():
    from defocus_cl.bench.report import cpu_name
    cpu = cpu_name()
    be = dc.get_backend("opencl")
    import pyopencl
    return (f"{cpu}, {os.cpu_count()} cores; OpenCL: {be.describe()}; Python {platform.python_version()}, "
            f"NumPy {np.__version__}, pyopencl {pyopencl.VERSION_TEXT}; load average before the run "
            f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")


def _timed(fn, runs=3):
    fn()
    ts = []
    for _ in range(runs):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), out


def _psnr(a, b, margin):
    d = (np.asarray(a, np.float64) - np.asarray(b, np.float64))[margin:-margin, margin:-margin, :3]
    mse = float(np.mean(d * d))
    return float("inf") if mse == 0 else 10 * np.log10(1.0 / mse)


def photo_scene(size, c_front, c_back):
    from skimage import data, transform
    fgimg = transform.resize(data.chelsea(), (size, size), anti_aliasing=True)
    bgimg = transform.resize(data.astronaut(), (size, size), anti_aliasing=True)
    horse = transform.resize((~data.horse()).astype(float), (size, size), anti_aliasing=True)
    bg = np.concatenate([bgimg ** 2.2, np.ones((size, size, 1))], axis=2)
    fg = np.concatenate([fgimg ** 2.2 * horse[..., None], horse[..., None]], axis=2)
    return dc.Scene([dc.Layer(fg, coc=c_front, name="horse"), dc.Layer(bg, coc=c_back, name="astronaut")])


def layered_scene(size, cocs, seed=1):
    """Procedural textured layers: discs and bars over a textured background."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:size, :size].astype(np.float32) / size
    layers = []
    for k, c in enumerate(cocs):
        tex = np.stack([0.5 + 0.4 * np.sin((xx * (7 + k) + yy * 3) * 6.3),
                        0.5 + 0.4 * np.cos((yy * (5 + k) - xx * 2) * 6.3),
                        0.5 + 0.3 * np.sin((xx + yy) * (11 + k) * 6.3)], axis=2)
        if k == len(cocs) - 1:
            alpha = np.ones((size, size), np.float32)
        else:
            cx, cy = rng.uniform(0.2, 0.8, 2)
            alpha = (((xx - cx) ** 2 + (yy - cy) ** 2) < (0.08 + 0.05 * k) ** 2).astype(np.float32)
            alpha = np.maximum(alpha, ((np.abs(xx - (0.15 + 0.2 * k)) < 0.03) & (yy > 0.3)).astype(np.float32))
        rgba = np.concatenate([tex * alpha[..., None], alpha[..., None]], axis=2)
        layers.append(dc.Layer(rgba, coc=c, name=f"L{k}"))
    return dc.Scene(layers)


def auto_section(size, samples, lines):
    lines.append(f"## `auto` against `rpb` ({size}x{size} photo scenes, OpenCL, {samples} samples)\n")
    lines.append("PSNR against `rpb` with 4096 samples (interior, a band of the largest reach excluded).\n")
    lines.append("| scene | c_f / c_b | model | time (ms) | PSNR (dB) | tiles convolve / coombs / rpb | speed-up of auto over rpb |")
    lines.append("|---|---|---|---|---|---|---|")
    results = {}
    for label, cf, cb in (("both defocused", -6.0, 8.0), ("both defocused, focus behind", -9.0, -3.0),
                          ("occluder in focus", 0.0, 8.0)):
        sc = photo_scene(size, cf, cb)
        margin = int(max(abs(cf), abs(cb))) + 2
        ref = dc.render(sc, model="rpb", samples=4096, backend="opencl")
        counts = dc.plan(sc, model="auto", backend="opencl", samples=samples).model_counts
        row, times, outs = {}, {m: [] for m in ("auto", "rpb", "coombs")}, {}
        for m in times:  # warm-up
            outs[m] = dc.render(sc, model=m, samples=samples, backend="opencl")
        for _ in range(5):  # interleaved, so that load on the machine hits every model alike
            for m in times:
                t0 = time.perf_counter()
                dc.render(sc, model=m, samples=samples, backend="opencl")
                times[m].append(time.perf_counter() - t0)
        for m in times:
            row[m] = (statistics.median(times[m]), _psnr(outs[m], ref, margin))
        for model in ("auto", "rpb", "coombs"):
            t, p = row[model]
            tiles = f"{counts['convolve']} / {counts['coombs']} / {counts['rpb']}" if model == "auto" else ""
            speed = f"{row['rpb'][0] / row['auto'][0]:.2f}x" if model == "auto" else ""
            lines.append(f"| {label} | {cf:+.0f} / {cb:+.0f} | {model} | {t * 1e3:.1f} | {p:.2f} | {tiles} | {speed} |")
        results[label] = (row, counts)
    lines.append("")
    return results


def models_section(size, lines):
    lines.append(f"## Time per model (OpenCL, {size}x{size}, ms)\n")
    scenes = {"photo, both defocused": photo_scene(size, -6.0, 8.0),
              "photo, occluder in focus": photo_scene(size, 0.0, 8.0),
              "3 layers": layered_scene(size, (-5.0, 0.0, 7.0))}
    models = [("convolve", "zero"), ("mcb", "zero"), ("coombs", "zero"), ("coombs", "epc"),
              ("rpb", "zero"), ("auto", "zero")]
    lines.append("| scene | " + " | ".join(f"{m}{'+epc' if b == 'epc' else ''}" for m, b in models) + " |")
    lines.append("|---|" + "---|" * len(models))
    for name, sc in scenes.items():
        cells = []
        for m, b in models:
            t, _ = _timed(lambda: dc.render(sc, model=m, boundary=b, backend="opencl"))
            cells.append(f"{t * 1e3:.1f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("")


def tiling_section(size, budget, lines):
    be = dc.get_backend("opencl")
    sc = layered_scene(size, (-7.0, -2.5, 3.0, 9.0), seed=3)
    lines.append(f"## Tiling past a device budget ({size}x{size}, 4 layers, OpenCL)\n")
    lines.append("| model | passes | budget (MiB) | plan peak (MiB) | measured peak (MiB) | one pass (s) | tiled (s) "
                 "| max abs diff | rel L2 |")
    lines.append("|---|---|---|---|---|---|---|---|---|")
    ok = True
    for model in ("coombs", "auto"):
        one = dc.plan(sc, model=model, backend=be, samples=64, max_pass=size)  # one pass: untiled
        assert len(one.passes) == 1
        dc.execute(one, sc, be)  # warm-up: kernel builds, content masks
        t0 = time.perf_counter()
        untiled = dc.execute(one, sc, be)
        t_un = time.perf_counter() - t0
        p = dc.plan(sc, model=model, backend=be, samples=64, max_device_bytes=budget)
        be.release_scratch()
        gc.collect()
        be.reset_peak()
        t0 = time.perf_counter()
        tiled = dc.execute(p, sc, be)
        t_t = time.perf_counter() - t0
        peak = be.peak_bytes
        d = np.abs(tiled.astype(np.float64) - untiled)
        rel = float(np.sqrt((d ** 2).sum() / (untiled.astype(np.float64) ** 2).sum()))
        ok &= rel <= 1e-6 and peak <= budget and p.peak_device_bytes <= budget
        lines.append(f"| {model} | {len(p.passes)} | {budget / 2**20:.1f} | {p.peak_device_bytes / 2**20:.1f} | "
                     f"{peak / 2**20:.1f} | {t_un:.2f} | {t_t:.2f} | {d.max():.2e} | {rel:.2e} |")
        del untiled, tiled, d
    lines.append("")
    lines.append(f"Tiled equals untiled within 1e-6 and stays under the budget: **{'yes' if ok else 'NO'}**. "
                 "The measured peak counts every device array the backend holds plus the convolution "
                 "engine's scratch planes.\n")
    return ok


def async_section(size, budget, lines):
    from defocus_cl.backends.opencl_backend import OpenCLBackend
    sc = layered_scene(size, (-7.0, -2.5, 3.0, 9.0), seed=3)
    bes = {"off": OpenCLBackend(async_transfers=False), "on": OpenCLBackend(async_transfers=True)}
    lines.append(f"## Asynchronous transfers ({size}x{size}, 4 layers, OpenCL)\n")
    lines.append("| model | passes | off (s) | on (s) | on / off | same image |")
    lines.append("|---|---|---|---|---|---|")
    for model, kw in (("coombs", dict(max_device_bytes=budget)), ("coombs", {}),
                      ("auto", dict(max_device_bytes=budget, samples=64))):
        times, imgs = {k: [] for k in bes}, {}
        for k, be in bes.items():
            imgs[k] = dc.execute(dc.plan(sc, model=model, backend=be, **kw), sc, be)  # warm-up
        for _ in range(3):
            for k, be in bes.items():
                p = dc.plan(sc, model=model, backend=be, **kw)
                t0 = time.perf_counter()
                dc.execute(p, sc, be)
                times[k].append(time.perf_counter() - t0)
        off, on = statistics.median(times["off"]), statistics.median(times["on"])
        lines.append(f"| {model} | {len(p.passes)} | {off:.2f} | {on:.2f} | {on / off:.2f} | "
                     f"{'yes' if np.array_equal(imgs['off'], imgs['on']) else 'NO'} |")
        del imgs
    lines.append("")


def stream_section(h, w, lines):
    import tempfile
    import tracemalloc
    from defocus_cl import io as dio
    cocs = (-6.0, -2.0, 3.0, 8.0)
    mem = layered_scene(w, cocs, seed=5)  # square tiles stacked into a tall frame
    max_pass = 256
    lines.append(f"## Streaming file layers ({w} px wide, 4 layers, `render_to_file`, {max_pass}-px passes)\n")
    lines.append("| frame | input files | model | backend | time (s) | host peak (MiB) | float64 layers (MiB) "
                 "| one float32 frame (MiB) | rel L2 to in-memory |")
    lines.append("|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for rows, tiled, runs in ((h // 2, False, (("coombs", "opencl"),)),
                                  (h, False, (("coombs", "opencl"), ("auto", "opencl"), ("coombs", "numpy"))),
                                  (h, True, (("coombs", "opencl"), ("auto", "opencl")))):
            layers = []
            for k, lay in enumerate(mem.layers):
                path = os.path.join(tmp, f"L{k}.exr")
                img = np.tile(lay.rgba, (-(-rows // w), 1, 1))[:rows]
                if tiled:
                    _write_tiled_exr(path, img, 64)
                else:
                    dio.write_image(path, img)
                layers.append(dc.FileLayer(path, coc=cocs[k]))
            fs = dc.Scene(layers)
            ms = dc.Scene([dc.Layer(dio.read_image(l.path), coc=c) for l, c in zip(layers, cocs)])
            for model, backend in runs:
                out = os.path.join(tmp, "out.exr")
                gc.collect()
                tracemalloc.start()
                t0 = time.perf_counter()
                dc.render_to_file(fs, out, model=model, backend=backend, samples=64, max_pass=max_pass)
                t = time.perf_counter() - t0
                _, peak = tracemalloc.get_traced_memory()
                tracemalloc.stop()
                ref = dc.render(ms, model=model, backend=backend, samples=64)
                got = dio.read_image(out).astype(np.float64)
                rel = float(np.sqrt(((got - ref) ** 2).sum() / (np.asarray(ref, np.float64) ** 2).sum()))
                lines.append(f"| {w}x{rows} | {'tiled' if tiled else 'scanline'} EXR | {model} | {backend} | "
                             f"{t:.2f} | {peak / 2**20:.1f} | "
                             f"{4 * rows * w * 32 / 2**20:.0f} | {rows * w * 16 / 2**20:.0f} | {rel:.1e} |")
                del ref, got
            del fs, ms, layers
    lines.append("")
    lines.append("The host peak counts NumPy's allocations (tracemalloc) during the render: the plan, the "
                 "pass buffers and, for scanline input files, one band of full rows per layer (each file "
                 "layer keeps its last band) with its conversions; tiled inputs are read by the tiles a pass "
                 "needs, and the EXR output is written tiled, pass by pass. It does not grow with the "
                 "height.\n")


def _write_tiled_exr(path, img, tile):
    import OpenImageIO as oiio
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], 4, "float")
    spec.channelnames = ("R", "G", "B", "A")
    spec.alpha_channel = 3
    spec.tile_width = spec.tile_height = tile
    out = oiio.ImageOutput.create(path)
    if not (out.open(path, spec) and out.write_image(np.asarray(img, np.float32)) and out.close()):
        raise RuntimeError(f"{path}: tiled write failed")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default=None, help="markdown file to write (default: print)")
    ap.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    args = ap.parse_args(argv)
    size, big, budget = (128, 512, 4 << 20) if args.quick else (512, 4096, 96 << 20)
    tall = (512, 128) if args.quick else (4096, 1024)
    lines = ["# Scheduler benchmark", "",
             f"Generated by `python benchmarks/scheduler.py{' --quick' if args.quick else ''}"
             f"{' -o ' + args.output if args.output else ''}` on "
             f"{time.strftime('%Y-%m-%d')}. Machine: {_machine()}.", ""]
    t0 = time.perf_counter()
    auto_section(size, 256, lines)
    models_section(size, lines)
    ok = tiling_section(big, budget, lines)
    async_section(big, budget, lines)
    stream_section(*tall, lines)
    lines.append(f"Whole run: {time.perf_counter() - t0:.0f} s.")
    text = "\n".join(lines) + "\n"
    if args.output:
        with open(args.output, "w") as f:
            f.write(text)
    print(text)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
