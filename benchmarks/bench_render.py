"""A whole coombs render, host arrays in and out, against the same model written by hand.

Run:  python benchmarks/bench_render.py [--size 2048] [--repeat 5] [--out benchmarks/results/bench_render.md]

The scene: four layers of ``--size`` squared RGBA float32 at c = -12, 0, +8, +30 px (a
textured disk in front, an in-focus panel, a half-transparent grid, an opaque background),
zero boundary, the area-coverage disk.  Both sides get the same float32 arrays:

* ``defocus_cl``: ``dc.render(dc.Scene([dc.Layer(...), ...]), model="coombs",
  backend="opencl")`` -- making the scene (validation, the one conversion) and rendering,
  timed together and apart;
* by hand, as a user would write it with OpenCV and NumPy (the code is :func:`by_hand`):
  per layer back to front ``B = cv2.filter2D(P, -1, k, borderType=BORDER_CONSTANT)``,
  ``C = B + (1 - B[..., 3:4]) * C`` (a radius-0 layer is used as it is), with OpenCV's
  default thread count.

Every timed call gets fresh copies of the layers (made outside the timing), so nothing
comes from a cache; medians of ``--repeat`` after one warm-up.  The render's time inside
kernels is measured from OpenCL profiling events (a profiling queue), and the rest --
validation, conversion, planning, transfers, the Python between kernels -- reported as
the time outside kernels, with the plan's own time apart; the time inside is broken down by
kernel (medians of each kernel's total per render).  Errors are relative L2 against
a float64 NumPy render of the same scene.  Writes a markdown table with the machine.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import platform
import sys
import time

import numpy as np
from defocus_cl.bench.report import cpu_name

HERE = pathlib.Path(__file__).resolve().parent
COCS = (-12.0, 0.0, 8.0, 30.0)


def scene_arrays(n, seed=0):
    """The four premultiplied float32 layers, front to back."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:n, :n].astype(np.float32) / n

    def texture():
        t = rng.random((n // 8 + 1, n // 8 + 1, 3)).astype(np.float32)
        return np.repeat(np.repeat(t, 8, axis=0), 8, axis=1)[:n, :n]

    def layer(alpha):
        out = np.empty((n, n, 4), np.float32)
        out[..., :3] = texture() * alpha[..., None]
        out[..., 3] = alpha
        return out

    disk = (((xx - 0.35) ** 2 + (yy - 0.4) ** 2) < 0.2 ** 2).astype(np.float32)
    panel = ((xx > 0.55) & (xx < 0.9) & (yy > 0.1) & (yy < 0.6)).astype(np.float32)
    grid = np.where((np.floor(xx * 16) + np.floor(yy * 16)) % 2 == 0, 0.6, 0.0).astype(np.float32)
    return [layer(disk), layer(panel), layer(grid), layer(np.ones((n, n), np.float32))]


def kernel32(r):
    """The area-coverage disk of radius ``r``, normalised in float64, rounded once."""
    import defocus_cl as dc
    return np.asarray(dc.Disk().footprint(r).weights, np.float32)


def by_hand(layers, cocs, kernels):
    """Coombs' model back to front with cv2.filter2D and NumPy (the peer)."""
    import cv2
    C = None
    for P, c in zip(reversed(layers), reversed(cocs)):
        B = P if c == 0 else cv2.filter2D(P, -1, kernels[c], borderType=cv2.BORDER_CONSTANT)
        C = B.copy() if C is None else B + (1.0 - B[..., 3:4]) * C
    return C


class KernelClock:
    """Sums the device time of every kernel a render enqueues (a profiling queue)."""

    def __init__(self):
        from pyopencl import _cl
        self._cl, self.events, self._real = _cl, [], _cl.enqueue_nd_range_kernel
        self.names = []

    def __enter__(self):
        def recording(queue, kernel, *a, **k):
            ev = self._real(queue, kernel, *a, **k)
            self.events.append(ev)
            self.names.append(kernel.function_name)
            return ev
        self._cl.enqueue_nd_range_kernel = recording
        return self

    def __exit__(self, *exc):
        self._cl.enqueue_nd_range_kernel = self._real

    def seconds(self):
        return sum((e.profile.end - e.profile.start) for e in self.events) * 1e-9

    def by_kernel(self) -> dict:
        """Device seconds per kernel name (what the time inside kernels is made of)."""
        out = {}
        for name, e in zip(self.names, self.events):
            out[name] = out.get(name, 0.0) + (e.profile.end - e.profile.start) * 1e-9
        return out


def median(xs):
    return float(np.median(xs))


class FFTClock:
    """Seconds inside the host FFT engine (``fft_engine.convolve``) while the block runs."""

    def __enter__(self):
        from defocus_cl.backends import fft_engine
        self.mod, self.real, self.seconds = fft_engine, fft_engine.convolve, 0.0

        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return self.real(*a, **k)
            finally:
                self.seconds += time.perf_counter() - t0
        fft_engine.convolve = timed
        return self

    def __exit__(self, *exc):
        self.mod.convolve = self.real
        return False


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", type=int, default=2048)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out", type=pathlib.Path, default=HERE / "results" / "bench_render.md")
    args = ap.parse_args(argv)
    import cv2
    import pyopencl as cl
    import defocus_cl as dc
    from defocus_cl.backends.opencl_backend import OpenCLBackend

    n = args.size
    base = scene_arrays(n)
    kernels = {c: kernel32(abs(c)) for c in COCS if c != 0}
    ctx = dc.get_backend("opencl").rt.context
    queue = cl.CommandQueue(ctx, properties=cl.command_queue_properties.PROFILING_ENABLE)
    be = OpenCLBackend(context=ctx, queue=queue)
    make = lambda arrs: dc.Scene([dc.Layer(a, coc=c) for a, c in zip(arrs, COCS)])  # noqa: E731

    ref = dc.render(make(base), model="coombs", backend="numpy")
    out = dc.render(make(base), model="coombs", backend=be)           # warm-up: kernels built
    hand = by_hand(base, COCS, kernels)
    err_dc = float(np.linalg.norm(out - ref) / np.linalg.norm(ref))
    err_hand = float(np.linalg.norm(hand - ref) / np.linalg.norm(ref))

    t_hand, t_scene, t_render, t_kernels, t_plan, t_passes, t_fft, t_spatial = [], [], [], [], [], [], [], []
    engines = [f"{op.name or op.layer} (c = {op.coc:+g}): {op.engine}"
               for op in dc.plan(make(base), model="coombs", backend=be).ops if op.op == "convolve"]
    t_by_kernel = {}
    load0 = os.getloadavg()
    for _ in range(args.repeat):       # interleaved, fresh arrays each call
        arrs = [a.copy() for a in base]
        t0 = time.perf_counter()
        by_hand(arrs, COCS, kernels)
        t_hand.append(time.perf_counter() - t0)

        arrs = [a.copy() for a in base]
        t0 = time.perf_counter()
        sc = make(arrs)
        t1 = time.perf_counter()
        with KernelClock() as clock, FFTClock() as fft_clock:
            dc.render(sc, model="coombs", backend=be)
        t2 = time.perf_counter()
        t_fft.append(fft_clock.seconds)
        t_scene.append(t1 - t0)
        t_render.append(t2 - t1)
        t_kernels.append(clock.seconds())
        for name, sec in clock.by_kernel().items():
            t_by_kernel.setdefault(name, []).append(sec)
        sc2 = make(arrs)
        t0 = time.perf_counter()
        dc.plan(sc2, model="coombs", backend=be)
        t_plan.append(time.perf_counter() - t0)
        # the same render in 1024 px passes (the convolution models' cap before one pass)
        sc3 = make(arrs)
        t0 = time.perf_counter()
        dc.execute(dc.plan(sc3, model="coombs", backend=be, max_pass=1024), sc3, be)
        t_passes.append(time.perf_counter() - t0)
        sc4 = make(arrs)
        t0 = time.perf_counter()
        dc.render(sc4, model="coombs", backend=be, engine="spatial")
        t_spatial.append(time.perf_counter() - t0)
    load1 = os.getloadavg()

    hand_ms, scene_ms, render_ms = median(t_hand) * 1e3, median(t_scene) * 1e3, median(t_render) * 1e3
    kern_ms, plan_ms = median(t_kernels) * 1e3, median(t_plan) * 1e3
    passes_ms = median(t_passes) * 1e3
    total_ms = scene_ms + render_ms
    fft_ms, spatial_ms = median(t_fft) * 1e3, median(t_spatial) * 1e3
    outside = total_ms - kern_ms - fft_ms
    cpu = cpu_name()
    lines = [
        f"# Whole coombs render, {n}x{n}, 4 RGBA float32 layers (c = {', '.join(f'{c:+g}' for c in COCS)} px), "
        "host arrays in and out",
        "",
        f"- **CPU**: {cpu}, {os.cpu_count()} logical cores",
        f"- **OpenCL**: {be.describe()}",
        f"- **versions**: pyopencl {cl.VERSION_TEXT}, cv2 {cv2.__version__} ({cv2.getNumThreads()} threads), "
        f"numpy {np.__version__}, Python {platform.python_version()}",
        f"- **load average** before {' '.join(f'{x:.2f}' for x in load0)}, after {' '.join(f'{x:.2f}' for x in load1)}",
        f"- medians of {args.repeat} interleaved runs after a warm-up, fresh layer arrays per call; "
        "`python benchmarks/bench_render.py" + (f" --size {n}" if n != 2048 else "") + "`",
        "",
        "| what | ms | rel L2 vs float64 |",
        "|---|---|---|",
        f"| by hand: cv2.filter2D per layer + NumPy composite | {hand_ms:.1f} | {err_hand:.2e} |",
        f"| defocus_cl: make the scene (4 x dc.Layer: copy, validation) | {scene_ms:.1f} | |",
        f"| defocus_cl: dc.render(model='coombs', backend='opencl') | {render_ms:.1f} | {err_dc:.2e} |",
        f"| defocus_cl: scene + render (what a user waits for) | {total_ms:.1f} | |",
        f"| of which inside OpenCL kernels (profiling events) | {kern_ms:.1f} | |",
        f"| of which inside the host FFT engine (`engine='auto'` chose it for: "
        f"{', '.join(e for e in engines if e.endswith('fft')) or 'no layer'}) | {fft_ms:.1f} | |",
        f"| of which outside both (validation, conversion, planning, transfers, Python) | {outside:.1f} "
        f"({100 * outside / total_ms:.0f} %) | |",
        f"| of which planning alone (dc.plan) | {plan_ms:.1f} | |",
        *(f"| kernel `{name}` (all its launches in one render) | {median(v) * 1e3:.1f} | |"
          for name, v in sorted(t_by_kernel.items(), key=lambda kv: -median(kv[1]))),
        f"| the render in 1024 px passes (`max_pass=1024`, the earlier default) | {passes_ms:.1f} | |",
        f"| the render with `engine='spatial'` (every layer on the spatial kernels) | {spatial_ms:.1f} | |",
        "",
        f"Speed-up over the hand-written pipeline: **{hand_ms / total_ms:.2f}x** with the scene made "
        f"in the timing, {hand_ms / render_ms:.2f}x for the render alone (target: 2x); time outside "
        f"kernels and the FFT engine {100 * outside / total_ms:.0f} % of scene + render (target: <= 10 %).",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
