"""Deep OpenEXR input (defocus_cl.deep): samples binned by circle of confusion into layers."""
from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl import deep, rgbd
from defocus_cl import io as dio
from defocus_cl.scenefile import SceneFileError, load_scene

from conftest import REL_L2, rel_l2, require_module  # noqa: E402

require_module("OpenImageIO")

CAM = dc.ThinLens(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=2e-5)
H, W = 24, 32


def _layered(rng):
    """Three float32-exact layers: a foreground square, a mid plane with holes, a background at
    infinity (placed by coc: a layer at infinity has no finite depth)."""
    fg = np.zeros((H, W, 4), np.float32)
    fg[6:16, 8:20, 3] = rng.uniform(0.3, 1.0, (10, 12))
    fg[6:16, 8:20, :3] = rng.uniform(0, 1, (10, 12, 3)) * fg[6:16, 8:20, 3:]
    mid = np.zeros((H, W, 4), np.float32)
    mid[:, 12:, 3] = 1.0
    mid[:, 12:, :3] = rng.uniform(0, 1, (H, W - 12, 3))
    bg = np.ones((H, W, 4), np.float32)
    bg[..., :3] = rng.uniform(0, 1, (H, W, 3))
    return dc.Scene([dc.Layer(fg, depth=1.25, name="fg"), dc.Layer(mid, depth=3.5, name="mid"),
                     dc.Layer(bg, coc=CAM.coc_scale / CAM.focus_distance, name="sky")], camera=CAM)


def _options(model):
    return {"samples": 32} if model in dc.options.RAY_MODELS else {}


# ---------------------------------------------------------------------------
# a layered scene written as deep samples renders as its layers
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("model", dc.MODELS)
def test_deep_exr_of_a_layered_scene_renders_as_the_layers(tmp_path, backend, model):
    scene = _layered(np.random.default_rng(1))
    path = deep.write_deep_exr(tmp_path / "shot.exr", scene)
    back = deep.load_deep(path)                         # camera from the header
    assert back.camera == CAM
    assert len(back) == 3 and back.coc_error == 0.0     # one depth per slice: no quantisation
    np.testing.assert_allclose(back.cocs, scene.cocs, rtol=0, atol=1e-12)
    for a, b in zip(back.layers, scene.layers):         # the pixels, exactly (float32 in, float32 out)
        np.testing.assert_array_equal(a.rgba, b.rgba)
    want = dc.render(scene, model=model, backend=backend, **_options(model))
    got = dc.render(back, model=model, backend=backend, **_options(model))
    assert rel_l2(got, want) <= REL_L2[backend]


def test_loading_reports_progress(tmp_path):
    path = deep.write_deep_exr(tmp_path / "shot.exr", _layered(np.random.default_rng(5)))
    calls = []
    scene = deep.load_deep(path, progress=lambda done, total, what: calls.append((done, total, what)))
    reads = [c for c in calls if c[2].startswith("read ")]
    assert [c[0] for c in reads] == [1, 2, 3, 4, 5] and reads[0][1] == 5   # R, G, B, A, Z
    assert calls[-1][0] == calls[-1][1] and calls[-1][2] == f"{len(scene)} layers"
    assert all(0 <= d <= t for d, t, _ in calls)


def test_a_tiled_half_deep_file_with_other_channels_reads(tmp_path):
    """What renderers write: tiled, half colour, float Z/ZBack, an extra uint channel (ignored)."""
    oiio = require_module("OpenImageIO")
    w, h = 20, 12
    spec = oiio.ImageSpec(w, h, 7, "half")
    spec.channelnames = ("R", "G", "B", "A", "Z", "ZBack", "id")
    spec.channelformats = (oiio.TypeDesc("half"),) * 4 + (oiio.TypeDesc("float"),) * 2 + (oiio.TypeDesc("uint"),)
    spec.alpha_channel, spec.z_channel, spec.deep = 3, 4, True
    spec.tile_width = spec.tile_height = 8
    dd = oiio.DeepData()
    dd.init(spec)
    for p in range(w * h):
        dd.set_samples(p, 1)
    for p in range(w * h):
        for c, v in enumerate((0.25, 0.5, 0.125, 0.5, 3.0 + (p % 2), 3.0 + (p % 2))):
            dd.set_deep_value(p, c, 0, v)
        dd.set_deep_value_uint(p, 6, 0, p)
    path = str(tmp_path / "tiled.exr")
    out = oiio.ImageOutput.create(path)
    assert out.open(path, spec) and out.write_deep_image(dd) and out.close()
    s = deep.load_deep(path, camera=CAM)
    assert s.shape == (h, w) and len(s) == 2
    np.testing.assert_array_equal(s.composite()[0, :2], [[0.25, 0.5, 0.125, 0.5]] * 2)
    np.testing.assert_allclose(s.cocs, [CAM.coc(3.0), CAM.coc(4.0)], rtol=0, atol=1e-12)


