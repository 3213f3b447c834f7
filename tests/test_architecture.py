"""The house's rules, read from the package's own source with ``ast`` (docs/architecture.md).

* no import loop among the modules of ``defocus_cl`` -- function-level imports count;
* no module imports the package's ``__init__`` (it is the face, above everything);
* a name with a leading underscore is used only in the module that defines it, except the
  names of modules whose own name starts with an underscore (the package's shared internals);
* no ``hasattr`` probing of a backend and no backend internals (``.rt``) in the renderer.

Each rule is also run against a small made-up package that breaks it, so the checks can fail.
"""
from __future__ import annotations

import ast
import textwrap
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "defocus_cl"


def _modules(root: Path, package: str) -> dict:
    """``{dotted name: (path, is_package)}`` for every ``.py`` under ``root``."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).with_suffix("")
        parts = [package, *rel.parts]
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts = parts[:-1]
        out[".".join(parts)] = (path, is_pkg)
    return out


def _resolve(mod: str, is_pkg: bool, level: int, target: str | None) -> str:
    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
    if level:
        base = base[:len(base) - (level - 1)]
        return ".".join(base + ([target] if target else []))
    return target or ""


class _Reader(ast.NodeVisitor):
    """Imports (with the names they bind) and attribute uses of one module."""

    def __init__(self, mod, is_pkg, modules):
        self.mod, self.is_pkg, self.modules = mod, is_pkg, modules
        self.imports = set()       # modules of the package this one imports
        self.private_uses = []     # (line, "module:name") of another module's private name
        self.aliases = {}          # local name -> package module it is bound to
        self.hasattr_calls = []
        self.rt_uses = []

    def _module_of(self, dotted):
        while dotted and dotted not in self.modules:
            dotted = dotted.rpartition(".")[0]
        return dotted or None

    def _note_private(self, line, owner, name):
        if not name.startswith("_") or name.startswith("__"):
            return
        if owner == self.mod or owner.rpartition(".")[2].startswith("_"):
            return
        self.private_uses.append((line, f"{owner}:{name}"))

    def visit_Import(self, node):
        for a in node.names:
            m = self._module_of(a.name)
            if m:
                self.imports.add(m)
                self.aliases[a.asname or a.name.split(".")[0]] = m if a.asname else a.name.split(".")[0]

    def visit_ImportFrom(self, node):
        base = _resolve(self.mod, self.is_pkg, node.level, node.module)
        if not base.split(".")[0] == self.mod.split(".")[0]:
            return
        for a in node.names:
            sub = f"{base}.{a.name}"
            if sub in self.modules:                  # "from . import io": a module
                self.imports.add(sub)
                self.aliases[a.asname or a.name] = sub
                continue
            owner = self._module_of(base)
            if owner:
                self.imports.add(owner)
                self._note_private(node.lineno, owner, a.name)

    def visit_Attribute(self, node):
        if isinstance(node.value, ast.Name) and node.value.id in self.aliases:
            owner = self.aliases[node.value.id]
            if owner in self.modules:
                self._note_private(node.lineno, owner, node.attr)
        if node.attr == "rt" and not (isinstance(node.value, ast.Name) and node.value.id == "self"):
            self.rt_uses.append(node.lineno)
        self.generic_visit(node)

    def visit_Call(self, node):
        for kw in node.keywords:  # a private parameter is the callee's business
            if kw.arg and kw.arg.startswith("_") and not kw.arg.startswith("__"):
                self.private_uses.append((node.lineno, f"keyword {kw.arg}="))
        if isinstance(node.func, ast.Name) and node.func.id in ("hasattr", "getattr"):
            self.hasattr_calls.append(node.lineno)
        self.generic_visit(node)


def read_package(root: Path, package: str) -> dict:
    modules = _modules(root, package)
    out = {}
    for mod, (path, is_pkg) in modules.items():
        r = _Reader(mod, is_pkg, modules)
        r.visit(ast.parse(path.read_text(), filename=str(path)))
        r.imports.discard(mod)
        out[mod] = r
    return out


def import_loops(readers: dict) -> list:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, loops = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(readers[v].imports):
            if w not in readers:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                loops.append(sorted(comp))

    for v in sorted(readers):
        if v not in index:
            visit(v)
    return loops


def _violations(root: Path, package: str, renderer=None) -> dict:
    renderer = RENDERER if renderer is None else renderer
    readers = read_package(root, package)
    return {
        "loops": import_loops(readers),
        "face": sorted(m for m, r in readers.items() if package in r.imports and m != f"{package}.__main__"),
        "private": sorted(f"{m}:{line} uses {what}" for m, r in readers.items() for line, what in r.private_uses),
        "probing": sorted(f"{m}:{line}" for m, r in readers.items()
                          if m in renderer for line in r.hasattr_calls + r.rt_uses),
    }


#: modules that run the models against the backend protocol: they may not probe a backend
RENDERER = {"defocus_cl.renderer", "defocus_cl.stream", "defocus_cl.planner", "defocus_cl.planner.schedule",
            "defocus_cl.planner.memory", "defocus_cl.planner.classify"}


def test_no_import_loop():
    assert _violations(PACKAGE, "defocus_cl")["loops"] == []


def test_nothing_imports_the_package_face():
    assert _violations(PACKAGE, "defocus_cl")["face"] == []


def test_no_private_name_across_modules():
    assert _violations(PACKAGE, "defocus_cl")["private"] == []


def test_renderer_does_not_probe_backends():
    assert _violations(PACKAGE, "defocus_cl")["probing"] == []


def test_renderer_modules_exist():
    """The probing rule names real modules (a rename must update it, not silently pass)."""
    mods = _modules(PACKAGE, "defocus_cl")
    assert {"defocus_cl.renderer", "defocus_cl.stream", "defocus_cl.planner"} <= set(mods)


def _write(root: Path, files: dict):
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(textwrap.dedent(text))


def test_the_checks_can_fail(tmp_path):
    """A made-up package with one of each fault is caught by each rule."""
    _write(tmp_path / "pkg", {
        "__init__.py": "",
        "a.py": "def f():\n    from . import b\n    return b._hidden()\n",
        "b.py": "from .a import f\nimport pkg\ndef _hidden():\n    return f\n",
        "_shared.py": "def _ok():\n    return 1\n",
        "c.py": "from ._shared import _ok\nfrom .b import _hidden\n_ok(_x=1)\n",
        "render.py": "def run(be):\n    return hasattr(be, 'x') or be.rt\n",
    })
    v = _violations(tmp_path / "pkg", "pkg")
    assert v["loops"] == [["pkg.a", "pkg.b"]]
    assert v["face"] == ["pkg.b"]
    assert v["private"] == ["pkg.a:3 uses pkg.b:_hidden", "pkg.c:2 uses pkg.b:_hidden",
                            "pkg.c:3 uses keyword _x="]
    assert _violations(tmp_path / "pkg", "pkg", {"pkg.render"})["probing"] == ["pkg.render:2", "pkg.render:2"]


def test_kernel_comments_and_docs_cite_the_repository():
    """No comment cites a design document outside the repository."""
    top = PACKAGE.parent
    hits = []
    for folder in ("defocus_cl", "kernels", "tests", "docs"):
        for path in (top / folder).rglob("*"):
            if path.suffix in (".py", ".cl", ".md") and path.is_file():
                for i, line in enumerate(path.read_text().splitlines(), 1):
                    if "DESIGN \u00a7" in line or "DESIGN" + ".md" in line or "HARD" + "_CASES" in line \
                            or "/work/" + "shared" in line:
                        hits.append(f"{path.relative_to(top)}:{i}")
    assert hits == []


def test_docstring_examples_run_in_a_fresh_interpreter():
    """The doctests run in one process where earlier tests imported ``defocus_cl.io``; a user's
    fresh interpreter has only ``import defocus_cl as dc`` (``dc.io`` failed there)."""
    import subprocess
    import sys
    code = ("import numpy as np, os, tempfile, defocus_cl as dc\n"
            "path = os.path.join(tempfile.mkdtemp(), 'plane.exr')\n"
            "dc.io.write_image(path, np.full((4, 6, 4), 0.5))\n"
            "print(dc.FileLayer(path, coc=2.0).shape)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "(4, 6)"


def test_no_package_name_shadows_its_submodule():
    """``dc.plan`` was the function and hid the module ``defocus_cl.plan`` (``dc.plan.x`` failed):
    no name a package's ``__init__`` binds may equal one of its submodules."""
    mods = _modules(PACKAGE, "defocus_cl")
    clashes = []
    for pkg, (path, is_pkg) in mods.items():
        if not is_pkg:
            continue
        subs = {m.rpartition(".")[2] for m in mods if m.rpartition(".")[0] == pkg}
        tree = ast.parse(path.read_text())
        bound = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                bound |= {a.asname or a.name for a in node.names
                          if f"{_resolve(pkg, True, node.level, node.module)}.{a.name}" not in mods}
            elif isinstance(node, (ast.FunctionDef, ast.ClassDef)):
                bound.add(node.name)
        clashes += sorted(f"{pkg}.{n}" for n in bound & subs)
    assert clashes == []


def test_every_hard_case_test_is_in_the_guarantees_table():
    """docs/guarantees.md lists the hard cases; every test of tests/test_hard_cases.py that
    holds one (its docstring names its "Row") is in that table, and the table names no other."""
    import re
    top = PACKAGE.parent
    tree = ast.parse((top / "tests" / "test_hard_cases.py").read_text())
    rows = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)
            and re.search(r"Row '", ast.get_docstring(n) or "")}
    table = set(re.findall(r"\| `(test_\w+)` \|", (top / "docs" / "guarantees.md").read_text()))
    assert len(rows) >= 30 and table == rows, (sorted(rows - table), sorted(table - rows))
