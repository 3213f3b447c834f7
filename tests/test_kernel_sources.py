"""Static checks of the OpenCL sources (``kernels/*.cl``), read as text.

Buffer indices must not be computed in 32-bit ``int``: a product such as ``y * W + x`` or
``k * plane`` overflows past 2^31 elements, which one buffer on a big-memory GPU reaches.
Every subscript or pointer offset of a ``__global`` buffer argument that multiplies is
computed in ``size_t``/``ptrdiff_t`` (a cast, or a variable declared so), except in the
small tables (samples, taps, spans, tiles, a kernel's summed-area table) whose length is a
few thousand.  A plain ``int`` subscript (``hp[i]``, ``row[x]``) is safe because the planner
keeps every pass below 2^31 pixels (``planner.schedule.MAX_PASS_PIXELS``: the kernels' pixel
counts are ``int``).  The checker is run against a deliberately bad kernel too.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

KERNELS = Path(__file__).resolve().parents[1] / "kernels"
#: buffers that are short tables, not images: indexing them in int is fine
TABLES = {"taps", "weights", "tiles", "spans", "tapw", "chunks", "count", "shi", "slo"}
WIDE = ("size_t", "ptrdiff_t", "long", "ulong")


def _functions(src):
    """``(name, params, body)`` of every function definition (kernels and helpers)."""
    src = re.sub(r"/\*.*?\*/", "", src, flags=re.S)
    src = re.sub(r"//[^\n]*", "", src)
    out = []
    for m in re.finditer(r"\b(\w+)\s*\(([^;{)]*(?:\([^)]*\)[^;{)]*)*)\)\s*\{", src):
        name, params = m.group(1), m.group(2)
        if name in ("if", "for", "while", "switch", "do"):
            continue
        depth, i = 1, m.end()
        while depth and i < len(src):
            depth += {"{": 1, "}": -1}.get(src[i], 0)
            i += 1
        out.append((name, params, src[m.end():i - 1]))
    return out


def _balanced(text, start, open_="[", close="]"):
    depth, i = 1, start
    while depth and i < len(text):
        depth += (text[i] == open_) - (text[i] == close)
        i += 1
    return text[start:i - 1]


def _offset_expr(text, start):
    """The additive offset after ``ptr +``: up to a comma, semicolon or closing bracket at depth 0."""
    depth, i = 0, start
    while i < len(text):
        c = text[i]
        if c in "([":
            depth += 1
        elif c in ")]":
            if depth == 0:
                break
            depth -= 1
        elif c in ",;" and depth == 0:
            break
        i += 1
    return text[start:i]


def narrow_indices(src) -> list:
    """``(function, buffer, index expression)`` of every buffer index not computed wide."""
    bad = []
    for name, params, body in _functions(src):
        pointers = set(re.findall(r"__global[^,]*\*\s*(\w+)\s*(?=,|$)", params))
        wide = set(re.findall(r"\b(?:%s)\s+(?:const\s+)?(\w+)" % "|".join(WIDE), body))
        # int variables that hold a product (an index computed in int, used later)
        products = {m.group(1) for m in re.finditer(r"\bint\s+(\w+)\s*=\s*([^;,]*)", body) if "*" in m.group(2)}
        for buf in sorted(pointers - TABLES):
            hits = [_balanced(body, m.end()) for m in re.finditer(r"\b%s\s*\[" % buf, body)]
            hits += [_offset_expr(body, m.end()) for m in re.finditer(r"\b%s\s*\+(?!\+)" % buf, body)]
            for expr in hits:
                e = expr.strip()
                if re.search(r"\((?:%s)\)" % "|".join(WIDE), e):
                    continue
                if "*" not in e and not (set(re.findall(r"[A-Za-z_]\w*", e)) & products):
                    continue  # a plain subscript: below 2^31 (see the module docs)
                if any(i in wide for i in re.findall(r"[A-Za-z_]\w*", e)):
                    continue  # computed in the wide type of that variable
                bad.append((name, buf, e))
    return bad


def test_no_buffer_index_is_computed_in_int():
    found = {f.name: narrow_indices(f.read_text()) for f in sorted(KERNELS.glob("*.cl"))}
    found = {k: v for k, v in found.items() if v}
    assert found == {}


def test_the_checker_finds_int_indices():
    bad = """
    __kernel void k(__global float4 *img, __global const float *taps, const int W, const int n)
    {
        const int i = get_global_id(0), j = get_global_id(1);
        const size_t ok = (size_t)j * W + i;
        const int d = j * W + i;
        img[ok] = img[(size_t)j * W + i] + img[j * W + i] + taps[3 * i] + img[d];
        float4 v = *(img + i * W);
        img[i] = v;
    }
    """
    assert narrow_indices(bad) == [("k", "img", "j * W + i"), ("k", "img", "d"), ("k", "img", "i * W")]


def test_passes_stay_below_the_kernels_pixel_limit(monkeypatch):
    """The other half of the rule: no pass window reaches ``MAX_PASS_PIXELS`` (lowered here so
    a small frame shows it; the real limit is 2^31 - 1 pixels), and the split image is the same."""
    import numpy as np
    import defocus_cl as dc
    from defocus_cl.planner import schedule as plan_module
    rng = np.random.default_rng(3)
    img = rng.random((60, 70, 4))
    img[..., 3] = 1.0
    sc = dc.Scene([dc.Layer(img, coc=2.5)])
    whole = dc.render(sc, backend="numpy")
    monkeypatch.setattr(plan_module, "MAX_PASS_PIXELS", 1500)
    p = dc.plan(sc, backend="numpy")
    assert len(p.passes) > 1
    assert max((q.window[1] - q.window[0]) * (q.window[3] - q.window[2]) for q in p.passes) <= 1500
    assert np.abs(dc.execute(p, sc) - whole).max() <= 1e-12


#: OpenCL builtins whose 16-wide overloads pass a 512-bit vector by value
WIDE_BUILTINS = ("vload16", "vstore16", "vload_half16", "vstore_half16", "vloada_half16", "vstorea_half16",
                 "shuffle", "shuffle2", "select", "clamp", "fmax", "fmin", "mad", "fma", "mix", "dot", "native_")
SIXTEEN_WIDE = re.compile(r"\b(float|int|uint|uchar|char|short|ushort|long|ulong|double)16\b")


def _wide_builtin_calls(src):
    """``(line, builtin)`` of every call of a vector builtin on a 16-wide value: ``vload16`` and
    ``vstore16`` always, the others when their line names a 16-wide type."""
    src = re.sub(r"/\*.*?\*/", lambda m: "\n" * m.group(0).count("\n"), src, flags=re.S)
    out = []
    for ln, line in enumerate(src.splitlines(), 1):
        line = re.sub(r"//.*", "", line)
        for name in re.findall(r"\b(v(?:load|store)a?(?:_half)?16)\s*\(", line):
            out.append((ln, name))
        if SIXTEEN_WIDE.search(line):
            out += [(ln, n) for n in re.findall(r"\b(" + "|".join(WIDE_BUILTINS[6:]) + r")\s*\(", line)]
    return out


def test_no_builtin_takes_or_returns_a_16_wide_vector():
    """A float16 passed to or returned from a library builtin (``vload16``, ``vstore16``...)
    changes the calling convention where the compiler targets a core without AVX-512: PyPI's
    PoCL 3.0 (LLVM 14) on newer AMD cores then aborted the process compiling rpb_gather.cl,
    or returned the vector's upper half as garbage.  The kernels' own inline helpers are
    compiled with the kernel and are safe; builtins from PoCL's prebuilt library are not."""
    bad = [f"{p.name}:{ln}: {name}" for p in sorted(KERNELS.glob("*.cl"))
           for ln, name in _wide_builtin_calls(p.read_text())]
    assert not bad, "16-wide vectors through builtins (load/store float4 by float4 instead):\n" + "\n".join(bad)


