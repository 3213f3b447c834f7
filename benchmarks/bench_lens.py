"""What each lens effect of docs/design.md §8 (and the anamorphic squeeze and colour apertures
of §2/§7) costs against the plain render, with ``auto`` and with ``coombs``.

Run:  python benchmarks/bench_lens.py [--repeat 3] [--backend opencl] [--out FILE]

Scenes, each rendered plain and with one effect at a time, one after the other in this run on
one backend, host arrays out:

* **layered**: ``examples/scene/scene.toml`` (three file layers at 1.2, 2 and 10 m, 85 mm f/1.4);
* **layered 1024**: the same kind of scene at 1024² made here (a textured wall at 6 m, a card in
  focus at 2 m, a card at 1.2 m; 50 mm f/1.4, radii -10.2, 0 and +10.2 px);
* **rgbd**: ``examples/rgbd/scene.toml`` (the Middlebury motorcycle, 14 slices); its time is
  ``scene.with_camera(camera)`` (slicing for the camera) plus the render, since a tilted
  camera slices the photo in its own ``c``.

Effects: a tilted plane of focus (``focus_tilt=(-25, 0)``: a miniature look, about the
horizontal axis; ``(0, -25)``, about the vertical one; ``(-20, -20)``, about both, whose kernel
varies along rows and columns alike), vignetting (``v = 1``), anamorphic squeeze (``Disk(squeeze=2)``) and a colour aperture (against the same image as luminance).  Each time is the median of ``--repeat`` runs after one warm-up.  Each
run is paired with a run of the plain render right before it, and the ratio is the median of
the pairs' ratios (a 2-core shared machine's speed drifts between runs; a pair sees the same).

Writes ``benchmarks/results/bench_lens.md`` (``--out``).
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


TOP = pathlib.Path(__file__).resolve().parents[1]
MODELS = ("coombs", "auto")
TARGET = 2.0


def colour_aperture():
    """A colour aperture image whose red disk is wider than its blue one (chromatic fringes)."""
    n = 65
    y, x = np.mgrid[:n, :n] - (n - 1) / 2
    r = np.hypot(x, y)
    img = np.stack([np.clip(32.5 - r, 0, 1), np.clip(30.5 - r, 0, 1), np.clip(28.5 - r, 0, 1)], -1)
    return dc.ImageAperture(img, channels="rgb", radius=32.0)


def cases(scene):
    """``(name, scene, aperture)`` per effect."""
    cam = scene.camera
    out = [("plain", scene, "disk"),
           ("tilt (-25, 0)", scene.with_camera(cam.with_lens(focus_tilt=(-25.0, 0.0))), "disk"),
           ("tilt (0, -25)", scene.with_camera(cam.with_lens(focus_tilt=(0.0, -25.0))), "disk"),
           ("tilt (-20, -20)", scene.with_camera(cam.with_lens(focus_tilt=(-20.0, -20.0))), "disk"),
           ("vignetting 1", scene.with_camera(cam.with_lens(vignetting=1.0)), "disk"),
           ("squeeze 2", scene, dc.Disk(squeeze=2.0))]
    grey = dc.ImageAperture(colour_aperture_grey(), radius=32.0)
    return out + [("image (luminance)", scene, grey), ("image (colour)", scene, colour_aperture())]


def colour_aperture_grey():
    n = 65
    y, x = np.mgrid[:n, :n] - (n - 1) / 2
    return np.clip(30.5 - np.hypot(x, y), 0, 1)


def layered_1024():
    rng = np.random.default_rng(0)
    n = 1024
    wall = np.ones((n, n, 4))
    wall[..., :3] = np.kron(rng.random((n // 8, n // 8, 3)), np.ones((8, 8, 1)))
    y, x = np.mgrid[:n, :n]
    card = np.zeros((n, n, 4))
    card[(abs(x - 400) < 200) & (abs(y - 500) < 300)] = (0.6, 0.3, 0.2, 1.0)
    front = np.zeros((n, n, 4))
    front[(abs(x - 760) < 120) & (abs(y - 620) < 200)] = (0.1, 0.4, 0.6, 1.0)
    cam = dc.ThinLens(focal_length=0.05, f_number=1.4, focus_distance=2.0, pixel_pitch=3e-5)
    return dc.Scene([dc.Layer(front, depth=1.2), dc.Layer(card, depth=2.0), dc.Layer(wall, depth=6.0)], camera=cam)


def _timed(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def run(label, scene, backend, repeat, reslice):
    """``(scene, effect, model, median time, median ratio)`` per case.  Each effect's run is
    paired with a run of its baseline (the plain render; the luminance image for the colour
    aperture) right before it, and the ratio is the median of the pairs' ratios: this machine's
    speed drifts between runs, and a pair sees the same drift."""
    def render_fn(sc, ap, model):
        if reslice:
            return lambda: dc.render(sc.with_camera(sc.camera), model=model, aperture=ap, backend=backend)
        return lambda: dc.render(sc, model=model, aperture=ap, backend=backend)
    cs = cases(scene)
    base_of = {name: ("image (luminance)" if name == "image (colour)" else "plain") for name, _, _ in cs}
    by_name = {name: (sc, ap) for name, sc, ap in cs}
    rows = []
    for name, sc, ap in cs:
        for model in MODELS:
            fn, base = render_fn(sc, ap, model), render_fn(*by_name[base_of[name]], model)
            fn(), base()  # warm-up (kernel builds, tables, allocation)
            ts, ratios = [], []
            for _ in range(repeat):
                tb = _timed(base)
                t = _timed(fn)
                ts.append(t)
                ratios.append(t / tb)
            t, ratio = float(np.median(ts)), float(np.median(ratios))
            rows.append((label, name, model, t, ratio))
            print(f"  {label:8s} {name:18s} {model:7s} {t * 1e3:9.1f} ms  {ratio:5.2f}x", flush=True)
    return rows


def report(rows, be, repeat, wall):
    lines = ["# Lens effects: cost against the plain render", "",
             f"Measured {datetime.date.today().isoformat()} by `python benchmarks/bench_lens.py --repeat {repeat}` "
             f"({wall:.0f} s).", "",
             f"- CPU: {cpu_name()}, {os.cpu_count()} logical cores",
             f"- backend: {be.describe()}",
             f"- numpy {np.__version__}, Python {platform.python_version()}",
             f"- load average before the run: {' '.join(f'{x:.2f}' for x in os.getloadavg())}", "",
             "Host arrays out; one warm-up per case.  *time*: the median of the case's runs.  *ratio*: each "
             "run is paired with a run of the same scene and model plain (the colour aperture: with the same "
             "image aperture as luminance) right before it, and the ratio is the median of the pairs' ratios "
             "(the plain rows: plain against plain, the pairing's own spread).  The issue's target is at most "
             f"{TARGET:g}x.", "",
             "| scene | effect | model | time (ms) | ratio | within 2x |", "|---|---|---|---:|---:|:-:|"]
    for s, n, m, t, ratio in rows:
        lines.append(f"| {s} | {n} | {m} | {t * 1e3:.1f} | {ratio:.2f} | {'yes' if ratio <= TARGET else 'no'} |")
    lines += ["", "What the times are made of is in docs/design.md §8 (a disk's per-pixel kernel under a tilt "
              "or vignetting, its speed against its error in field_kernel.md; other apertures' knots and "
              "levels, printed by `defocus-cl plan`).", ""]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--backend", default="opencl")
    ap.add_argument("--out", default=str(TOP / "benchmarks" / "results" / "bench_lens.md"))
    ap.add_argument("--scenes", default="layered,layered1024,rgbd")
    args = ap.parse_args(argv)
    be = dc.get_backend(args.backend)
    print(be.describe())
    t0 = time.perf_counter()
    rows = []
    wanted = args.scenes.split(",")
    if "layered" in wanted:
        rows += run("layered", dc.load_scene(TOP / "examples" / "scene" / "scene.toml").scene, be, args.repeat, False)
    if "layered1024" in wanted:
        rows += run("layered 1024", layered_1024(), be, args.repeat, False)
    if "rgbd" in wanted:
        rows += run("rgbd", dc.load_scene(TOP / "examples" / "rgbd" / "scene.toml").scene, be, args.repeat, True)
    text = report(rows, be, args.repeat, time.perf_counter() - t0)
    pathlib.Path(args.out).write_text(text)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
