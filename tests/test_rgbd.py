"""Photographs with depth maps (``Scene.from_depth``, ``defocus_cl.rgbd``; docs/rgbd.md).

Depth kinds, the slicing contract, seam-free sharing against the exact thin-lens image of a
tilted plane, the occlusion fill against the layers a flattened scene came from, focus
where you point, and the bad inputs.  Every scene is small: the whole file runs in seconds.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl import rgbd
from _support import rgbd_truth as rt

CAM = dc.ThinLens(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=1e-5)


def _depth_of(c, cam=CAM):
    return 1.0 / (1.0 / cam.focus_distance - np.asarray(c, float) / cam.coc_scale)


# ---------------------------------------------------------------------------
# the slicing contract
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("values", [np.linspace(-10, 20, 997), np.r_[np.linspace(-3, -1.2, 50), 4.0, 4.3, 9.0],
                                    np.random.default_rng(1).normal(2, 5, 5000)])
@pytest.mark.parametrize("tol", [0.5, 0.2])
def test_coc_slices_keep_every_value_within_tolerance(values, tol):
    s = rgbd.coc_slices(values, tol)
    assert np.all(np.diff(s.levels) > 0)
    front, back, t = s.assign(values)
    near = np.minimum(np.abs(values - s.levels[front]), np.abs(values - s.levels[back]))
    assert near.max() <= tol + 1e-12
    shared = front != back
    assert np.all(s.levels[back[shared]] - s.levels[front[shared]] <= 2 * tol + 1e-12)
    # the light-weighted mean radius is the value itself
    mean = (1 - t) * s.levels[front] + t * s.levels[back]
    assert np.allclose(mean[shared | ~s.snapped[front]], values[shared | ~s.snapped[front]], atol=1e-12)
    # fewest: no more than ceil(width / 2 tol) + 2 per cluster
    for k in np.unique(s.cluster):
        sel = s.cluster == k
        w = s.upper[sel][0] - s.lower[sel][0]
        assert sel.sum() <= math.ceil(w / (2 * tol)) + 2


def test_coc_slices_levels_between_a_runs_ends_are_coc_edges():
    values = np.linspace(0.7, 6.1, 200)              # one run, the focus plane outside it
    np.testing.assert_array_equal(rgbd.coc_slices(values, 0.4).levels, rgbd.coc_edges(0.7, 6.1, 0.4))
    s = rgbd.coc_slices(np.linspace(-3.3, 2.2, 300), 0.5)   # the focus plane inside: edges on each side
    np.testing.assert_array_equal(s.levels, np.r_[rgbd.coc_edges(-3.3, 0.0, 0.5)[:-1], rgbd.coc_edges(0.0, 2.2, 0.5)])


def test_coc_slices_exact_depths_and_the_focus_plane_are_levels():
    assert rgbd.coc_slices([-5.0, -5.0, 0.0, 6.0, 6.0]).levels.tolist() == [-5.0, 0.0, 6.0]
    s = rgbd.coc_slices(np.linspace(-2.3, 7.9, 300))
    assert 0.0 in s.levels.tolist() and s.levels[0] == -2.3 and s.levels[-1] == 7.9
    assert len(rgbd.coc_slices(np.linspace(3.0, 3.9, 10))) == 1          # 0.9 px wide: one level
    with pytest.raises(ValueError, match="coc_tolerance"):
        rgbd.coc_slices([1.0], 0)


# ---------------------------------------------------------------------------
# depth kinds
# ---------------------------------------------------------------------------
def test_every_depth_kind_gives_the_same_inverse_depth():
    z = np.array([[1.0, 2.0], [4.0, np.inf]])
    w = 1.0 / z
    assert np.array_equal(rgbd.inverse_depth(z), w)
    assert np.allclose(rgbd.inverse_depth(z * 1000, scale=0.001), w)
    B, f, off = 0.2, 1000.0, 5.0
    disp = B * f / z - off
    assert np.allclose(rgbd.inverse_depth(disp, kind="disparity", baseline=B, focal_px=f, disparity_offset=off)
                       [np.isfinite(z)], w[np.isfinite(z)])
    rel = 3.0 * w + 7.0       # an estimator's affine inverse depth
    assert np.allclose(rgbd.inverse_depth(rel, kind="inverse", near=1.0, far=np.inf), w)
    assert np.allclose(rgbd.inverse_depth(rel, kind="inverse", references=((0, 0, 1.0), (1, 0, 2.0))), w)


def test_sixteen_bit_png_depth_is_read_as_linear_integers(tmp_path):
    import OpenImageIO as oiio
    mm = np.array([[500, 1000, 2000], [4000, 8000, 65535]], np.uint16)
    path = str(tmp_path / "depth.png")
    out = oiio.ImageOutput.create(path)
    out.open(path, oiio.ImageSpec(3, 2, 1, "uint16"))
    out.write_image(mm[..., None])
    out.close()
    assert np.array_equal(dc.io.read_depth(path), mm.astype(float))       # no sRGB decoding, no /65535
    s = dc.Scene.from_depth(np.full((2, 3, 3), 0.5), path, camera=CAM, scale=0.001)
    assert s.depth_at(1, 0) == pytest.approx(1.0) and s.depth_at(0, 1) == pytest.approx(4.0)


def test_exr_z_channel_and_colour_image_refused(tmp_path):
    z = np.linspace(1, 3, 12).reshape(3, 4)
    path = str(tmp_path / "z.exr")
    dc.io.write_image(path, z[..., None].astype(np.float32))
    assert np.allclose(dc.io.read_depth(path), z)
    colour = str(tmp_path / "photo.png")
    dc.io.write_image(colour, np.random.default_rng(0).random((3, 4, 4)))
    with pytest.raises(dc.io.ImageIOError, match="colour image"):
        dc.io.read_depth(colour)


def test_unknown_depth_warns_with_the_count_and_infinity_is_valid():
    z = np.full((6, 6), 2.0)
    z[:, 3:] = 5.0
    z[1, 4], z[2, 4], z[3, 1] = np.nan, 0.0, -1.0
    z[5, 5] = np.inf
    with pytest.warns(RuntimeWarning, match="3 pixel"):
        s = dc.Scene.from_depth(np.full((6, 6, 3), 0.5), z, camera=CAM)
    assert s.depth_at(4, 1) == 5.0 and s.depth_at(4, 2) == 5.0      # the farthest depth around the hole
    assert s.depth_at(5, 5) == math.inf
    assert max(s.cocs) == pytest.approx(CAM.coc_scale / CAM.focus_distance)   # c = K / d_o
    with pytest.raises(ValueError, match="every pixel"):
        dc.Scene.from_depth(np.ones((2, 2, 3)), np.zeros((2, 2)), camera=CAM)


# ---------------------------------------------------------------------------
# seams: sharing composites back to the pixel; the tilted plane against its exact image
# ---------------------------------------------------------------------------
def test_over_of_the_slices_gives_back_every_pixel():
    rng = np.random.default_rng(3)
    H, W = 40, 50
    c = rt.coc_map(H, W, *rt.plane(H, W))
    c[10:25, 10:30] = -7.3           # an occluder with a depth edge
    img = rng.random((H, W, 3))
    s = dc.Scene.from_depth(img, _depth_of(c), camera=CAM)
    assert np.abs(s.composite()[..., :3] - img).max() < 1e-6          # float32 slices
    assert np.all(s.composite()[..., 3] >= 1 - 1e-6)


@pytest.fixture(scope="module")
def tilted():
    H, W = 64, 96
    a, b = rt.plane(H, W)            # c from -10 px (left) to +20 px (right)
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    img = rt.texture(xx, yy, box=True)
    z = _depth_of(rt.coc_map(H, W, a, b))
    truth = rt.truth(H, W, a, b, samples=768)
    return img, z, truth, truth[..., 3] == 1.0


def test_tilted_plane_matches_the_thin_lens_truth(tilted):
    """PSNR >= 45 dB (rays) over every pixel whose rays all meet the plane inside the frame;
    benchmarks/bench_rgbd.py reports the figures at a larger size."""
    img, z, truth, seen = tilted
    s = dc.Scene.from_depth(img, z, camera=CAM)
    lo, hi = min(s.cocs), max(s.cocs)
    assert lo <= -10 + 1e-9 and hi >= 20 and len(s) == math.ceil(-lo - 1e-9) + math.ceil(hi) + 1
    out = dc.render(s, model="rpb", samples=768)
    assert rt.psnr(out[seen], truth[seen]) >= 45.0
    co = dc.render(s, model="coombs")
    assert co[seen][:, 3].min() >= 1 - 1e-6        # no seam: alpha never dips under over


def test_naive_binary_slicing_has_seams_that_sharing_removes(tilted):
    img, z, truth, seen = tilted
    c = CAM.coc(z)
    sl = rgbd.coc_slices(c)
    idx = np.abs(c[..., None] - sl.levels).argmin(axis=2)
    rgba = np.concatenate([img, np.ones(img.shape[:2] + (1,))], axis=2)
    naive = dc.Scene([dc.Layer(rgba * (idx == k)[..., None], coc=float(L)) for k, L in enumerate(sl.levels)
                      if (idx == k).any()])
    out = dc.render(naive, model="coombs")
    assert out[seen][:, 3].min() < 0.9             # the dark seams of the issue
    ours = dc.render(dc.Scene.from_depth(img, z, camera=CAM), model="coombs")
    assert rt.psnr(ours[seen], truth[seen]) > rt.psnr(out[seen], truth[seen]) + 10


# ---------------------------------------------------------------------------
# occlusion fill, against the layers a flattened scene came from
# ---------------------------------------------------------------------------
def _layered():
    H, W = 48, 64
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    bg = np.concatenate([rt.texture(xx, yy, box=True), np.ones((H, W, 1))], axis=2)
    mid = np.zeros((H, W, 4))
    mid[8:40, 30:56] = (0.9, 0.3, 0.1, 1.0)
    fg = np.zeros((H, W, 4))
    fg[14:34, 10:26] = (0.1, 0.2, 0.9, 1.0)
    cocs = (-4.0, 0.0, 5.0)
    layers = [dc.Layer(fg, coc=cocs[0]), dc.Layer(mid, coc=cocs[1]), dc.Layer(bg, coc=cocs[2])]
    scene = dc.Scene(layers, camera=CAM)
    flat = scene.composite()
    c = np.where(fg[..., 3] > 0, cocs[0], np.where(mid[..., 3] > 0, cocs[1], cocs[2]))
    return scene, flat, c, (fg, mid, bg)


def test_fill_is_the_background_own_colour_within_reach_only():
    scene, flat, c, (fg, mid, bg) = _layered()
    s = dc.Scene.from_depth(flat[..., :3], _depth_of(c), camera=CAM)
    assert s.cocs == pytest.approx([-4.0, 0.0, 5.0], abs=1e-12)     # exactly the layers' (depth round trip)
    back = s.layers[-1].rgba
    hidden = fg[..., 3] > 0
    assert back[hidden][:, 3].min() == 1.0 and back[hidden][:, :3].min() > 0.05    # never black
    blue = np.array([0.1, 0.2, 0.9])
    assert np.abs(back[hidden][:, :3] - blue).sum(axis=1).min() > 0.3            # never the occluder's colour
    reach = math.ceil(rgbd.REACH_SUPPORT * (5 + 4)) + 2
    mid_layer = s.layers[1].rgba
    far = np.zeros_like(hidden)
    far[14 + reach:, :] = True     # nothing to fill more than the reach from the edge it hides
    assert not (mid_layer[..., 3][hidden & far] > 0).any()


def test_flattened_scene_renders_as_its_layers_outside_the_hidden_bands():
    scene, flat, c, _ = _layered()
    ref = dc.render(scene, model="coombs")
    filled = dc.render(dc.Scene.from_depth(flat[..., :3], _depth_of(c), camera=CAM), model="coombs")
    empty = dc.render(dc.Scene.from_depth(flat[..., :3], _depth_of(c), camera=CAM, fill=False), model="coombs")
    from scipy import ndimage
    jump = (ndimage.maximum_filter(c, size=3) - c) > 1
    edge = ndimage.binary_dilation(jump, np.ones((3, 3), bool), iterations=4 + 5 + 2)
    assert np.abs(filled - ref)[~edge].max() < 1e-6
    band = edge & (np.abs(filled - ref).max(axis=2) > 1e-6)
    assert rt.psnr(filled[band], ref[band]) > rt.psnr(empty[band], ref[band]) + 3


def test_mixed_edge_pixels_are_split_into_both_surfaces_and_composite_back():
    """An anti-aliased column on a depth edge: each of its pixels goes to the far surface with
    that surface's colour and lays the near colour over it with a coverage alpha (about
    0.5 here), so the all-in-focus image is the photograph; ``split_edges=False`` leaves it
    whole in the slice its depth puts it in."""
    scene, flat, c, _ = _layered()
    mixed = flat.copy()
    mixed[14:34, 9] = 0.5 * flat[14:34, 8] + 0.5 * flat[14:34, 10]     # an anti-aliased column
    s = dc.Scene.from_depth(mixed[..., :3], _depth_of(c), camera=CAM)
    assert np.abs(s.composite()[..., :3] - mixed[..., :3]).max() < 1e-6
    front = s.layers[0].rgba
    assert np.all(np.abs(front[15:33, 9, 3] - 0.5) < 0.15)              # the near share, about half
    whole = dc.Scene.from_depth(mixed[..., :3], _depth_of(c), camera=CAM, split_edges=False)
    assert np.abs(whole.composite()[..., :3] - mixed[..., :3]).max() < 1e-6
    back = whole.layers[-1].rgba
    assert np.abs(back[14:34, 9, :3] - mixed[14:34, 9, :3]).max() < 1e-6       # whole, in its own slice
    assert not whole.layers[0].rgba[14:34, 9].any()
    assert np.abs(dc.render(s.with_camera(CAM.with_focus(s.depth_at(9, 20))), model="convolve")[0, 9, :3]
                  - mixed[0, 9, :3]).max() < 1e-6


def test_no_slice_behind_takes_the_foreground_colour():
    """A pure red disk over a background with no red, its edge anti-aliased: no slice behind
    it (its own pixels, the split edge pixels' far colour, the fill under it) holds more red
    than the background has, and the split edges lay their red over it at the disk's blur."""
    H, W = 64, 80
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    bg = np.stack([np.zeros((H, W)), 0.3 + 0.3 * np.sin(xx / 5.0) ** 2, 0.2 + 0.5 * (yy / H)], axis=2)
    r = np.hypot(xx - 40.0, yy - 30.0)
    cover = np.clip(14.5 - r, 0.0, 1.0)                # anti-aliased disk
    img = cover[..., None] * np.array([0.9, 0.0, 0.0]) + (1.0 - cover[..., None]) * bg
    z = np.where(cover >= 0.5, 1.0, 4.0)
    cam = dc.ThinLens(focal_length=0.05, f_number=2.0, focus_distance=1.0, pixel_pitch=1e-5)
    s = dc.Scene.from_depth(img, z, camera=cam)
    behind = [lay.rgba for lay, c in zip(s.layers, s.cocs) if c > 0.0]
    assert behind and max(px[..., 0].max() for px in behind) <= 1e-6
    assert max(px[..., 3].max() for px in behind) == 1.0             # the fill is there, opaque
    assert np.abs(s.composite()[..., :3] - img).max() < 1e-5
    front = s.layers[0].rgba
    ring = (cover > 0.05) & (cover < 0.95)
    assert np.all(front[..., 0][ring] > 0) and np.all(front[..., 3][ring] < 1.0)
    # whole edge pixels put the disk's red into the background's slice: what the split avoids
    whole = dc.Scene.from_depth(img, z, camera=cam, split_edges=False)
    assert np.abs(whole.composite()[..., :3] - img).max() < 1e-5
    assert max(lay.rgba[..., 0].max() for lay, c in zip(whole.layers, whole.cocs) if c > 0.0) > 0.05


def test_slices_made_per_region_are_their_frame_and_bands_change_nothing(monkeypatch):
    # 300 rows: the per-pixel maps are made in bands of 4 TILE = 128 rows, the own shares on
    # runs of 32-row tiles; depth edges and a fill cross the band boundaries
    H, W = 300, 90
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    c = -3.0 + 9.0 * yy / (H - 1)
    c[128:256, 20:50] = -7.0                        # an occluder whose edges are band edges ...
    c[250:290, 60:80] = 1.2
    img = np.random.default_rng(3).random((H, W, 4))
    img[..., 3] = np.where(xx > 84, 0.5, 1.0)      # ... and a half-transparent strip
    img[..., :3] *= img[..., 3:4]
    s = dc.Scene.from_depth(img, _depth_of(c), camera=CAM)
    monkeypatch.setattr(rgbd, "TILE", 1024)        # one band, one tile: whole-frame passes
    whole = dc.Scene.from_depth(img, _depth_of(c), camera=CAM)
    assert s.cocs == whole.cocs and len(s) > 8
    for lay, ref in zip(s.layers, whole.layers):
        px = lay.rgba
        assert px.dtype == np.float32 and px.shape == (H, W, 4)
        assert np.array_equal(px, ref.rgba)
        assert np.array_equal(lay.region((120, 260, 7, 61)), px[120:260, 7:61])
        nz = px.any(axis=2)
        rows, cols = np.nonzero(nz.any(axis=1))[0], np.nonzero(nz.any(axis=0))[0]
        assert lay.content_bbox() == (rows[0], rows[-1] + 1, cols[0], cols[-1] + 1)
        assert isinstance(lay.content_bbox(), dc.geometry.Box) and isinstance(lay, dc.LazyLayer)
    assert any(l.rgba[150, 35, 3] == 1.0 for l in s.layers[1:])      # filled behind the occluder
    assert np.abs(s.composite() - img).max() < 1e-6


# ---------------------------------------------------------------------------
# focus where you point
# ---------------------------------------------------------------------------
def test_focus_at_puts_the_pixel_at_coc_zero_exactly(tilted):
    img, z, _, _ = tilted
    s = dc.Scene.from_depth(img, z, camera=CAM, focus_at=(37, 20))
    assert s.camera.focus_distance == pytest.approx(z[20, 37])
    assert 0.0 in s.cocs
    k = s.cocs.index(0.0)
    assert s.layers[k].rgba[20, 37, 3] == 1.0 and all(l.rgba[20, 37, 3] == 0 for l in s.layers[:k])
    again = s.with_camera(s.camera.with_focus(4.0)).with_camera(CAM.with_focus(s.depth_at(37, 20)))
    assert 0.0 in again.cocs
    out = dc.render(again)
    assert np.abs(out[20, 37, :3] - img[20, 37]).max() < 0.02      # the texture there is sharp


def test_depth_at_and_focus_layer_on_layered_scenes():
    scene, *_ = _layered()
    cam = scene.camera
    assert scene.depth_at(15, 20) == pytest.approx(cam.depth_at_coc(-4.0))
    assert scene.depth_at(40, 20) == pytest.approx(cam.depth_at_coc(0.0))
    assert scene.depth_at(2, 2) == pytest.approx(cam.depth_at_coc(5.0))
    assert scene.layer_depth("1") == pytest.approx(cam.depth_at_coc(0.0))
    with pytest.raises(ValueError, match="no layer named"):
        scene.layer_depth("sky")
    with pytest.raises(ValueError, match="x must be"):
        scene.depth_at(64, 0)


# ---------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------
def test_bad_inputs_name_the_input_and_value():
    img = np.full((4, 5, 3), 0.5)
    z = np.full((4, 5), 2.0)
    with pytest.raises(ValueError, match=r"shape \(4, 6\).*5 x 4"):
        dc.Scene.from_depth(img, np.ones((4, 6)), camera=CAM)
    with pytest.raises(ValueError, match="'metres'"):
        dc.Scene.from_depth(img, z, camera=CAM, kind="metres")
    with pytest.raises(ValueError, match="baseline"):
        dc.Scene.from_depth(img, z, camera=CAM, kind="disparity")
    with pytest.raises(ValueError, match="near"):
        dc.Scene.from_depth(img, z, camera=CAM, kind="inverse")
    with pytest.raises(TypeError, match="srgb_to_linear"):
        dc.Scene.from_depth((img * 255).astype(np.uint8), z, camera=CAM)
    with pytest.raises(TypeError, match="srgb_to_linear"):
        dc.Layer((img * 255).astype(np.uint8), coc=0.0)
    with pytest.raises(TypeError, match="ThinLens"):
        dc.Scene.from_depth(img, z, camera=None)
    with pytest.raises(dc.io.ImageIOError, match="no such file"):
        dc.Scene.from_depth(img, "/nonexistent/depth.exr", camera=CAM)


def test_uint8_srgb_is_linearised_on_request():
    enc = np.array([[[0, 128, 255]]], np.uint8)
    s = dc.Scene.from_depth(enc, np.full((1, 1), 2.0), camera=CAM, encoding="srgb")
    assert np.allclose(s.composite()[0, 0, :3], dc.io.srgb_to_linear(enc[0, 0] / 255.0), atol=1e-7)


def test_highlight_recovery_is_opt_in_and_follows_its_curve():
    enc = np.array([[[255, 255, 255], [230, 230, 230], [100, 100, 100]]], np.uint8)
    z = np.full((1, 3), 2.0)
    plain = dc.Scene.from_depth(enc, z, camera=CAM, encoding="srgb").composite()[0, :, 0]
    hi = dc.Scene.from_depth(enc, z, camera=CAM, encoding="srgb", highlights=True).composite()[0, :, 0]
    assert hi[0] == pytest.approx(plain[0] * rgbd.HIGHLIGHT_GAIN, rel=1e-6)
    s = (230 / 255 - rgbd.HIGHLIGHT_THRESHOLD) / (1 - rgbd.HIGHLIGHT_THRESHOLD)
    assert hi[1] == pytest.approx(plain[1] * (1 + (rgbd.HIGHLIGHT_GAIN - 1) * s * s), rel=1e-6)
    assert hi[2] == plain[2]


# ---------------------------------------------------------------------------
# the command line and scene files
# ---------------------------------------------------------------------------
@pytest.fixture()
def photo(tmp_path):
    """A 24 x 16 photo (8-bit PNG) with a metric depth EXR: a near box over a far wall."""
    rng = np.random.default_rng(5)
    img = rng.random((16, 24, 3))
    z = np.full((16, 24), 4.0, np.float32)
    z[4:12, 6:14] = 1.5
    dc.io.write_image(tmp_path / "photo.png", img, bits=8)
    dc.io.write_image(tmp_path / "depth.exr", z[..., None])
    return tmp_path


CAMFLAGS = ["--focal-length", "0.05", "--f-number", "2", "--pixel-pitch", "1e-5", "--backend", "numpy"]


def test_cli_renders_a_photo_with_its_depth_focused_where_pointed(photo, capsys):
    from defocus_cl import cli
    out = photo / "out.exr"
    assert cli.main(["render", str(photo / "photo.png"), "--depth", str(photo / "depth.exr"), "--focus-at", "8,6",
                     "-o", str(out), *CAMFLAGS]) == 0
    text = capsys.readouterr().out
    assert "slices   2" in text and "focus 1.5 m" in text
    hdr = dc.io.read_header(out)
    assert hdr["defocus_cl:focus_distance"] == pytest.approx(1.5) and hdr["defocus_cl:slices"] == 2
    src = dc.io.read_image(photo / "photo.png")
    assert np.abs(dc.io.read_image(out)[8, 10] - src[8, 10]).max() < 1e-5    # the box is in focus


def test_toml_rgbd_table_renders_like_the_command_line(photo, capsys):
    from defocus_cl import cli
    (photo / "scene.toml").write_text(
        '[camera]\nfocal_length = 0.05\nf_number = 2\npixel_pitch = 1e-5\n\n'
        '[rgbd]\nimage = "photo.png"\ndepth = "depth.exr"\nfocus_at = [8, 6]\n')
    a, b = photo / "a.exr", photo / "b.exr"
    assert cli.main(["render", str(photo / "scene.toml"), "-o", str(a), "--backend", "numpy"]) == 0
    assert cli.main(["render", str(photo / "photo.png"), "--depth", str(photo / "depth.exr"), "--focus-at", "8,6",
                     "-o", str(b), *CAMFLAGS]) == 0
    assert np.array_equal(dc.io.read_image(a), dc.io.read_image(b))
    assert cli.main(["plan", str(photo / "scene.toml"), "--backend", "numpy"]) == 0
    assert "rgbd: 2 slices" in capsys.readouterr().out


def test_focus_at_and_focus_layer_on_a_layered_scene_file(capsys):
    from defocus_cl import cli
    import pathlib
    scene = str(pathlib.Path(__file__).resolve().parents[1] / "examples" / "scene" / "scene.toml")
    sf = dc.load_scene(scene)
    assert cli.main(["plan", scene, "--focus-layer", "background", "--backend", "numpy"]) == 0
    assert cli.main(["plan", scene, "--focus-at", "5,5", "--backend", "numpy"]) == 0
    assert sf.scene.depth_at(5, 5) in (1.2, 2.0, 10.0)
    assert cli.main(["plan", scene, "--focus-layer", "sky", "--backend", "numpy"]) == 1
    assert "no layer named 'sky'" in capsys.readouterr().err


@pytest.mark.parametrize("toml,message", [
    ('[rgbd]\nimage = "photo.png"\ndepth = "depth.exr"\nfocus_at = [8, 6]\n', "needs a [camera]"),
    ('[camera]\nfocal_length = 0.05\nf_number = 2\npixel_pitch = 1e-5\nfocus_distance = 2\n'
     '[rgbd]\nimage = "photo.png"\ndepth = "small.exr"\n', "small.exr' of 5 x 4 px differs"),
    ('[camera]\nfocal_length = 0.05\nf_number = 2\npixel_pitch = 1e-5\nfocus_distance = 2\n'
     '[rgbd]\nimage = "photo.png"\ndepth = "garbage.exr"\n', "depth 'garbage.exr'"),
    ('[camera]\nfocal_length = 0.05\nf_number = 2\npixel_pitch = 1e-5\nfocus_distance = 2\n'
     '[rgbd]\nimage = "photo.png"\ndepth = "depth.exr"\nkind = "metres"\n', "kind must be one of"),
    ('[camera]\nfocal_length = 0.05\nf_number = 2\npixel_pitch = 1e-5\nfocus_distance = 2\n'
     '[rgbd]\nimage = "photo.png"\ndepth = "depth.exr"\nkind = "disparity"\n', "needs baseline"),
    ('[camera]\nfocal_length = 0.05\nf_number = 2\npixel_pitch = 1e-5\nfocus_distance = 2\n'
     '[rgbd]\nimage = "photo.png"\ndepth = "photo.png"\n', "colour image, not a depth map"),
    ('[camera]\nfocal_length = 0.05\nf_number = 2\npixel_pitch = 1e-5\nfocus_distance = 2\n'
     '[rgbd]\nimage = "photo.png"\ndepth = "depth.exr"\nblur = 3\n', "unknown key 'blur' in [rgbd]"),
])
def test_bad_rgbd_scene_files_name_the_file_and_value(photo, toml, message):
    from defocus_cl.scenefile import SceneFileError
    dc.io.write_image(photo / "small.exr", np.ones((4, 5, 1), np.float32))
    (photo / "garbage.exr").write_bytes(b"not an exr at all" * 10)
    (photo / "scene.toml").write_text(toml)
    with pytest.raises(SceneFileError, match="scene.toml") as err:
        dc.load_scene(photo / "scene.toml")
    assert message in str(err.value)


def test_cli_photo_needs_its_camera(photo, capsys):
    from defocus_cl import cli
    args = ["render", str(photo / "photo.png"), "--depth", str(photo / "depth.exr"), "-o", str(photo / "o.exr")]
    assert cli.main(args + ["--backend", "numpy"]) == 1
    assert "--focal-length" in capsys.readouterr().err
    assert cli.main(args + ["--focal-length", "50", "--f-number", "2", "--pixel-pitch", "1e-5"]) == 1
    assert "metres" in capsys.readouterr().err
    assert cli.main(["render", str(photo / "scene_missing.toml"), "--depth-kind", "metric", "-o", "x.exr"]) == 1
    assert "apply to a photo with --depth" in capsys.readouterr().err


def test_rgbd_sequence_sweeps_with_keyed_focus_and_names_a_missing_frame(photo, capsys):
    """An [rgbd] table names per-frame images like layers do, and [[camera.keys]] focus each
    frame: every swept frame equals the single render of that frame's photo at that focus."""
    from defocus_cl import cli
    import shutil
    for f in (1, 2):
        shutil.copy(photo / "photo.png", photo / f"photo.{f:04d}.png")
        shutil.copy(photo / "depth.exr", photo / f"depth.{f:04d}.exr")
    (photo / "seq.toml").write_text(
        '[camera]\nfocal_length = 0.05\nf_number = 2\npixel_pitch = 1e-5\nfocus_distance = 1.5\n'
        '[[camera.keys]]\nframe = 1\nfocus_distance = 1.5\n[[camera.keys]]\nframe = 2\nfocus_distance = 4.0\n\n'
        '[rgbd]\nimage = "photo.%04d.png"\ndepth = "depth.%04d.exr"\n')
    assert cli.main(["sweep", str(photo / "seq.toml"), "--frames", "1-2", "-o", str(photo / "out.%04d.exr"),
                     "--backend", "numpy"]) == 0
    for f, focus in ((1, 1.5), (2, 4.0)):
        one = photo / f"one.{f}.exr"
        assert cli.main(["render", str(photo / "photo.png"), "--depth", str(photo / "depth.exr"), "--focus",
                         str(focus), "-o", str(one), *CAMFLAGS]) == 0
        assert dc.io.read_header(photo / f"out.{f:04d}.exr")["defocus_cl:focus_distance"] == pytest.approx(focus)
        assert np.array_equal(dc.io.read_image(photo / f"out.{f:04d}.exr"), dc.io.read_image(one))
    capsys.readouterr()
    assert cli.main(["sweep", str(photo / "seq.toml"), "--frames", "1-3", "-o", str(photo / "more.%04d.exr"),
                     "--backend", "numpy"]) != 0
    err = capsys.readouterr().err
    assert "frame 3" in err and "photo.0003.png" in err
    assert not list(photo.glob("more.*"))


@pytest.mark.parametrize("flag", ["--highlights", "--no-fill", "--whole-edge-pixels"])
def test_rgbd_flags_apply_to_a_photo_with_depth_and_to_an_rgbd_scene_file(photo, flag, capsys):
    """``--highlights`` and ``--no-fill`` change the render of a photo given with ``--depth``
    and of the same photo given by a scene file's ``[rgbd]`` table, alike (the table was
    refused them); a layered scene file still refuses them."""
    from defocus_cl import cli
    img = dc.io.read_image(photo / "photo.png")[..., :3]
    img[2:6, 2:20] = 1.0   # clipped highlights, for --highlights to recover
    dc.io.write_image(photo / "photo.png", img, bits=8)
    (photo / "scene.toml").write_text(
        '[camera]\nfocal_length = 0.05\nf_number = 2\npixel_pitch = 1e-5\n\n'
        '[rgbd]\nimage = "photo.png"\ndepth = "depth.exr"\nfocus_at = [2, 2]\n')
    depth_form = ["render", str(photo / "photo.png"), "--depth", str(photo / "depth.exr"), "--focus-at", "2,2",
                  *CAMFLAGS]
    file_form = ["render", str(photo / "scene.toml"), "--backend", "numpy"]
    out = {}
    for name, args in (("depth", depth_form), ("file", file_form)):
        for with_flag in (False, True):
            path = photo / f"{name}{int(with_flag)}.exr"
            assert cli.main(args + ["-o", str(path)] + ([flag] if with_flag else [])) == 0, capsys.readouterr().err
            out[name, with_flag] = dc.io.read_image(path)
    assert np.array_equal(out["depth", True], out["file", True])
    assert np.array_equal(out["depth", False], out["file", False])
    assert np.abs(out["file", True] - out["file", False]).max() > 1e-3   # the flag did something
    layered = photo / "layers.toml"
    layered.write_text('[[layers]]\nimage = "photo.png"\ncoc = 1.0\n')
    assert cli.main(["render", str(layered), "-o", str(photo / "x.exr"), flag, "--backend", "numpy"]) == 1
    assert "apply to a photo with --depth" in capsys.readouterr().err
    assert cli.main(file_form + ["-o", str(photo / "y.exr"), "--depth-kind", "inverse"]) == 1
    assert "[rgbd] table" in capsys.readouterr().err


def test_load_scene_rgbd_overrides_are_checked_like_the_files_keys(photo):
    from defocus_cl.scenefile import SceneFileError
    (photo / "scene.toml").write_text(
        '[camera]\nfocal_length = 0.05\nf_number = 2\npixel_pitch = 1e-5\nfocus_distance = 2\n\n'
        '[rgbd]\nimage = "photo.png"\ndepth = "depth.exr"\n')
    with pytest.raises(SceneFileError, match="highlights must be true or false"):
        dc.load_scene(photo / "scene.toml", rgbd={"highlights": "yes"})
    with pytest.raises(SceneFileError, match="unknown key 'blur'"):
        dc.load_scene(photo / "scene.toml", rgbd={"blur": 3})
    (photo / "layers.toml").write_text('[[layers]]\nimage = "photo.png"\ncoc = 1.0\n')
    with pytest.raises(SceneFileError, match="no \\[rgbd\\] table"):
        dc.load_scene(photo / "layers.toml", rgbd={"fill": False})
