"""The ``defocus-cl`` command line (defocus_cl.cli), on tiny scenes and the NumPy backend."""
from __future__ import annotations

import io as _io
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from defocus_cl import cli
from defocus_cl import io as dio
from defocus_cl.scenefile import SceneFileError

from conftest import IN_CI, require_module, write_two_layer_scene  # noqa: E402

require_module("OpenImageIO")

NP = ["--backend", "numpy"]


@pytest.fixture()
def scene_dir(tmp_path):
    """A 12x10 TOML scene: straight-alpha PNG foreground, float EXR background with a 1e7 highlight."""
    h, w = 10, 12
    fg = np.zeros((h, w, 4), np.float32)
    fg[:, :5] = [0.3, 0.2, 0.1, 1.0]
    bg = np.random.default_rng(0).random((h, w, 4)).astype(np.float32)
    bg[..., 3] = 1.0
    bg[2, 9, :3] = 1e7
    write_two_layer_scene(tmp_path, fg, bg, defaults='model = "mcb"\nboundary = "epc"')
    (tmp_path / "coc.toml").write_text("""
[[layers]]
image = "fg.png"
coc = -1.5
[[layers]]
image = "bg.exr"
coc = 2.0
""")
    return tmp_path


def run(args, capsys):
    rc = cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


def _one_line_error(rc, err, match):
    assert rc == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("defocus-cl: error: "), err
    assert match in lines[0], err
    assert "Traceback" not in err


