"""The focus map and the aperture preview (defocus_cl.preview; issue 23 item 5): the signed c
each pixel shows, the tilt ramp on it, the colours that mark it, and the kernel across the
frame with vignetting; the command line's --focus-map, --aperture-preview and --preview-coc."""
from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl import preview

from conftest import require_module

DOCS = Path(__file__).resolve().parents[1] / "docs"


def _two_layers(camera=None, *, fg_at=None, bg_at=None, shape=(12, 16)):
    """A front layer over the left half (a soft column at x = 8, alpha 0.3; rows 0-1 of the right
    half hold only it, at alpha 0.3, over a hole in the back layer) and a back layer elsewhere."""
    H, W = shape
    fg = np.zeros((H, W, 4))
    fg[:, :8] = [0.4, 0.3, 0.2, 1.0]
    fg[:, 8] = [0.12, 0.09, 0.06, 0.3]
    fg[:2, 8:] = [0.12, 0.09, 0.06, 0.3]
    bg = np.tile([0.1, 0.2, 0.3, 1.0], (H, W, 1))
    bg[:2, 8:] = 0.0
    bg[:2, 12:] = 0.0
    fg[:2, 12:] = 0.0          # rows 0-1, x >= 12: nothing at all
    kw_f = {"coc": -3.0} if fg_at is None else {"depth": fg_at}
    kw_b = {"coc": 5.0} if bg_at is None else {"depth": bg_at}
    return dc.Scene([dc.Layer(fg, name="fg", **kw_f), dc.Layer(bg, name="bg", **kw_b)], camera=camera)


def test_coc_map_is_each_layers_c_where_it_is_visible():
    c = dc.coc_map(_two_layers())
    assert c.shape == (12, 16) and c.dtype == np.float64
    assert np.all(c[:, :8] == -3.0)                 # the front layer, opaque
    assert np.all(c[2:, 8] == 5.0)                  # alpha 0.3 in front of an opaque back: the back shows
    assert np.all(c[2:, 9:] == 5.0)
    assert np.all(c[:2, 8:12] == -3.0)              # alpha 0.3 over nothing: the largest visible share
    assert np.all(np.isnan(c[:2, 12:]))             # nothing there
    # no camera, so no ramp and no depth: the coc layers keep their c
    assert _two_layers().camera is None


def test_coc_map_of_a_glow_only_pixel_is_its_layer():
    glow = np.zeros((4, 4, 4))
    glow[1, 1, :3] = 2.0                             # light with alpha 0 (additive)
    s = dc.Scene([dc.Layer(glow, coc=-2.0), dc.Layer(np.zeros((4, 4, 4)), coc=1.0)])
    c = dc.coc_map(s)
    assert c[1, 1] == -2.0 and np.isnan(c[0, 0])


def _tilted(tilt=(30.0, 60.0), vignetting=0.0):
    return dc.ThinLens(focal_length=0.2, f_number=1.0, focus_distance=0.5, pixel_pitch=1e-5, focus_tilt=tilt,
                       vignetting=vignetting)


def _expected_c(cam, z, shape):
    """The issue's formula, written out here apart from the package: ``K (1/D - 1/z)`` plus
    ``(R_A / D) ((x - cx) tan(ty) + (y - cy) tan(tx))``."""
    H, W = shape
    f, N, D, p = cam.focal_length, cam.f_number, cam.focus_distance, cam.pixel_pitch
    RA = f / (2 * N)
    K = RA * (f * D / (D - f)) / p
    tx, ty = (math.radians(t) for t in cam.focus_tilt)
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    cx, cy = (W - 1) / 2, (H - 1) / 2
    return K * (1 / D - 1 / np.asarray(z, np.float64)) + (RA / D) * ((x - cx) * math.tan(ty) + (y - cy) * math.tan(tx))


