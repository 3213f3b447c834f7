"""The lens field (issue 23; docs/design.md §8): a tilted plane of focus and optical vignetting.

* the ray gather against an independent brute-force integration of the definitions, at the
  frame's centre and corners, both layers defocused;
* each convolution model's planned tiles against the same model with the exact kernel at every
  pixel (>= 45 dB), and ``auto`` against the converged ray gather (>= 40 dB), on both backends;
* the tilt: a surface built on the tilted plane of focus renders as its texture; the
  vignetting: the corner kernel keeps 0.391 of the disk (two unit disks one radius apart).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl.aperture import Disk
from defocus_cl.lens import LensField, vignette_footprint, window_terms
from defocus_cl.planner.field import FIELD_TOLERANCE, MIN_SPACING, kernel_at, tiling

from _support.lens_reference import brute_force_pixel, exact_model

LENS = dict(focal_length=0.05, f_number=1.4, focus_distance=2.0)
EFFECTS = {
    "tilt": dict(focus_tilt=(40.0, -50.0)),
    "vignetting": dict(vignetting=1.0),
    "both": dict(focus_tilt=(-30.0, 20.0), vignetting=0.7),
    # a gentle tilt about both axes: the disk's kernel blended in |c| between levels
    "gentle tilt": dict(focus_tilt=(3.0, -4.0)),
}


def psnr(a, b):
    return 10 * math.log10(1.0 / float(np.mean((np.asarray(a, np.float64) - b) ** 2)))


def _blocks(rng, h, w, cell=4):
    t = rng.random((h // cell + 1, w // cell + 1, 3))
    return np.kron(t, np.ones((cell, cell, 1)))[:h, :w]


def two_layers(rng, H, W, corners=True):
    """An opaque textured front card over a textured background (both defocused), with front
    patches in two corners so that the corners see both layers."""
    fg = np.zeros((H, W, 4))
    y0, y1, x0, x1 = H // 5, H - H // 5, W // 4, W - W // 4
    fg[y0:y1, x0:x1, :3] = 0.8 * _blocks(rng, y1 - y0, x1 - x0)
    fg[y0:y1, x0:x1, 3] = 1.0
    if corners:
        fg[:5, :5] = (0.7, 0.6, 0.5, 1.0)
        fg[-5:, -5:] = (0.2, 0.3, 0.4, 1.0)
    bg = np.ones((H, W, 4))
    bg[..., :3] = _blocks(rng, H, W)
    return fg, bg


def scene_of(effect, fg, bg, pitch):
    cam = dc.ThinLens(pixel_pitch=pitch, **LENS, **EFFECTS[effect])
    return dc.Scene([dc.Layer(fg, depth=1.6), dc.Layer(bg, depth=3.5)], camera=cam)


# ---------------------------------------------------------------------------------------
# the camera's parameters
# ---------------------------------------------------------------------------------------
def test_lens_parameters_are_checked_with_their_values():
    with pytest.raises(ValueError, match=r"vignetting must be >= 0 and < 2.*-0\.5"):
        dc.ThinLens(pixel_pitch=1e-5, **LENS, vignetting=-0.5)
    with pytest.raises(ValueError, match=r"vignetting .* got 2"):
        dc.ThinLens(pixel_pitch=1e-5, **LENS, vignetting=2)
    with pytest.raises(ValueError, match=r"focus_tilt\[1\] must lie strictly between -90 and 90 degrees, got 90"):
        dc.ThinLens(pixel_pitch=1e-5, **LENS, focus_tilt=(0, 90))
    with pytest.raises(ValueError, match="focus_tilt must be two angles"):
        dc.ThinLens(pixel_pitch=1e-5, **LENS, focus_tilt=3.0)
    with pytest.raises(ValueError, match="finite"):
        dc.ThinLens(pixel_pitch=1e-5, **LENS, focus_tilt=(float("nan"), 0))
    assert dc.ThinLens(pixel_pitch=1e-5, **LENS).field((10, 10)) is None


def test_a_tilt_that_puts_focus_behind_the_camera_is_refused_with_the_values():
    cam = dc.ThinLens(pixel_pitch=1e-5, **LENS, focus_tilt=(89.0, 0.0))
    with pytest.raises(ValueError, match=r"focus_tilt \(89\.0, 0\.0\) puts the plane of focus .* at pixel \(0, 0\) "
                                         r"of the 4000x4000 frame: 1/d_f = -?[0-9.]+"):
        cam.field((4000, 4000))
    layer = dc.Layer(np.ones((4000, 4000, 4), np.float32), depth=3.0)
    with pytest.raises(ValueError, match="puts the plane of focus"):
        dc.render(dc.Scene([layer], camera=cam), backend="numpy")


def test_a_tilt_needs_depths_and_names_the_layer_placed_by_coc():
    cam = dc.ThinLens(pixel_pitch=1e-5, **LENS, focus_tilt=(10.0, 0.0))
    img = np.ones((8, 8, 4))
    with pytest.raises(ValueError, match=r"layer 'card'.*coc=2\.0 px and has no depth.*tilted"):
        dc.Scene([dc.Layer(img, depth=3.0), dc.Layer(img, coc=2.0, name="card")], camera=cam)


def test_the_ramp_is_the_definition_of_the_tilted_plane():
    """``c = K (1/d_f - 1/z)`` with ``d_f = D / (1 + ((x - cx) tan ty + (y - cy) tan tx) p / d_i)``
    equals the layer's radius plus the field's ramp, at every corner and the centre."""
    H, W = 300, 400
    cam = dc.ThinLens(pixel_pitch=1e-5, **LENS, focus_tilt=(12.0, -7.0))
    f = cam.field((H, W))
    cx, cy = (W - 1) / 2, (H - 1) / 2
    tx, ty = (math.radians(t) for t in cam.focus_tilt)
    for z in (1.0, 2.5, 40.0):
        for X, Y in ((0, 0), (W - 1, 0), (0, H - 1), (W - 1, H - 1), (cx, cy), (17, 201)):
            d_f = cam.focus_distance / (1 + ((X - cx) * math.tan(ty) + (Y - cy) * math.tan(tx))
                                        * cam.pixel_pitch / cam.sensor_distance)
            want = cam.coc_scale * (1 / d_f - 1 / z)
            assert cam.coc(z) + float(f.ramp(X, Y)) == pytest.approx(want, rel=1e-12, abs=1e-12)
    # positive tx brings the bottom nearer: a far layer blurs less at the bottom than at the top
    down = dc.ThinLens(pixel_pitch=1e-5, **LENS, focus_tilt=(5.0, 0.0)).field((H, W))
    assert down.ramp(0, H - 1) > 0 > down.ramp(0, 0)


# ---------------------------------------------------------------------------------------
# the ray gather against brute force
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("effect", sorted(EFFECTS))
def test_ray_gather_matches_brute_force_at_the_centre_and_corners(effect, backend):
    rng = np.random.default_rng(7)
    H, W = 24, 32
    fg, bg = two_layers(rng, H, W)
    sc = scene_of(effect, fg, bg, 6e-5)
    assert all(abs(c) > 1.5 for c in sc.cocs)  # both layers defocused
    n = 20000
    out = dc.render(sc, model="rpb", backend=backend, samples=n)
    for X, Y in ((0, 0), (W - 1, 0), (0, H - 1), (W - 1, H - 1), (W // 2, H // 2)):
        want = brute_force_pixel([fg, bg], sc.cocs, sc.camera, X, Y, inside=lambda x, y: x * x + y * y <= 1.0, n=801)
        # measured: <= 2.2e-4 with 40000 samples (the spiral's error where the mask cuts it)
        assert np.abs(out[Y, X] - want).max() < 1.5e-3, (effect, X, Y, out[Y, X], want)


def test_squeezed_vignetted_rays_match_brute_force(backend):
    rng = np.random.default_rng(3)
    H, W = 24, 32
    fg, bg = two_layers(rng, H, W)
    sc = scene_of("both", fg, bg, 6e-5)
    ap = dc.Disk(squeeze=1.5)
    out = dc.render(sc, model="rpb", aperture=ap, backend=backend, samples=20000)
    for X, Y in ((0, 0), (W - 1, H - 1), (W // 2, H // 2)):
        want = brute_force_pixel([fg, bg], sc.cocs, sc.camera, X, Y, support=ap.support, n=801,
                                 inside=lambda x, y: x * x + (y / 1.5) ** 2 <= 1.0)
        assert np.abs(out[Y, X] - want).max() < 1.5e-3, (X, Y, out[Y, X], want)


def test_colour_aperture_rays_match_brute_force_under_the_field(backend):
    """A colour aperture (red disk wider than green, green than blue) under a tilt and vignetting:
    each channel's rays against a brute-force integration of that channel's own weights."""
    rng = np.random.default_rng(11)
    H, W = 24, 32
    fg, bg = two_layers(rng, H, W)
    sc = scene_of("both", fg, bg, 6e-5)
    n = 65
    yy, xx = np.mgrid[:n, :n] - (n - 1) / 2
    rr = np.hypot(xx, yy)
    img = np.stack([rr <= 32.0, rr <= 26.0, rr <= 20.0], axis=-1).astype(np.float64)
    ap = dc.ImageAperture(img, channels="rgb", radius=32.5)
    edges = (np.arange(n + 1) - n / 2) / 32.5    # the image's pixel edges in aperture units

    def weights(sx, sy):
        px = np.clip(np.searchsorted(edges, sx, side="right") - 1, 0, n - 1)
        py = np.clip(np.searchsorted(edges, sy, side="right") - 1, 0, n - 1)
        inside = (sx >= edges[0]) & (sx < edges[-1]) & (sy >= edges[0]) & (sy < edges[-1])
        return img[py, px] * inside[..., None]
    out = dc.render(sc, model="rpb", aperture=ap, backend=backend, samples=20000)
    for X, Y in ((0, 0), (W - 1, 0), (0, H - 1), (W - 1, H - 1), (W // 2, H // 2)):
        want = brute_force_pixel([fg, bg], sc.cocs, sc.camera, X, Y, support=ap.support, n=801,
                                 inside=lambda x, y: np.ones(x.shape, bool), channel_weights=weights)
        # measured: <= 3.6e-4 on both backends
        assert np.abs(out[Y, X] - want).max() < 1.5e-3, (X, Y, out[Y, X], want)


def test_field_gather_without_a_field_is_the_plain_gather(backend):
    rng = np.random.default_rng(1)
    fg, bg = two_layers(rng, 20, 24)
    be = dc.get_backend(backend)
    s, w = Disk().ray_samples(300)
    lay = [be.upload(fg), be.upload(bg)]
    plain = be.download(be.rpb(lay, [-3.0, 4.0], s, w, tile_size=8))
    field = be.download(be.rpb(lay, [-3.0, 4.0], s, w, tile_size=8, field=(0.0,) * 6))
    np.testing.assert_allclose(field, plain, atol=2e-6 if backend == "opencl" else 1e-12)


@pytest.mark.parametrize("terms", [(0.3, 0.05, -0.04, -0.5, -0.4, 0.02),
                                   # vignetting alone, and a tilt about the horizontal axis (with and
                                   # without vignetting): the flat path, a work-item's 4 pixels (one
                                   # row, one c) sharing taps
                                   (0.0, 0.0, 0.0, -0.6, -0.45, 0.025),
                                   (0.4, 0.0, -0.09, -0.6, -0.45, 0.025),
                                   (-0.2, 0.0, 0.07, 0.0, 0.0, 0.0),
                                   # a tilt about both axes: each of the 4 pixels has its own c; most
                                   # samples' crossings share a whole-pixel offset (one set of loads,
                                   # each pixel's own fractions), and where gx is steep most do not
                                   # (pixel by pixel)
                                   (0.3, 0.05, -0.04, 0.0, 0.0, 0.0),
                                   (-2.0, 0.3, 0.05, 0.0, 0.0, 0.0)],
                         ids=["tilt and vignetting", "flat", "row tilt and vignetting", "row tilt", "two-axis tilt",
                              "steep two-axis tilt"])
def test_opencl_field_gather_matches_numpy(opencl_backend, terms):
    rng = np.random.default_rng(2)
    fg, bg = two_layers(rng, 40, 48)
    s, w = Disk().ray_samples(2000)
    nb = dc.get_backend("numpy")
    ref = nb.rpb([fg, bg], [-3.0, 4.0], s, w, field=terms, tile_size=8)
    got = opencl_backend.download(opencl_backend.rpb([opencl_backend.upload(fg), opencl_backend.upload(bg)],
                                                     [-3.0, 4.0], s, w, field=terms, tile_size=8))
    # float32 positions: a sample on the vignetting disk's rim may fall either side
    assert np.abs(got - ref).max() < 2e-3
    assert float(np.mean(np.abs(got - ref))) < 2e-5


# ---------------------------------------------------------------------------------------
# the planned approximation
# ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def approx_case():
    rng = np.random.default_rng(0)
    fg, bg = two_layers(rng, 40, 56)
    return fg, bg


@pytest.mark.parametrize("model", ["coombs", "mcb", "convolve"])
@pytest.mark.parametrize("effect", ["tilt", "vignetting", "gentle tilt"])
def test_planned_tiles_are_within_45_db_of_the_exact_per_pixel_kernel(approx_case, model, effect, backend):
    fg, bg = approx_case
    sc = scene_of(effect, fg, bg, 4e-5)
    assert min(abs(c) for c in sc.cocs) > 2
    ref = exact_model(model, [fg, bg], sc.cocs, sc.camera.field(sc.shape), Disk(), dominant=sc.dominant_coc())
    got = dc.render(sc, model=model, backend=backend)
    p = dc.plan(sc, model=model, backend=backend)
    assert any(op.tiling is not None and not op.tiling.constant for op in p.ops)  # the tiles ran
    blended = [op for op in p.ops if getattr(op.tiling, "radius_levels", ())]
    assert bool(blended) == (effect == "gentle tilt")   # the level blend, where it is within its bound
    assert psnr(got, ref) >= 45.0, psnr(got, ref)


@pytest.mark.parametrize("effect", ["tilt", "vignetting", "both"])
def test_auto_is_within_40_db_of_the_converged_rays(approx_case, effect, backend):
    fg, bg = approx_case
    sc = scene_of(effect, fg, bg, 4e-5)
    truth = dc.render(sc, model="rpb", backend="opencl" if backend == "opencl" else "numpy", samples=8000)
    got = dc.render(sc, model="auto", backend=backend)
    assert dc.plan(sc, model="auto", backend=backend).model_counts["rpb"] > 0
    assert psnr(got, truth) >= 40.0, psnr(got, truth)


@pytest.mark.parametrize("effect", ["both", "gentle tilt"])
def test_passes_equal_one_pass_under_a_field(approx_case, effect, backend):
    fg, bg = approx_case
    sc = scene_of(effect, fg, bg, 4e-5)
    one = dc.render(sc, model="coombs", backend=backend)
    p = dc.plan(sc, model="coombs", backend=backend, max_pass=16)
    assert len(p.passes) > 4
    many = dc.execute(p, sc, backend)
    np.testing.assert_allclose(many, one, atol=2e-6 if backend == "opencl" else 1e-12)


def test_the_plan_shows_the_tiles_and_their_bound(approx_case):
    fg, bg = approx_case
    # a disk: its own kernel at every pixel, under a tilt and under vignetting; a polygon under a
    # tilt alone: levels in c
    p = dc.plan(scene_of("tilt", fg, bg, 4e-5), model="coombs", backend="numpy")
    assert "per-pixel disk kernel" in str(p)
    p = dc.plan(scene_of("tilt", fg, bg, 4e-5), model="coombs", backend="numpy", aperture="polygon")
    assert "radii from" in str(p) and "kernel L1 error <=" in str(p)
    p = dc.plan(scene_of("vignetting", fg, bg, 4e-5), model="coombs", backend="numpy")
    text = str(p)
    assert "lens field: vignetting 1" in text
    assert "per-pixel disk kernel" in text and "kernel L1 error <=" in text
    assert all(op.tiling.bound <= FIELD_TOLERANCE for op in p.ops if op.tiling)
    # a polygon has no per-pixel kernel: knots, each grid within the tolerance or as fine as
    # the planner goes (the bound then printed)
    p = dc.plan(scene_of("vignetting", fg, bg, 4e-5), model="coombs", backend="numpy", aperture="polygon")
    assert "knots" in str(p)
    assert all(op.tiling.bound <= FIELD_TOLERANCE or min(op.tiling.spacing) < 2 * MIN_SPACING
               for op in p.ops if op.tiling)


# ---------------------------------------------------------------------------------------
# the checks
# ---------------------------------------------------------------------------------------
def test_vignetting_one_keeps_0391_of_the_disk_at_a_corner():
    """At v = 1 a corner pixel's disk kernel, before renormalisation, is the lens-shaped
    intersection of two unit disks one radius apart: (2 pi / 3 - sqrt(3) / 2) / pi = 0.3910."""
    f = LensField((300, 400), vignetting=1.0)
    lens_area = (2 * math.pi / 3 - math.sqrt(3) / 2) / math.pi
    for c in (40.0, -40.0):
        fp = Disk().footprint(c)
        share = vignette_footprint(fp, c, f.shift(0, 0), 1.0, raw=True).sum()
        assert share == pytest.approx(0.391, abs=5e-4)
        assert share == pytest.approx(lens_area, rel=1e-4)
        # the passing set's centroid is o / 2 by symmetry, so the kernel's is c o / 2 = c u / 2 at
        # the corner (rho = 1, |o| = v R = 1): towards the frame's edge behind focus (c > 0)
        w = vignette_footprint(fp, c, f.shift(0, 0), 1.0).weights
        h = w.shape[0] // 2
        d = np.arange(-h, h + 1)
        mx, my = float((w.sum(axis=0) * d).sum()), float((w.sum(axis=1) * d).sum())
        ux, uy = -199.5 / math.hypot(199.5, 149.5), -149.5 / math.hypot(199.5, 149.5)
        assert mx == pytest.approx(c * ux / 2, rel=0.01) and my == pytest.approx(c * uy / 2, rel=0.01)
    # the centre of the frame sees the whole aperture
    assert vignette_footprint(Disk().footprint(40.0), 40.0, f.shift(199.5, 149.5), 1.0, raw=True).sum() \
        == pytest.approx(1.0, abs=1e-12)


def test_vignetting_moves_a_point_lights_blur_by_half_the_shift(backend):
    """The kernel (gather form) is centred at ``c o / 2``, ``o = v rho R u``; a point light's
    blur spot is its point reflection, so it moves by ``-c o / 2``: behind focus (c > 0) towards
    the frame's centre, in front of it towards the edge (docs/design.md §8)."""
    H, W = 256, 256
    img = np.zeros((H, W, 4))
    img[20, 20] = (1.0, 1.0, 1.0, 1.0)
    y, x = np.mgrid[:H, :W]
    for depth in (6.0, 1.1):
        lay = dc.Layer(img, depth=depth)
        plain = dc.Scene([lay], camera=dc.ThinLens(pixel_pitch=3e-5, **LENS))
        sc = dc.Scene([lay], camera=dc.ThinLens(pixel_pitch=3e-5, **LENS, vignetting=1.0))
        c = sc.cocs[0]
        assert abs(c) > 8
        base = dc.render(plain, model="coombs", backend=backend)[..., 0]
        spot = dc.render(sc, model="coombs", backend=backend)[..., 0]
        assert (spot > 1e-9).sum() < 0.8 * (base > 1e-9).sum()  # part of the aperture is cut
        f = sc.camera.field(sc.shape)
        ox, oy = f.shift(20, 20)
        mx, my = (spot * x).sum() / spot.sum() - 20, (spot * y).sum() / spot.sum() - 20
        # o changes by v / r_corner per pixel, so across the spot by a share 2 |c| v / r_corner
        tol = 2 * abs(c) * f.vignetting / f.corner_radius
        assert mx == pytest.approx(-c * ox / 2, rel=tol) and my == pytest.approx(-c * oy / 2, rel=tol), (c, mx, my)