# ---------------------------------------------------------------------------
# demo
# ---------------------------------------------------------------------------
def test_demo_writes_an_image_and_reports(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, out, err = run(["demo", "--size", "48x32", *NP], capsys)
    assert rc == 0, err
    img = dio.read_image(tmp_path / "defocus_demo.png")
    assert img.shape == (32, 48, 4) and np.all(img[..., 3] == 1)
    assert img[..., :3].std() > 0.01  # not blank
    for word in ("model", "coombs", "backend", "numpy", "device", "48 x 32 px", "3 layers", "time", "wrote"):
        assert word in out
    assert os.listdir(tmp_path) == ["defocus_demo.png"]


def test_demo_save_scene_is_a_layered_exr_that_renders_the_same(tmp_path, capsys):
    rc, _, err = run(["demo", "--size", "40x24", "-o", tmp_path / "d.exr", "--save-scene", tmp_path / "l.exr", *NP],
                     capsys)
    assert rc == 0, err
    rc, _, err = run(["render", tmp_path / "l.exr", "-o", tmp_path / "r.exr", *NP], capsys)
    assert rc == 0, err
    np.testing.assert_allclose(dio.read_image(tmp_path / "r.exr"), dio.read_image(tmp_path / "d.exr"),
                               rtol=1e-6, atol=1e-6)
    assert dio.read_header(tmp_path / "r.exr")["defocus_cl:boundary"] == "epc"  # the demo's defaults travel


def test_demo_runs_with_no_arguments_as_a_program(tmp_path):
    """The README's 'run it' command: default backend 'auto', no input file."""
    r = subprocess.run([sys.executable, "-m", "defocus_cl", "demo", "--size", "64x40"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "defocus_demo.png").exists()
    assert "backend" in r.stdout and "device" in r.stdout


# ---------------------------------------------------------------------------
# render
# ---------------------------------------------------------------------------
def test_render_exr_carries_camera_and_model(scene_dir, capsys):
    out = scene_dir / "out.exr"
    rc, stdout, err = run(["render", scene_dir / "scene.toml", "-o", out, *NP], capsys)
    assert rc == 0, err
    hdr = dio.read_header(out)
    assert hdr["defocus_cl:model"] == "mcb" and hdr["defocus_cl:boundary"] == "epc"  # the file's defaults
    assert hdr["defocus_cl:focal_length"] == 0.05 and hdr["defocus_cl:focus_distance"] == 2.0
    assert hdr["defocus_cl:f_number"] == 2.0 and hdr["defocus_cl:pixel_pitch"] == 2e-4
    assert hdr["defocus_cl:backend"].startswith("numpy")
    img = dio.read_image(out)
    assert img.shape == (10, 12, 4) and np.all(np.isfinite(img))
    assert img.max() > 1e5  # the 1e7 highlight stays HDR in EXR

    # command-line options override the file
    rc, _, err = run(["render", scene_dir / "scene.toml", "-o", out, "--model", "rpb", "--samples", "8",
                      "--boundary", "zero", "--focus", "3", "--f-number", "4", "--aperture", "polygon:5", *NP],
                     capsys)
    assert rc == 0, err
    hdr = dio.read_header(out)
    assert (hdr["defocus_cl:model"], hdr["defocus_cl:samples"], hdr["defocus_cl:aperture"]) == ("rpb", 8, "polygon:5")
    assert hdr["defocus_cl:focus_distance"] == 3.0 and hdr["defocus_cl:f_number"] == 4.0


def test_render_png_and_half_exr(scene_dir, capsys):
    rc, _, err = run(["render", scene_dir / "scene.toml", "-o", scene_dir / "o.png", *NP], capsys)
    assert rc == 0, err
    assert dio.read_image(scene_dir / "o.png").shape == (10, 12, 4)
    rc, _, err = run(["render", scene_dir / "scene.toml", "-o", scene_dir / "h.exr", "--half", *NP], capsys)
    _one_line_error(rc, err, "do not fit a half EXR")
    assert not (scene_dir / "h.exr").exists()
    rc, _, err = run(["render", scene_dir / "scene.toml", "-o", scene_dir / "h.png", "--half", *NP], capsys)
    _one_line_error(rc, err, "--half applies to EXR")
    rc, _, err = run(["render", scene_dir / "scene.toml", "-o", scene_dir / "o16.png", "--bits", "16", *NP], capsys)
    assert rc == 0, err


def test_pack_then_render_equals_render_of_the_toml(scene_dir, capsys):
    rc, _, err = run(["pack", scene_dir / "scene.toml", "-o", scene_dir / "layers.exr"], capsys)
    assert rc == 0, err
    for src, dst in (("scene.toml", "a.exr"), ("layers.exr", "b.exr")):
        rc, _, err = run(["render", scene_dir / src, "-o", scene_dir / dst, *NP], capsys)
        assert rc == 0, err
    assert np.array_equal(dio.read_image(scene_dir / "a.exr"), dio.read_image(scene_dir / "b.exr"))


def test_render_coc_scene_and_focus_needs_a_camera(scene_dir, capsys):
    rc, _, err = run(["render", scene_dir / "coc.toml", "-o", scene_dir / "c.exr", *NP], capsys)
    assert rc == 0, err
    assert "defocus_cl:focal_length" not in dio.read_header(scene_dir / "c.exr")
    rc, _, err = run(["render", scene_dir / "coc.toml", "-o", scene_dir / "d.exr", "--focus", "3", *NP], capsys)
    _one_line_error(rc, err, "need a camera")


@pytest.mark.parametrize("args,match", [
    (["render", "{d}/missing.toml", "-o", "{d}/o.exr"], "missing.toml: no such scene file"),
    (["render", "{d}/scene.toml", "-o", "{d}/o.jpg"], "cannot write '.jpg' files; name the output with one of"),
    (["render", "{d}/scene.toml", "-o", "{d}/nodir/o.exr"], "does not exist"),
    (["render", "{d}/scene.toml", "-o", "{d}/o.exr", "--focus", "0.01"], "focus_distance must exceed"),
    (["render", "{d}/scene.toml", "-o", "{d}/o.exr", "--aperture", "heart"], "aperture must be one of"),
    (["render", "{d}/bg.exr", "-o", "{d}/o.exr"], "needs exactly one float attribute defocus_cl:depth"),
    (["render", "{d}/fg.png", "-o", "{d}/o.exr"], "unknown scene file type '.png'"),
])
def test_errors_are_one_line_without_traceback(scene_dir, capsys, args, match):
    args = [a.format(d=scene_dir) for a in args] + NP
    before = sorted(os.listdir(scene_dir))
    rc, _, err = run(args, capsys)
    _one_line_error(rc, err, match)
    assert sorted(os.listdir(scene_dir)) == before


def test_debug_shows_the_exception(scene_dir, capsys):
    with pytest.raises(SceneFileError, match="no such scene file"):
        cli.main(["render", str(scene_dir / "missing.toml"), "-o", str(scene_dir / "o.exr"), "--debug", *NP])
    with pytest.raises(SceneFileError):
        cli.main(["--debug", "render", str(scene_dir / "missing.toml"), "-o", str(scene_dir / "o.exr"), *NP])


def test_bad_scene_file_error_names_file_and_key(scene_dir, capsys):
    (scene_dir / "bad.toml").write_text("[[layers]]\nimage = 'fg.png'\ndepth = 'far'\n")
    rc, _, err = run(["render", scene_dir / "bad.toml", "-o", scene_dir / "o.exr", *NP], capsys)
    _one_line_error(rc, err, "bad.toml: layers[0] depth must be a number, got 'far'")


def test_failed_or_interrupted_render_leaves_the_old_output(scene_dir, capsys, monkeypatch):
    out = scene_dir / "keep.exr"
    rc, _, _ = run(["render", scene_dir / "scene.toml", "-o", out, *NP], capsys)
    assert rc == 0
    before = out.read_bytes()
    from defocus_cl import renderer as models

    def boom(*a, **k):
        raise RuntimeError("device lost\nsecond line of detail")

    monkeypatch.setattr(models, "render", boom)
    rc, _, err = run(["render", scene_dir / "scene.toml", "-o", out, "--model", "coombs", *NP], capsys)
    assert rc == 1 and "internal error: RuntimeError: device lost" in err and "--debug" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(models, "render", interrupt)
    rc, _, err = run(["render", scene_dir / "scene.toml", "-o", out, *NP], capsys)
    assert rc == 130 and "interrupted" in err
    assert out.read_bytes() == before
    assert not [f for f in os.listdir(scene_dir) if ".tmp-" in f]

    # the interruption during the write itself
    def interrupted_write(path, tmp, items):
        with open(tmp, "wb") as fh:
            fh.write(b"partial")
        raise KeyboardInterrupt

    monkeypatch.undo()
    from defocus_cl.io import _oiio  # the one module that talks to OpenImageIO
    monkeypatch.setattr(_oiio, "write_oiio", interrupted_write)
    rc, _, err = run(["render", scene_dir / "scene.toml", "-o", out, *NP], capsys)
    assert rc == 130
    assert out.read_bytes() == before
    assert not [f for f in os.listdir(scene_dir) if ".tmp-" in f]


# ---------------------------------------------------------------------------
# sweep
# ---------------------------------------------------------------------------
def test_sweep_renders_frames_with_progress_and_resumes(scene_dir, capsys):
    pattern = scene_dir / "frames" / "f.%04d.exr"
    args = ["sweep", scene_dir / "scene.toml", "--focus", "1.5:4.5:3", "-o", pattern, "--model", "coombs", *NP]
    rc, out, err = run(args, capsys)
    assert rc == 0, err
    frames = [scene_dir / "frames" / f"f.{i:04d}.exr" for i in (1, 2, 3)]
    assert [dio.read_header(f)["defocus_cl:focus_distance"] for f in frames] == [1.5, 3.0, 4.5]
    assert err.count("sweep [") == 3 and "3/3" in err and "s/frame" in err
    assert "3 frame(s) rendered, 0 existing skipped" in out

    mtimes = [f.stat().st_mtime_ns for f in frames]
    rc, out, err = run(args, capsys)
    assert rc == 0 and "0 frame(s) rendered, 3 existing skipped" in out and "skipped" in err
    assert [f.stat().st_mtime_ns for f in frames] == mtimes

    frames[1].unlink()  # an interrupted sweep: resume renders only what is missing
    rc, out, _ = run(args, capsys)
    assert rc == 0 and "1 frame(s) rendered, 2 existing skipped" in out
    assert frames[0].stat().st_mtime_ns == mtimes[0]

    # a different range does not silently reuse frames of another focus
    rc, _, err = run(["sweep", scene_dir / "scene.toml", "--focus", "1.5:6:3", "-o", pattern, *NP], capsys)
    _one_line_error(rc, err, "rendered at focus 3 m, not 3.75 m")
    rc, out, err = run(["sweep", scene_dir / "scene.toml", "--focus", "1.5:6:3", "-o", pattern, "--force", *NP],
                       capsys)
    assert rc == 0 and "3 frame(s) rendered" in out
    assert dio.read_header(frames[1])["defocus_cl:focus_distance"] == 3.75


def test_sweep_png_frames_and_start(scene_dir, capsys):
    rc, _, err = run(["sweep", scene_dir / "scene.toml", "--focus", "2:2:1", "-o", scene_dir / "p_%03d.png",
                      "--start", "7", *NP], capsys)
    assert rc == 0, err
    assert (scene_dir / "p_007.png").exists()


@pytest.mark.parametrize("focus,pattern,match", [
    ("1:2", "f.%04d.exr", "expected A:B:N"),
    ("a:2:3", "f.%04d.exr", "must be numbers"),
    ("0:2:3", "f.%04d.exr", "finite and > 0"),
    ("1:2:0", "f.%04d.exr", "N must be >= 1"),
    ("1:2:3", "f.exr", "needs one frame-number field"),
    ("1:2:3", "f.%s.exr", "needs one frame-number field"),
])
def test_sweep_rejects_bad_ranges_and_patterns(scene_dir, capsys, focus, pattern, match):
    rc, _, err = run(["sweep", scene_dir / "scene.toml", "--focus", focus, "-o", scene_dir / pattern, *NP], capsys)
    _one_line_error(rc, err, match)


def test_sweep_needs_a_camera(scene_dir, capsys):
    rc, _, err = run(["sweep", scene_dir / "coc.toml", "--focus", "1:2:2", "-o", scene_dir / "f%d.exr", *NP], capsys)
    _one_line_error(rc, err, "needs a camera")


def test_progress_redraws_in_place_on_a_terminal():
    class TTY(_io.StringIO):
        def isatty(self):
            return True

    s = TTY()
    p = cli.Progress(2, stream=s)
    p.update(1, "a", rendered=True)
    p.update(2, "b", rendered=True)
    p.close()
    text = s.getvalue()
    assert text.count("\r") == 2 and text.endswith("\n") and "2/2" in text


# ---------------------------------------------------------------------------
# compare, info, entry points
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["matplotlib", "numpy-flag", "no-matplotlib-installed"])
def test_compare_sheet(scene_dir, capsys, monkeypatch, mode):
    args = ["compare", scene_dir / "scene.toml", "-o", scene_dir / "sheet.png", "--samples", "8", "--row", "3", *NP]
    if mode == "matplotlib":
        require_module("matplotlib")
    elif mode == "numpy-flag":
        args.append("--no-matplotlib")
    else:
        monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    rc, out, err = run(args, capsys)
    assert rc == 0, err
    sheet = dio.read_image(scene_dir / "sheet.png")
    assert sheet.shape[1] > 7 * 12 and sheet.shape[0] > 10  # seven panels side by side, plus profiles
    assert "7 panels" in out and "row 3" in out and "auto " in out  # auto, the recommended model, is one


def test_compare_rejects_a_row_outside_the_image(scene_dir, capsys):
    rc, _, err = run(["compare", scene_dir / "scene.toml", "-o", scene_dir / "s.png", "--row", "10", *NP], capsys)
    _one_line_error(rc, err, "--row 10: must be within 0..9")


def test_numpy_font_covers_the_labels():
    from defocus_cl import _sheet
    m = _sheet.text_mask("rpb 64 samples (f/1.4)", scale=1)
    assert m.shape == (7, 22 * 6 - 1) and m.any()


def test_info(capsys):
    rc, out, err = run(["info"], capsys)
    assert rc == 0, err
    assert "defocus_cl" in out and "OpenImageIO" in out and "backend 'auto'" in out
    assert "backends available:" in out and "numpy" in out


def test_no_command_prints_help(capsys):
    rc, _, err = run([], capsys)
    assert rc == 2 and "demo" in err and "render" in err


def test_python_dash_m_and_console_script():
    r = subprocess.run([sys.executable, "-m", "defocus_cl", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "sweep" in r.stdout and "compare" in r.stdout
    exe = shutil.which("defocus-cl") or os.path.join(os.path.dirname(sys.executable), "defocus-cl")
    if not os.path.exists(exe):
        # the project's own install makes the script: under CI=true its absence is a failure
        if IN_CI:
            pytest.fail(f"CI=true but the defocus-cl console script is not installed (looked for {exe})")
        pytest.skip("defocus-cl console script not installed in this environment")
    r = subprocess.run([exe, "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and "defocus-cl" in r.stdout


def test_help_does_not_import_oiio_or_pyopencl():
    code = ("import sys\nfrom defocus_cl import cli\n"
            "try:\n    cli.main(['--help'])\nexcept SystemExit:\n    pass\n"
            "bad = [m for m in ('OpenImageIO', 'pyopencl') if m in sys.modules]\n"
            "sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_plan_prints_what_would_run_and_renders_nothing(scene_dir, capsys):
    before = sorted(os.listdir(scene_dir))
    rc, out, err = run(["plan", scene_dir / "coc.toml", "--model", "auto", "--samples", "16", *NP], capsys)
    assert rc == 0, err
    assert out.startswith("Plan: auto on 12x10, 2 layer(s)") and "tiles (8 px)" in out and "16 ray samples" in out
    assert "layer 0" in out and "layer 1" in out
    assert sorted(os.listdir(scene_dir)) == before
    rc, out, err = run(["plan", scene_dir / "coc.toml", "--max-device-mb", "0.01", *NP], capsys)
    assert rc == 0, err
    assert int(out.split("passes ")[1].split(",")[0]) > 1


def test_engine_flag_reaches_the_plan_and_the_environment(scene_dir, capsys, monkeypatch):
    """--engine picks each convolution's engine (printed with its reason), for the whole command
    as $DEFOCUS_CL_ENGINE; a bad value is argparse's error naming the choices."""
    monkeypatch.setenv("DEFOCUS_CL_ENGINE", "")  # empty: auto; restored after the test, the CLI's setting too
    rc, out, err = run(["plan", scene_dir / "coc.toml", "--engine", "fft", *NP], capsys)
    assert rc == 0, err
    assert "engine fft: engine='fft' asked" in out and os.environ["DEFOCUS_CL_ENGINE"] == "fft"
    monkeypatch.setenv("DEFOCUS_CL_ENGINE", "")
    rc, out, err = run(["plan", scene_dir / "coc.toml", *NP], capsys)
    assert rc == 0 and "engine spatial" in out and "engine fft" not in out
    with pytest.raises(SystemExit):
        cli.main(["plan", str(scene_dir / "coc.toml"), "--engine", "gpu"])
    assert "invalid choice: 'gpu'" in capsys.readouterr().err
    monkeypatch.setenv("DEFOCUS_CL_ENGINE", "vkfft")
    rc, out, err = run(["plan", scene_dir / "coc.toml", *NP], capsys)
    assert rc != 0 and "$DEFOCUS_CL_ENGINE must be one of" in err and "'vkfft'" in err


def test_nonfinite_from_the_command_line(tmp_path, capsys):
    bad = np.full((6, 8, 4), 0.5, np.float32)
    bad[..., 3] = 1.0
    bad[2, 3, 0] = np.nan
    dio.write_image(tmp_path / "nan.exr", bad)
    (tmp_path / "s.toml").write_text('[[layers]]\nimage = "nan.exr"\ncoc = 1.0\n')
    args = ["render", tmp_path / "s.toml", "-o", tmp_path / "o.exr", *NP]
    rc, _, err = run(args, capsys)
    _one_line_error(rc, err, "nonfinite='zero'")
    with pytest.warns(RuntimeWarning, match="set to 0"):
        rc, out, err = run([*args, "--nonfinite", "zero"], capsys)
    assert rc == 0, err
    assert np.all(np.isfinite(dio.read_image(tmp_path / "o.exr")))
    (tmp_path / "s.toml").write_text('[defaults]\nnonfinite = "zero"\n[[layers]]\nimage = "nan.exr"\ncoc = 1.0\n')
    with pytest.warns(RuntimeWarning, match="set to 0"):
        rc, _, err = run(args, capsys)
    assert rc == 0, err
    rc, _, err = run([*args, "--nonfinite", "raise"], capsys)  # the command line overrides the file
    _one_line_error(rc, err, "NaN/Inf")


def test_render_help_says_where_each_default_comes_from(capsys):
    with pytest.raises(SystemExit):
        cli.main(["render", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "frame boundary (default: the scene file's [defaults], else zero)" in text
    assert "--nonfinite {raise,zero}" in text
    with pytest.raises(SystemExit):
        cli.main(["demo", "--help"])
    assert "frame boundary (default: epc)" in " ".join(capsys.readouterr().out.split())


def _choices(parser):
    """``{(command, option): choices}`` of every option with a choice list, subcommands included."""
    import argparse
    out = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out.update({(name, opt): c for (_, opt), c in _choices(sub).items()})
        elif action.choices is not None and action.option_strings:
            out[("", action.option_strings[-1])] = action.choices
    return out


def test_every_choice_list_is_the_one_in_options():
    """The command line keeps no choice list of its own: each is the very tuple of
    defocus_cl.options (so a new model, boundary or depth kind reaches every command)."""
    from defocus_cl import options
    found = _choices(cli.build_parser())
    want = {"--model": options.MODELS, "--boundary": options.BOUNDARIES, "--backend": options.BACKENDS,
            "--nonfinite": options.NONFINITE, "--depth-kind": options.DEPTH_KINDS, "--engine": options.ENGINES}
    seen = set()
    for (command, opt), choices in found.items():
        if opt in want:
            assert choices is want[opt], (command, opt, choices)
            seen.add(opt)
        else:
            assert opt == "--bits" and list(choices) == [8, 16, 32], (command, opt, choices)
    assert seen == set(want)
    assert {c for c, o in found if o == "--nonfinite"} == {"render", "plan", "sweep", "compare", "fit"}


def test_compare_shows_every_model_and_ends_with_the_reference():
    from defocus_cl import options
    assert {m for _, m, _ in cli.COMPARE if m is not None} == set(options.MODELS)
    assert {b for _, m, b in cli.COMPARE if m is not None} == set(options.BOUNDARIES)
    assert cli.COMPARE[-1][1] == "rpb"


def test_sweep_frame_pattern_is_the_scene_files(monkeypatch):
    """``sweep -o`` and a scene file's image sequences read one definition of a frame field
    (scenefile.FRAME_FIELD): widening it there widens what -o takes."""
    import re
    from defocus_cl import scenefile
    for pattern in ("o.%04d.exr", "o.%d.exr", "o.%%d.%03d.exr", "o.%-3i.exr", "o.exr", "o.%d.%d.exr",
                    "o.%s.exr", "o.%04d.%s.exr"):
        ok = scenefile.frame_fields(pattern)[1]
        if ok:
            assert cli.frame_path(pattern, 7) == pattern % 7
        else:
            with pytest.raises(cli.CLIError, match="needs one frame-number field"):
                cli.frame_path(pattern, 7)
    with pytest.raises(cli.CLIError):
        cli.frame_path("o.%x.exr", 7)
    monkeypatch.setattr(scenefile, "FRAME_FIELD", re.compile(r"%[-+ #0]*\d*[diux]"))
    assert cli.frame_path("o.%x.exr", 255) == "o.ff.exr"


def test_fit_region_is_a_named_box():
    """``fit --region X0,Y0,X1,Y1`` hands fit() a Box, not the deprecated plain tuple."""
    from defocus_cl.geometry import Box
    args = cli.build_parser().parse_args(["fit", "s.toml", "p.exr", "--region", "1,2,30,40"])
    assert type(args.region) is Box and args.region.xyxy == (1, 2, 30, 40)


def test_host_memory_check_is_the_planners(monkeypatch, tmp_path, capsys):
    """The command line's refusal is planner.memory's (one check, one message)."""
    from defocus_cl.planner import memory
    calls = []
    real = memory.require_host_memory
    monkeypatch.setattr(memory, "require_host_memory", lambda *a, **k: calls.append((a, k)) or real(*a, **k))
    assert cli.main(["demo", "--size", "16x12", "-o", str(tmp_path / "d.png"), *NP]) == 0, capsys.readouterr().err
    assert len(calls) == 1 and calls[0][0][:4] == ("demo --size 16x12", 12, 16, 3)
    assert "--stream" in calls[0][1]["advice"]


def _options_by_command(parser):
    """``{command: {option strings}}`` of the subcommands."""
    import argparse
    out = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out[name] = {o for a in sub._actions for o in a.option_strings}
    return out


def test_squeeze_flag_renders_the_squeezed_aperture(tmp_path, capsys):
    """``--squeeze S`` on every command that takes ``--aperture``; a render with it is the API's
    render with the squeezed aperture (a point light: an ellipse S times as tall as wide), and its
    header and summary say so; a squeeze the aperture does not take, or out of range, is refused."""
    import defocus_cl as dc
    opts = _options_by_command(cli.build_parser())
    with_aperture = {c for c, o in opts.items() if "--aperture" in o}
    assert with_aperture >= {"demo", "render", "plan", "sweep", "compare", "fit"}
    assert all("--squeeze" in opts[c] for c in with_aperture)
    light = np.zeros((40, 24, 4), np.float32)
    light[20, 12] = 1.0
    dio.write_image(tmp_path / "light.exr", light)
    (tmp_path / "light.toml").write_text('[[layers]]\nimage = "light.exr"\ncoc = 5.0\n')
    out = tmp_path / "o.exr"
    rc, stdout, err = run(["render", tmp_path / "light.toml", "-o", out, "--squeeze", "2", *NP], capsys)
    assert rc == 0, err
    want = dc.render(dc.Scene([dc.Layer(light.astype(np.float64), coc=5.0)]), aperture=dc.Disk(squeeze=2),
                     backend="numpy")
    img = dio.read_image(out)
    np.testing.assert_allclose(img, want, rtol=0, atol=1e-7)
    rows, cols = np.nonzero(img[..., 3].max(axis=1))[0], np.nonzero(img[..., 3].max(axis=0))[0]
    assert (rows[-1] - rows[0] + 1, cols[-1] - cols[0] + 1) == (21, 11)
    assert dio.read_header(out)["defocus_cl:squeeze"] == 2.0 and "aperture disk, squeeze 2," in stdout
    rc, stdout, err = run(["plan", tmp_path / "light.toml", "--squeeze", "3", "--aperture", "polygon:5", *NP], capsys)
    assert rc == 0, err
    rc, _, err = run(["render", tmp_path / "light.toml", "-o", out, "--squeeze", "2", "--aperture", "gaussian", *NP],
                     capsys)
    _one_line_error(rc, err, "aperture 'gaussian' takes no squeeze")
    for bad in ("5", "0.1", "nan", "wide"):
        with pytest.raises(SystemExit):
            cli.main(["render", str(tmp_path / "light.toml"), "-o", str(out), "--squeeze", bad, *NP])
        assert f"argument --squeeze: expected a number in [0.25, 4], got '{bad}'" in capsys.readouterr().err


def test_squeeze_from_the_scene_file_and_the_command_line_over_it(tmp_path, capsys):
    light = np.zeros((40, 24, 4), np.float32)
    light[20, 12] = 1.0
    dio.write_image(tmp_path / "light.exr", light)
    (tmp_path / "light.toml").write_text('[defaults]\nsqueeze = 0.5\n[[layers]]\nimage = "light.exr"\ncoc = 8.0\n')
    out = tmp_path / "o.exr"
    for extra, size in (([], (9, 17)), (["--squeeze", "1"], (17, 17))):
        rc, _, err = run(["render", tmp_path / "light.toml", "-o", out, *extra, *NP], capsys)
        assert rc == 0, err
        a = dio.read_image(out)[..., 3]
        rows, cols = np.nonzero(a.max(axis=1))[0], np.nonzero(a.max(axis=0))[0]
        assert (rows[-1] - rows[0] + 1, cols[-1] - cols[0] + 1) == size, extra
    rc, _, err = run(["pack", tmp_path / "light.toml", "-o", tmp_path / "l.exr"], capsys)
    assert rc == 0, err
    assert dio.read_header(tmp_path / "l.exr")["defocus_cl:default_squeeze"] == 0.5
    rc, _, err = run(["render", tmp_path / "light.toml", "-o", out, "--aperture", "gaussian", *NP], capsys)
    _one_line_error(rc, err, "aperture 'gaussian' takes no squeeze")


def test_focus_tilt_and_vignetting_flags_and_camera_keys(tmp_path, capsys):
    """``--focus-tilt TX,TY`` and ``--vignetting V`` change the scene's camera as the API's
    ``ThinLens(focus_tilt=, vignetting=)`` does; the ``[camera]`` keys ``focus_tilt = [tx, ty]``
    and ``vignetting`` do the same from a file; bad values are one-line errors naming them."""
    import defocus_cl as dc
    rng = np.random.default_rng(4)
    img = rng.random((24, 32, 4)).astype(np.float32)
    img[..., 3] = 1.0
    dio.write_image(tmp_path / "wall.exr", img)
    cam = '[camera]\nfocal_length = 0.05\nf_number = 1.4\nfocus_distance = 2.0\npixel_pitch = 6e-5\n'
    (tmp_path / "s.toml").write_text(cam + '[[layers]]\nimage = "wall.exr"\ndepth = 3.5\n')
    out = tmp_path / "o.exr"
    lens = dict(focal_length=0.05, f_number=1.4, focus_distance=2.0, pixel_pitch=6e-5)
    layer = dc.Layer(dio.read_image(tmp_path / "wall.exr").astype(np.float64), depth=3.5)
    for flags, kw in ((["--focus-tilt=-30,10"], dict(focus_tilt=(-30.0, 10.0))),
                      (["--vignetting", "0.8"], dict(vignetting=0.8))):
        rc, _, err = run(["render", tmp_path / "s.toml", "-o", out, "--model", "coombs", *flags, *NP], capsys)
        assert rc == 0, err
        want = dc.render(dc.Scene([layer], camera=dc.ThinLens(**lens, **kw)), model="coombs", backend="numpy")
        np.testing.assert_allclose(dio.read_image(out), want, atol=1e-6)
        plain = dc.render(dc.Scene([layer], camera=dc.ThinLens(**lens)), model="coombs", backend="numpy")
        assert np.abs(want - plain).max() > 1e-3  # the flag changed the render
    (tmp_path / "t.toml").write_text(cam + 'focus_tilt = [-30, 10]\nvignetting = 0.8\n'
                                     '[[layers]]\nimage = "wall.exr"\ndepth = 3.5\n')
    rc, _, err = run(["render", tmp_path / "t.toml", "-o", out, "--model", "coombs", *NP], capsys)
    assert rc == 0, err
    want = dc.render(dc.Scene([layer], camera=dc.ThinLens(**lens, focus_tilt=(-30, 10), vignetting=0.8)),
                     model="coombs", backend="numpy")
    np.testing.assert_allclose(dio.read_image(out), want, atol=1e-6)
    (tmp_path / "bad.toml").write_text(cam + 'vignetting = 3\n[[layers]]\nimage = "wall.exr"\ndepth = 3.5\n')
    rc, _, err = run(["render", tmp_path / "bad.toml", "-o", out, *NP], capsys)
    _one_line_error(rc, err, "vignetting must be >= 0 and < 2")
    (tmp_path / "bad2.toml").write_text(cam + 'focus_tilt = 5\n[[layers]]\nimage = "wall.exr"\ndepth = 3.5\n')
    rc, _, err = run(["render", tmp_path / "bad2.toml", "-o", out, *NP], capsys)
    _one_line_error(rc, err, "focus_tilt must be two angles")
    for flag, bad, msg in (("--focus-tilt", "=95,0", "strictly between -90 and 90"), ("--focus-tilt", "=x", "TX,TY"),
                           ("--vignetting", "2", ">= 0 and < 2")):
        with pytest.raises(SystemExit):
            cli.main(["render", str(tmp_path / "s.toml"), "-o", str(out), flag + bad if bad[0] == "=" else flag,
                      *([] if bad[0] == "=" else [bad]), *NP])
        assert msg in capsys.readouterr().err
    (tmp_path / "c.toml").write_text('[[layers]]\nimage = "wall.exr"\ncoc = 2.0\n')
    rc, _, err = run(["render", tmp_path / "c.toml", "-o", out, "--vignetting", "1", *NP], capsys)
    _one_line_error(rc, err, "--vignetting need a camera")
