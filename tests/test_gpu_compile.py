"""The offline GPU compile check (benchmarks/gpu_compile.py, .ci/gpu_compile) and its inputs.

* ``benchmarks/results/kernel_variants.json`` (benchmarks/collect_variants.py) holds every
  kernel file, and what the collector finds now for cheap models is in it;
* ``benchmarks/results/gpu_compile.md`` has a row for every ``__kernel`` of every GPU-profile
  variant on every target, none failed;
* the compile check fails on a broken kernel and names it (where clang-15 and libclc exist).
"""
from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import require_opencl

TOP = Path(__file__).resolve().parents[1]
RESULTS = TOP / "benchmarks" / "results"
VARIANTS = RESULTS / "kernel_variants.json"
TABLE = RESULTS / "gpu_compile.md"


def _module(name):
    spec = importlib.util.spec_from_file_location(f"benchmarks_{name}", TOP / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


gc = _module("gpu_compile")


def _entries():
    return json.loads(VARIANTS.read_text())


def _key(e):
    return (e["file"], tuple(e["options"]), e["profile"])


def test_kernel_names_finds_every_kernel():
    for path in sorted((TOP / "kernels").glob("*.cl")):
        text = re.sub(r"//[^\n]*|/\*.*?\*/", " ", path.read_text(), flags=re.S)
        names = gc.kernel_names(path.read_text())
        assert len(names) == len(re.findall(r"\b__kernel\b", text)) > 0, (path.name, names)
    assert gc.kernel_names("__kernel DC_ATTR void a(int x) {}\n// __kernel void b(\n__kernel void c() {}") == ["a", "c"]


def test_variants_list_covers_every_kernel_file():
    entries = _entries()
    files = sorted(p.name for p in (TOP / "kernels").glob("*.cl"))
    assert entries == sorted(entries, key=lambda e: (e["file"], e["profile"], e["options"]))
    assert len({_key(e) for e in entries}) == len(entries)
    for profile in ("cpu", "gpu"):
        assert sorted({e["file"] for e in entries if e["profile"] == profile}) == files, profile
    for e in entries:
        defined = gc.kernel_names((TOP / "kernels" / e["file"]).read_text())
        assert e["kernels"] and set(e["kernels"]) <= set(defined), e
        assert e["seen_in"], e
    # every __kernel of every file is launched from some build
    for f in files:
        launched = {k for e in entries if e["file"] == f for k in e["kernels"]}
        assert launched == set(gc.kernel_names((TOP / "kernels" / f).read_text())), f


def test_variants_list_is_up_to_date_for_cheap_models(tmp_path):
    """What the collector finds for coombs and auto (disk, both boundaries, both profiles) is
    in the committed list, scenario labels included: rerun benchmarks/collect_variants.py
    (then benchmarks/gpu_compile.py) when a build option changes."""
    require_opencl()
    out = tmp_path / "variants.json"
    r = subprocess.run([sys.executable, str(TOP / "benchmarks" / "collect_variants.py"), "--models", "coombs,auto",
                        "--apertures", "disk", "--no-extras", "--out", str(out)],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
    found = json.loads(out.read_text())
    committed = {_key(e): e for e in _entries()}
    assert {e["profile"] for e in found} == {"cpu", "gpu"}
    stale = [e for e in found if _key(e) not in committed]
    assert not stale, f"variants missing from {VARIANTS.name} (rerun benchmarks/collect_variants.py): {stale}"
    for e in found:
        c = committed[_key(e)]
        assert set(e["seen_in"]) <= set(c["seen_in"]) and set(e["kernels"]) <= set(c["kernels"]), (e, c)
    # and the committed list has nothing for these scenarios that the collector no longer builds
    labels = {f"render:{m}:disk:{b}" for m in ("coombs", "auto") for b in ("zero", "epc")}
    now = {_key(e) for e in found}
    gone = [k for k, c in committed.items() if labels & set(c["seen_in"]) and k not in now]
    assert not gone, f"variants {VARIANTS.name} lists for coombs/auto that are no longer built: {gone}"


def test_table_names_every_gpu_kernel_variant_and_target():
    text = TABLE.read_text()
    assert "proxy for the vendors' own compilers" in text and "no register target is set" in text
    assert re.search(r"run time: \*\*[\d.]+ s\*\*", text) and "Compile failures: **0**" in text
    assert "**failed**" not in text
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 8 and cells[0].startswith("`"):
            rows[(cells[0].strip("`"), cells[1], cells[2].strip("`"), cells[4])] = cells
    targets = list(gc.AMD_TARGETS) + list(gc.NV_TARGETS)
    gpu = [e for e in _entries() if e["profile"] == "gpu"]
    assert gpu
    for e in gpu:
        opts = " ".join(e["options"]) or "(defaults)"
        for k in gc.kernel_names((TOP / "kernels" / e["file"]).read_text()):
            for t in targets:
                row = rows.get((k, e["file"], opts, t))
                assert row is not None, f"{TABLE.name} has no row for {k} [{opts}] on {t}: rerun gpu_compile.py"
                assert re.match(r"\d+", row[5]), row          # registers
                assert row[3] == ("yes" if k in e["kernels"] else "no"), row
    assert len(rows) == sum(len(gc.kernel_names((TOP / "kernels" / e["file"]).read_text())) for e in gpu) * len(targets)


def test_compile_check_fails_on_a_broken_kernel_and_names_it(tmp_path):
    tools = gc.find_tools(need_amd=True, need_nv=False)
    if tools.missing:
        pytest.skip("offline GPU compilers missing: " + "; ".join(tools.missing))
    kdir = tmp_path / "kernels"
    kdir.mkdir()
    (kdir / "composite.cl").write_text((TOP / "kernels" / "composite.cl").read_text())
    (kdir / "broken.cl").write_text("__kernel void broken(__global float *a) { a[0] = not_declared; }\n")
    (kdir / "unresolved.cl").write_text("float dc_nowhere(float);\n"
                                        "__kernel void unresolved(__global float *a) { a[0] = dc_nowhere(a[1]); }\n")
    variants = tmp_path / "variants.json"
    variants.write_text(json.dumps([
        {"file": f, "options": o, "profile": "gpu", "kernels": [k], "seen_in": ["test"]}
        for f, o, k in (("composite.cl", [], "composite"), ("broken.cl", ["-DX=1"], "broken"),
                        ("unresolved.cl", [], "unresolved"))]))
    out = tmp_path / "table.md"
    r = subprocess.run([sys.executable, str(TOP / "benchmarks" / "gpu_compile.py"), "--check", "--targets", "gfx906",
                        "--variants", str(variants), "--kernels", str(kdir), "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "FAILED: broken.cl [-DX=1] on gfx906" in r.stderr and "not_declared" in r.stderr, r.stderr
    assert "FAILED: unresolved.cl [(defaults)] on gfx906" in r.stderr and "dc_nowhere" in r.stderr, r.stderr
    text = out.read_text()
    assert "Compile failures: **2**" in text
    assert re.search(r"\| `composite` \| composite.cl \| `\(defaults\)` \| yes \| gfx906 \| \d+ V / \d+ S \|", text), text
