"""Progress: the API's one ``progress(done, total, what)`` callback, and the command line's bar
(on a terminal only, after about a second; elsewhere at most one final line when forced)."""
from __future__ import annotations

import io as _io
import time

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl import cli

from conftest import require_module


class TTY(_io.StringIO):
    def isatty(self):
        return True


def _scene(h=40, w=48):
    fg = np.zeros((h, w, 4))
    fg[:, : w // 2] = [0.5, 0.4, 0.3, 1.0]
    bg = np.full((h, w, 4), 0.25)
    bg[..., 3] = 1.0
    return dc.Scene([dc.Layer(fg, coc=-2.0, name="fg"), dc.Layer(bg, coc=3.0, name="bg")])


@pytest.mark.parametrize("budget", [None, 20_000])
def test_render_reports_layer_steps_up_to_the_total(budget):
    calls = []
    out = dc.render(_scene(), backend="numpy", max_device_bytes=budget,
                    progress=lambda d, t, w: calls.append((d, t, w)))
    ref = dc.render(_scene(), backend="numpy")
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12)
    done = [d for d, _, _ in calls]
    totals = {t for _, t, _ in calls}
    assert len(totals) == 1 and done[0] == 0 and done[-1] == totals.pop()
    assert done == sorted(done)                        # never goes back
    n_passes = len(dc.plan(_scene(), backend="numpy", max_device_bytes=budget).passes)
    assert len(calls) == n_passes + 1                  # before the first pass, after each
    assert calls[-1][2] == f"{n_passes}/{n_passes} passes"
    if budget:
        assert n_passes > 1


def test_render_to_file_reports_progress(tmp_path):
    require_module("OpenImageIO")
    calls = []
    dc.render_to_file(_scene(), tmp_path / "o.exr", backend="numpy", max_pass=16,
                      progress=lambda d, t, w: calls.append((d, t)))
    assert calls[0][0] == 0 and calls[-1][0] == calls[-1][1] and len(calls) > 2


def test_execute_takes_the_same_callback():
    sc = _scene()
    p = dc.plan(sc, backend="numpy")
    calls = []
    dc.execute(p, sc, progress=lambda d, t, w: calls.append(d))
    assert calls[0] == 0 and calls[-1] > 0


def test_quick_work_draws_nothing_on_a_terminal():
    s = TTY()
    with cli.WorkBar("render", stream=s) as bar:
        bar(1, 2, "1/2 passes")
        bar(2, 2, "2/2 passes")
    assert s.getvalue() == ""


def test_long_work_redraws_in_place_on_a_terminal_and_ends_the_line():
    s = TTY()
    with cli.WorkBar("render", stream=s, delay=0.05) as bar:
        bar(0, 4, "0/2 passes")
        time.sleep(0.4)  # one long step: the elapsed time is refreshed meanwhile
        bar(4, 4, "2/2 passes")
    text = s.getvalue()
    assert text.count("\r") >= 2 and text.endswith("\n") and text.count("\n") == 1
    assert "render [" in text and "4/4 steps" in text


def test_a_log_gets_nothing_unless_forced_then_one_line():
    s = _io.StringIO()
    with cli.WorkBar("render", stream=s, delay=0.0) as bar:
        bar(1, 2)
        bar(2, 2)
    assert s.getvalue() == ""
    s = _io.StringIO()
    with cli.WorkBar("render", stream=s, force=True, delay=0.0) as bar:
        bar(1, 2)
        bar(2, 2)
    assert s.getvalue().count("\n") == 1 and "\r" not in s.getvalue() and "2/2 steps" in s.getvalue()
    s = TTY()
    with cli.WorkBar("render", stream=s, force=False, delay=0.0) as bar:
        bar(2, 2)
    assert s.getvalue() == ""


def test_compare_parts_fill_one_bar():
    s = _io.StringIO()
    with cli.WorkBar("compare", stream=s, force=True) as bar:
        for i in range(3):
            cb = bar.part(i, 3, f"model {i}")
            cb(1, 1)
    assert "3/3 renders" in s.getvalue() and "#" * 24 in s.getvalue()


def test_cli_forced_progress_writes_one_line_to_a_log(tmp_path, capsys, monkeypatch):
    require_module("OpenImageIO")
    monkeypatch.setenv(cli.PROGRESS_ENV, "1")
    rc = cli.main(["demo", "-o", str(tmp_path / "d.png"), "--size", "32x24", "--backend", "numpy"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert err.count("demo [") == 1 and err.endswith("\n") and "\r" not in err
    rc = cli.main(["demo", "-o", str(tmp_path / "d.png"), "--size", "32x24", "--backend", "numpy",
                   "--no-progress"])
    assert rc == 0 and "demo [" not in capsys.readouterr().err
