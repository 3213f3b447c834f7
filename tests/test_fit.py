"""dc.fit and ``defocus-cl fit`` (defocus_cl.fitting): the blur fitted back from photographs
rendered by the ray-traced reference, with noise and 8-bit quantisation."""
from __future__ import annotations

import math

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl.geometry import Box
from defocus_cl.fitting import psnr

from conftest import rel_l2, require_module, require_opencl

N = 64


def _texture(rng, mask=None):
    t = np.ones((N, N, 4))
    t[..., :3] = rng.random((N, N, 3))
    return t if mask is None else t * mask[..., None]


def _photograph(scene, rng, samples=2048, aperture="disk", model="rpb"):
    """The ray-traced reference (or ``model``), plus noise sigma 0.01, 8-bit quantised."""
    ref = dc.render(scene, model=model, aperture=aperture, samples=samples, backend="opencl")[..., :3]
    noisy = np.clip(ref + rng.normal(0.0, 0.01, ref.shape), 0.0, 1.0)
    return np.round(noisy * 255.0) / 255.0


@pytest.fixture(scope="module")
def three_planes():
    require_opencl()
    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[:N, :N]
    fg = _texture(rng, ((xx - 24) ** 2 + (yy - 32) ** 2 < 16 ** 2).astype(float))
    mid = _texture(rng, (xx > 36).astype(float))
    bg = _texture(rng)
    truth = [-4.5, 0.0, 3.2]
    names = ["fg", "mid", "bg"]
    scene = dc.Scene([dc.Layer(p, coc=c, name=n) for p, c, n in zip((fg, mid, bg), truth, names)])
    return scene, _photograph(scene, rng), truth, (fg, mid, bg), names


def test_radii_are_recovered_from_a_ray_traced_photograph(three_planes):
    scene, photo, truth, planes, names = three_planes
    start = dc.Scene([dc.Layer(p, coc=c, name=n) for p, c, n in zip(planes, (-2.0, 0.0, 1.0), names)])
    calls = []
    r = dc.fit(start, photo, backend="opencl", progress=lambda d, t, w: calls.append((d, t)))
    assert r.model == "auto" and r.names == names
    for got, want in zip(r.cocs, truth):
        if want == 0:
            assert abs(got) < 0.5
        else:
            assert abs(got - want) < 0.1, (r.cocs, truth)
    assert abs(r.gain - 1) < 0.01 and abs(r.offset) < 0.01
    # the noise alone: sigma 0.01 and the 8-bit step give MSE ~1e-4
    assert 0.8e-4 < r.mse < 1.3e-4 and r.psnr == pytest.approx(psnr(r.mse))
    assert r.residual.shape == (N, N, 3) and r.evaluations > 10
    assert calls and calls[-1][0] == calls[-1][1] and all(d <= t for d, t in calls)
    # the fitted scene renders the fit
    again = dc.render(r.scene, model="auto", backend="opencl")[..., :3]
    assert np.abs(photo - (r.gain * again + r.offset) - r.residual).max() < 1e-6


def test_coombs_fit_reports_its_area_coverage_bias(three_planes):
    scene, photo, truth, planes, names = three_planes
    r = dc.fit(scene, photo, model="coombs", backend="opencl")
    assert any("sqrt(r^2 + 1/3)" in n for n in r.notes)
    assert r.ray_radii == pytest.approx([math.sqrt(max(c * c - 1 / 3, 0)) for c in r.cocs])
    assert "ray radius" in r.summary()


def test_region_and_exposure(three_planes):
    scene, photo, truth, planes, names = three_planes
    dim = 0.5 * photo + 0.1   # another exposure
    r = dc.fit(scene, dim, backend="opencl", region=Box.from_xyxy(0, 0, 40, 64), fit="radii")
    assert r.gain == pytest.approx(0.5, abs=0.01) and r.offset == pytest.approx(0.1, abs=0.005)
    assert r.residual.shape == (64, 40, 3)
    assert abs(r.cocs[0] - truth[0]) < 0.1


