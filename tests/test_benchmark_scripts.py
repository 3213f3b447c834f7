"""The committed benchmark scripts run (at tiny sizes): README and the results files quote
them, so a script that no longer runs would leave numbers no command reproduces.  Their
figures at these sizes mean nothing; what is checked is that each runs to its report."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from conftest import require_module, require_opencl

TOP = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("script,args,ok", [
    ("bench_render.py", ["--size", "64", "--repeat", "1"], (0,)),
    ("bench_blur.py", ["--size", "64", "--repeat", "1", "--radii", "2,8", "--no-fft", "--hdr-size", "64",
                       "--sparse-size", "128", "--sweep", "2,6"], (0,)),
    ("bench_fft.py", ["--size", "64", "--error-size", "24", "--repeat", "1"], (0,)),
    # exits 1 when its own convergence targets are missed, as they are at 32 px and 64 samples
    ("thesis_table.py", ["--size", "32", "--samples", "64"], (0, 1)),
    ("bench_deep.py", ["--size", "32", "--repeat", "1", "--tolerances", "0.5"], (0,)),
    ("bench_distributed.py", ["--size", "64", "--frames", "2", "--big", "128", "--pass", "64", "--rounds", "1"],
     (0,)),
    ("bench_rgbd.py", ["--size", "48", "--samples", "64", "--cost-size", "120x90", "--repeat", "1"], (0,)),
    ("bench_fit.py", ["--quick"], (0,)),
    ("bench_fit.py", ["--fit-time-only", "--size", "48"], (0,)),
    ("bench_colour.py", ["--size", "64", "--repeat", "1"], (0,)),
    ("bench_lens.py", ["--scenes", "layered", "--repeat", "1"], (0,)),
    ("calibrate_field_kernel.py", ["--samples", "8", "--size", "64", "--repeat", "1"], (0,)),
])
def test_benchmark_script_runs_to_its_report(tmp_path, script, args, ok):
    require_opencl()
    require_module("cv2")
    out = tmp_path / "report.md"
    r = subprocess.run([sys.executable, str(TOP / "benchmarks" / script), *args, "--out", str(out)],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode in ok and "Traceback" not in r.stderr, (r.stdout + r.stderr)[-3000:]
    assert out.exists() and out.stat().st_size > 200, (r.stdout + r.stderr)[-3000:]


def test_scheduler_benchmark_quick_run(tmp_path):
    require_opencl()
    out = tmp_path / "scheduler.md"
    r = subprocess.run([sys.executable, str(TOP / "benchmarks" / "scheduler.py"), "--quick", "-o", str(out)],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0 and "Traceback" not in r.stderr, (r.stdout + r.stderr)[-3000:]
    assert "auto" in out.read_text()
