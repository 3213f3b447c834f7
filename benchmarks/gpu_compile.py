"""Every GPU-profile kernel variant compiled offline for AMD and NVIDIA GPUs, without a GPU.

Run:  python benchmarks/gpu_compile.py                  # writes benchmarks/results/gpu_compile.md
      python benchmarks/gpu_compile.py --check --out /tmp/gpu_compile.md   # CI (.ci/gpu_compile)

The variants are the GPU-profile entries of ``benchmarks/results/kernel_variants.json``
(``benchmarks/collect_variants.py``: every ``(kernel file, build options)`` the package builds
with ``DEFOCUS_CL_PROFILE=gpu`` or on a GPU).  Each is compiled from ``kernels/<file>`` with
its own ``-D`` options, as OpenCL C 1.2 (what a driver assumes without ``-cl-std``), ``-O3``:

* AMD: ``clang-15 -target amdgcn-mesa-mesa3d -mcpu=gfx906`` (GCN 5, Vega 20) and
  ``-mcpu=gfx1030`` (RDNA 2, wave32), libclc's amdgcn library linked as builtin bitcode
  (``-Xclang -mlink-builtin-bitcode``: only the functions used, internalised, given the
  kernel's target attributes; libclc-15 ships no RDNA library, and its GCN ones are all the
  one generic build, so gfx1030 links that); ``-Rpass-analysis=kernel-resource-usage`` gives
  VGPRs, SGPRs, spills, scratch and occupancy (waves per SIMD) per kernel.  ``llvm-nm -u``
  on the object catches a builtin libclc lacks (the AMDGPU backend leaves it undefined).
* NVIDIA: the same clang to PTX (``-target nvptx64-nvidia-nvcl -march=sm_80``, libclc's
  ``nvptx64--nvidiacl.bc``), then ``ptxas -arch=sm_80 -v`` and ``-arch=sm_90 -v`` from PyPI's
  ``nvidia-cuda-nvcc-cu12`` (no register cap): registers, spill stores and loads, stack.

Any compile error (or undefined symbol, or a ``__kernel`` missing from the output) is printed
with the variant and the compiler's output and makes the exit status 1.  The table (markdown)
says which compilers made it; these are the offline compilers' proxy for the vendors' own
(AMD's ROCm compiler is LLVM's AMDGPU backend with its own device library; NVIDIA's driver
compiles OpenCL C with NVVM, not clang, before its ptxas), a baseline with no register target.

Tools: ``$CLANG`` or clang-15, ``$LLVM_NM`` or llvm-nm-15, ``$LIBCLC_DIR`` or the usual libclc
folders, ``$PTXAS`` or the ``nvidia-cuda-nvcc-cu12`` package's ptxas (then ``ptxas`` on PATH).
At most ``--jobs`` (default 2) compiler processes run at once.
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import datetime
import importlib.util
import json
import math
import os
import pathlib
import platform
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time

TOP = pathlib.Path(__file__).resolve().parents[1]
VARIANTS = TOP / "benchmarks" / "results" / "kernel_variants.json"
DEFAULT_OUT = TOP / "benchmarks" / "results" / "gpu_compile.md"
KERNELS = TOP / "kernels"

AMD_TARGETS = ("gfx906", "gfx1030")
NV_TARGETS = ("sm_80", "sm_90")
PTX_ARCH = "sm_80"          # clang-15 knows no sm_90: ptxas compiles sm_80 PTX for sm_90
COMMON = ["-x", "cl", "-cl-std=CL1.2", "-O3", "-Xclang", "-finclude-default-header"]
LIBCLC_DIRS = ("/usr/lib/clc", "/usr/share/clc", "/usr/lib/llvm-15/lib/clc", "/usr/lib/llvm-15/share/clc",
               "/usr/local/lib/clc", "/usr/local/share/clc")
#: clang links libclc's nvptx library, triple nvptx64-unknown-nvidiacl, into an nvptx64-nvidia-nvcl
#: module: the same target under two spellings (not counted as a warning)
BENIGN = ("Linking two modules of different target triples",)


# ---------------------------------------------------------------------------------- tools
@dataclasses.dataclass
class Tools:
    clang: str | None = None
    llvm_nm: str | None = None
    libclc: str | None = None
    ptxas: str | None = None
    versions: dict = dataclasses.field(default_factory=dict)
    missing: list = dataclasses.field(default_factory=list)


def _which(env, *names):
    if os.environ.get(env):
        return os.environ[env]
    for n in names:
        p = shutil.which(n) or (n if os.path.isabs(n) and os.access(n, os.X_OK) else None)
        if p:
            return p
    return None


def _ptxas():
    if os.environ.get("PTXAS"):
        return os.environ["PTXAS"], "$PTXAS"
    spec = importlib.util.find_spec("nvidia.cuda_nvcc") if importlib.util.find_spec("nvidia") else None
    for loc in (spec.submodule_search_locations if spec else []):
        p = pathlib.Path(loc) / "bin" / "ptxas"
        if p.exists():
            return str(p), "PyPI nvidia-cuda-nvcc-cu12"
    p = shutil.which("ptxas")
    return (p, "PATH") if p else (None, None)


def _first_line(cmd, pattern=None):
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=60).stdout
    except OSError:
        return "?"
    lines = [l.strip() for l in out.splitlines() if l.strip()]
    if pattern:
        lines = [l for l in lines if re.search(pattern, l)] or lines
    return lines[0] if lines else "?"


def find_tools(need_amd=True, need_nv=True) -> Tools:
    t = Tools()
    t.clang = _which("CLANG", "clang-15", "/usr/lib/llvm-15/bin/clang")
    t.llvm_nm = _which("LLVM_NM", "llvm-nm-15", "/usr/lib/llvm-15/bin/llvm-nm")
    dirs = [os.environ["LIBCLC_DIR"]] if os.environ.get("LIBCLC_DIR") else list(LIBCLC_DIRS)
    t.libclc = next((d for d in dirs if os.path.exists(os.path.join(d, "nvptx64--nvidiacl.bc"))), None)
    t.ptxas, src = _ptxas()
    if t.clang is None:
        t.missing.append("clang-15 (apt-get install clang-15, or set CLANG)")
    else:
        t.versions["clang"] = _first_line([t.clang, "--version"])
    if t.libclc is None:
        t.missing.append("libclc (apt-get install libclc-15, or set LIBCLC_DIR)")
    else:
        pkg = _first_line(["dpkg-query", "-W", "-f=${Package} ${Version}\n", "libclc-15"]) \
            if shutil.which("dpkg-query") else "?"
        t.versions["libclc"] = f"{t.libclc} ({pkg})"
    if need_amd and t.libclc is not None and not os.path.exists(os.path.join(t.libclc, "gfx906-amdgcn-mesa-mesa3d.bc")):
        t.missing.append(f"libclc's amdgcn library ({t.libclc}/gfx906-amdgcn-mesa-mesa3d.bc)")
    if need_amd and t.llvm_nm is None:
        t.missing.append("llvm-nm-15 (apt-get install llvm-15, or set LLVM_NM)")
    if need_nv:
        if t.ptxas is None:
            t.missing.append("ptxas (pip install nvidia-cuda-nvcc-cu12, or set PTXAS)")
        else:
            t.versions["ptxas"] = f"{_first_line([t.ptxas, '--version'], r'release')} ({src})"
    return t


# ---------------------------------------------------------------------------------- compiling
@dataclasses.dataclass
class Result:
    file: str
    options: tuple
    target: str
    ok: bool = True
    kernels: dict = dataclasses.field(default_factory=dict)   # name -> counts
    log: str = ""
    note: str = ""          # this script's own finding (undefined symbols, a kernel missing)
    command: str = ""
    warnings: list = dataclasses.field(default_factory=list)
    seconds: float = 0.0


def kernel_names(source: str) -> list[str]:
    """The ``__kernel`` functions a source defines (any attributes or macros before ``void``)."""
    text = re.sub(r"//[^\n]*|/\*.*?\*/", " ", source, flags=re.S)
    return re.findall(r"\b(?:__)?kernel\b[^;{}()]*?\bvoid\s+(\w+)\s*\(", text)


def _run(cmd, timeout=300):
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        return 124, (exc.stdout or "") + (exc.stderr or "") + f"\n(timed out after {timeout} s)"
    return r.returncode, r.stdout + r.stderr


def _warnings(log):
    return [l.strip() for l in log.splitlines()
            if "warning:" in l and not any(b in l for b in BENIGN)]


def _amd_bitcode(tools, cpu):
    own = os.path.join(tools.libclc, f"{cpu}-amdgcn-mesa-mesa3d.bc")
    return own if os.path.exists(own) else os.path.join(tools.libclc, "gfx906-amdgcn-mesa-mesa3d.bc")


def parse_amd(log):
    """Per kernel: the kernel-resource-usage remarks' counts."""
    out, cur = {}, None
    for line in log.splitlines():
        m = re.search(r"remark:\s+(.*?):\s*(\S+)\s*\[-Rpass-analysis=kernel-resource-usage\]", line)
        if not m:
            continue
        key, val = m.group(1).strip(), m.group(2)
        if key == "Function Name":
            cur = out.setdefault(val, {})
        elif cur is not None:
            cur[key] = int(val) if val.lstrip("-").isdigit() else val
    return out


