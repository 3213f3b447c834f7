"""Frames and tiles on a Dask LocalCluster against the serial run, side by side on the same data.

Measures (one run, this machine; ratios compare figures of this run only):

* equality: the frames of a sweep and the tiles of a streamed frame rendered by 2 workers
  against the serial run, bit for bit (same backend);
* steady-state time per frame (512 px, a focus pull) and per tile (a streamed frame in
  passes) with the serial loop, 1 worker and 2 workers (cluster started and every worker's
  kernels built first; the start-up is reported on its own);
* the client's own cost per tile (receive, finite check, EXR tile write): the rate no number
  of workers can pass;
* from the plan: bytes each pass reads (its windows, halos included) and sends back.

    python benchmarks/bench_distributed.py [--size 512] [--frames 8] [--big 2048] [--pass 512]
                                          [--out benchmarks/results/bench_distributed.md]
"""
from __future__ import annotations

import argparse
import concurrent.futures
import contextlib
import datetime
import os
import multiprocessing
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

import defocus_cl as dc
from defocus_cl import distributed as dd
from defocus_cl.planner import plan as make_plan
from defocus_cl.stream import render_to_file as serial_stream


def layers(h, w, seed=0):
    rng = np.random.default_rng(seed)
    fg = np.zeros((h, w, 4), np.float32)
    fg[h // 4:3 * h // 4, w // 5:w // 2] = rng.random((3 * h // 4 - h // 4, w // 2 - w // 5, 4))
    fg[..., 3] = np.where(fg[..., 3] > 0, 1.0, 0.0)
    fg[..., :3] *= fg[..., 3:]
    bg = rng.random((h, w, 4)).astype(np.float32)
    bg[..., 3] = 1.0
    return fg, bg


SCENE = """
[camera]
focal_length = 0.05
f_number = 2.0
focus_distance = 2.0
pixel_pitch = {pitch}

[[layers]]
image = "fg.exr"
depth = 1.0

[[layers]]
image = "bg.exr"
depth = 6.0
"""


def warm(toml, focus, big_scene, max_pass, d, kw):
    """On a worker: every frame and every pass of the measured runs once, on its own backend."""
    os.makedirs(d, exist_ok=True)
    be = dd.worker_backend(kw["backend"])
    opts = dict(kw, backend=be)
    sc = dc.scenefile.load_scene(toml).scene
    for f in focus:
        dc.render(sc.with_camera(sc.camera.with_focus(f)), **opts)
    serial_stream(big_scene, os.path.join(d, f"warm{os.getpid()}.exr"), max_pass=max_pass, **opts)


#: the row of a 1-worker cluster as the module ran before its per-task savings: Dask's own
#: idle settings, one frame per task, tiles back through Dask's connections
DEFAULTS = "1, as before"


@contextlib.contextmanager
def _as_before(on):
    """Within: the embedded cluster keeps Dask's defaults and a sweep sends one frame per task."""
    if not on:
        yield
        return
    saved = dd.QUIET_CONFIG, dd.MAX_BATCH
    dd.QUIET_CONFIG, dd.MAX_BATCH = {}, 1
    try:
        yield
    finally:
        dd.QUIET_CONFIG, dd.MAX_BATCH = saved


_serial_scene = {}


def serial_job(what, toml, focus, big_scene, max_pass, d, kw):
    """In the serial process: the focus pull's frames (``what`` = "frames") or the streamed frame
    ("tiles") rendered and written as a serial run does; (outputs, wall s, CPU s of this process)."""
    os.makedirs(d, exist_ok=True)
    if toml not in _serial_scene:
        _serial_scene[toml] = dc.scenefile.load_scene(toml).scene
    sc0 = _serial_scene[toml]
    t0, c0 = time.perf_counter(), cpu_seconds()
    if what == "frames":
        outs = [dc.io.write_image(os.path.join(d, f"f{i:03d}.exr"),
                                  dc.render(sc0.with_camera(sc0.camera.with_focus(f)), **kw))
                for i, f in enumerate(focus)]
    else:
        outs = [serial_stream(big_scene, os.path.join(d, "big.exr"), max_pass=max_pass, **kw)]
    return outs, time.perf_counter() - t0, cpu_seconds() - c0


def cpu_seconds():
    """User + system CPU seconds of this process, every thread (PoCL's included), at the clock's
    resolution (``os.times`` counts in 10 ms ticks)."""
    return time.process_time()


def cluster_cpu(client):
    """CPU seconds of the client process (the LocalCluster's scheduler runs in it) and of every
    worker process (the nannies, which only watch, are left out)."""
    return cpu_seconds() + sum(client.run(cpu_seconds).values())


def label(n):
    return ("1 local worker, as before (Dask's defaults, 1 frame per task, tiles through Dask)" if n == DEFAULTS
            else f"{n} local worker(s)")


def same(a, b):
    return all(np.array_equal(dc.io.read_image(x), dc.io.read_image(y)) for x, y in zip(a, b))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--big", type=int, default=2048)
    ap.add_argument("--pass", dest="max_pass", type=int, default=512)
    ap.add_argument("--model", default="coombs")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds; the best of each is reported")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "bench_distributed.md"))
    a = ap.parse_args(argv)
    be = dc.backends.registry.get_backend("opencl")
    kw = dict(model=a.model, backend="opencl")
    tmp = tempfile.mkdtemp(prefix="bench_distributed_")
    # --- data: a scene file (frames) and a big frame of file layers (tiles) ---
    fg, bg = layers(a.size, a.size)
    dc.io.write_image(os.path.join(tmp, "fg.exr"), fg)
    dc.io.write_image(os.path.join(tmp, "bg.exr"), bg)
    toml = os.path.join(tmp, "scene.toml")
    with open(toml, "w") as fh:
        fh.write(SCENE.format(pitch=2e-4 * 512 / a.size))
    focus = list(np.linspace(1.5, 4.0, a.frames))
    big = os.path.join(tmp, "big")
    os.makedirs(big)
    gfg, gbg = layers(a.big, a.big, seed=1)
    dc.io.write_image(os.path.join(big, "fg.exr"), gfg)
    dc.io.write_image(os.path.join(big, "bg.exr"), gbg)
    del gfg, gbg
    bsc = dc.Scene([dc.FileLayer(os.path.join(big, "fg.exr"), coc=-6.0),
                    dc.FileLayer(os.path.join(big, "bg.exr"), coc=4.0)])
    p = make_plan(bsc, max_pass=a.max_pass, backend=be, model=a.model)
    n_tiles = len(p.passes)

    # --- serial, steady state, in a process of its own (no Dask in it: the clusters' schedulers
    # run in this one), its kernels built by a first run ---
    serial = concurrent.futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))

    def run_serial(what, d):
        return serial.submit(serial_job, what, toml, focus, bsc, a.max_pass, d, kw).result()

    run_serial("frames", os.path.join(tmp, "warm"))
    run_serial("tiles", os.path.join(tmp, "warm"))

    # --- the clusters: start-up, then every worker builds its kernels ---
    stack = contextlib.ExitStack()
    stack.callback(serial.shutdown)
    clients, rows = {}, {}
    for n in (1, 2, DEFAULTS):
        t0 = time.perf_counter()
        with _as_before(n == DEFAULTS):
            clients[n] = stack.enter_context(dd.cluster(workers=1 if n == DEFAULTS else n))
        clients[n].wait_for_workers(1 if n == DEFAULTS else n)
        t_up = time.perf_counter() - t0
        t0 = time.perf_counter()
        clients[n].run(warm, toml, focus, bsc, a.max_pass, os.path.join(tmp, f"w{n}"), kw)
        rows[n] = dict(up=t_up, warm=time.perf_counter() - t0, frame=[], tile=[], cframe=[], ctile=[])
    # Dask's own background (heartbeats, monitors, event loops) with nothing to run: this process
    # (every cluster's scheduler) and each cluster's workers
    time.sleep(0.5)
    w0 = {n: sum(c.run(cpu_seconds).values()) for n, c in clients.items()}
    c0, t0 = cpu_seconds(), time.perf_counter()
    time.sleep(3.0)
    idle_client = (cpu_seconds() - c0) / (time.perf_counter() - t0)
    for n, c in clients.items():
        rows[n]["idle"] = (sum(c.run(cpu_seconds).values()) - w0[n]) / (time.perf_counter() - t0)

    # --- interleaved rounds (the machine is shared): serial, 1 worker, 2 workers; best of each ---
    t_serial_frames, t_serial_big, c_serial_frames, c_serial_big = [], [], [], []
    with stack:
        for r in range(a.rounds):
            ref_frames, t, c = run_serial("frames", os.path.join(tmp, "serial"))
            t_serial_frames.append(t / a.frames)
            c_serial_frames.append(c / a.frames)
            for n, client in clients.items():
                t0, c0 = time.perf_counter(), cluster_cpu(client)
                with _as_before(n == DEFAULTS):
                    outs = dd.sweep(toml, [os.path.join(tmp, f"d{n}", f"f{i:03d}.exr") for i in range(a.frames)],
                                    client=client, focus=focus, **kw)
                rows[n]["frame"].append((time.perf_counter() - t0) / a.frames)
                rows[n]["cframe"].append((cluster_cpu(client) - c0) / a.frames)
                rows[n]["same_frames"] = same(ref_frames, outs)
            (ref_big,), t, c = run_serial("tiles", os.path.join(tmp, "serial"))
            t_serial_big.append(t / n_tiles)
            c_serial_big.append(c / n_tiles)
            for n, client in clients.items():
                t0, c0 = time.perf_counter(), cluster_cpu(client)
                out_big = dd.render_to_file(bsc, os.path.join(tmp, f"d{n}.exr"), client=client,
                                            max_pass=a.max_pass, spool=n != DEFAULTS, **kw)
                rows[n]["tile"].append((time.perf_counter() - t0) / n_tiles)
                rows[n]["ctile"].append((cluster_cpu(client) - c0) / n_tiles)
                rows[n]["same_big"] = same([ref_big], [out_big])
    for r in rows.values():
        r["frame"], r["tile"] = min(r["frame"]), min(r["tile"])
        r["cframe"], r["ctile"] = statistics.median(r["cframe"]), statistics.median(r["ctile"])

    # --- the client's own cost per tile: write the serial result's tiles again ---
    img = dc.io.read_image(ref_big).astype(np.float32)
    tile = next(t for t in (64, 32, 16, 8) if a.max_pass % t == 0)
    t_client = []
    for r in range(a.rounds):  # best of the rounds, as above
        t0 = time.perf_counter()
        with dc.io.StreamWriter(os.path.join(tmp, "client.exr"), a.big, a.big, 4, tile=tile) as w:
            for q in p.passes:
                y0, y1, x0, x1 = q.region
                px = img[y0:y1, x0:x1]
                dc._arrays.all_finite(px)
                w.write_region(y0, y1, x0, x1, px)
        t_client.append((time.perf_counter() - t0) / n_tiles)
    t_client_tile = min(t_client)
    del img

    # --- bytes per pass, from the plan ---
    live = [[op for op in q.ops if op.window is not None] for q in p.passes]
    def area(b):
        return (b[1] - b[0]) * (b[3] - b[2])

    read_px = [sum(area(op.window) for op in ops) for ops in live]
    halo = sum(read_px) / max(1, sum(area(op.region) for ops in live for op in ops if op.region is not None))
    reach = max((op.window[1] - op.window[0] - (q.region[1] - q.region[0])) // 2
                for q, ops in zip(p.passes, live) for op in ops)
    itemsize = be.dtype.itemsize

    load = os.getloadavg()
    cpu = platform.processor() or platform.machine()
    try:
        cpu = subprocess.run(["sh", "-c", "grep -m1 'model name' /proc/cpuinfo | cut -d: -f2"],
                             capture_output=True, text=True).stdout.strip() or cpu
    except OSError:
        pass
    sf_, st_ = min(t_serial_frames), min(t_serial_big)
    csf, cst = (max(1e-9, statistics.median(c)) for c in (c_serial_frames, c_serial_big))
    L = [f"# bench_distributed: frames and tiles on a Dask LocalCluster against the serial run",
         "",
         f"Run {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')} on {cpu} ({os.cpu_count()} cores), "
         f"{be.describe()}; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} at the end (the machine is "
         f"shared). Command: `python benchmarks/bench_distributed.py {' '.join(argv or sys.argv[1:])}`.",
         f"Model `{a.model}`, backend opencl (float32); each worker one process, one thread, PoCL limited to "
         f"its share of the cores (`POCL_MAX_PTHREAD_COUNT` = cores / workers).",
         "",
         f"Frames: a {a.frames}-frame focus pull of a {a.size} px two-layer scene file, rendered and written "
         f"(EXR) per frame. Tiles: a {a.big} px two-layer frame of file layers streamed in {n_tiles} passes of "
         f"{a.max_pass} px into a tiled EXR.",
         "",
         "## Equal to the serial run",
         "",
         "| workers | frames bit for bit | streamed frame bit for bit |",
         "|---|---|---|"]
    for n, r in rows.items():
        L.append(f"| {label(n)} | {'yes' if r['same_frames'] else 'NO'} ({a.frames} frames) | "
                 f"{'yes' if r['same_big'] else 'NO'} ({n_tiles} tiles) |")
    L += ["",
          "## Steady state (cluster started, kernels built on every worker)",
          "",
          f"Best of {a.rounds} interleaved rounds (serial, 1 worker, 2 workers in turn, so the other users' "
          "load falls on each alike).",
          "",
          "| run | per frame (wall) | vs serial | CPU s per frame | per tile (wall) | vs serial | CPU s per tile |",
          "|---|---|---|---|---|---|---|",
          f"| serial (a process of its own, no Dask) | {sf_ * 1e3:.1f} ms | 1.00 | {csf * 1e3:.1f} ms | {st_ * 1e3:.1f} ms | "
          f"1.00 | {cst * 1e3:.1f} ms |"]
    for n, r in rows.items():
        L.append(f"| {label(n)} | {r['frame'] * 1e3:.1f} ms | {r['frame'] / sf_:.2f} | "
                 f"{r['cframe'] * 1e3:.1f} ms | {r['tile'] * 1e3:.1f} ms | {r['tile'] / st_:.2f} | "
                 f"{r['ctile'] * 1e3:.1f} ms |")
    L += ["",
          "Wall: best of the rounds. CPU: the median of the rounds' user + system seconds of the serial "
          "process, or of the client process (which runs the LocalClusters' schedulers) and every worker "
          "process of the cluster -- work done, which the other users' load does not inflate as it does the "
          "wall time.",
          "",
          f"Overhead of 1 worker against the serial loop: {100 * (rows[1]['frame'] / sf_ - 1):+.1f} % per frame, "
          f"{100 * (rows[1]['tile'] / st_ - 1):+.1f} % per tile in wall time (target: <= 10 % on {a.size} px "
          f"frames); {100 * (rows[1]['cframe'] / csf - 1):+.1f} % and {100 * (rows[1]['ctile'] / cst - 1):+.1f} % "
          f"in CPU time. 1 -> 2 workers: {rows[1]['frame'] / rows[2]['frame']:.2f}x frames/s, "
          f"{rows[1]['tile'] / rows[2]['tile']:.2f}x tiles/s on this {os.cpu_count()}-core machine. "
          f"With nothing to run, the workers use {rows[1]['idle'] * 1e3:.0f} ms (1 worker) and "
          f"{rows[2]['idle'] * 1e3:.0f} ms (2 workers) of CPU per second (heartbeats, event loops), against "
          f"{rows[DEFAULTS]['idle'] * 1e3:.0f} ms (1 worker) with Dask's default settings (its profiler and "
          "monitors: `defocus_cl.distributed.QUIET_CONFIG` turns them off in the embedded cluster), and this "
          f"process, which runs the {len(clients)} clusters' schedulers (one of them with Dask's defaults), "
          f"{idle_client * 1e3:.0f} ms -- counted in every cluster row's CPU above, so those rows carry the "
          "other clusters' idle schedulers too (against the cluster; the serial run has a process of its own, "
          "without Dask). The rest of the CPU "
          "difference is the per-task cost (submission, scheduling, the worker's task machinery, the result's "
          f"return), a fixed amount per task, shared by {dd._batch(a.frames, 1)} frames per task here "
          "(1 worker; `distributed._batch`), so its share falls as the frames grow. "
          f"As before (Dask's defaults, one frame per task, tiles back through Dask's connections), 1 worker "
          f"cost {100 * (rows[DEFAULTS]['cframe'] / csf - 1):+.1f} % CPU per frame and "
          f"{100 * (rows[DEFAULTS]['ctile'] / cst - 1):+.1f} % per tile in this run.",
          "",
          "Start-up, not in the figures above:",
          "",
          "| workers | cluster start (processes, scheduler) | first frame + first tile on every worker (kernels built) |",
          "|---|---|---|"]
    for n, r in rows.items():
        L.append(f"| {label(n)} | {r['up']:.2f} s | {r['warm']:.2f} s |")
    out_b = 4 * itemsize * a.max_pass ** 2
    L += ["",
          "## The client's share, and bytes per tile (from the plan)",
          "",
          f"The client's own work per {a.max_pass} px tile (finite check + tiled EXR write, measured here by "
          f"writing the serial result's tiles again, best of {a.rounds}): {t_client_tile * 1e3:.1f} ms, i.e. at most "
          f"{1 / t_client_tile:.0f} tiles/s ({a.max_pass ** 2 / t_client_tile / 1e6:.0f} Mpx/s) whatever the "
          "number of workers: the one writer is where scaling stops once the workers are fast.",
          "",
          f"Each pass reads its layers' windows (output region + the reach of the blur, here up to {reach} px a "
          f"side) and sends back its region: {statistics.mean(read_px) * 4 * 4 / 2**20:.2f} MiB read per pass on "
          f"average (float32 RGBA as decoded; {len(live[0])} live layer(s) in the first pass), "
          f"{out_b / 2**20:.2f} MiB back per full tile; halo overhead: the windows hold {100 * (halo - 1):.1f} % more pixels "
          "than the regions the layers write. (With scanline input files a worker decodes whole rows of its band: the "
          "bytes decoded exceed the window by the frame width over the pass width.)",
          "",
          "## On paper: an 8K, 8-layer frame on N GPU workers (an estimate, not a measurement)",
          "",
          "Not measured here: no GPU ran this benchmark. From the figures above only: an 8192 x 4320 frame in "
          f"{a.max_pass} px passes is {-(-8192 // a.max_pass) * -(-4320 // a.max_pass)} tiles; each reads 8 "
          f"windows of about ({a.max_pass} + 2r)^2 px (r the largest blur reach; r = 32 adds "
          f"{100 * ((a.max_pass + 64) ** 2 / a.max_pass ** 2 - 1):.0f} %) = "
          f"{8 * (a.max_pass + 64) ** 2 * 16 / 2**20:.0f} MiB of float32 RGBA decoded per tile, and returns "
          f"{out_b / 2**20:.2f} MiB. The client writes "
          f"{-(-8192 // a.max_pass) * -(-4320 // a.max_pass)} tiles at the measured {t_client_tile * 1e3:.1f} ms "
          f"each: {(-(-8192 // a.max_pass) * -(-4320 // a.max_pass)) * t_client_tile:.1f} s per frame at best, "
          "however many GPU workers there are; the workers' share is (per-tile GPU time + decoding 8 windows "
          f"+ {out_b / 2**20:.2f} MiB over the network) / N. Scaling stops when that falls below the client's "
          "write time: the one output file is written by one process (and, on a 10 Gbit/s network, "
          f"{out_b / 1.25e9 * 1e3:.1f} ms per tile to bring each tile back, an assumed link speed). Past that "
          "point more workers help only a sweep (frames are independent files, written by the workers).",
          ""]
    text = "\n".join(L)
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    with open(a.out, "w") as fh:
        fh.write(text)
    print(text)
    ok = all(r["same_frames"] and r["same_big"] for r in rows.values())
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
