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


# ---------------------------------------------------------------------------
# each fact in one place, rooms a newcomer can find, public hooks
# ---------------------------------------------------------------------------
#: the longest module the house allows (docs/architecture.md, "Rooms")
MAX_MODULE_LINES = 800


def long_modules(root: Path, package: str, limit: int = MAX_MODULE_LINES) -> list:
    """``"module: N lines"`` for every module of ``root`` longer than ``limit``."""
    return sorted(f"{m}: {n} lines" for m, (path, _) in _modules(root, package).items()
                  if (n := len(path.read_text().splitlines())) > limit)


def _strings(node):
    """The strings of a tuple/list/set literal of two or more string constants, else None."""
    if isinstance(node, (ast.Tuple, ast.List, ast.Set)) and len(node.elts) >= 2 \
            and all(isinstance(e, ast.Constant) and isinstance(e.value, str) for e in node.elts):
        return frozenset(e.value for e in node.elts)
    return None


def _is_literal(node) -> bool:
    if isinstance(node, ast.Constant):
        return True
    if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
        return all(_is_literal(e) for e in node.elts)
    if isinstance(node, ast.UnaryOp):
        return _is_literal(node.operand)
    return False


def facts_twice(root: Path, package: str) -> dict:
    """Facts written in more than one place.

    * ``constants``: an UPPER_CASE module-level name given the same literal value in two
      modules (one defines it, the others import it);
    * ``choices``: a literal list of strings equal, as a set, to a module-level UPPER_CASE
      choice list, written anywhere but at that list's definition;
    * ``thin_lens``: ``1/a - 1/b`` (the thin-lens circle of confusion's core) outside ``camera``.
    """
    defined, lists, literals, lens = {}, {}, [], []
    for mod, (path, _) in _modules(root, package).items():
        tree = ast.parse(path.read_text(), filename=str(path))
        top = set()
        for node in tree.body:
            if isinstance(node, (ast.Assign, ast.AnnAssign)):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                for t in targets:
                    if isinstance(t, ast.Name) and t.id.isupper() and node.value is not None \
                            and _is_literal(node.value):
                        defined.setdefault((t.id, ast.dump(node.value)), []).append(mod)
                        top.add(id(node.value))
                        if (s := _strings(node.value)) is not None:
                            lists.setdefault(s, []).append(f"{mod}.{t.id}")
        for node in ast.walk(tree):
            if (s := _strings(node)) is not None and id(node) not in top:
                literals.append((s, f"{mod}:{node.lineno}"))
            if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Sub) and mod.rpartition(".")[2] != "camera" \
                    and all(isinstance(side, ast.BinOp) and isinstance(side.op, ast.Div)
                            and isinstance(side.left, ast.Constant) and side.left.value == 1
                            for side in (node.left, node.right)):
                lens.append(f"{mod}:{node.lineno}")
    return {
        "constants": sorted(f"{n} in {', '.join(ms)}" for (n, _), ms in defined.items() if len(set(ms)) > 1),
        "choices": sorted(f"{where} repeats {', '.join(lists[s])}" for s, where in literals if s in lists)
                   + sorted(f"{', '.join(names)} are one list" for names in lists.values() if len(names) > 1),
        "thin_lens": sorted(lens),
    }


#: words that tell a subclass to write or set a name
_HOOK_WORDS = (r"(?:define|defines|defining|implement|implements|implementing|override|overrides|set|sets|"
               r"supply|supplies|supplying|subclass|subclasses|built on|builds on)")


def private_hooks(root: Path, package: str, docs: Path | None = None) -> list:
    """Documented hooks with an underscore name: an abstract method named ``_x``, or a
    docstring (or a page of ``docs``) that tells a user to define, implement, override, set or
    subclass ``_x``."""
    import re
    pattern = re.compile(r"\b" + _HOOK_WORDS + r"\b(?:[\s,]+[\w()]+){0,3}?[\s,]+``?(_[A-Za-z]\w*)")
    hits = []
    for mod, (path, _) in _modules(root, package).items():
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name.startswith("_") \
                    and not node.name.startswith("__") \
                    and any((isinstance(d, ast.Name) and d.id == "abstractmethod")
                            or (isinstance(d, ast.Attribute) and d.attr == "abstractmethod")
                            for d in node.decorator_list):
                hits.append(f"{mod}:{node.lineno} abstract {node.name}")
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
                for m in pattern.finditer(ast.get_docstring(node) or ""):
                    hits.append(f"{mod}: docstring of {getattr(node, 'name', 'the module')} names {m.group(1)}")
    for page in sorted(docs.rglob("*.md")) if docs is not None else []:
        for m in pattern.finditer(page.read_text()):
            hits.append(f"{page.name} names {m.group(1)}")
    return sorted(hits)


def test_no_module_is_over_the_line_limit():
    assert long_modules(PACKAGE, "defocus_cl") == []


def test_each_constant_choice_list_and_formula_has_one_definition():
    assert facts_twice(PACKAGE, "defocus_cl") == {"constants": [], "choices": [], "thin_lens": []}


def test_no_documented_hook_is_underscore_named():
    assert private_hooks(PACKAGE, "defocus_cl", PACKAGE.parent / "docs") == []


def test_backend_is_abstract_and_a_backend_without_a_primitive_fails_when_made():
    import inspect

    import pytest

    from defocus_cl.backends.base import Backend
    assert inspect.isabstract(Backend)
    missing = sorted(Backend.__abstractmethods__)
    assert "rpb" in missing and "convolve" in missing
    # every primitive but rpb: the class cannot be made, and the error names what it lacks
    body = {name: (lambda self, *a, **k: None) for name in missing if name != "rpb"}
    half = type("HalfBackend", (Backend,), dict(body, name="half"))
    with pytest.raises(TypeError, match="rpb"):
        half()


def test_the_fact_and_room_checks_can_fail(tmp_path):
    """A made-up package that repeats a constant, a choice list and the thin-lens formula,
    has a long module and documents a private hook, is caught by each check."""
    long_body = "x = 1\n" * (MAX_MODULE_LINES + 1)
    _write(tmp_path / "pkg", {
        "__init__.py": "",
        "options.py": 'EDGES = ("zero", "epc")\nTOLERANCE = 0.5\nHINT = "pip install a"\n',
        "scene.py": 'TOLERANCE = 0.5\nHINT = "pip install b"\n'
                    'def f(k, d, z):\n    """A subclass defines ``_footprint(c)``."""\n'
                    '    return k * (1.0 / d - 1.0 / z), ("epc", "zero")\n',
        "camera.py": "def coc(k, d, z):\n    return k * (1 / d - 1 / z)\n",
        "big.py": long_body,
        "hooks.py": "import abc\nclass A(abc.ABC):\n    @abc.abstractmethod\n    def _kernel(self):\n        pass\n",
    })
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "x.md").write_text("A layer sets its placement and\n`_shape` by hand.\n")
    assert long_modules(tmp_path / "pkg", "pkg") == [f"pkg.big: {MAX_MODULE_LINES + 1} lines"]
    assert facts_twice(tmp_path / "pkg", "pkg") == {
        "constants": ["TOLERANCE in pkg.options, pkg.scene"],
        "choices": ["pkg.scene:5 repeats pkg.options.EDGES"],
        "thin_lens": ["pkg.scene:5"]}
    assert private_hooks(tmp_path / "pkg", "pkg", tmp_path / "docs") == [
        "pkg.hooks:4 abstract _kernel", "pkg.scene: docstring of f names _footprint", "x.md names _shape"]
