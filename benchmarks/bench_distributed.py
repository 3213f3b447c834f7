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
import statistics
import sys
import tempfile
import time

import numpy as np
from defocus_cl.bench.report import cpu_name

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


def workers_cpu(client):
    """CPU seconds of every worker process of ``client``'s cluster (the nannies, which only
    watch, are left out; the scheduler runs in this process)."""
    return sum(client.run(cpu_seconds).values())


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

    # --- the clusters, one at a time (a phase each), so that no idle scheduler of another cluster
    # runs in this process during a measurement: 1 worker, 2 workers, 1 worker as before; each
    # phase with its own serial rounds ---
    rows, phases = {}, {}
    try:
        for group in ((1,), (2,), (DEFAULTS,)):
            with contextlib.ExitStack() as stack:
                clients = {}
                for n in group:  # start-up, then every worker builds its kernels
                    t0 = time.perf_counter()
                    with _as_before(n == DEFAULTS):
                        clients[n] = stack.enter_context(dd.cluster(workers=1 if n == DEFAULTS else n))
                    clients[n].wait_for_workers(1 if n == DEFAULTS else n)
                    t_up = time.perf_counter() - t0
                    t0 = time.perf_counter()
                    clients[n].run(warm, toml, focus, bsc, a.max_pass, os.path.join(tmp, f"w{len(rows)}"), kw)
                    rows[n] = dict(up=t_up, warm=time.perf_counter() - t0, frame=[], tile=[], cframe=[], ctile=[],
                                   wframe=[], wtile=[], phase=group)
                # Dask's own background (heartbeats, monitors, event loops) with nothing to run: this
                # process (the phase's schedulers) and each cluster's workers
                time.sleep(0.5)
                w0 = {n: workers_cpu(c) for n, c in clients.items()}
                c0, t0 = cpu_seconds(), time.perf_counter()
                time.sleep(3.0)
                ph = phases[group] = dict(idle_client=(cpu_seconds() - c0) / (time.perf_counter() - t0),
                                          frame=[], tile=[], cframe=[], ctile=[])
                for n, c in clients.items():
                    rows[n]["idle"] = (workers_cpu(c) - w0[n]) / (time.perf_counter() - t0)
                # interleaved rounds (the machine is shared): serial, then each cluster; best of each
                for r in range(a.rounds):
                    ref_frames, t, c = run_serial("frames", os.path.join(tmp, "serial"))
                    ph["frame"].append(t / a.frames)
                    ph["cframe"].append(c / a.frames)
                    for n, client in clients.items():
                        t0, c0, w0 = time.perf_counter(), cpu_seconds(), workers_cpu(client)
                        with _as_before(n == DEFAULTS):
                            outs = dd.sweep(toml, [os.path.join(tmp, f"d{n}", f"f{i:03d}.exr")
                                                   for i in range(a.frames)], client=client, focus=focus, **kw)
                        t, c, w = time.perf_counter() - t0, cpu_seconds() - c0, workers_cpu(client) - w0
                        rows[n]["frame"].append(t / a.frames)
                        rows[n]["cframe"].append((c + w) / a.frames)
                        rows[n]["wframe"].append(w / a.frames)
                        rows[n]["same_frames"] = same(ref_frames, outs)
                    (ref_big,), t, c = run_serial("tiles", os.path.join(tmp, "serial"))
                    ph["tile"].append(t / n_tiles)
                    ph["ctile"].append(c / n_tiles)
                    for n, client in clients.items():
                        t0, c0, w0 = time.perf_counter(), cpu_seconds(), workers_cpu(client)
                        out_big = dd.render_to_file(bsc, os.path.join(tmp, f"d{n}.exr"), client=client,
                                                    max_pass=a.max_pass, spool=n != DEFAULTS, **kw)
                        t, c, w = time.perf_counter() - t0, cpu_seconds() - c0, workers_cpu(client) - w0
                        rows[n]["tile"].append(t / n_tiles)
                        rows[n]["ctile"].append((c + w) / n_tiles)
                        rows[n]["wtile"].append(w / n_tiles)
                        rows[n]["same_big"] = same([ref_big], [out_big])
    finally:
        serial.shutdown()
    for r in list(rows.values()) + list(phases.values()):
        r["frame"], r["tile"] = min(r["frame"]), min(r["tile"])
        for k in ("cframe", "ctile", "wframe", "wtile"):
            if k in r:
                r[k] = max(1e-9, statistics.median(r[k]))
    for r in rows.values():  # against the serial rounds of the same phase
        ph = phases[r["phase"]]
        r["vs"] = {k: r[k] / ph[k] for k in ("frame", "tile", "cframe", "ctile")}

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
    cpu = cpu_name()
    L = ["# bench_distributed: frames and tiles on a Dask LocalCluster against the serial run",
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
    A, B = phases[(1,)], phases[(DEFAULTS,)]
    r1, r2, r0 = rows[1], rows[2], rows[DEFAULTS]

    def pct(x):
        return f"{100 * (x - 1):+.1f} %"

    L += ["",
          "## Steady state (cluster started, kernels built on every worker)",
          "",
          f"Best of {a.rounds} interleaved rounds (serial, then the cluster, in turn, so the other users' "
          "load falls on each alike), in three phases, one cluster running at a time: 1 worker, 2 workers, "
          "then 1 worker as before (Dask's defaults, one frame per task, tiles back through Dask's "
          "connections); each phase has its own serial rounds (the \"vs serial\" ratios are against them).",
          "",
          "| run | per frame (wall) | vs serial | CPU per frame (workers') | vs serial | per tile (wall) | "
          "vs serial | CPU per tile (workers') | vs serial |",
          "|---|---|---|---|---|---|---|---|---|"]
    for name, ph in (("serial, phase 1 (a process of its own, no Dask)", A), ("serial, phase 2", phases[(2,)]),
                     ("serial, phase 3", B)):
        L.append(f"| {name} | {ph['frame'] * 1e3:.1f} ms | 1.00 | {ph['cframe'] * 1e3:.1f} ms | 1.00 | "
                 f"{ph['tile'] * 1e3:.1f} ms | 1.00 | {ph['ctile'] * 1e3:.1f} ms | 1.00 |")
    for n, r in rows.items():
        v = r["vs"]
        L.append(f"| {label(n)} | {r['frame'] * 1e3:.1f} ms | {v['frame']:.2f} | {r['cframe'] * 1e3:.1f} ms "
                 f"({r['wframe'] * 1e3:.1f}) | {v['cframe']:.2f} | {r['tile'] * 1e3:.1f} ms | {v['tile']:.2f} | "
                 f"{r['ctile'] * 1e3:.1f} ms ({r['wtile'] * 1e3:.1f}) | {v['ctile']:.2f} |")
    L += ["",
          "Wall: best of the rounds. CPU: the median of the rounds' user + system seconds of the serial "
          "process, or of the client process (which runs the LocalCluster's scheduler) and every worker "
          "process of the cluster (in brackets: the workers' alone; the rest is the client process's) -- "
          "work done, which the other users' load does not inflate as much as the wall time.",
          "",
          f"Overhead of 1 worker against the serial loop: {pct(r1['vs']['frame'])} per frame, "
          f"{pct(r1['vs']['tile'])} per tile in wall time (target: <= 10 % on {a.size} px frames); "
          f"{pct(r1['vs']['cframe'])} and {pct(r1['vs']['ctile'])} in CPU time. As before: "
          f"{pct(r0['vs']['frame'])} and {pct(r0['vs']['tile'])} wall, {pct(r0['vs']['cframe'])} and "
          f"{pct(r0['vs']['ctile'])} CPU. 1 -> 2 workers: {r1['frame'] / r2['frame']:.2f}x frames/s, "
          f"{r1['tile'] / r2['tile']:.2f}x tiles/s on this {os.cpu_count()}-core machine (across phases; "
          f"their serial rounds: {A['frame'] / phases[(2,)]['frame']:.2f}x and "
          f"{A['tile'] / phases[(2,)]['tile']:.2f}x, the other users' load).",
          "",
          f"Where the CPU goes. The 1-worker cluster's own worker process spends "
          f"{(r1['wframe'] - A['cframe']) * 1e3:+.1f} ms per frame and {(r1['wtile'] - A['ctile']) * 1e3:+.1f} ms "
          f"per tile against the whole serial process, and the client process "
          f"{(r1['cframe'] - r1['wframe']) * 1e3:.1f} ms per frame and {(r1['ctile'] - r1['wtile']) * 1e3:.1f} ms "
          "per tile (the scheduler, submitting, receiving; for tiles also the EXR tile write, which the "
          "serial process does itself). "
          f"With nothing to run, the workers use {r1['idle'] * 1e3:.0f} ms (1 worker) and "
          f"{r2['idle'] * 1e3:.0f} ms (2 workers) of CPU per second and the client process "
          f"{A['idle_client'] * 1e3:.0f} ms (its scheduler), against {r0['idle'] * 1e3:.0f} ms and "
          f"{B['idle_client'] * 1e3:.0f} ms with Dask's default settings (its statistical profiler, GIL and "
          "memory monitors: `defocus_cl.distributed.QUIET_CONFIG` turns them off in the embedded cluster). "
          "The rest is the per-task cost (submission, scheduling, the worker's task machinery, the "
          f"result's return), a fixed amount per task, here shared by {dd._batch(a.frames, 1)} frames per "
          "task (1 worker; `distributed._batch`), so its share falls as the frames grow.",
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