def parse_ptxas(log):
    out, cur = {}, None
    for line in log.splitlines():
        m = re.search(r"Compiling entry function '(\w+)'", line)
        if m:
            cur = out.setdefault(m.group(1), {})
            continue
        if cur is None:
            continue
        m = re.search(r"(\d+) bytes stack frame, (\d+) bytes spill stores, (\d+) bytes spill loads", line)
        if m:
            cur.update(stack=int(m.group(1)), spill_stores=int(m.group(2)), spill_loads=int(m.group(3)))
        m = re.search(r"Used (\d+) registers", line)
        if m:
            cur["registers"] = int(m.group(1))
    return out


def compile_amd(tools, src, options, cpu, tmp):
    obj = os.path.join(tmp, f"{cpu}.o")
    cmd = [tools.clang, *COMMON, "-target", "amdgcn-mesa-mesa3d", f"-mcpu={cpu}",
           "-Xclang", "-mlink-builtin-bitcode", "-Xclang", _amd_bitcode(tools, cpu),
           "-Rpass-analysis=kernel-resource-usage", *options, "-c", "-o", obj, str(src)]
    rc, log = _run(cmd)
    r = Result(src.name, tuple(options), cpu, ok=rc == 0, log=log, command=" ".join(cmd))
    if rc == 0:
        r.kernels = parse_amd(log)
        if tools.llvm_nm:
            rc2, undef = _run([tools.llvm_nm, "-u", obj])
            names = [l.split()[-1] for l in undef.splitlines() if l.strip()]
            if rc2 != 0 or names:
                r.ok = False
                r.note += f"undefined symbols in the {cpu} object (a builtin libclc lacks?): {names or undef}\n"
    return r


