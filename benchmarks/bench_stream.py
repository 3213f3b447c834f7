"""Streaming benchmark: `defocus-cl render --stream` against the direct cost of the same work.

Run:  python benchmarks/bench_stream.py [--size 24000] [--formats exr,png] [--before DIR]
      [--timeout 900] [--out benchmarks/results/bench_stream.md]

The scene (made here, in bands, never whole): a SIZE x SIZE two-layer scene file whose
layers hold content only in a 1000-px vertical stripe (the front a textured disc pattern at
coc -4, the back an opaque textured stripe at coc +6), written as zip EXR (float) or PNG
(8-bit, a sequential format: it cannot be read by region).

For each format:

* **direct** -- the floor a streamed render is held to: each input decoded once, top to
  bottom (`io.scan_image`, linear premultiplied float32), the content's columns (plus the
  blur's reach) rendered in memory (`dc.render`, OpenCL), and the SIZE^2 output written as a
  tiled zip EXR (`io.StreamWriter`) from that result.  Timed in this process; the three
  parts and their sum.
* **stream** -- `python -m defocus_cl render SCENE -o OUT --stream` in a child process under
  `/usr/bin/time -v`: wall time and peak resident memory; the output is compared band by
  band with the direct result (largest absolute difference, relative L2 in the stripe).
* **before** (``--before DIR``: a copy of an older package, e.g. made with
  ``git archive``) -- the same command with ``PYTHONPATH=DIR``, same files, same run.

Targets (issue 15): streamed time <= 1.5x the direct cost; host memory bounded by the pass
area, not the frame's width; sequential formats decoded once.
"""
from __future__ import annotations

import argparse
import datetime
import os
import pathlib
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
from defocus_cl.bench.report import cpu_name

import defocus_cl as dc
from defocus_cl import io as dio

STRIPE = 1000
COCS = (-4.0, 6.0)
BAND = 512