def test_the_wide_builtin_check_finds_a_bad_kernel():
    bad = ("inline float16 f(__global const float *p) { return vload16(0, p); }\n"
           "/* vload16( in a comment is fine */\n"
           "float16 g(float16 a, float16 b) { return fmax(a, b); }\n")
    assert _wide_builtin_calls(bad) == [(1, "vload16"), (3, "fmax")]


# ---------------------------------------------------------------- launchers and build switches
SCALARS = {"int": "int32", "uint": "uint32", "long": "int64", "float": "float32"}


def kernel_signatures(src) -> dict:
    """``{kernel: [(argument, dtype name or None for a buffer), ...]}`` of every ``__kernel``."""
    src = re.sub(r"/\*.*?\*/|//[^\n]*", " ", src, flags=re.S)
    out = {}
    for m in re.finditer(r"__kernel\s+(?:\w+\s+)*?void\s+(\w+)\s*\(([^)]*)\)", src):
        args = []
        for param in (p.strip() for p in m.group(2).split(",")):
            words = re.findall(r"\w+", param)
            if "*" in param:
                args.append((words[-1], None))
            else:
                args.append((words[-1], SCALARS.get(words[-2], words[-2])))
        out[m.group(1)] = args
    return out


def test_every_kernel_has_one_launcher_that_matches_its_signature():
    """cl_launch declares each ``__kernel`` once, with the source's argument names, order and
    scalar types (buffers as BUFFER): the argument list lives in the source and in one launcher."""
    from defocus_cl import rgbd_device
    from defocus_cl.backends import cl_launch
    launchers = {**cl_launch.LAUNCHERS, **rgbd_device.LAUNCHERS}   # RGB-D slicing declares its own
    declared = {(f.name, k): sig for f in sorted(KERNELS.glob("*.cl"))
                for k, sig in kernel_signatures(f.read_text()).items()}
    assert set(launchers) == set(declared), (sorted(set(declared) - set(launchers)),
                                             sorted(set(launchers) - set(declared)))
    for key, launcher in launchers.items():
        got = [(n, None if t is cl_launch.BUFFER else np.dtype(t).name) for n, t in launcher.args]
        assert got == declared[key], key