def compile_nvidia(tools, src, options, tmp):
    ptx = os.path.join(tmp, "k.ptx")
    cmd = [tools.clang, *COMMON, "-target", "nvptx64-nvidia-nvcl", f"-march={PTX_ARCH}",
           "-Xclang", "-mlink-builtin-bitcode", "-Xclang", os.path.join(tools.libclc, "nvptx64--nvidiacl.bc"),
           *options, "-S", "-o", ptx, str(src)]
    rc, log = _run(cmd)
    results = []
    for sm in NV_TARGETS:
        r = Result(src.name, tuple(options), sm, ok=rc == 0, log=log, command=" ".join(cmd))
        if rc == 0:
            pcmd = [tools.ptxas, f"-arch={sm}", "-v", ptx, "-o", os.path.join(tmp, f"{sm}.cubin")]
            rc2, plog = _run(pcmd)
            r.log += plog
            r.command += " && " + " ".join(pcmd)
            r.ok = rc2 == 0
            r.kernels = parse_ptxas(plog) if rc2 == 0 else {}
        results.append(r)
    return results


def _job(kind, tools, kernels_dir, file, options, target):
    src = pathlib.Path(kernels_dir) / file
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="gpu_compile_") as tmp:
        if not src.exists():
            rs = [Result(file, tuple(options), t, ok=False, note=f"no such kernel file: {src}")
                  for t in ((target,) if kind == "amd" else NV_TARGETS)]
        elif kind == "amd":
            rs = [compile_amd(tools, src, options, target, tmp)]
        else:
            rs = compile_nvidia(tools, src, options, tmp)
    want = kernel_names(src.read_text()) if src.exists() else []
    for r in rs:
        r.seconds = (time.perf_counter() - t0) / len(rs)
        r.warnings = _warnings(r.log)
        lost = [k for k in want if k not in r.kernels]
        if r.ok and lost:
            r.ok = False
            r.note += f"__kernel function(s) missing from the {r.target} output: {lost}\n"
    return rs