def stripe_columns(size):
    x0 = max(0, size // 2 - STRIPE // 2)
    return x0, min(size, x0 + STRIPE)


def layer_band(k, y0, y1, size):
    """Rows y0:y1 of layer k, only the stripe's columns (the rest of the row is 0)."""
    x0, x1 = stripe_columns(size)
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    img = np.empty((y1 - y0, x1 - x0, 4), np.float32)
    img[..., 0] = 0.5 + 0.4 * np.sin(xx / (9.0 + k) + k)
    img[..., 1] = 0.5 + 0.4 * np.cos(yy / (13.0 + k))
    img[..., 2] = 0.5 + 0.3 * np.sin((xx + yy) / 29.0)
    if k == 0:  # discs on a 200-px grid inside the stripe
        d = np.hypot((xx - x0) % 200 - 100, yy % 200 - 100)
        a = np.clip(70.0 - d, 0.0, 1.0).astype(np.float32)
    else:
        a = np.ones_like(xx)
    img[..., 3] = a
    img[..., :3] *= a[..., None]
    return img


def make_scene(folder, size, fmt):
    folder.mkdir(parents=True, exist_ok=True)
    x0, x1 = stripe_columns(size)
    names = []
    for k in range(2):
        path = folder / f"layer{k}.{fmt}"
        names.append(path.name)
        if path.exists():
            continue
        with dio.StreamWriter(path, size, size, 4) as wr:
            for y in range(0, size, BAND):
                y1 = min(y + BAND, size)
                rows = np.zeros((y1 - y, size, 4), np.float32)
                rows[:, x0:x1] = layer_band(k, y, y1, size)
                wr.write_rows(rows)
    toml = folder / "scene.toml"
    toml.write_text("".join(f'[[layers]]\nimage = "{n}"\ncoc = {c}\n' for n, c in zip(names, COCS)))
    return toml, [folder / n for n in names]


def direct(paths, size, out):
    """(decode s, render s, write s, result over the rendered columns, its x0)."""
    reach = int(np.ceil(max(abs(c) for c in COCS))) + 2
    x0, x1 = stripe_columns(size)
    c0, c1 = max(0, x0 - 2 * reach), min(size, x1 + 2 * reach)
    t = time.perf_counter()
    crops = []
    for p in paths:
        crop = np.empty((size, c1 - c0, 4), np.float32)
        for y0, rgba in dio.scan_image(p, BAND):
            crop[y0:y0 + rgba.shape[0]] = rgba[:, c0:c1]
        crops.append(crop)
    t_decode = time.perf_counter() - t
    sc = dc.Scene([dc.Layer(c, coc=k) for c, k in zip(crops, COCS)])
    dc.render(dc.Scene([dc.Layer(c[:64], coc=k) for c, k in zip(crops, COCS)]), backend="opencl")  # kernels built
    t = time.perf_counter()
    res = dc.render(sc, backend="opencl")
    t_render = time.perf_counter() - t
    del sc, crops
    t = time.perf_counter()
    T = 64
    with dio.StreamWriter(out, size, size, 4, tile=T) as wr:
        for y in range(0, size, 1024):
            y1 = min(y + 1024, size)
            rows = np.zeros((y1 - y, size, 4), np.float32)
            rows[:, c0:c1] = res[y:y1]
            for x in range(0, size, 1024):
                wr.write_region(y, y1, x, min(x + 1024, size), rows[:, x:x + 1024])
    t_write = time.perf_counter() - t
    return t_decode, t_render, t_write, res, c0


def streamed(scene, out, env_path, timeout):
    """(wall s, peak RSS bytes, ok, stderr tail) of `render --stream` in a child process."""
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    if env_path:
        env["PYTHONPATH"] = env_path
    env["DEFOCUS_CL_PROGRESS"] = "1"
    cmd = ["/usr/bin/time", "-v", sys.executable, "-m", "defocus_cl", "render", str(scene), "-o", str(out),
           "--stream", "--backend", "opencl"]
    t = time.perf_counter()
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env,
                           cwd=tempfile.gettempdir())
    except subprocess.TimeoutExpired:
        return time.perf_counter() - t, None, False, f"did not finish in {timeout} s (stopped)"
    wall = time.perf_counter() - t
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", r.stderr)
    rss = int(m.group(1)) * 1024 if m else None
    tail = [ln for ln in r.stderr.splitlines() if "render [" in ln or "error" in ln.lower()]
    return wall, rss, r.returncode == 0, (tail[-1] if tail else r.stderr[-300:]).strip()


def compare(out, res, c0, size):
    """(largest |difference| outside the rendered columns, relative L2 inside them)."""
    worst, num, den = 0.0, 0.0, 0.0
    c1 = c0 + res.shape[1]
    for y0, rgba in dio.scan_image(out, BAND):
        y1 = y0 + rgba.shape[0]
        inside = rgba[:, c0:c1].astype(np.float64)
        ref = res[y0:y1].astype(np.float64)
        num += float(((inside - ref) ** 2).sum())
        den += float((ref ** 2).sum())
        outside = np.concatenate([rgba[:, :c0].ravel(), rgba[:, c1:].ravel()])
        if outside.size:
            worst = max(worst, float(np.abs(outside).max()))
    return worst, (num / den) ** 0.5 if den else 0.0


def machine():
    cpu = cpu_name()
    mem = ""
    try:
        for line in open("/proc/meminfo"):
            if line.startswith("MemTotal"):
                mem = f", {int(line.split()[1]) / 2**20:.0f} GiB RAM"
    except OSError:
        pass
    be = dc.get_backend("opencl")
    return f"{cpu}, {os.cpu_count()} cores{mem}; OpenCL: {be.describe()}; Python {platform.python_version()}"


