"""The OpenCL driver's own register counts for every GPU-profile kernel variant.

Run:  python benchmarks/driver_registers.py [--out benchmarks/results/driver_registers.md]
      [--offline gpu_compile.json]     # put benchmarks/gpu_compile.py's offline counts beside them

Builds each GPU-profile program of ``benchmarks/results/kernel_variants.json`` on the device
``PYOPENCL_CTX`` names (else the first GPU, else any device) with its own options, plus the
driver's verbose switch where it has one (NVIDIA: ``-cl-nv-verbose``, whose build log carries
ptxas's ``Used N registers`` lines), and records per ``__kernel``: the log's registers, spill
stores / loads and stack, and what every driver reports through ``clGetKernelWorkGroupInfo``
(the largest work-group the kernel can launch with, private and local memory, the preferred
work-group multiple).  The raw ``Used N registers`` lines and the full build logs go into the
table and ``<out>.logs.txt``.  Exits 1 if a build fails.  Part of ``benchmarks/device_check.sh``.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import pathlib
import re
import sys
import time

TOP = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(TOP / "benchmarks"))
from gpu_compile import kernel_names, load_variants, parse_ptxas  # noqa: E402

VARIANTS = TOP / "benchmarks" / "results" / "kernel_variants.json"
DEFAULT_OUT = TOP / "benchmarks" / "results" / "driver_registers.md"


def verbose_options(platform_name: str) -> list[str]:
    """The build switch that makes the driver's log report registers, where there is one."""
    return ["-cl-nv-verbose"] if "NVIDIA" in platform_name else []


def _context(cl):
    if os.environ.get("PYOPENCL_CTX") is not None:
        return cl.create_some_context(interactive=False)
    for dtype in (cl.device_type.GPU, cl.device_type.ALL):
        for p in cl.get_platforms():
            try:
                devs = p.get_devices(device_type=dtype)
            except cl.Error:
                continue
            if devs:
                return cl.Context([devs[0]])
    raise SystemExit("driver_registers: no OpenCL device")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--variants", default=str(VARIANTS))
    ap.add_argument("--kernels", default=str(TOP / "kernels"))
    ap.add_argument("--out", default=str(DEFAULT_OUT))
    ap.add_argument("--offline", default=None, help="gpu_compile.py --json output to compare with")
    a = ap.parse_args(argv)
    import pyopencl as cl
    ctx = _context(cl)
    dev = ctx.devices[0]
    plat = dev.platform.name.strip()
    extra = verbose_options(plat)
    offline = {}
    if a.offline and os.path.exists(a.offline):
        for r in json.loads(pathlib.Path(a.offline).read_text()):
            for k, c in r["kernels"].items():
                offline[(r["file"], tuple(r["options"]), k, r["target"])] = c
    wg = cl.kernel_work_group_info
    rows, logs, raw, failed = [], [], [], 0
    t0 = time.perf_counter()
    for v in load_variants(a.variants):
        f, opts = v["file"], list(v["options"])
        src = (pathlib.Path(a.kernels) / f).read_text()
        try:
            prg = cl.Program(ctx, src).build(options=opts + extra)
            log = prg.get_build_info(dev, cl.program_build_info.LOG) or ""
        except cl.Error as exc:
            failed += 1
            logs.append(f"=== {f} {' '.join(opts)}: BUILD FAILED\n{exc}\n")
            rows.append((f, opts, "(build failed)", {}, {}, {}))
            continue
        logs.append(f"=== {f} {' '.join(opts + extra)}\n{log.strip()}\n")
        raw += [f"{f} [{' '.join(opts) or '(defaults)'}]: {l.strip()}" for l in log.splitlines()
                if re.search(r"Used \d+ registers|Compiling entry function", l)]
        counts = parse_ptxas(log)
        for k in kernel_names(src):
            kern = cl.Kernel(prg, k)
            info = {}
            for key, name in (("max_wg", "WORK_GROUP_SIZE"), ("private", "PRIVATE_MEM_SIZE"),
                              ("local", "LOCAL_MEM_SIZE"), ("multiple", "PREFERRED_WORK_GROUP_SIZE_MULTIPLE")):
                try:
                    info[key] = int(kern.get_work_group_info(getattr(wg, name), dev))
                except cl.Error:
                    info[key] = None
            off = {t: offline.get((f, tuple(opts), k, t), {}) for t in ("sm_80", "sm_90")}
            rows.append((f, opts, k, counts.get(k, {}), info, off))
    seconds = time.perf_counter() - t0
    today = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = ["# Driver register counts (the device's own compiler)", "",
             f"- date: {today}; device: {plat} / {dev.name.strip()} ({dev.version.strip()}, driver "
             f"{dev.driver_version.strip()}); {seconds:.1f} s",
             f"- variants: the GPU-profile programs of `{os.path.basename(a.variants)}`, built with their own options"
             + (f" plus `{' '.join(extra)}`" if extra else " (this driver has no register report switch: "
                                                            "work-group limits only)"),
             "- max WG: `CL_KERNEL_WORK_GROUP_SIZE` (registers bound it); private / local: "
             "`CL_KERNEL_PRIVATE_MEM_SIZE` / `CL_KERNEL_LOCAL_MEM_SIZE` bytes", "",
             "| kernel | file | variant options | launched | driver regs | spill st / ld, stack (B) | offline ptxas "
             "sm_80 / sm_90 regs | max WG | private B | local B | WG multiple |",
             "|---|---|---|---|---:|---|---|---:|---:|---:|---:|"]
    launched = {(v["file"], tuple(v["options"])): set(v["kernels"]) for v in load_variants(a.variants)}
    for f, opts, k, c, info, off in rows:
        o = " ".join(opts) or "(defaults)"
        if not info:
            lines.append(f"| {k} | {f} | `{o}` | | | | | | | | |")
            continue
        spill = (f"{c.get('spill_stores', '?')} / {c.get('spill_loads', '?')}, {c.get('stack', '?')}"
                 if c else "—")
        offl = " / ".join(str(off[t].get("registers", "—")) for t in ("sm_80", "sm_90"))
        lines.append(f"| `{k}` | {f} | `{o}` | {'yes' if k in launched.get((f, tuple(opts)), ()) else 'no'} | "
                     f"{c.get('registers', '—')} | {spill} | {offl} | {info['max_wg']} | {info['private']} | "
                     f"{info['local']} | {info['multiple']} |")
    lines += ["", "## The build logs' register lines", "", "```"] + (raw or ["(none: the driver reports no registers)"]) \
        + ["```", ""]
    out = pathlib.Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines))
    pathlib.Path(str(out) + ".logs.txt").write_text("\n".join(logs))
    print(f"driver_registers: {len(rows)} kernels, {failed} build failures, {seconds:.1f} s -> {out}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