def test_a_surface_on_the_tilted_plane_of_focus_renders_as_its_texture(backend):
    """Depth map from the 3-D geometry of the tilted plane of focus: every pixel's chief ray meets
    the plane at ``d_f(x, y)``.  ``Scene.from_depth`` slices in the tilted ``c``, which is 0
    everywhere: one slice in focus, and the render is the texture itself."""
    H, W = 48, 64
    rng = np.random.default_rng(5)
    photo = _blocks(rng, H, W, cell=3).astype(np.float32)
    fast = dict(focal_length=0.1, f_number=1.0, focus_distance=1.0, pixel_pitch=3e-5)
    cam = dc.ThinLens(**fast, focus_tilt=(-60.0, 70.0))
    cx, cy = (W - 1) / 2, (H - 1) / 2
    y, x = np.mgrid[:H, :W].astype(np.float64)
    tx, ty = (math.radians(t) for t in cam.focus_tilt)
    d_f = cam.focus_distance / (1 + ((x - cx) * math.tan(ty) + (y - cy) * math.tan(tx))
                                * cam.pixel_pitch / cam.sensor_distance)
    untilted = dc.ThinLens(**fast)
    assert np.ptp(untilted.coc(d_f)) > 8  # without the tilt the surface spans many radii
    sc = dc.Scene.from_depth(photo, d_f, camera=cam)
    assert sc.cocs == [0.0] and len(dc.Scene.from_depth(photo, d_f, camera=untilted).layers) > 4
    for model in ("coombs", "auto", "rpb", "mcb"):
        out = dc.render(sc, model=model, backend=backend)
        np.testing.assert_allclose(out[..., :3], photo, atol=2e-6 if backend == "opencl" else 1e-12,
                                   err_msg=model)
        np.testing.assert_allclose(out[..., 3], 1.0, atol=2e-6)
    flat = dc.render(dc.Scene.from_depth(photo, d_f, camera=untilted), model="coombs", backend=backend)
    assert np.abs(flat[..., :3] - photo).max() > 0.05  # the untilted lens blurs it