def test_focus_distance_is_recovered_within_one_percent():
    require_opencl()
    rng = np.random.default_rng(5)
    yy, xx = np.mgrid[:N, :N]
    fg = _texture(rng, ((xx - 24) ** 2 + (yy - 32) ** 2 < 16 ** 2).astype(float))
    bg = _texture(rng)
    cam = dc.ThinLens(focal_length=0.05, f_number=2.8, focus_distance=2.0, pixel_pitch=2e-5)
    scene = dc.Scene([dc.Layer(fg, depth=1.5, name="fg"), dc.Layer(bg, depth=4.0, name="bg")], camera=cam)
    photo = _photograph(scene, rng)
    r = dc.fit(scene.with_camera(cam.with_focus(3.0)), photo, fit="camera", backend="opencl")
    assert r.camera.focus_distance == pytest.approx(2.0, rel=0.01)
    assert r.camera.f_number == 2.8 and not r.at_bound
    assert r.scene.camera.focus_distance == r.camera.focus_distance


def test_a_focus_in_front_and_one_behind_are_both_reported():
    require_opencl()
    rng = np.random.default_rng(5)
    cam = dc.ThinLens(focal_length=0.05, f_number=2.8, focus_distance=3.0, pixel_pitch=2e-5)
    scene = dc.Scene([dc.Layer(_texture(rng), depth=4.0)], camera=cam)
    photo = dc.render(scene, model="auto", backend="opencl")
    for start, want, other in ((2.5, 3.0, 6.0), (5.0, 6.0, 3.0)):
        r = dc.fit(scene.with_camera(cam.with_focus(start)), photo, fit="camera", backend="opencl")
        assert r.camera.focus_distance == pytest.approx(want, rel=0.01)   # the one nearer the start
        assert [d for d, _ in r.alternatives] == [pytest.approx(other, rel=0.01)]
        assert any("in front of" in n for n in r.notes)


@pytest.mark.parametrize("truth", ["disk", "gaussian"])
def test_the_blur_that_made_the_photograph_explains_it_better(truth):
    require_opencl()
    rng = np.random.default_rng(7)
    plane = _texture(rng)
    photo = _photograph(dc.Scene([dc.Layer(plane, coc=4.0)]), rng, aperture=truth, model="auto")
    r = dc.fit(dc.Scene([dc.Layer(plane, coc=1.0)]), photo, aperture=("disk", "gaussian"), backend="opencl")
    assert r.aperture == truth and set(r.candidates) == {"disk", "gaussian"}
    assert abs(r.radii[0] - 4.0) < 0.1
    loser = r.candidates["gaussian" if truth == "disk" else "disk"]
    assert loser.psnr < r.psnr - 1.0
    assert "explains the photograph better" in r.summary()


def test_an_optimum_at_a_bound_is_said():
    require_opencl()
    rng = np.random.default_rng(8)
    plane = _texture(rng)
    photo = dc.render(dc.Scene([dc.Layer(plane, coc=9.0)]), model="auto", backend="opencl")
    with pytest.warns(RuntimeWarning, match="bound"):
        r = dc.fit(dc.Scene([dc.Layer(plane, coc=1.0)]), photo, backend="opencl", max_radius=5.0)
    assert r.at_bound == ["0"] and r.radii[0] == pytest.approx(5.0, abs=0.02)


def test_saturated_pixels_are_left_out():
    require_opencl()
    rng = np.random.default_rng(9)
    plane = _texture(rng)
    plane[20:30, 20:30, :3] = 40.0   # a highlight, clipped in the photograph
    photo = np.clip(dc.render(dc.Scene([dc.Layer(plane, coc=3.0)]), model="auto", backend="opencl")[..., :3], 0, 1)
    r = dc.fit(dc.Scene([dc.Layer(plane, coc=1.0)]), photo, backend="opencl")
    assert abs(r.radii[0] - 3.0) < 0.02 and any("saturated" in n for n in r.notes)
    assert np.all(np.isfinite(r.residual))