def test_tilted_camera_adds_the_ramp_to_every_layers_c():
    cam = _tilted()
    s = _two_layers(cam, fg_at=0.4, bg_at=0.7)
    z = np.where(np.arange(16)[None, :] < 8, 0.4, 0.7) * np.ones((12, 1))
    z[:2, 8:12] = 0.4
    want = _expected_c(cam, z, (12, 16))
    got = dc.coc_map(s)
    ok = ~np.isnan(got)
    assert np.array_equal(ok, ~np.isnan(dc.coc_map(_two_layers())))
    np.testing.assert_allclose(got[ok], want[ok], rtol=0, atol=1e-9)
    ramp = want - _expected_c(dc.ThinLens(0.2, 1.0, 0.5, 1e-5), z, (12, 16))
    assert np.ptp(ramp) > 5.0          # the ramp is not negligible here: the check means something
    # the same camera untilted: no ramp
    flat = dc.coc_map(_two_layers(dc.ThinLens(0.2, 1.0, 0.5, 1e-5), fg_at=0.4, bg_at=0.7))
    np.testing.assert_allclose(flat[ok], (want - ramp)[ok], atol=1e-9)
    # a tilted camera needs every layer's depth: coc layers are refused, naming the layer
    with pytest.raises(ValueError, match="placed by coc=.* and has no depth"):
        _two_layers(cam)


def test_vignetting_alone_changes_no_c():
    s = _two_layers(_tilted(tilt=(0.0, 0.0), vignetting=1.0))
    np.testing.assert_array_equal(dc.coc_map(s), dc.coc_map(_two_layers()))


def _display(img):
    return dc.io.linear_to_srgb(img)


def test_in_focus_marking_is_at_most_half_a_pixel():
    """Black layers (grey 0 under the colours) at c = 0, +-0.5, 0.6 and -0.6: the first three
    are the documented green blend, the others warm (near) and cool (far)."""
    cocs = [0.0, 0.5, -0.5, 0.6, -0.6]
    layers = []
    for k, c in enumerate(cocs):
        px = np.zeros((3, 10, 4))
        px[:, 2 * k:2 * k + 2, 3] = 1.0
        layers.append(dc.Layer(px, coc=c, name=f"l{k}"))
    img = dc.focus_map(dc.Scene(layers), saturate=4.0)
    assert img.shape == (3, 10, 3) and img.min() >= 0 and img.max() <= 1
    d = _display(img)
    green = 0.65 * np.asarray(preview.FOCUS_GREEN)
    for k, c in enumerate(cocs):
        cell = d[:, 2 * k:2 * k + 2].reshape(-1, 3)
        if abs(c) <= 0.5:
            np.testing.assert_allclose(cell, np.tile(green, (6, 1)), atol=1e-9)
        elif c > 0:
            assert np.all(cell[:, 2] > cell[:, 1]) and np.all(cell[:, 1] > cell[:, 0])   # cool
        else:
            assert np.all(cell[:, 0] > cell[:, 1]) and np.all(cell[:, 1] > cell[:, 2])   # warm


def test_colours_saturate_at_the_stated_c_and_the_legend_states_it():
    cocs = [-2.0, -8.0, -20.0, 2.0, 8.0, 20.0]
    layers = [dc.Layer(np.pad(np.ones((4, 2, 4)), ((0, 0), (2 * k, 10 - 2 * k), (0, 0))), coc=c, name=str(k))
              for k, c in enumerate(cocs)]
    s = dc.Scene(layers)
    img = _display(dc.focus_map(s, saturate=8.0))
    px = [img[0, 2 * k] for k in range(6)]
    assert not np.allclose(px[0], px[1]) and np.allclose(px[1], px[2])     # saturated from |c| = 8 on
    assert not np.allclose(px[3], px[4]) and np.allclose(px[4], px[5])
    assert preview.default_saturation(dc.coc_map(s)) == 20.0
    with pytest.raises(ValueError, match="saturate must exceed 0.5"):
        dc.focus_map(s, saturate=0.5)
    tall = dc.focus_map(s, legend=True)
    assert tall.shape[0] > 4 and tall.shape[1:] == (12, 3)
    np.testing.assert_array_equal(tall[:4], dc.focus_map(s))


