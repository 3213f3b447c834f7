"""The wheel holds the whole package: ``pyproject.toml`` lists its packages by hand (the kernels
folder is mapped into ``defocus_cl.kernels``), so a new subpackage could silently miss the wheel
while an editable install still works.  CI also builds the wheel and runs it outside the
checkout (``.ci/wheel_check``)."""
from __future__ import annotations

import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

TOP = Path(__file__).resolve().parents[1]


def _config():
    return tomllib.loads((TOP / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_every_subpackage_is_listed():
    on_disk = {".".join(p.parent.relative_to(TOP).parts) for p in (TOP / "defocus_cl").rglob("__init__.py")}
    listed = set(_config()["packages"])
    assert on_disk - listed == set(), "subpackages missing from pyproject.toml [tool.setuptools] packages"
    assert listed - on_disk == {"defocus_cl.kernels"}


def test_kernels_ship_as_package_data():
    cfg = _config()
    assert cfg["package-dir"]["defocus_cl.kernels"] == "kernels"
    assert "*.cl" in cfg["package-data"]["defocus_cl.kernels"]
    assert sorted(p.name for p in (TOP / "kernels").glob("*.cl"))