@pytest.mark.parametrize("kw, err, match", [
    (dict(photo=np.zeros((5, 5, 3))), ValueError, "5x5 px but the scene is 8x8"),
    (dict(region=Box.from_xyxy(0, 0, 9, 8)), ValueError, "region"),
    (dict(fit="camera"), ValueError, "camera"),
    (dict(fit="focus"), ValueError, "fit must be one of"),
    (dict(aperture=[]), ValueError, "empty"),
    (dict(photo=np.full((8, 8, 3), np.nan)), ValueError, "non-finite"),
    (dict(photo=np.zeros((8, 8, 3), np.uint8)), TypeError, "dtype"),
    (dict(max_radius=-1.0), ValueError, "max_radius"),
])
def test_bad_input_is_refused_by_name(kw, err, match):
    scene = dc.Scene([dc.Layer(np.ones((8, 8, 4)), coc=1.0)])
    photo = kw.pop("photo", np.ones((8, 8, 3)))
    with pytest.raises(err, match=match):
        dc.fit(scene, photo, backend="numpy", **kw)


def test_cli_fit_writes_a_scene_that_renders_the_fit(tmp_path, capsys):
    require_module("OpenImageIO")
    require_opencl()
    from defocus_cl import cli
    from defocus_cl import io as dio
    rng = np.random.default_rng(4)
    yy, xx = np.mgrid[:N, :N]
    fg = _texture(rng, ((xx - 30) ** 2 + (yy - 30) ** 2 < 14 ** 2).astype(float)).astype(np.float32)
    bg = _texture(rng).astype(np.float32)
    dio.write_image(tmp_path / "fg.exr", fg)
    dio.write_image(tmp_path / "bg.exr", bg)
    (tmp_path / "scene.toml").write_text("""
[camera]
focal_length = 0.05
f_number = 2.8
focus_distance = 3.0
pixel_pitch = 2e-5

[defaults]
model = "coombs"

[[layers]]
name = "fg"
image = "fg.exr"
depth = 1.5

[[layers]]
name = "bg"
image = "bg.exr"
depth = 4.0
""")
    cam = dc.ThinLens(focal_length=0.05, f_number=2.8, focus_distance=2.0, pixel_pitch=2e-5)
    scene = dc.Scene([dc.Layer(fg, depth=1.5), dc.Layer(bg, depth=4.0)], camera=cam)
    dio.write_image(tmp_path / "photo.exr", dc.render(scene, model="auto", backend="opencl"))
    out = tmp_path / "sub"
    out.mkdir()
    assert cli.main(["fit", str(tmp_path / "scene.toml"), str(tmp_path / "photo.exr"), "--camera",
                     "-o", str(out / "fitted.toml"), "--residual", str(out / "res.exr"), "--backend", "opencl"]) == 0
    text = capsys.readouterr().out
    assert "focus distance" in text and "PSNR" in text and "fitted.toml" in text
    sf = dc.load_scene(out / "fitted.toml")
    assert sf.camera.focus_distance == pytest.approx(2.0, rel=1e-3) and sf.defaults["model"] == "auto"
    assert dio.read_image(out / "res.exr").shape == (N, N, 4)
    # radii: a .toml that gives every layer its fitted coc, and renders the photograph
    assert cli.main(["fit", str(tmp_path / "scene.toml"), str(tmp_path / "photo.exr"), "--aperture", "disk,gaussian",
                     "-o", str(out / "radii.toml"), "--backend", "opencl", "--region", "4,4,60,60"]) == 0
    text = capsys.readouterr().out
    assert "compare  gaussian" in text
    sf = dc.load_scene(out / "radii.toml")
    assert [lay.depth for lay in sf.scene.layers] == [None, None]
    assert sf.scene.cocs == pytest.approx(scene.cocs, abs=0.05)
    again = dc.render(sf.scene, model="auto", backend="opencl")
    assert rel_l2(again, dio.read_image(tmp_path / "photo.exr")) < 1e-3
    # errors are one line
    assert cli.main(["fit", str(tmp_path / "scene.toml"), str(tmp_path / "photo.exr"), "--region", "0,0,99,9"]) == 1
    assert "region" in capsys.readouterr().err
    assert cli.main(["fit", str(tmp_path / "scene.toml"), str(tmp_path / "photo.exr"), "-o",
                     str(out / "x.png")]) == 1
    assert ".toml or .exr" in capsys.readouterr().err