def test_kernel_at_is_the_plain_footprint_without_a_field_effect():
    f = LensField((50, 60), gx=0.0, gy=0.0, vignetting=0.0)
    assert np.array_equal(kernel_at(f, Disk(), "coombs", 5.0, 3, 4).weights, Disk().footprint(5.0).weights)
    assert window_terms(None, (0, 0)) == (0.0,) * 6
    t = tiling(f, Disk(), "coombs", 5.0, (0, 50, 0, 60))
    assert t.constant and t.bound == 0.0


def test_rgbd_slices_of_a_tilted_camera_hold_the_tilt_within_the_tolerance():
    """A fronto-parallel wall seen by a tilted camera: sliced in the tilted ``c``, each slice's
    ``c`` is within ``coc_tolerance`` of ``c(z) + ramp`` at every pixel it holds."""
    H, W = 40, 60
    photo = np.full((H, W, 3), 0.5, np.float32)
    fast = dict(focal_length=0.1, f_number=1.0, focus_distance=1.0, pixel_pitch=3e-5)
    cam = dc.ThinLens(**fast, focus_tilt=(20.0, 60.0))
    sc = dc.Scene.from_depth(photo, np.full((H, W), 1.05), camera=cam)
    f = cam.field((H, W))
    y, x = np.mgrid[:H, :W]
    want = cam.coc(1.05) + f.ramp(x, y)
    seen = np.zeros((H, W), bool)
    for lay, c in zip(sc.layers, sc.cocs):  # front to back: a pixel's own slice is the first opaque one
        assert lay.tilt_in_coc
        a = (lay.region((0, H, 0, W))[..., 3] > 0.5) & ~seen
        assert np.all(np.abs(want[a] - c) <= 0.5 + 1e-9)
        seen |= a
    assert seen.all() and len(sc.layers) > 3
    p = dc.plan(sc, model="coombs", backend="numpy")
    assert all(op.tiling is None for op in p.ops)  # the slices' radii are constant: no ramp again


