"""``defocus-cl bench --quick``: the whole speed-against-error pipeline on tiny inputs.

Runs the command line in a subprocess (as CI and users do) into a temporary folder and
checks the report: a row for every model on every backend, finite times and errors, the
plots and one comparison sheet per focus case.  The committed outputs are not touched.
"""
import csv
import math
import subprocess
import sys

import pytest

from conftest import require_module  # noqa: E402

require_module("skimage")
require_module("cv2")
require_module("matplotlib")

from defocus_cl import bench  # noqa: E402


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    proc = subprocess.run([sys.executable, "-m", "defocus_cl", "bench", "--quick", "-o", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return out, proc


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_every_model_on_every_backend_has_finite_numbers(quick_run):
    out, _ = quick_run
    rows = _rows(out / "speed_vs_error.csv")
    backends = {r["backend"] for r in rows}
    assert {"numpy", "cv2+numpy"} <= backends
    for be in backends - {"cv2+numpy"}:
        families = {r["family"] for r in rows if r["backend"] == be}
        assert {"convolve", "mcb", "coombs", "coombs+epc", "rpb", "auto"} <= families, (be, families)
    assert {r["aperture"] for r in rows} == set(bench.QUICK.apertures)
    assert {r["case"] for r in rows} == {c[0] for c in bench.CASES}
    for r in rows:
        t = float(r["time_s"])
        assert math.isfinite(t) and t > 0, r
        p = float(r["psnr"])
        assert not math.isnan(p), r      # inf means exact; HDR errors > 1 give PSNR < 0 at peak 1
        assert math.isfinite(float(r["maxerr"])), r


def test_report_plots_and_sheets(quick_run):
    out, proc = quick_run
    doc = (out / "BENCHMARKS.md").read_text()
    assert "QUICK MODE" in doc
    for section in ("## Headline", "### Thesis ordering", "### Claims checked", "## Scaling", "### Where `auto` sits",
                    "### Which model to choose", "### What limits speed"):
        assert section in doc
    for model in ("convolve", "mcb", "coombs", "coombs+epc", "rpb 4", "auto 16", "coombs by hand (cv2)"):
        assert f"| {model} |" in doc, model
    assert "nan" not in doc.split("## Headline")[1].split("###")[0].lower()
    for spec in bench.build_suite(16):
        assert (out / f"pareto_{spec.name}.png").stat().st_size > 0
    for _, slug, _ in bench.CASES:
        assert (out / f"sheet_{slug}.png").stat().st_size > 0
    for kind in ("resolution", "radius", "layers"):
        assert (out / f"scaling_{kind}.png").stat().st_size > 0
    scaling = _rows(out / "scaling.csv")
    assert {r["kind"] for r in scaling} == {"resolution", "radius", "layers"}
    assert all(float(r["time_s"]) > 0 for r in scaling)


def test_missing_extra_is_one_line(monkeypatch, capsys):
    from defocus_cl import cli
    monkeypatch.setattr(bench, "missing_dependencies", lambda: ["skimage"])
    assert cli.main(["bench", "--quick"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert "pip install 'defocus_cl[bench]'" in err