def test_the_map_lies_over_the_dimmed_in_focus_image():
    """Where nothing is (NaN), or in focus, the colour is a blend with the dimmed grey of the
    composite's luminance: brighter content gives a brighter map."""
    bright = dc.Layer(np.tile([1.0, 1.0, 1.0, 1.0], (2, 2, 1)), coc=0.0)
    dark = dc.Layer(np.tile([0.05, 0.05, 0.05, 1.0], (2, 2, 1)), coc=0.0)
    a, b = _display(dc.focus_map(dc.Scene([bright]))), _display(dc.focus_map(dc.Scene([dark])))
    assert np.all(a > b)
    np.testing.assert_allclose(a[0, 0], 0.35 * preview.FOCUS_DIM + 0.65 * np.asarray(preview.FOCUS_GREEN),
                               atol=1e-9)


def test_rgbd_scene_maps_each_pixels_own_depth():
    H, W = 10, 60
    z = np.broadcast_to(np.linspace(1.0, 6.0, W), (H, W)).copy()
    cam = dc.ThinLens(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=2e-5)
    s = dc.Scene.from_depth(np.full((H, W, 3), 0.5), z, camera=cam)
    c = dc.coc_map(s)
    np.testing.assert_allclose(c, cam.coc(z), rtol=0, atol=1e-9)
    assert len(np.unique(np.round(c, 9))) == W > len(s)          # per pixel, not per slice
    img = dc.focus_map(s)
    assert img.shape == (H, W, 3) and np.all(np.isfinite(img))
    # refocused: the map follows the new camera
    s2 = s.with_camera(cam.with_focus(4.0))
    np.testing.assert_allclose(dc.coc_map(s2), cam.with_focus(4.0).coc(z), atol=1e-9)
    # tilted: plus the ramp
    tilted = dc.ThinLens(0.05, 2.0, 2.0, 2e-5, focus_tilt=(20.0, -35.0))
    np.testing.assert_allclose(dc.coc_map(s.with_camera(tilted)), _expected_c(tilted, z, (H, W)), atol=1e-9)


def test_deep_scene_maps_each_pixels_front_sample():
    from defocus_cl.deep import DeepImage
    cam = dc.ThinLens(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=2e-5)
    # 1 x 4 pixels: samples given back to front in pixel 0, a thin sample over a solid one in
    # pixel 1, one thin sample in pixel 2, none in pixel 3
    counts = [2, 2, 1, 0]
    rgba = np.array([[0.5, 0.5, 0.5, 1.0], [0.2, 0.2, 0.2, 0.6],
                     [0.1, 0.1, 0.1, 0.3], [0.5, 0.5, 0.5, 1.0],
                     [0.1, 0.1, 0.1, 0.2]])
    z = np.array([5.0, 1.5, 1.2, 3.0, 2.5])
    deep = DeepImage(1, 4, counts, rgba, z, z.copy())
    s = dc.load_deep(deep, camera=cam)
    c = dc.coc_map(s)
    np.testing.assert_allclose(c[0, :3], cam.coc(np.array([1.5, 3.0, 2.5])), atol=1e-9)
    assert np.isnan(c[0, 3])
    assert dc.focus_map(s).shape == (1, 4, 3)


