"""The command line prints a warning as one readable line, not Python's file:line form."""
import subprocess
import sys

import numpy as np

import defocus_cl as dc


def test_a_warning_is_one_line_naming_the_program(tmp_path):
    img = np.zeros((8, 8, 4))
    img[2:5, 2:5] = 0.5
    img[3, 3, 0] = np.nan
    dc.io.write_image(tmp_path / "a.exr", img.astype(np.float32))
    (tmp_path / "s.toml").write_text('[[layers]]\nimage = "a.exr"\ncoc = 1.5\nnonfinite = "zero"\n')
    r = subprocess.run([sys.executable, "-m", "defocus_cl", "render", str(tmp_path / "s.toml"), "-o",
                        str(tmp_path / "o.exr"), "--backend", "numpy"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "warning" in ln.lower()]
    assert lines and all(ln.startswith("defocus-cl: warning: ") for ln in lines), r.stderr
    assert "RuntimeWarning" not in r.stderr and ".py:" not in r.stderr