def uptime():
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=8000)
    ap.add_argument("--formats", default="exr,png")
    ap.add_argument("--before", help="folder holding an older defocus_cl package to run side by side")
    ap.add_argument("--before-formats", default=None, help="formats to run the older package on (default all)")
    ap.add_argument("--timeout", type=int, default=900, help="seconds a streamed render may run")
    ap.add_argument("--work", default=None, help="folder for the scene and outputs (default a temporary one)")
    ap.add_argument("--out", default=None, help="markdown report (default: printed only)")
    args = ap.parse_args(argv)
    work = pathlib.Path(args.work or tempfile.mkdtemp(prefix="bench_stream-"))
    try:
        return _run(args, work)
    finally:
        if not args.work:
            shutil.rmtree(work, ignore_errors=True)


def _run(args, work):
    lines = [f"# Streaming a {args.size}x{args.size} two-layer scene: `render --stream` against the direct cost",
             "", f"Machine: {machine()}.", f"Date: {datetime.date.today().isoformat()}.",
             f"Before the run: `{uptime()}`.", "",
             f"Scene: two layers, content a {STRIPE}-px vertical stripe (cocs {COCS[0]:+g}, {COCS[1]:+g}), "
             f"model coombs, OpenCL backend; `python benchmarks/bench_stream.py --size {args.size}`.", "",
             "| format | run | time (s) | direct parts: decode / render / write (s) | host peak RSS | "
             "vs direct | output vs direct (max abs outside / rel L2 inside) |",
             "|---|---|---:|---|---:|---:|---|"]
    failed = False
    verdicts = []
    for fmt in args.formats.split(","):
        folder = work / f"{fmt}_{args.size}"
        t = time.perf_counter()
        scene, paths = make_scene(folder, args.size, fmt)
        print(f"{fmt}: scene made in {time.perf_counter() - t:.1f} s ({folder})", flush=True)
        td, tr, tw, res, c0 = direct(paths, args.size, folder / "direct.exr")
        d = td + tr + tw
        print(f"{fmt}: direct {d:.1f} s (decode {td:.1f}, render {tr:.1f}, write {tw:.1f})", flush=True)
        os.remove(folder / "direct.exr")
        lines.append(f"| {fmt} | direct | {d:.1f} | {td:.1f} / {tr:.1f} / {tw:.1f} | | 1 | |")
        runs = [("stream (this branch)", None)]
        if args.before and (args.before_formats is None or fmt in args.before_formats.split(",")):
            runs.append(("stream (before)", args.before))
        for label, env_path in runs:
            out = folder / "streamed.exr"
            wall, rss, ok, tail = streamed(scene, out, env_path, args.timeout)
            cmp_txt = ""
            if ok:
                worst, rel = compare(out, res, c0, args.size)
                cmp_txt = f"{worst:.3g} / {rel:.2g}"
                failed |= env_path is None and (worst > 0 or rel > 1e-6)
                os.remove(out)
            else:
                failed |= env_path is None
                cmp_txt = tail
            rss_txt = "" if rss is None else f"{rss / 2**30:.2f} GiB"
            time_txt = f"{wall:.1f}" if ok else f"> {wall:.0f}"
            lines.append(f"| {fmt} | {label} | {time_txt} | | {rss_txt} | {wall / d:.2f} | {cmp_txt} |")
            print(lines[-1], flush=True)
            if env_path is None:
                verdicts.append(f"- {fmt}: streamed time {wall:.1f} s = {wall / d:.2f}x the direct {d:.1f} s: "
                                f"target <= 1.5x {'met' if ok and wall <= 1.5 * d else 'NOT met'}; host peak "
                                f"{rss_txt} (a full float32 frame is {args.size ** 2 * 16 / 2**30:.1f} GiB)")
        del res
    lines += ["", "Targets (this branch):", *verdicts, "", f"After the run: `{uptime()}`.", ""]
    text = "\n".join(lines)
    print(text)
    if args.out:
        pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(args.out).write_text(text)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