def test_preview_shows_the_full_disk_at_the_centre_and_a_vignetted_one_at_the_corners():
    cam = _tilted(tilt=(0.0, 0.0), vignetting=1.0)
    s = dc.Scene([dc.Layer(np.ones((30, 40, 4)), coc=6.0, name="far"), dc.Layer(np.ones((30, 40, 4)), coc=-2.0)],
                 camera=cam)
    ks = preview.preview_kernels(s)
    assert [(k.x, k.y) for k in ks] == [(x, y) for y in (0.0, 14.5, 29.0) for x in (0.0, 19.5, 39.0)]
    disk = dc.Disk().footprint(6.0)
    centre = ks[4]
    assert centre.coc == 6.0 and centre.passed == 1.0 and centre.shift == (0.0, 0.0)
    np.testing.assert_array_equal(centre.footprint.weights, disk.weights)
    h = disk.half
    d = np.arange(-h, h + 1)
    for k in (ks[0], ks[2], ks[6], ks[8]):
        w = k.footprint.weights
        assert np.count_nonzero(w) < 0.6 * np.count_nonzero(disk.weights)      # smaller
        assert 0 < k.passed < 0.6 and abs(w.sum() - 1) < 1e-12
        cx, cy = (w.sum(axis=0) * d).sum(), (w.sum(axis=1) * d).sum()
        # off-centre, towards c * shift (the vignetting disk's centre, in pixels)
        assert cx * k.shift[0] > 0 and cy * k.shift[1] > 0 and math.hypot(cx, cy) > 1.5
    # the edge midpoints are cut less than the corners
    assert ks[0].passed < ks[1].passed < 1 and ks[3].passed < 1
    img = preview.aperture_preview(s)
    assert img.ndim == 3 and img.shape[2] == 3 and np.all((img >= 0) & (img <= 1))
    assert preview.representative_coc(s) == 6.0


def test_preview_at_a_given_c_with_the_ramp():
    cam = _tilted(tilt=(30.0, 60.0))
    s = dc.Scene([dc.Layer(np.ones((20, 24, 4)), depth=cam.depth_at_coc(3.0))], camera=cam)
    ks = preview.preview_kernels(s, aperture="polygon:5", coc=-4.0)
    RA, D = cam.aperture_radius, cam.focus_distance
    tx, ty = (math.radians(t) for t in cam.focus_tilt)
    for k in ks:
        ramp = (RA / D) * ((k.x - 11.5) * math.tan(ty) + (k.y - 9.5) * math.tan(tx))
        assert k.coc == pytest.approx(-4.0 + ramp, abs=1e-9)
        np.testing.assert_array_equal(k.footprint.weights, dc.Polygon(5).footprint(k.coc).weights)
    assert ks[4].coc == -4.0 and ks[8].coc > ks[0].coc + 5


def test_the_functions_are_public_and_documented():
    assert {"focus_map", "coc_map"} <= set(dc.__all__)
    api = (DOCS / "design.md").read_text().split("## 4. Public API")[1].split("## 5.")[0]
    for name in ("focus_map", "coc_map"):
        assert re.search(rf"\| `{name}\(", api), name
    text = (DOCS / "cli_and_files.md").read_text()
    for flag in ("--focus-map", "--aperture-preview", "--preview-coc"):
        assert flag in text


# ---------------------------------------------------------------------------
# the command line
# ---------------------------------------------------------------------------
@pytest.fixture()
def scene_file(tmp_path):
    require_module("OpenImageIO")
    from conftest import write_two_layer_scene
    h, w = 10, 12
    fg = np.zeros((h, w, 4), np.float32)
    fg[:, :5] = [0.3, 0.2, 0.1, 1.0]
    bg = np.random.default_rng(0).random((h, w, 4)).astype(np.float32)
    bg[..., 3] = 1.0
    return write_two_layer_scene(tmp_path, fg, bg)


NP = ["--backend", "numpy"]


def _run(args, capsys):
    from defocus_cl import cli
    rc = cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


def test_render_writes_the_focus_map_and_the_aperture_preview(scene_file, capsys):
    d = scene_file.parent
    rc, out, err = _run(["render", scene_file, "-o", d / "o.exr", "--focus-map", d / "fm.png",
                         "--aperture-preview", d / "ap.png", *NP], capsys)
    assert rc == 0, err
    assert "fm.png (focus map: c " in out and "ap.png (aperture preview: disk at c " in out
    fm = dc.io.read_image(d / "fm.png")
    assert fm.shape[1] == 12 and fm.shape[0] > 10                 # the frame and its legend
    scene = dc.load_scene(scene_file).scene
    want = dc.focus_map(scene, legend=True)
    np.testing.assert_allclose(fm[..., :3], want, atol=2.5 / 255)   # 8-bit sRGB of the same image
    assert dc.io.read_image(d / "ap.png").shape[2] == 4
    assert (d / "o.exr").exists()


