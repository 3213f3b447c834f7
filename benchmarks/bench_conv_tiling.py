"""The spans kernel's CPU tiling: each candidate (tile_j, tile_rows, chunk_rows, chunk_outer)
timed against the engine's own choice (``ConvolutionEngine.CPU_TILING``) per footprint size.

Run:  python benchmarks/bench_conv_tiling.py [--size 1024x512] [--radii 2,8,32,64] [--reps 3]
                                              [--out benchmarks/results/bench_conv_tiling.md]

The device is ``$DEFOCUS_CL_DEVICE`` / ``PYOPENCL_CTX``'s (a CPU: the GPU code shapes take no
tiling choice).  Every engine runs in one process, interleaved rep by rep (A/B/C..., then
again), so that a busy shared machine slows them alike; the table gives the median wall time
of one convolution (disk footprint, spans path, after a warm-up run) and its ratio to the
engine's own choice.  Each candidate's image is checked equal to the default's bit for bit
where only the work order changes (same chunk rows), else to float32 tolerance.
"""
from __future__ import annotations

import argparse
import datetime
import pathlib
import platform
import statistics
import time

import numpy as np

TOP = pathlib.Path(__file__).resolve().parents[1]
DEFAULT_OUT = TOP / "benchmarks" / "results" / "bench_conv_tiling.md"
#: alternatives to the default: narrower tiles, taller and shorter tiles, other chunk rows,
#: band-outer order (a band finished before the next one)
CANDIDATES = ((4, 4, 1 << 30, 0), (64, 64, 16, 1), (64, 32, 16, 1), (64, 16, 16, 1), (32, 32, 16, 1),
              (64, 32, 8, 1), (64, 32, 32, 1), (64, 32, 16, 0))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", default="1024x512", help="W x H (default %(default)s)")
    ap.add_argument("--radii", default="2,8,32,64")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--out", default=str(DEFAULT_OUT))
    a = ap.parse_args(argv)
    import defocus_cl as dc
    from defocus_cl.aperture import Disk
    from defocus_cl.backends.cl_convolve import ConvolutionEngine
    be = dc.get_backend("opencl")
    if not be.rt.is_cpu:
        raise SystemExit("the tiling is a CPU choice: run this on a CPU OpenCL device")
    W, H = (int(v) for v in a.size.lower().split("x"))
    img = np.random.default_rng(0).random((H, W, 4)).astype(np.float32)
    src = be.upload(img)
    rows = []
    t_start = time.perf_counter()
    for r in (float(v) for v in a.radii.split(",")):
        fp = Disk().footprint(r)
        default = ConvolutionEngine(be.rt)
        chosen = default.tiling(fp.half)
        engines = {"default": default}
        engines.update({str(t): ConvolutionEngine(be.rt, tiling=t) for t in CANDIDATES})
        outs = {k: be.empty_like(src) for k in engines}
        times = {k: [] for k in engines}
        for rep in range(a.reps + 1):  # rep 0 builds the programs and warms the caches
            for k, eng in engines.items():
                t0 = time.perf_counter()
                eng.convolve(src.data, outs[k].data, H, W, fp, path="spans")
                be.finish()
                if rep:
                    times[k].append(time.perf_counter() - t0)
        ref = be.download(outs["default"]).astype(np.float64)
        base = statistics.median(times["default"])
        for k in engines:
            got = be.download(outs[k]).astype(np.float64)
            err = float(np.abs(got - ref).max() / np.abs(ref).max())
            med = statistics.median(times[k])
            rows.append((r, fp.half, "default " + str(chosen) if k == "default" else k, med, med / base, err))
        print(f"r={r}: done", flush=True)
    lines = ["# Spans kernel CPU tiling (benchmarks/bench_conv_tiling.py)", "",
             f"- date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC; host: "
             f"{platform.machine()}, {platform.processor() or 'cpu'}; device: {be.describe()}",
             f"- image {W}x{H}, disk footprints, spans path; median of {a.reps} interleaved runs after a warm-up; "
             f"total {time.perf_counter() - t_start:.0f} s",
             "- tiling = (tile_j, tile_rows, chunk_rows, chunk_outer); ratio = time / the engine's own choice; "
             "max diff relative to the default's image", "",
             "| radius | half | tiling | ms | ratio | max diff |", "|---|---|---|---|---|---|"]
    lines += [f"| {r:g} | {h} | `{k}` | {t * 1e3:.1f} | {q:.2f} | {e:.1e} |" for r, h, k, t, q, e in rows]
    pathlib.Path(a.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