def test_fitted_scene_as_layered_exr(tmp_path):
    require_module("OpenImageIO")
    require_opencl()
    from defocus_cl import io as dio
    from defocus_cl.fitting import write_fitted_scene
    rng = np.random.default_rng(6)
    plane = _texture(rng).astype(np.float32)
    dio.write_image(tmp_path / "p.exr", plane)
    (tmp_path / "s.toml").write_text('[[layers]]\nname = "p"\nimage = "p.exr"\ncoc = 1.0\n')
    photo = dc.render(dc.Scene([dc.Layer(plane, coc=2.5)]), model="auto", backend="opencl")
    r = dc.fit(dc.load_scene(tmp_path / "s.toml").scene, photo, backend="opencl", tol=0.05)
    write_fitted_scene(r, tmp_path / "s.toml", tmp_path / "fit.exr")
    sf = dc.load_scene(tmp_path / "fit.exr")
    assert sf.scene.cocs == pytest.approx([2.5], abs=0.05) and sf.defaults["model"] == "auto"
    with pytest.raises(ValueError, match=".toml or .exr"):
        write_fitted_scene(r, tmp_path / "s.toml", tmp_path / "fit.png")


def test_benchmarks_md_copies_the_thesis_fit_table(tmp_path):
    from defocus_cl.bench.report import fit_section
    md = tmp_path / "bench_fit.md"
    md.write_text("# x\n\n- **date**: 2026-12-16 10:00 UTC\n\n## 1. The thesis' situation (8x8)\n\nintro\n\n"
                  "| a | b |\n|---|---|\n| 1 | 2 |\n\n## 2. next\n\nother\n")
    lines = fit_section(lambda p: "benchmarks/results/bench_fit.md", md)
    text = "\n".join(lines)
    assert lines[0].startswith("## Fitting the blur") and "| 1 | 2 |" in text and "other" not in text
    assert "2026-12-16 10:00 UTC" in text and "The thesis' situation (8x8):" in text
    assert "python benchmarks/bench_fit.py" in "\n".join(fit_section(str, tmp_path / "missing.md"))


def test_region_as_a_plain_sequence_is_deprecated_and_keeps_its_meaning():
    """``region=(x0, y0, x1, y1)`` still selects the same pixels as the named ``Box``, with a warning."""
    rng = np.random.default_rng(3)
    plane = rng.uniform(0.2, 0.8, (24, 32, 4))
    plane[..., 3] = 1.0
    photo = dc.render(dc.Scene([dc.Layer(plane, coc=2.0)]), model="coombs", backend="numpy")[..., :3]
    start = dc.Scene([dc.Layer(plane, coc=1.0)])
    with pytest.warns(DeprecationWarning, match="Box.from_xyxy"):
        old = dc.fit(start, photo, model="coombs", backend="numpy", region=(4, 2, 30, 20))
    new = dc.fit(start, photo, model="coombs", backend="numpy", region=Box.from_xyxy(4, 2, 30, 20))
    assert old.region == new.region == (4, 2, 30, 20)
    assert new.box == Box(y0=2, y1=20, x0=4, x1=30)
    assert old.cocs == new.cocs and old.residual.shape == (18, 26, 3)


def test_the_search_mse_from_sums_is_the_reported_mse(rng):
    """Each evaluation's MSE comes from five sums (no residual image); it is the MSE the result
    reports (``compare``), to float64 rounding."""
    from defocus_cl.fitting import _Objective
    from defocus_cl.aperture import Disk
    img = rng.random((40, 50, 4))
    img[..., 3] = 1.0
    sc = dc.Scene([dc.Layer(img, coc=2.0)])
    photo = np.asarray(dc.render(dc.Scene([dc.Layer(img, coc=3.0)]), backend="numpy"))[..., :3] * 0.8 + 0.05
    photo += rng.normal(0, 0.01, photo.shape)
    for keep in (None, rng.random((30, 40)) > 0.3):
        obj = _Objective(sc, photo, (5, 5, 45, 35), "coombs", Disk(), "zero", dc.get_backend("numpy"), None, 8,
                         None, 1, keep)
        for c in (1.0, 2.5, 4.0):
            x = obj.render((c,))
            assert obj.mse(x) == pytest.approx(obj.compare(x)[0], rel=1e-9)