def test_the_signature_reader_reads_qualifiers():
    src = ("/* __kernel void not_me(int a) */\n__kernel DC_ATTR void k(__global const float4 *restrict a,\n"
           "  SAMPLE_SPACE const float *w, const int n, float s, volatile __global int *c) {}\n")
    assert kernel_signatures(src) == {"k": [("a", None), ("w", None), ("n", "int32"), ("s", "float32"),
                                            ("c", None)]}


def switches_read(src) -> set:
    """Names a kernel source tests or defines with the preprocessor (its ``-D`` switches)."""
    src = re.sub(r"/\*.*?\*/|//[^\n]*", " ", src, flags=re.S)
    names = set()
    for line in re.findall(r"^\s*#\s*(?:if|ifdef|ifndef|elif)\b([^\n]*)", src, flags=re.M):
        names |= set(re.findall(r"[A-Za-z_]\w*", line)) - {"defined"}
    return names


def unread_switches(options_by_file) -> list:
    """``(file, switch)`` of every ``-DNAME`` passed to a file that does not read NAME."""
    bad = []
    for fname, options in options_by_file:
        read = switches_read((KERNELS / fname).read_text())
        for opt in options:
            name = re.match(r"-D(\w+)", opt)
            if name and name.group(1) not in read:
                bad.append((fname, name.group(1)))
    return sorted(set(bad))


def test_every_build_switch_passed_is_read_by_its_kernel():
    """Every ``-D`` option of every program the package builds (benchmarks/results/
    kernel_variants.json, both profiles) is a switch its kernel file reads: a misspelt or
    stale switch would build and change nothing."""
    import json
    variants = json.loads((KERNELS.parent / "benchmarks" / "results" / "kernel_variants.json").read_text())
    assert variants and unread_switches((v["file"], v["options"]) for v in variants) == []


def test_the_switch_check_finds_an_unread_switch():
    assert unread_switches([("convolve_spans.cl", ("-DDC_WIDE=1", "-DDC_TILE_JB=8")),
                            ("rpb_gather.cl", ("-DBOUNDARY_EPC=1", "-DCLAMP_EDGES=1"))]) == [
        ("convolve_spans.cl", "DC_TILE_JB"), ("rpb_gather.cl", "CLAMP_EDGES")]
