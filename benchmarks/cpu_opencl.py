"""The three CPU OpenCL implementations side by side: bench_blur and bench_render on each, one
after the other on one machine, and a summary of their ratios to OpenCV.

Run:  python benchmarks/cpu_opencl.py [--devices "pocl 3.0,pocl 3.1,intel"] [--summary-only]

Each device (``--device`` words, see ``defocus-cl info``) gets ``bench_blur.py`` and
``bench_render.py`` run with ``DEFOCUS_CL_DEVICE`` set, their tables written to
``benchmarks/results/cpu_opencl/bench_{blur,render}_<device>.md``; then
``benchmarks/results/cpu_opencl.md`` gathers, per implementation, the wall-time ratio to
``cv2.filter2D`` of the engine (device buffers) and of ``dc.blur`` (host to host) at each
radius, and of the whole coombs render (scene made and rendered) to the hand-written
cv2 + NumPy pipeline.  Ratios > 1: defocus_cl is faster.  Compare ratios, not times, across
implementations: each ratio's two sides ran in the same run.  ``--summary-only`` rebuilds the
summary from the files already there.  The CPU's model and flags (``/proc/cpuinfo``) head it.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import re
import subprocess
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
OUT = HERE / "results" / "cpu_opencl"


def slug(device):
    return re.sub(r"[^a-z0-9]+", "_", device.lower()).strip("_")


def cpu_facts():
    text = pathlib.Path("/proc/cpuinfo").read_text() if os.path.exists("/proc/cpuinfo") else ""
    name = re.search(r"^model name\s*:\s*(.*)$", text, re.M)
    flags = re.search(r"^flags\s*:\s*(.*)$", text, re.M)
    fam = re.search(r"^cpu family\s*:\s*(\d+)", text, re.M)
    model = re.search(r"^model\s*:\s*(\d+)", text, re.M)
    return (name.group(1).strip() if name else "?", flags.group(1).split() if flags else [],
            f"family {fam.group(1)} model {model.group(1)}" if fam and model else "")


def blur_ratios(path):
    """{r: (engine vs cv2, dc.blur vs cv2)} from a bench_blur table."""
    out, text = {}, path.read_text()
    for m in re.finditer(r"^\| (\d+) \| [^|]+\|(?:[^|]*\|){6} ([\d.]+)x \|", text, re.M):
        out.setdefault(int(m.group(1)), [None, None])[0] = m.group(2)
    host = text.split("## Host to host", 1)[-1]
    for m in re.finditer(r"^\| (\d+) \| [\d.]+ \| [^|]+ \| ([\d.]+)x \|", host, re.M):
        out.setdefault(int(m.group(1)), [None, None])[1] = m.group(2)
    return out


def render_ratio(path):
    m = re.search(r"\*\*([\d.]+)x\*\* with the scene made in the timing, ([\d.]+)x for the render alone",
                  path.read_text())
    return (m.group(1), m.group(2)) if m else ("?", "?")


def opencl_line(path):
    m = re.search(r"^- \*\*OpenCL\*\*: (.*)$", path.read_text(), re.M)
    return m.group(1) if m else "?"


def _names(cl_devices, words, found, info):
    """Whether ``words`` (``--device`` text) picks ``info`` among ``found``."""
    try:
        return cl_devices.select(words, found).key == info.key
    except ValueError:
        return False


def summary(devices):
    name, flags, fm = cpu_facts()
    simd = [f for f in flags if re.match(r"(sse|ssse|avx|fma|f16c)", f)]
    lines = ["# The CPU OpenCL implementations against OpenCV", "",
             f"- **CPU**: {name} ({fm}), {os.cpu_count()} logical cores",
             f"- **vector flags**: {' '.join(simd)}",
             f"- **all flags**: {' '.join(flags)}",
             f"- {time.strftime('%Y-%m-%d %H:%M')}; `python benchmarks/cpu_opencl.py` ran "
             "`bench_blur.py` (2048x2048 RGBA float32, medians of 5) and `bench_render.py` (the 4-layer "
             "2048x2048 coombs render) on each implementation, one after the other; their tables are in "
             "`benchmarks/results/cpu_opencl/`", "",
             "Wall-time ratio to OpenCV in the same run (> 1: defocus_cl is faster). *engine*: the "
             "convolution on device buffers; *dc.blur*: host array in and out; *coombs*: scene made and "
             "rendered, against cv2.filter2D + NumPy by hand (the render alone in brackets).", ""]
    blur = {d: blur_ratios(OUT / f"bench_blur_{slug(d)}.md") for d in devices}
    radii = sorted({r for b in blur.values() for r in b})
    lines.append("| implementation | " + " | ".join(f"r = {r}: engine / dc.blur" for r in radii) + " | coombs |")
    lines.append("|---|" + "---|" * (len(radii) + 1))
    for d in devices:
        rr = render_ratio(OUT / f"bench_render_{slug(d)}.md")
        cells = [f"{blur[d].get(r, ['?', '?'])[0]}x / {blur[d].get(r, ['?', '?'])[1]}x" for r in radii]
        lines.append(f"| {d}: {opencl_line(OUT / f'bench_blur_{slug(d)}.md')} | " + " | ".join(cells)
                     + f" | {rr[0]}x ({rr[1]}x) |")
    # auto's rule against this run: the geometric mean of every ratio above, per implementation
    import math
    score = {}
    for d in devices:
        vals = [float(v) for r in radii for v in blur[d].get(r, []) if v not in (None, "?")]
        vals += [float(v) for v in render_ratio(OUT / f"bench_render_{slug(d)}.md") if v != "?"]
        score[d] = math.exp(sum(math.log(v) for v in vals) / len(vals)) if vals else float("nan")
    ranked = sorted(devices, key=lambda d: -score[d])
    names = []
    try:
        from defocus_cl.backends import cl_devices
        found = cl_devices.devices()
        for x in cl_devices.auto_order(found):
            names += [w for w in devices if not x.is_gpu and _names(cl_devices, w, found, x)][:1]
    except Exception as exc:  # noqa: BLE001 - the summary still stands without the rule
        names = [f"(auto's order unknown here: {exc})"]
    lines += ["", "Geometric mean of the ratios above: " + ", ".join(f"{d} {score[d]:.2f}x" for d in ranked) + ".",
              f"By that mean the order is {' > '.join(ranked)}; `backend=\"auto\"` tries the CPU implementations "
              f"here in the order {' > '.join(names)} "
              f"({'the same' if names == ranked else 'not the same'})."]
    (HERE / "results" / "cpu_opencl.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--devices", default="pocl 3.0,pocl 3.1,intel")
    ap.add_argument("--summary-only", action="store_true")
    args = ap.parse_args(argv)
    devices = [d.strip() for d in args.devices.split(",") if d.strip()]
    OUT.mkdir(parents=True, exist_ok=True)
    if not args.summary_only:
        for d in devices:
            env = dict(os.environ, DEFOCUS_CL_DEVICE=d)
            for bench in ("bench_blur", "bench_render"):
                subprocess.run([sys.executable, str(HERE / f"{bench}.py"), "--out",
                                str(OUT / f"{bench}_{slug(d)}.md")], env=env, check=True)
    summary(devices)


if __name__ == "__main__":
    main()
