"""The latency of the first render in a fresh process: empty caches against warm ones, this
checkout against an earlier commit (before each program was first built in a check process).

Run:  python benchmarks/bench_first_render.py [--before REV] [--device WORDS ...] [--repeat 3]

Each measurement is one new Python process that imports defocus_cl, renders a 256x256
three-layer scene with ``--model`` (coombs and auto by default) on one OpenCL device, and
exits; the time is the whole process's wall time (what a user of the command line waits
for) and, apart, the time from the render call to its result.  "empty" runs get a new
PoCL kernel cache folder (``POCL_CACHE_DIR``) and a new folder for the verdict cache and
pyopencl's binary cache (``DEFOCUS_CL_CACHE_DIR``, ``XDG_CACHE_HOME``) each; "warm" runs share folders that one untimed run filled.  The earlier commit is
installed (no dependencies) into a temporary folder with ``pip install --target``.
Medians of ``--repeat``; writes ``benchmarks/results/bench_first_render.md``.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

from defocus_cl.bench.report import cpu_name

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent

CHILD = r"""
import sys, time, json
t0 = time.perf_counter()
import numpy as np
import defocus_cl as dc
from defocus_cl.backends.opencl_backend import OpenCLBackend
import pyopencl as cl
model, words = sys.argv[1], sys.argv[2].lower().split()
# the device picked by hand, not by dc.get_backend(device=): the earlier commit has no device=
devs = [(p, d) for p in cl.get_platforms() for d in p.get_devices()]
hit = [d for p, d in devs if all(w in f"{p.name} {p.version} {d.name} {d.version}".lower() for w in words)]
be = OpenCLBackend(context=cl.Context([hit[0]]))
rng = np.random.default_rng(0)
layers = []
for k, c in enumerate((-6.0, 0.0, 9.0)):
    a = rng.random((256, 256, 4)).astype(np.float32)
    a[..., 3] = 1.0 if k == 2 else (a[..., 3] > 0.5)
    a[..., :3] *= a[..., 3:]
    layers.append(dc.Layer(a, coc=c))
scene = dc.Scene(layers)
t1 = time.perf_counter()
dc.render(scene, model=model, samples=64, backend=be)
t2 = time.perf_counter()
print(json.dumps({"render": t2 - t1, "import": t1 - t0}))
"""


def run_once(pythonpath, model, device, pocl_cache, verdicts):
    # every cache in the two folders: PoCL's kernels, the build verdicts, and pyopencl's binary
    # cache (XDG_CACHE_HOME; pyopencl caches binaries for every implementation but PoCL)
    env = dict(os.environ, POCL_CACHE_DIR=pocl_cache, DEFOCUS_CL_CACHE_DIR=verdicts, XDG_CACHE_HOME=verdicts)
    env.pop("PYOPENCL_CTX", None)
    env.pop("DEFOCUS_CL_DEVICE", None)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", CHILD, model, device], capture_output=True, text=True, env=env,
                         cwd=tempfile.gettempdir())
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        return None, f"exit {res.returncode}: {res.stderr.strip().splitlines()[-1] if res.stderr.strip() else ''}"
    import json
    line = [ln for ln in res.stdout.splitlines() if ln.startswith("{")][-1]
    return (wall, json.loads(line)["render"]), None


def measure(pythonpath, model, device, repeat, tmp):
    out = {}
    for cache in ("empty", "warm"):
        times, why = [], None
        if cache == "warm":
            pc, vd = tempfile.mkdtemp(dir=tmp), tempfile.mkdtemp(dir=tmp)
            _, why = run_once(pythonpath, model, device, pc, vd)
        for _ in range(repeat):
            if why:
                break
            if cache == "empty":
                pc, vd = tempfile.mkdtemp(dir=tmp), tempfile.mkdtemp(dir=tmp)
            t, why = run_once(pythonpath, model, device, pc, vd)
            if t:
                times.append(t)
        out[cache] = (statistics.median(x[0] for x in times), statistics.median(x[1] for x in times)) \
            if times and not why else why
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", default="36405ff", help="the earlier commit (default: 36405ff)")
    ap.add_argument("--device", action="append", help="words naming a device (repeatable; default: every "
                                                       "PoCL and Intel CPU device there is)")
    ap.add_argument("--model", action="append", help="models (default: coombs and auto)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default=str(HERE / "results" / "bench_first_render.md"))
    args = ap.parse_args(argv)
    from defocus_cl.backends import cl_devices
    devices = args.device or [("pocl " + d.platform_version.split("PoCL", 1)[1].split()[0]).lower()
                              if "PoCL" in d.platform_version else d.platform.lower()
                              for d in cl_devices.devices()]
    models = args.model or ["coombs", "auto"]
    tmp = tempfile.mkdtemp(prefix="first-render-")
    try:
        before = os.path.join(tmp, "before")
        wt = os.path.join(tmp, "tree")
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", wt, args.before], check=True,
                       capture_output=True)
        try:
            subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", before, wt],
                           check=True, capture_output=True)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", wt], capture_output=True)
        rows = []
        for device in devices:
            for model in models:
                for label, path in ((f"before ({args.before})", before), ("this checkout", "")):
                    r = measure(path, model, device, args.repeat, tmp)
                    rows.append((device, model, label, r))
                    print(device, model, label, r, flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    fmt = (lambda v: f"{v[0]:.2f} s ({v[1]:.2f} s)" if isinstance(v, tuple) else f"fails: {v}")
    lines = ["# First render in a fresh process", "",
             f"Machine: {cpu_name()}, {os.cpu_count()} cores; load average at the end "
             f"{os.getloadavg()[0]:.2f}; {time.strftime('%Y-%m-%d %H:%M')}.", "",
             "Process wall time (in brackets: the render call alone), median of "
             f"{args.repeat}, a 256x256 three-layer scene (c = -6, 0, 9 px), 64 ray samples. "
             "*empty*: new PoCL kernel cache, verdict cache and pyopencl binary cache; *warm*: all filled by an "
             "earlier process. *before* had no check process (each program built in-process only). "
             "`python benchmarks/bench_first_render.py` made this table.", "",
             "| device | model | code | empty caches | warm caches |", "|---|---|---|---|---|"]
    for device, model, label, r in rows:
        lines.append(f"| {device} | {model} | {label} | {fmt(r['empty'])} | {fmt(r['warm'])} |")
    pathlib.Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