def test_infinite_depth_is_the_limit_radius_and_the_file_keeps_it(tmp_path):
    scene = _layered(np.random.default_rng(2))
    path = deep.write_deep_exr(tmp_path / "shot.exr", scene)
    d = deep.read_deep_exr(path)
    assert np.isinf(d.z).any() and np.all(d.z > 0)
    assert deep.load_deep(path).cocs[-1] == pytest.approx(CAM.coc_scale / CAM.focus_distance, abs=1e-12)


# ---------------------------------------------------------------------------
# volume samples
# ---------------------------------------------------------------------------
Z0, Z1, ZBG = 2.5, 4.0, 6.0


def _fog(h=H, w=W, seed=0):
    """A fog slab (volume samples from Z0 to Z1, a smooth density bump) in front of a textured
    opaque plane at ZBG: two samples per pixel."""
    yy, xx = np.mgrid[0:h, 0:w]
    a = 0.8 * np.exp(-((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / 60.0)
    col = a[..., None] * np.array([0.9, 0.6, 0.3])
    bg = np.ones((h, w, 4))
    bg[..., :3] = np.random.default_rng(seed).uniform(0, 1, (h, w, 3))
    n = h * w
    rgba = np.zeros((2 * n, 4))
    rgba[0::2, :3], rgba[0::2, 3] = col.reshape(-1, 3), a.reshape(-1)
    rgba[1::2] = bg.reshape(-1, 4)
    z = np.tile([Z0, ZBG], n).astype(float)
    zb = np.tile([Z1, ZBG], n).astype(float)
    return deep.DeepImage(h, w, np.full(n, 2), rgba, z, zb), a, col, bg


def _piece(a, col, z_lo, z_hi):
    """The fog between z_lo and z_hi as one thin layer (Beer-Lambert: exact for any cut)."""
    f = (z_hi - z_lo) / (Z1 - Z0)
    ap = -np.expm1(f * np.log1p(-a))
    scale = np.where(a > 0, ap / np.where(a > 0, a, 1.0), f)
    return np.concatenate([col * scale[..., None], ap[..., None]], axis=-1)


def test_volume_pieces_composite_back_to_the_sample_exactly():
    d, a, col, bg = _fog()
    want = np.concatenate([col, a[..., None]], -1) + (1 - a[..., None]) * bg   # the fog over the plane
    for tol in (0.05, 0.5, 100.0):
        s = deep.load_deep(d, camera=CAM, coc_tolerance=tol)
        assert s.coc_error <= tol
        np.testing.assert_allclose(s.composite(), want, rtol=0, atol=2e-7)      # float32 slices
    assert len(deep.load_deep(d, camera=CAM, coc_tolerance=100.0)) == 1


def test_a_point_inside_a_volume_sees_only_the_volume_in_front_of_it():
    """Fog over 2.5..4 m and an opaque point at 3 m in one pixel: the point is behind a third
    of the fog, whatever the slicing (the volume is cut at the point's depth)."""
    a, col, pt = 0.6, np.array([0.3, 0.2, 0.1]), np.array([0.1, 0.5, 0.9, 1.0])
    d = deep.DeepImage(1, 1, [2], [[*col, a], pt], [Z0, 3.0], [Z1, 3.0])
    front = _piece(np.array(a), col, Z0, 3.0)
    want = front + (1 - front[3]) * pt
    for tol in (0.05, 0.5, 100.0):
        s = deep.load_deep(d, camera=CAM, coc_tolerance=tol)
        np.testing.assert_allclose(s.composite()[0, 0], want, rtol=0, atol=1e-7)


def _piece_of(col, a, z0, z1, lo, hi):
    ap = 1 - (1 - a) ** ((hi - lo) / (z1 - z0))
    return np.r_[col * ap, ap]


def test_overlapping_volumes_are_one_medium_where_they_overlap():
    """Fog A over 2..4 m and fog B over 3..5 m in one pixel.  The truth: both cut into 400 thin
    layers each, interleaved in depth (A then B within each step); the deep scene must match
    it (the mean of both orders, whose first-order errors cancel), where over of the pieces
    that overlap would miss by more than 1e-2."""
    ca, cb = np.array([0.6, 0.1, 0.1]), np.array([0.1, 0.1, 0.7])
    aa, ab = 0.7, 0.5
    d = deep.DeepImage(1, 1, [2], [[*ca * aa, aa], [*cb * ab, ab]], [2.0, 3.0], [4.0, 5.0])

    def thin(first_b):
        m = 400
        out, T = np.zeros(4), 1.0
        for i in range(3 * m):                   # steps of (5 - 2) / (3 m) m from 2 m to 5 m
            z = 2.0 + (i + 0.5) / m
            pieces = []
            for col, a, z0, z1 in ((ca, aa, 2.0, 4.0), (cb, ab, 3.0, 5.0)):
                if z0 < z < z1:
                    ap = 1 - (1 - a) ** (1.0 / m / (z1 - z0))
                    pieces.append(np.r_[col * ap, ap])
            for p in (pieces[::-1] if first_b else pieces):
                out, T = out + T * p, T * (1 - p[3])
        return out

    truth = 0.5 * (thin(False) + thin(True))       # the two orders' first-order errors cancel
    # what over of the coincident pieces (A's over B's, 3..4 m) would give instead
    pa = _piece_of(ca, aa, 2.0, 4.0, 3.0, 4.0)
    pb = _piece_of(cb, ab, 3.0, 5.0, 3.0, 4.0)
    front, back = _piece_of(ca, aa, 2.0, 4.0, 2.0, 3.0), _piece_of(cb, ab, 3.0, 5.0, 4.0, 5.0)
    over = front
    for p in (pa, pb, back):
        over = over + (1 - over[3]) * p
    assert np.abs(over - truth).max() > 1e-2
    for tol in (0.05, 0.5, 100.0):
        got = deep.load_deep(d, camera=CAM, coc_tolerance=tol).composite()[0, 0]
        np.testing.assert_allclose(got, truth, rtol=0, atol=2e-6)


@pytest.mark.parametrize("a1, a2", [(0.0, 0.0), (0.0, 0.5), (1.0, 0.5), (1.0, 1.0), (1e-12, 0.3)])
def test_coincident_volumes_merge_without_nan_at_the_extremes(a1, a2):
    """Two volumes over the same depths: emission only (alpha 0) adds, an opaque one wins (the
    mean of the opaque ones), a tiny alpha is continuous with alpha 0."""
    c1, c2 = np.array([0.2, 0.3, 0.4]), np.array([0.5, 0.1, 0.0])       # premultiplied colours
    d = deep.DeepImage(1, 1, [2], [[*c1, a1], [*c2, a2]], [2.0, 2.0], [3.0, 3.0])
    got = deep.load_deep(d, camera=CAM, coc_tolerance=100.0).composite()[0, 0].astype(np.float64)
    A = 1 - (1 - a1) * (1 - a2)
    if a1 == 1.0 or a2 == 1.0:
        op = [c for c, a in ((c1, a1), (c2, a2)) if a == 1.0]
        want = np.r_[np.mean(op, axis=0), 1.0]
    else:
        u = [-np.log1p(-a) for a in (a1, a2)]
        w = sum(c * (ui / a if a > 0 else 1.0) for c, a, ui in ((c1, a1, u[0]), (c2, a2, u[1])))
        want = np.r_[w * (A / sum(u) if sum(u) > 0 else 1.0), A]
    assert np.isfinite(got).all()
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)


@pytest.mark.parametrize("model", dc.MODELS)
def test_volume_renders_as_thin_layers_cut_at_the_slices(backend, model):
    """The fog given as 48 thin layers, cut also at the slice edges and each placed at its
    slice's radius, is the same input as the deep scene (Beer-Lambert pieces of the same
    extents, merged in focus as the scene merges equal-radius layers): every model renders
    it the same within the float tolerance."""
    d, a, col, bg = _fog()
    s = deep.load_deep(d, camera=CAM)
    z_edges = [float(CAM.depth_at_coc(c)) for c in s.coc_edges]
    cuts = np.unique(np.concatenate([np.linspace(Z0, Z1, 49), [z for z in z_edges if Z0 < z < Z1]]))
    layers = []
    for lo, hi in zip(cuts[:-1], cuts[1:]):
        c = CAM.coc(0.5 * (lo + hi))                  # the cuts keep each piece in one slice
        k = int(np.searchsorted(s.coc_edges, c, side="right")) - 1
        rep = next(r for r in s.cocs if s.coc_edges[k] <= r <= s.coc_edges[k + 1])
        layers.append(dc.Layer(_piece(a, col, lo, hi), coc=rep, name=f"t{len(layers)}"))
    layers.append(dc.Layer(bg, coc=s.cocs[-1], name="bg"))
    thin = dc.Scene(layers, camera=CAM)
    assert len(thin) == len(s) and len(layers) > 3 * len(s)
    want = dc.render(thin, model=model, backend=backend, **_options(model))
    got = dc.render(s, model=model, backend=backend, **_options(model))
    # the deep slices are float32: a float32 rounding of each pixel, whatever the backend
    assert rel_l2(got, want) <= max(REL_L2[backend], 1e-7)


@pytest.mark.parametrize("model", ["convolve", "mcb", "rpb"])
def test_volume_against_thin_layers_at_their_own_depths_converges_with_the_tolerance(model):
    """Against 64 thin layers at their true depths the only difference is the blur radius
    moved by up to coc_tolerance.  convolve, mcb and rpb give the same image for two layers
    at one radius as for their merge, so what is left is that quantisation.  Measured (max abs,
    radii 3.2-10.7 px): mcb 4.0e-4 at 0.5 px and 4.6e-6 at 0.05 px, rpb 2.1e-4 and 2.0e-6,
    convolve 1.4e-9 (one plane: float32 rounding only).  The test asks for at most 1e-3 of the
    image's range at 0.5 px and at least 4x less at 0.05 px (first order would be 10x).
    (coombs is left out: it is not the same for a plane split in two -- 4.1e-3 and 1.8e-4
    here -- so thin layers are another input to it; the test above covers it.)"""
    d, a, col, bg = _fog()
    cuts = np.linspace(Z0, Z1, 65)
    layers = [dc.Layer(_piece(a, col, lo, hi), depth=0.5 * (lo + hi), name=f"t{i}")
              for i, (lo, hi) in enumerate(zip(cuts[:-1], cuts[1:]))]
    thin = dc.Scene(layers + [dc.Layer(bg, depth=ZBG, name="bg")], camera=CAM)
    want = dc.render(thin, model=model, backend="numpy", **_options(model))
    errs = [float(np.abs(dc.render(deep.load_deep(d, camera=CAM, coc_tolerance=tol), model=model,
                                   backend="numpy", **_options(model)) - want).max()) for tol in (0.5, 0.05)]
    assert errs[0] <= 1e-3
    assert errs[1] <= errs[0] / 4 or errs[1] <= 1e-8


# ---------------------------------------------------------------------------
# the binning
# ---------------------------------------------------------------------------
def test_coc_edges_contract():
    """The slice edges deep binning uses (rgbd.coc_edges, shared with RGB-D slicing): the
    fewest equal slices of at most 2 tol from c_min to c_max."""
    for c_min, c_max, tol in ((-10.0, 20.0, 0.5), (3.0, 3.0, 0.5), (-1.0, 1.0, 1.0), (0.0, 7.3, 0.25)):
        edges = rgbd.coc_edges(c_min, c_max, tol)
        n = len(edges) - 1
        assert edges[0] == c_min and edges[-1] == c_max and n >= 1
        assert np.all(np.diff(edges) <= 2 * tol * (1 + 1e-12)) and np.all(np.diff(edges) >= 0)
        assert n == max(1, math.ceil((c_max - c_min) / (2 * tol)))   # n - 1 slices of 2 tol fall short
        assert (n - 1) * 2 * tol < (c_max - c_min) or n == 1
    assert len(rgbd.coc_edges(-10.0, 20.0, 0.5)) == 31
    with pytest.raises(ValueError, match="coc_tolerance"):
        rgbd.coc_edges(0.0, 1.0, 0.0)
    # the layers of a deep scene sit at the middles of these edges' slices
    d, *_ = _fog()
    s = deep.load_deep(d, camera=CAM, coc_tolerance=0.5)
    np.testing.assert_array_equal(s.coc_edges, rgbd.coc_edges(s.coc_edges[0], s.coc_edges[-1], 0.5))


def test_one_tolerance_default_and_the_old_names_warn(tmp_path):
    assert deep.DEFAULT_COC_TOLERANCE == rgbd.DEFAULT_COC_TOLERANCE == 0.5
    assert "DEFAULT_COC_TOLERANCE" in deep.__all__
    with pytest.warns(DeprecationWarning, match=r"deep\.frame_size is deprecated; use defocus_cl\.deep\.sliced_size"):
        assert deep.frame_size is deep.sliced_size
    with pytest.warns(DeprecationWarning, match=r"scenefile\.frame_size is deprecated; use defocus_cl\.scenefile\.scene_size"):
        assert dc.scenefile.frame_size is dc.scenefile.scene_size
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        deep.no_such_name


@pytest.mark.parametrize("tol", [0.5, 0.2, 2.0])
def test_binning_keeps_every_sample_within_the_tolerance(tol):
    """One sample per pixel of a 1-row image, at random depths (some at infinity, some volumes):
    every layer holding a pixel sits within tol of that sample's radii, and no more slices
    are made than equal slices of 2 tol need."""
    rng = np.random.default_rng(3)
    n = 400
    z = 1.0 / rng.uniform(0.0, 1.0 / 0.6, n)          # 0.6 m .. inf
    z[:5] = np.inf
    zb = z.copy()
    vol = np.arange(n) % 7 == 0
    zb[vol] = z[vol] * rng.uniform(1.0, 1.6, vol.sum())
    rgba = np.zeros((n, 4))
    rgba[:, 3] = rng.uniform(0.2, 1.0, n)
    rgba[:, :3] = rgba[:, 3:] * rng.uniform(0, 1, (n, 3))
    d = deep.DeepImage(1, n, np.ones(n), rgba, z, zb)
    s = deep.load_deep(d, camera=CAM, coc_tolerance=tol)
    cf, cb = CAM.coc_scale * (1 / CAM.focus_distance - 1 / z), CAM.coc_scale * (1 / CAM.focus_distance - 1 / zb)
    held = np.stack([lay.rgba[0, :, 3] > 0 for lay in s.layers])          # (layers, pixels)
    cocs = np.asarray(s.cocs)[:, None]
    assert held.any(axis=0).all()
    assert np.all(~held | ((cocs >= cf - tol - 1e-9) & (cocs <= cb + tol + 1e-9)))
    points = ~vol
    assert np.all(held[:, points].sum(axis=0) == 1)                      # a point sample: one layer
    assert len(s) <= max(1, math.ceil((cb.max() - cf.min()) / (2 * tol)))
    assert s.coc_error <= tol
    assert deep.sliced_size(d, camera=CAM, coc_tolerance=tol) == (1, n, len(s))   # counted, not built
    np.testing.assert_allclose(s.composite()[0], rgba.astype(np.float32), rtol=0, atol=1e-6)


def test_z_scale_reads_other_units():
    d, *_ = _fog()
    cm = dataclasses.replace(d, z=d.z * 100, zback=d.zback * 100)
    a, b = deep.load_deep(d, camera=CAM), deep.load_deep(cm, camera=CAM, z_scale=0.01)
    np.testing.assert_allclose(b.cocs, a.cocs, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.composite(), a.composite(), rtol=0, atol=1e-7)
    with pytest.raises(ValueError, match="z_scale"):
        deep.load_deep(d, camera=CAM, z_scale=0)


def test_refocus_slices_again_for_the_new_camera():
    d, *_ = _fog()
    s = deep.load_deep(d, camera=CAM)
    wide = s.with_camera(CAM.with_f_number(0.5))      # 4x the radii: more slices, same tolerance
    assert isinstance(wide, deep.DeepScene) and len(wide) > len(s) and wide.coc_error <= 0.5
    far = s.with_camera(CAM.with_focus(ZBG))
    assert far.cocs[-1] == pytest.approx(0.0, abs=1e-12)


# ---------------------------------------------------------------------------
# entry points: load_scene, TOML, CLI
# ---------------------------------------------------------------------------
def test_load_scene_and_cli_read_a_deep_exr(tmp_path, capsys):
    from defocus_cl import cli
    scene = _layered(np.random.default_rng(4))
    path = deep.write_deep_exr(tmp_path / "shot.exr", scene)
    sf = load_scene(path)
    assert isinstance(sf.scene, deep.DeepScene) and len(sf.scene) == 3
    assert dc.scenefile.scene_size(path) == (H, W, 3) == deep.sliced_size(path)
    out = tmp_path / "out.exr"
    assert cli.main(["render", str(path), "-o", str(out), "--backend", "numpy", "--model", "mcb"]) == 0
    want = dc.render(scene, model="mcb", backend="numpy")
    np.testing.assert_allclose(dio.read_image(out), want, rtol=0, atol=1e-6)
    capsys.readouterr()


def test_sliced_size_then_load_reads_the_file_once_and_a_changed_file_again(tmp_path, monkeypatch):
    path = deep.write_deep_exr(tmp_path / "shot.exr", _layered(np.random.default_rng(6)))
    reads = []
    real = deep.read_deep_exr
    monkeypatch.setattr(deep, "read_deep_exr", lambda p, **kw: reads.append(p) or real(p, **kw))
    assert deep.sliced_size(path)[2] == len(deep.load_deep(path)) == 3
    assert len(reads) == 1 and len(deep._READ) == 0     # the load took the samples: nothing held
    deep.sliced_size(path)
    d, *_ = _fog()
    deep.write_deep_exr(path, dataclasses.replace(d, attributes={
        f"defocus_cl:{a}": float(getattr(CAM, a)) for a in ("focal_length", "f_number", "focus_distance",
                                                            "pixel_pitch")}))
    assert len(deep.load_deep(path)) == len(deep.load_deep(d, camera=CAM)) and len(reads) == 3


def test_toml_deep_table_takes_the_camera_and_tolerance(tmp_path):
    d, *_ = _fog()
    deep.write_deep_exr(tmp_path / "fog.exr", d)      # no camera in this file
    (tmp_path / "s.toml").write_text(
        "[camera]\nfocal_length = 0.05\nf_number = 2.0\nfocus_distance = 2.0\npixel_pitch = 2e-5\n"
        "[defaults]\nmodel = \"rpb\"\n[deep]\nimage = \"fog.exr\"\ncoc_tolerance = 0.25\n")
    sf = load_scene(tmp_path / "s.toml")
    assert sf.defaults == {"model": "rpb"} and sf.scene.coc_tolerance == 0.25 and sf.camera == CAM
    assert len(sf.scene) == len(deep.load_deep(d, camera=CAM, coc_tolerance=0.25))
    assert dc.scenefile.scene_size(tmp_path / "s.toml") == (H, W, len(sf.scene))
    (tmp_path / "bad.toml").write_text("[deep]\nimage = \"fog.exr\"\nfocus = 3\n")
    with pytest.raises(SceneFileError, match=r"bad.toml: unknown key 'focus' in \[deep\]"):
        load_scene(tmp_path / "bad.toml")
    (tmp_path / "both.toml").write_text("[deep]\nimage = \"fog.exr\"\n[[layers]]\nimage = \"fog.exr\"\ncoc = 1\n")
    with pytest.raises(SceneFileError, match=r"both.toml: give either \[deep\] or \[\[layers\]\], not both"):
        load_scene(tmp_path / "both.toml")
    (tmp_path / "gone.toml").write_text("[deep]\nimage = \"gone.exr\"\n")
    with pytest.raises(SceneFileError, match=r"gone.toml: \[deep\] image 'gone.exr': .*gone.exr: no such file"):
        load_scene(tmp_path / "gone.toml")
    (tmp_path / "nocam.toml").write_text("[deep]\nimage = \"fog.exr\"\n")
    with pytest.raises(SceneFileError, match=r"fog.exr: needs a camera"):
        load_scene(tmp_path / "nocam.toml")


# ---------------------------------------------------------------------------
# bad inputs
# ---------------------------------------------------------------------------
def _write_channels(path, names, z=2.0):
    n = H * W
    values = {c: np.full(n, z if c.startswith("Z") else 0.5, np.float32) for c in names}
    return dio.write_deep(path, H, W, np.ones(n), values)


@pytest.mark.parametrize("names, match", [
    (("R", "G", "B", "A"), "has no Z channel"),
    (("R", "G", "B", "Z"), "has no alpha channel A"),
    (("R", "G", "A", "Z"), "mismatched colour channels: has R, G but not B"),
    (("A", "Z"), "has no colour channels"),
    (("R", "G", "B", "AR", "AG", "AB", "Z"), "per-channel alpha AR, AG, AB is not supported"),
])
def test_missing_or_mismatched_channels_name_the_file(tmp_path, names, match):
    path = _write_channels(tmp_path / "bad.exr", names)
    with pytest.raises(deep.DeepFileError, match=match) as info:
        deep.load_deep(path, camera=CAM)
    assert "bad.exr" in str(info.value)


def test_a_flat_exr_is_not_deep(tmp_path):
    path = dio.write_image(tmp_path / "flat.exr", np.ones((4, 4, 4)))
    with pytest.raises(deep.DeepFileError, match=r"flat.exr: is not a deep image"):
        deep.load_deep(path, camera=CAM)
    assert not dio.is_deep(path)


def test_invalid_z_is_dropped_with_a_count_or_refused(tmp_path):
    d, *_ = _fog()
    d.z[[0, 2]] = [np.nan, -1.0]                      # pixel 0's and pixel 1's fog sample
    path = deep.write_deep_exr(tmp_path / "nan.exr", d)
    with pytest.warns(RuntimeWarning, match=r"nan.exr: 2 sample\(s\) with an invalid Z .*Z = nan") as got:
        s = deep.load_deep(path, camera=CAM)
    assert len(got) == 1 and got[0].filename == __file__   # one warning, pointing at the caller
    assert s.composite()[0, 0, 3] == pytest.approx(1.0)  # the plane behind is still there
    with pytest.raises(deep.DeepFileError, match=r"nan.exr: 2 sample\(s\) have an invalid Z .*x=0, y=0"):
        deep.load_deep(path, camera=CAM, invalid_z="raise")


def test_alpha_just_outside_the_unit_range_is_clamped_with_a_count():
    d, *_ = _fog()
    d.rgba[[1, 3], 3] = 1.0005                         # two opaque plane samples
    d.rgba[0, 3] = -1e-4                               # and a fog sample
    with pytest.warns(RuntimeWarning, match=r"3 sample alpha value\(s\) within 0.001 outside \[0, 1\] clamped"):
        s = deep.load_deep(d, camera=CAM)
    assert d.rgba[1, 3] == 1.0005                     # the caller's samples are left as they were
    a = s.composite()[..., 3]
    assert np.isfinite(s.composite()).all() and a.min() >= 0 and a.max() <= 1


def test_a_depth_near_the_lens_is_invalid_and_a_huge_radius_range_is_refused():
    d, *_ = _fog()
    d.z[0] = 1e-30                                     # a denormal-ish Z: c of about -1e32 px
    with pytest.warns(RuntimeWarning, match=r"1 sample\(s\) with an invalid Z .*focal length 0.05 m"):
        deep.load_deep(d, camera=CAM)
    # beyond f the radii lie in -R_A / p .. K / d_o (R_A / p, the aperture radius in px: 25 000 here)
    macro = dc.ThinLens(focal_length=0.05, f_number=1.0, focus_distance=2.0, pixel_pitch=1e-6)
    d, *_ = _fog()
    d.z[0] = 0.0501                                    # just beyond f: c of about -24 900 px
    with pytest.raises(deep.DeepFileError, match=r"blur radii span -249\d\d.* more than 10000 slices"):
        deep.load_deep(d, camera=macro)


def test_bad_zback_becomes_a_point_sample_with_a_warning():
    d, *_ = _fog()
    d.zback[0] = 1.0                                   # before Z
    with pytest.warns(RuntimeWarning, match=r"1 sample\(s\) with a ZBack .* point samples"):
        deep.load_deep(d, camera=CAM)


@pytest.mark.parametrize("change, match", [
    (lambda d: d.rgba.__setitem__((0, 3), np.nan), r"1 sample\(s\) have NaN/Inf alpha"),
    (lambda d: d.rgba.__setitem__((0, 3), 1.5), r"alpha must lie in \[0, 1\], got range"),
    (lambda d: d.rgba.__setitem__((1, 0), np.inf), r"1 sample\(s\) have NaN/Inf colour"),
    (lambda d: d.z.__setitem__(slice(None), np.nan), "has no valid samples"),
])
def test_bad_samples_raise_naming_the_source(change, match):
    d, *_ = _fog()
    d.source = "shot.exr"
    change(d)
    with pytest.raises(deep.DeepFileError, match=match) as info, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        deep.load_deep(d, camera=CAM)
    assert "shot.exr" in str(info.value)


def test_truncated_deep_file_names_the_file(tmp_path):
    d, *_ = _fog(8, 8)
    data = open(deep.write_deep_exr(tmp_path / "fog.exr", d), "rb").read()
    (tmp_path / "cut.exr").write_bytes(data[: len(data) // 2])
    with pytest.raises(dio.ImageIOError, match=r"cut.exr: cannot read deep samples"):
        deep.load_deep(tmp_path / "cut.exr", camera=CAM)
    with pytest.raises(SceneFileError, match=r"cut.exr: cannot read deep samples"):
        load_scene(tmp_path / "cut.exr")


def test_bad_arguments(tmp_path):
    d, *_ = _fog()
    for tol in (0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="coc_tolerance"):
            deep.load_deep(d, camera=CAM, coc_tolerance=tol)
    with pytest.raises(ValueError, match="invalid_z must be one of"):
        deep.load_deep(d, camera=CAM, invalid_z="zero")
    with pytest.raises(deep.DeepFileError, match="needs a camera"):
        deep.load_deep(d)
    with pytest.raises(SceneFileError, match="needs a camera"):
        load_scene(deep.write_deep_exr(tmp_path / "nocam.exr", d))
    beyond = dc.Scene([dc.Layer(np.ones((2, 2, 4)), coc=CAM.coc_scale / CAM.focus_distance + 1)], camera=CAM)
    with pytest.raises(ValueError, match="beyond the radius of a plane at infinity"):
        deep.write_deep_exr(tmp_path / "x.exr", beyond)
    with pytest.raises(ValueError, match="needs a camera|no camera"):
        deep.write_deep_exr(tmp_path / "x.exr", dc.Scene([dc.Layer(np.ones((2, 2, 4)), coc=1.0)]))
    with pytest.raises(dio.ImageIOError, match="does not exist"):
        deep.write_deep_exr(tmp_path / "nowhere" / "x.exr", d)
    with pytest.raises(ValueError, match="must be written to an .exr"):
        deep.write_deep_exr(tmp_path / "x.png", d)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["nocam.exr"]   # no partial file left


def test_mutated_deep_files_load_or_raise_our_error(tmp_path):
    """Flipped bytes, truncations and overwritten runs of a small deep file (600 tried while
    writing this: no crash): each loads, or raises a DefocusError naming the file."""
    n = 64
    d = deep.DeepImage(8, 8, np.full(n, 2), np.tile([0.2, 0.1, 0.05, 0.4], (2 * n, 1)),
                       np.tile([2.0, 3.0], n), np.tile([2.5, 3.0], n))
    data = open(deep.write_deep_exr(tmp_path / "vol.exr", d), "rb").read()
    rng = np.random.default_rng(7)
    bad = tmp_path / "mutated.exr"
    for i in range(60):
        b = bytearray(data)
        if i % 3 == 0:
            for j in rng.integers(0, len(b), int(rng.integers(1, 8))):
                b[j] = int(rng.integers(0, 256))
        elif i % 3 == 1:
            b = b[:int(rng.integers(1, len(b)))]
        else:
            j = int(rng.integers(300, len(b)))
            b[j:j + 8] = rng.integers(0, 256, 8).astype(np.uint8).tobytes()
        bad.write_bytes(bytes(b))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                load_scene(bad) if i % 2 else deep.load_deep(bad, camera=CAM)
            except dc.DefocusError as exc:
                assert "mutated.exr" in str(exc)
