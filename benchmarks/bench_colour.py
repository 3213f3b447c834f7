"""What a colour aperture costs: the same render with ``ImageAperture(img)`` (one kernel) and
``ImageAperture(img, channels="rgb")`` (a kernel per colour channel), coombs and auto.

Run:  python benchmarks/bench_colour.py [--size 1024] [--repeat 5] [--backend opencl]
                                        [--out benchmarks/results/bench_colour.md]

The scene is bench_render.py's four layers (c = -12, 0, +8, +30 px, ``--size`` squared). Two
aperture images, each taken both ways:

* ``grey``: a 129 x 129 area-antialiased disk, the same in R, G and B -- the colour render's
  three kernels are the luminance's one, so the ratio is what the per-channel machinery costs;
* ``chromatic``: red a disk of radius 64, green 56, blue 48 (each two-level) -- a real colour
  aperture; its luminance is a soft-edged image (three levels), whose kernel has no spans.

Host arrays in and out, the scene made once; one warm-up per configuration, then the
configurations interleaved ``--repeat`` times (a busy shared machine moves all of them alike);
medians.  The ratio is colour / luminance for the same image, model and backend.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import pathlib
import platform
import statistics
import sys
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent


def _bench_render():
    spec = importlib.util.spec_from_file_location("bench_render", HERE / "bench_render.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def apertures():
    """``{name: (luminance aperture, colour aperture)}``."""
    import warnings
    from defocus_cl.aperture import Disk, ImageAperture

    def disk(r, n=129):
        k = Disk().footprint(r).weights
        k = k / k.max()
        return np.pad(k, (n - k.shape[0]) // 2)
    grey = np.repeat(disk(64.5)[..., None], 3, axis=2)
    chromatic = np.stack([disk(64.5), disk(56.5), disk(48.5)], axis=-1)
    out = {}
    for name, img in (("grey", grey), ("chromatic", chromatic)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # the luminance of a colour image
            out[name] = (ImageAperture(img), ImageAperture(img, channels="rgb"))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=1024)
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--backend", default="opencl")
    p.add_argument("--models", default="coombs,auto")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    import defocus_cl as dc
    from defocus_cl.bench.report import cpu_name
    br = _bench_render()
    layers = br.scene_arrays(a.size)
    sc = dc.Scene([dc.Layer(l, coc=c) for l, c in zip(layers, br.COCS)])
    be = dc.get_backend(a.backend)
    aps = apertures()
    models = a.models.split(",")
    configs = [(img, model, mode) for img in aps for model in models for mode in (0, 1)]
    load0 = os.getloadavg()[0]
    times = {c: [] for c in configs}
    for c in configs:  # warm-up: programs built, kernels cached
        dc.render(sc, model=c[1], aperture=aps[c[0]][c[2]], backend=be)
    for _ in range(a.repeat):
        for c in configs:
            t0 = time.perf_counter()
            dc.render(sc, model=c[1], aperture=aps[c[0]][c[2]], backend=be)
            times[c].append(time.perf_counter() - t0)
    lines = ["# A colour aperture's cost (benchmarks/bench_colour.py)", "",
             f"- host: {cpu_name()}, {platform.machine()}; backend: {be.describe()}",
             f"- scene: bench_render.py's four layers, {a.size} x {a.size}, c = {', '.join(f'{c:+g}' for c in br.COCS)}; "
             f"medians of {a.repeat} interleaved runs after one warm-up each, host arrays in and out",
             f"- load average (1 min) at the start and the end: {load0:.2f}, {os.getloadavg()[0]:.2f} "
             f"({os.cpu_count()} cores; the machine is shared, so the ratio, from interleaved runs, is the figure)", "",
             "| aperture image | model | luminance (s) | colour, channels=\"rgb\" (s) | colour / luminance |",
             "|---|---|---:|---:|---:|"]
    for img in aps:
        for model in models:
            lum = statistics.median(times[(img, model, 0)])
            col = statistics.median(times[(img, model, 1)])
            lines.append(f"| {img} | {model} | {lum:.3f} | {col:.3f} | {col / lum:.2f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if a.out:
        pathlib.Path(a.out).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