def compile_all(variants, tools, kernels_dir=KERNELS, jobs=2, amd=AMD_TARGETS, nvidia=True):
    work = []
    for v in variants:
        for cpu in amd:
            work.append(("amd", v["file"], tuple(v["options"]), cpu))
        if nvidia:
            work.append(("nvidia", v["file"], tuple(v["options"]), None))
    results = []
    with cf.ThreadPoolExecutor(max_workers=max(1, jobs)) as ex:  # each job runs its compilers one by one
        futs = [ex.submit(_job, kind, tools, kernels_dir, f, o, t) for kind, f, o, t in work]
        for fu in futs:
            results.extend(fu.result())
    return results


# ---------------------------------------------------------------------------------- report
def nv_warps(regs):
    """Warps per SM the register file allows (sm_80 / sm_90: 64 K registers, 256-register
    allocation per warp, at most 64 warps), ignoring the work-group granularity."""
    if not regs:
        return 64
    return min(64, 65536 // (math.ceil(regs * 32 / 256) * 256))


def _cells(r, k):
    c = r.kernels[k]
    if r.target.startswith("sm_"):
        regs = str(c.get("registers", "?"))
        spill = f"{c.get('spill_stores', '?')} B st / {c.get('spill_loads', '?')} B ld"
        if c.get("stack"):
            spill += f", stack {c['stack']} B"
        occ = f"<= {nv_warps(c.get('registers'))} warps/SM"
    else:
        regs = f"{c.get('VGPRs', '?')} V / {c.get('SGPRs', '?')} S" + (f" / {c['AGPRs']} A" if c.get("AGPRs") else "")
        spill = f"{c.get('VGPRs Spill', '?')} V / {c.get('SGPRs Spill', '?')} S"
        if c.get("ScratchSize [bytes/lane]"):
            spill += f", scratch {c['ScratchSize [bytes/lane]']} B/lane"
        if c.get("LDS Size [bytes/block]"):
            spill += f", LDS {c['LDS Size [bytes/block]']} B"
        occ = f"{c.get('Occupancy [waves/SIMD]', '?')} waves/SIMD"
    return regs, spill, occ


def _spilled(r, k):
    """``"sm_80: 8 B st / 8 B ld"``, ``"gfx906: 12 SGPR"`` (AMD spills SGPRs to VGPR lanes, VGPRs
    to scratch), or "" when nothing spilled."""
    c = r.kernels[k]
    if r.target.startswith("sm_"):
        st, ld = c.get("spill_stores", 0), c.get("spill_loads", 0)
        return f"{r.target}: {st} B st / {ld} B ld" if (st or ld) else ""
    parts = [f"{c[key]} {name}" for key, name in (("VGPRs Spill", "VGPR"), ("SGPRs Spill", "SGPR")) if c.get(key)]
    return f"{r.target}: " + ", ".join(parts) if parts else ""


def report(variants, results, tools, seconds, jobs, amd, kernels_dir, variants_path):
    seconds, cpu_seconds = seconds
    targets = list(amd) + list(NV_TARGETS)
    by = {(r.file, r.options, r.target): r for r in results}
    today = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = ["# GPU kernels compiled offline (compile check, no GPU)", "",
             "**The offline compilers' proxy for the vendors' own compilers**: clang-15 with libclc for AMD "
             "(LLVM's AMDGPU backend, as ROCm's compiler is, with libclc in place of ROCm's device library) and "
             "clang-15 to PTX then NVIDIA's ptxas (NVIDIA's driver compiles OpenCL C with NVVM, not clang, "
             "so its register counts differ). **A baseline: no register target is set** (no "
             "`-maxrregcount`, no `amdgpu-waves-per-eu`, no `reqd_work_group_size`); the counts are what "
             "the compilers choose. A device's own counts: `benchmarks/device_check.sh` on a GPU machine.", "",
             f"- date: {today}; host: {platform.machine()}, {os.cpu_count()} cores; "
             f"run time: **{seconds:.1f} s** ({jobs} compiler processes at once; {cpu_seconds:.1f} s of "
             "compiler CPU time)",
             f"- variants: the {len(variants)} GPU-profile programs of `{variants_path}`; "
             f"sources: `kernels/*.cl`; `-x cl -cl-std=CL1.2 -O3` plus each variant's `-D` options",
             f"- clang: {tools.versions.get('clang', '?')}",
             f"- libclc: {tools.versions.get('libclc', '?')}; AMD: `-target amdgcn-mesa-mesa3d "
             "-mcpu=gfx906` (GCN 5) and `-mcpu=gfx1030` (RDNA 2, wave32; libclc-15 ships no RDNA "
             "library, its generic amdgcn one is linked), `-Xclang -mlink-builtin-bitcode <libclc>`, "
             "counts from `-Rpass-analysis=kernel-resource-usage`",
             f"- ptxas: {tools.versions.get('ptxas', '?')}; PTX from `-target nvptx64-nvidia-nvcl "
             f"-march={PTX_ARCH}` (clang-15 has no sm_90), `ptxas -arch=sm_80 -v` / `-arch=sm_90 -v`",
             "- occupancy: AMD, waves per SIMD as LLVM computes it (registers, LDS, the default work-group "
             "bound of 256); NVIDIA, the warps per SM that the register count allows (64 K registers, "
             "256-register granules per warp, at most 64 warps), before work-group granularity", ""]
    failures = [r for r in results if not r.ok]
    lines += [f"Compile failures: **{len(failures)}**" + ("" if not failures else
              " — " + "; ".join(f"`{r.file}` `{' '.join(r.options) or '(defaults)'}` on {r.target}"
                                for r in failures)), ""]
    # headline: per kernel the largest count over its variants, per target
    names = []
    for v in variants:
        src = pathlib.Path(kernels_dir) / v["file"]
        for k in (kernel_names(src.read_text()) if src.exists() else []):
            if (v["file"], k) not in names:
                names.append((v["file"], k))
    lines += ["## Per kernel: the most over its variants", "",
              "| kernel | file | variants | " + " | ".join(
                  f"{t} {'VGPRs' if not t.startswith('sm_') else 'regs'}" for t in targets)
              + " | fewest AMD waves/SIMD (" + ", ".join(amd) + ") | fewest NVIDIA warps/SM | spills |",
              "|---|---|---:|" + "---:|" * len(targets) + "---|---|---|"]
    for f, k in names:
        vs = [v for v in variants if v["file"] == f]
        cells, spills, occ_amd, occ_nv = [], [], [], []
        for t in targets:
            vals = []
            for v in vs:
                r = by.get((f, tuple(v["options"]), t))
                if r and r.ok and k in r.kernels:
                    c = r.kernels[k]
                    vals.append(c.get("registers") if t.startswith("sm_") else c.get("VGPRs"))
                    if _spilled(r, k):
                        spills.append(_spilled(r, k))
                    if t.startswith("sm_"):
                        occ_nv.append(nv_warps(c.get("registers")))
                    else:
                        occ_amd.append((t, c.get("Occupancy [waves/SIMD]")))
            vals = [x for x in vals if isinstance(x, int)]
            cells.append(str(max(vals)) if vals else "—")
        amd_occ = ", ".join(str(min(o for tt, o in occ_amd if tt == t and isinstance(o, int)))
                            for t in amd if any(tt == t and isinstance(o, int) for tt, o in occ_amd)) or "—"
        lines.append(f"| `{k}` | {f} | {len(vs)} | " + " | ".join(cells) + f" | {amd_occ} | "
                     f"{min(occ_nv) if occ_nv else '—'} | {'; '.join(sorted(set(spills))) or 'none'} |")
    lines += ["", "## Every variant and target", "",
              "Launched: whether the package launches that `__kernel` from this build (a program "
              "compiles every kernel of its file).", "",
              "| kernel | file | variant options | launched | target | registers | spills | occupancy |",
              "|---|---|---|---|---|---|---|---|"]
    for v in variants:
        f, opts = v["file"], tuple(v["options"])
        src = pathlib.Path(kernels_dir) / f
        for k in (kernel_names(src.read_text()) if src.exists() else []):
            for t in targets:
                r = by.get((f, opts, t))
                if r is None:
                    continue
                if not r.ok or k not in r.kernels:
                    row = ("**failed**", "—", "—")
                else:
                    row = _cells(r, k)
                launched = "yes" if k in v.get("kernels", []) else "no"
                lines.append(f"| `{k}` | {f} | `{' '.join(opts) or '(defaults)'}` | {launched} | {t} | "
                             + " | ".join(row) + " |")
    warns = sorted({(r.file, w) for r in results for w in r.warnings})
    if warns:
        lines += ["", "## Compiler warnings", ""] + [f"- `{f}`: {w}" for f, w in warns]
    return "\n".join(lines) + "\n"


def _without_remarks(log):
    """The compiler output less the resource-usage remarks (and the source lines they quote)."""
    out, skip = [], 0
    for line in log.splitlines():
        if "remark:" in line:
            skip = 2
            continue
        if skip and not re.match(r"\S+:\d+:\d+: ", line):
            skip -= 1
            continue
        skip = 0
        out.append(line)
    return "\n".join(out)


def load_variants(path, profile="gpu"):
    entries = json.loads(pathlib.Path(path).read_text())
    return [e for e in entries if e["profile"] == profile]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true",
                    help="CI: compile everything, fail on any error or missing tool, write --out only")
    ap.add_argument("--out", default=None, help=f"markdown table (default {DEFAULT_OUT}; with --check: a "
                                                 "temporary file unless given)")
    ap.add_argument("--json", default=None, help="also write the counts as JSON here")
    ap.add_argument("--variants", default=str(VARIANTS), help="kernel_variants.json (default %(default)s)")
    ap.add_argument("--kernels", default=str(KERNELS), help="folder of the .cl files (default %(default)s)")
    ap.add_argument("--jobs", type=int, default=2, help="compiler processes at once (default %(default)s)")
    ap.add_argument("--targets", default=",".join(AMD_TARGETS + NV_TARGETS),
                    help="subset of %(default)s (sm_80 and sm_90 come together)")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    chosen = [t for t in a.targets.split(",") if t]
    bad = [t for t in chosen if t not in AMD_TARGETS + NV_TARGETS]
    if bad:
        ap.error(f"unknown targets {bad}")
    amd = tuple(t for t in AMD_TARGETS if t in chosen)
    nvidia = any(t in NV_TARGETS for t in chosen)
    tools = find_tools(need_amd=bool(amd), need_nv=nvidia)
    if tools.missing:
        print("gpu_compile: missing tools: " + "; ".join(tools.missing), file=sys.stderr)
        return 2
    variants = load_variants(a.variants)
    if not variants:
        print(f"gpu_compile: no GPU-profile variants in {a.variants}", file=sys.stderr)
        return 2
    kdir = pathlib.Path(a.kernels)
    missing_files = sorted({p.name for p in kdir.glob("*.cl")} - {v["file"] for v in variants})
    if missing_files:
        print(f"gpu_compile: kernel files with no GPU-profile variant in {a.variants} (rerun "
              f"benchmarks/collect_variants.py): {missing_files}", file=sys.stderr)
        if a.check:
            return 1
    for k, v in tools.versions.items():
        print(f"{k}: {v}")
    jobs = max(1, min(a.jobs, 2) if a.check else a.jobs)  # CI machines: 2 compiler processes at most
    results = compile_all(variants, tools, kdir, jobs=jobs, amd=amd, nvidia=nvidia)
    seconds = time.perf_counter() - t0
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_seconds = ru.ru_utime + ru.ru_stime
    failures = [r for r in results if not r.ok]
    for r in failures:
        print(f"\nFAILED: {r.file} [{' '.join(r.options) or '(defaults)'}] on {r.target}\n$ {r.command}\n"
              f"{_without_remarks(r.log).strip()[-6000:]}\n{r.note}", file=sys.stderr)
    md = report(variants, results, tools, (seconds, cpu_seconds), jobs, amd, kdir,
                os.path.relpath(a.variants, TOP) if a.variants.startswith(str(TOP)) else a.variants)
    out = pathlib.Path(a.out) if a.out else (pathlib.Path(tempfile.gettempdir()) / "gpu_compile.md"
                                             if a.check else DEFAULT_OUT)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(md)
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(
            [{"file": r.file, "options": list(r.options), "target": r.target, "ok": r.ok, "kernels": r.kernels}
             for r in results], indent=1) + "\n")
    n_ok = sum(r.ok for r in results)
    print(f"gpu_compile: {len(variants)} variants x {len(amd) + 2 * nvidia} targets: {n_ok} compiled, "
          f"{len(failures)} failed, {seconds:.1f} s ({cpu_seconds:.1f} s compiler CPU) -> {out}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