def test_focus_through_three_points_solves_distance_and_tilt():
    """``focused_through`` inverts the definition: the plane through three points of a tilted
    plane gives back its distance and tilt; in line, or behind the lens, is refused."""
    H, W = 60, 80
    cam = dc.ThinLens(pixel_pitch=3e-5, focal_length=0.1, f_number=1.0, focus_distance=1.0,
                      focus_tilt=(-35.0, 50.0))
    cx, cy = (W - 1) / 2, (H - 1) / 2
    tx, ty = (math.radians(t) for t in cam.focus_tilt)

    def d_f(x, y):
        return cam.focus_distance / (1 + ((x - cx) * math.tan(ty) + (y - cy) * math.tan(tx))
                                     * cam.pixel_pitch / cam.sensor_distance)
    pts = [(3, 7, d_f(3, 7)), (70, 12, d_f(70, 12)), (40, 55, d_f(40, 55))]
    plain = dc.ThinLens(pixel_pitch=3e-5, focal_length=0.1, f_number=1.0, focus_distance=4.0)
    got = plain.focused_through(pts, (H, W))
    assert got.focus_distance == pytest.approx(1.0, rel=1e-9)
    assert got.focus_tilt == pytest.approx((-35.0, 50.0), abs=1e-7)
    with pytest.raises(ValueError, match="lie on one line"):
        plain.focused_through([(0, 0, 2.0), (10, 10, 3.0), (20, 20, 4.0)], (H, W))
    with pytest.raises(ValueError, match="must exceed the focal length"):
        plain.focused_through([(0, 0, 0.01), (79, 0, 0.01), (0, 59, 0.01)], (H, W))
    # from_depth's focus_at with three pixels: the tilted plane's surface comes out in focus
    y, x = np.mgrid[:H, :W].astype(np.float64)
    depth = d_f(x, y)
    photo = _blocks(np.random.default_rng(2), H, W, cell=3).astype(np.float32)
    sc = dc.Scene.from_depth(photo, depth, camera=plain, focus_at=((3, 7), (70, 12), (40, 55)))
    assert sc.camera.focus_tilt == pytest.approx((-35.0, 50.0), abs=1e-6) and sc.cocs == [0.0]