def test_plan_writes_them_and_renders_nothing(scene_file, capsys):
    d = scene_file.parent
    before = set(os.listdir(d))
    rc, out, err = _run(["plan", scene_file, "--focus-map", d / "fm.exr", "--aperture-preview", d / "ap.tif",
                         "--preview-coc", "-3", *NP], capsys)
    assert rc == 0, err
    assert set(os.listdir(d)) - before == {"fm.exr", "ap.tif"}
    hdr = dc.io.read_header(d / "fm.exr")
    c = dc.coc_map(dc.load_scene(scene_file).scene)
    assert hdr["defocus_cl:focus_map_saturation"] == pytest.approx(np.nanmax(np.abs(c)), rel=1e-6)
    assert "disk at c -3 px" in out


def test_render_of_a_photo_with_depth_writes_the_focus_map(tmp_path, capsys):
    require_module("OpenImageIO")
    img = np.random.default_rng(5).random((16, 24, 3))
    z = np.full((16, 24), 4.0, np.float32)
    z[4:12, 6:14] = 1.5
    dc.io.write_image(tmp_path / "photo.png", img, bits=8)
    dc.io.write_image(tmp_path / "depth.exr", z[..., None])
    rc, out, err = _run(["render", tmp_path / "photo.png", "--depth", tmp_path / "depth.exr", "--focus-at", "8,6",
                         "-o", tmp_path / "o.exr", "--focal-length", "0.05", "--f-number", "2", "--pixel-pitch",
                         "1e-5", "--focus-map", tmp_path / "fm.exr", *NP], capsys)
    assert rc == 0, err
    fm = dc.io.read_image(tmp_path / "fm.exr")[:16, :, :3]
    d = _display(fm)
    box, wall = d[8, 10], d[1, 1]
    assert box[1] > box[0] and box[1] > box[2]                     # the box is in focus: green
    assert wall[2] > wall[1] > wall[0]                              # the wall behind: cool
    assert "fm.exr (focus map: c " in out


@pytest.mark.parametrize("extra,match", [
    (["--focus-map", "{d}/nodir/fm.png"], "--focus-map {d}/nodir/fm.png: directory {d}/nodir does not exist"),
    (["--aperture-preview", "{d}/ap.jpg"], "--aperture-preview {d}/ap.jpg: cannot write '.jpg' files"),
    (["--focus-map", "{d}/o.png"], "--focus-map {d}/o.png: -o writes that file too"),
    (["--focus-map", "{d}/a.png", "--aperture-preview", "{d}/a.png"], "--focus-map writes that file too"),
    (["--focus-map", "{d}"], "is a directory"),
    (["--preview-coc", "2"], "--preview-coc is the c of --aperture-preview FILE"),
])
def test_a_bad_preview_path_is_one_line_before_any_work(scene_file, capsys, extra, match):
    d = scene_file.parent
    before = sorted(os.listdir(d))
    args = ["render", scene_file, "-o", d / "o.png", *[a.format(d=d) for a in extra], *NP]
    rc, _, err = _run(args, capsys)
    assert rc == 1 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert match.format(d=d) in err
    assert sorted(os.listdir(d)) == before            # nothing written: not the render, no partial file


def test_a_failed_preview_write_leaves_no_file(scene_file, capsys, monkeypatch):
    """A write that fails half-way (here: a writer that leaves half a file, then raises) leaves
    neither the file nor its temporary name."""
    from defocus_cl.io import write as writer
    d = scene_file.parent
    before = sorted(os.listdir(d))

    def half_then_fail(path, tmp, items):
        Path(tmp).write_bytes(b"\x89PNG half")
        raise OSError(f"{path}: disk full")

    monkeypatch.setattr(writer._oiio, "write_oiio", half_then_fail)
    rc, _, err = _run(["plan", scene_file, "--focus-map", d / "fm.png", *NP], capsys)
    assert rc == 1 and "fm.png: disk full" in err and len(err.strip().splitlines()) == 1
    assert sorted(os.listdir(d)) == before
