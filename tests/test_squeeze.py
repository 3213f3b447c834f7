"""Anamorphic squeeze (issue 23): ``squeeze=s`` on ``Disk``, ``Polygon`` and ``ImageAperture``,
the kernel ``|c|`` wide and ``s |c|`` tall (docs/design.md §2, "Aperture").  The CLI flag and
the scene-file key are tested in test_cli.py and test_scene_file.py."""
from __future__ import annotations

import math
import re

import numpy as np
import pytest
from scipy import integrate

import defocus_cl as dc
from defocus_cl.aperture import SQUEEZE_RANGE, disk_coverage, disk_ray_coverage, get_aperture
from defocus_cl.aperture._spiral import _vogel
from defocus_cl.aperture.disk import _ellipse_taps

from conftest import assert_close, brute_convolve, require_module


def _soft_image():
    """A soft-edged, asymmetric aperture image (no two-level rim: each pixel a uniform square)."""
    y, x = np.mgrid[:9, :11]
    img = np.exp(-((x - 4.3) ** 2 / 8.0 + (y - 4.8) ** 2 / 5.0)) * (1.0 + 0.3 * (x > 5))
    img[img < 0.05] = 0.0
    return img


def _disk_image(n=33):
    """A rasterised (area-antialiased) disk: a two-level image, its rim pixels cut by edges."""
    return disk_coverage((n - 1) / 2.0, half=(n - 1) // 2)


MAKERS = {
    "disk": lambda **kw: dc.Disk(**kw),
    "polygon": lambda **kw: dc.Polygon(5, 0.3, **kw),
    "image": lambda **kw: dc.ImageAperture(_soft_image(), radius=4.0, **kw),
    "two-level image": lambda **kw: dc.ImageAperture(_disk_image(), **kw),
}


# ---------------------------------------------------------------------------
# the parameter
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("make", MAKERS.values(), ids=list(MAKERS))
@pytest.mark.parametrize("bad", [0.0, 0.2, 0.2499, 4.0001, 5, -2.0, math.nan, math.inf, -math.inf])
def test_a_squeeze_outside_the_range_is_refused_naming_it(make, bad):
    with pytest.raises(ValueError, match=r"squeeze must be a finite number in \[0\.25, 4\], got "
                                         + re.escape(repr(bad))):
        make(squeeze=bad)


@pytest.mark.parametrize("bad", ["2", True, None])
def test_a_squeeze_that_is_not_a_number_is_refused_naming_it(bad):
    with pytest.raises(TypeError, match=r"squeeze must be a real number"):
        dc.Disk(squeeze=bad)


def test_the_range_and_get_aperture():
    assert SQUEEZE_RANGE == (0.25, 4.0)
    for s in SQUEEZE_RANGE:   # both ends are taken
        for make in MAKERS.values():
            assert make(squeeze=s).squeeze == s
    ap = get_aperture("polygon:7", squeeze=3)
    assert isinstance(ap, dc.Polygon) and ap.blades == 7 and ap.squeeze == 3.0 and ap.support == 3.0
    disk = dc.Disk()
    assert get_aperture(disk, squeeze=1) is disk and get_aperture(disk) is disk
    tall = get_aperture(disk, squeeze=2.5)
    assert tall.squeeze == 2.5 and disk.squeeze == 1.0        # a copy: the given one is left as it is
    assert tall.with_squeeze(0.5).support == 1.0 and tall.support == 2.5
    with pytest.raises(ValueError, match=r"aperture 'gaussian' takes no squeeze .*got squeeze=2"):
        get_aperture("gaussian", squeeze=2)
    assert isinstance(get_aperture("gaussian", squeeze=1.0), dc.Gaussian)   # no squeeze: any aperture
    with pytest.raises(ValueError, match=r"squeeze must be a finite number in \[0\.25, 4\], got 9"):
        get_aperture("disk", squeeze=9)
    # the cache key and repr name the squeeze: kernels of different squeezes are not shared
    assert dc.Disk(squeeze=2).key() != dc.Disk().key() and "squeeze=2.0" in repr(dc.Disk(squeeze=2))
    assert "squeeze=0.5" in repr(dc.Polygon(squeeze=0.5)) and "squeeze=3.0" in repr(MAKERS["image"](squeeze=3))
    for make in MAKERS.values():
        a, b = make(), make(squeeze=2)
        assert a.key() != b.key() and b.footprint(3.0).weights.shape != a.footprint(3.0).weights.shape


@pytest.mark.parametrize("name", list(MAKERS))
def test_squeeze_one_is_the_unsqueezed_aperture_bit_for_bit(name):
    make = MAKERS[name]
    a, b, c = make(), make(squeeze=1), make(squeeze=1.0)
    assert a.key() == b.key() == c.key() and a.support == b.support == c.support
    for coc in (0.4, 1.5, -2.5, 6.3, -11.0):
        for x in (b, c):
            assert np.array_equal(a.footprint(coc).weights, x.footprint(coc).weights)
            assert np.array_equal(a.ray_footprint(coc).weights, x.ray_footprint(coc).weights)
    for n in (64, 301):
        for x in (b, c):
            for p, q in zip(a.ray_samples(n), x.ray_samples(n)):
                assert np.array_equal(p, q)
    if name == "disk":   # today's formulas themselves
        assert np.array_equal(a.samples(200)[0], _vogel(200))
        assert np.array_equal(disk_coverage(4.2), disk_coverage(4.2, squeeze=1.0))
    if name == "polygon":
        t = 0.3 + 2 * math.pi * np.arange(5) / 5
        assert np.array_equal(a.vertices(3.0), 3.0 * np.stack([np.cos(t), np.sin(t)], axis=1))


# ---------------------------------------------------------------------------
# coverage: exact areas of the squeezed shapes
# ---------------------------------------------------------------------------
def _supersampled(inside, h, n=200):
    """Each kernel pixel's area inside ``inside(x, y)`` by ``n x n`` midpoint supersampling."""
    u = (np.arange(n) + 0.5) / n - 0.5
    d = np.arange(-h, h + 1, dtype=np.float64)
    xs = (d[:, None] + u[None, :]).ravel()
    out = np.empty((2 * h + 1, 2 * h + 1))
    for j, dy in enumerate(d):
        X, Y = np.meshgrid(xs, dy + u)
        out[j] = inside(X, Y).reshape(n, 2 * h + 1, n).mean(axis=(0, 2))
    return out


@pytest.mark.parametrize("r,s", [(3.3, 2.0), (2.7, 0.5), (2.2, 4.0), (6.1, 0.25), (1.2, 3.0)])
def test_squeezed_disk_coverage_is_the_ellipse_area_of_each_pixel(r, s):
    cov = disk_coverage(r, squeeze=s)
    h = cov.shape[0] // 2
    assert h == int(math.floor(max(1.0, s) * r + 0.5))
    brute = _supersampled(lambda x, y: x * x + (y / s) ** 2 <= r * r, h)
    assert np.abs(cov - brute).max() < 1e-3
    assert cov.sum() == pytest.approx(math.pi * r * r * s, rel=1e-12)     # s times the disk's area: not kept
    # exact ones and zeros (the span structure): a pixel at 1 (0) is wholly inside (outside)
    assert np.all(brute[cov == 1.0] == 1.0) and np.all(brute[cov == 0.0] == 0.0)
    assert np.count_nonzero(cov == 1.0) > 0.5 * math.pi * r * r * s - 4 * (1 + s) * r
    fp = dc.Disk(squeeze=s).footprint(-r)     # the ellipse is its own point reflection
    np.testing.assert_array_equal(fp.weights, dc.Disk(squeeze=s).footprint(r).weights)
    assert fp.weights.sum() == pytest.approx(1.0, abs=1e-14) and fp.kind == "spans"


@pytest.mark.parametrize("c", [3.7, -3.7])
@pytest.mark.parametrize("s", [2.0, 0.5])
def test_squeezed_polygon_coverage_is_its_stretched_vertices_clipped(c, s):
    ap = dc.Polygon(5, 0.3, squeeze=s)
    unit = dc.Polygon(5, 0.3).vertices(c)          # the unsqueezed polygon at c (reflected for c < 0)
    np.testing.assert_array_equal(ap.vertices(c), unit * [1.0, s])
    k = ap.coverage(c)
    h = k.shape[0] // 2
    assert h == int(math.floor(max(1.0, s) * abs(c) + 0.5))

    def inside(x, y):  # (x, y / s) in the unsqueezed polygon (convex, either orientation)
        ok_pos = np.ones(x.shape, bool)
        ok_neg = np.ones(x.shape, bool)
        for i in range(5):
            (ax, ay), (bx, by) = unit[i], unit[(i + 1) % 5]
            cr = (bx - ax) * (y / s - ay) - (by - ay) * (x - ax)
            ok_pos &= cr >= 0
            ok_neg &= cr <= 0
        return ok_pos | ok_neg
    brute = _supersampled(inside, h)
    assert np.abs(k - brute).max() < 1e-3
    assert np.all(brute[k == 1.0] == 1.0) and np.all(brute[k == 0.0] == 0.0)
    # gather form: the kernel at -c is the point reflection of the one at c, as without squeeze
    np.testing.assert_allclose(ap.footprint(-c).weights, ap.footprint(c).weights[::-1, ::-1], atol=1e-15)


@pytest.mark.parametrize("c", [3.5, -5.25])
@pytest.mark.parametrize("s", [2.0, 3.0])
def test_squeezed_image_is_the_image_stretched_vertically(c, s):
    """A soft image (each pixel a uniform square) squeezed by an integer ``s`` is the image
    with every row repeated ``s`` times, in both kernels; the samples are its samples with
    ``y`` times ``s``."""
    img = _soft_image()
    ap = dc.ImageAperture(img, radius=4.0, squeeze=s)
    tall = dc.ImageAperture(np.repeat(img, int(s), axis=0), radius=4.0)
    for a, b in ((ap.footprint(c), tall.footprint(c)), (ap.ray_footprint(c), tall.ray_footprint(c))):
        n = max(a.half, b.half)
        pa, pb = (np.pad(f.weights, n - f.half) for f in (a, b))
        np.testing.assert_allclose(pa, pb, rtol=0, atol=1e-15)
    assert ap.support == pytest.approx(s * dc.ImageAperture(img, radius=4.0).support, rel=1e-15)
    p, w = ap.ray_samples(500)
    q, v = dc.ImageAperture(img, radius=4.0).ray_samples(500)
    np.testing.assert_array_equal(w, v)
    np.testing.assert_array_equal(p, q * [1.0, s])
    # a two-level shape stretched keeps its exact area and its single-span rows
    fp = dc.ImageAperture(_disk_image(), squeeze=s).footprint(c)
    assert fp.weights.shape[0] >= 2 * int(s * abs(c)) + 1 and abs(fp.weights.sum() - 1) < 1e-14


# ---------------------------------------------------------------------------
# the ray kernel: what the rays converge to
# ---------------------------------------------------------------------------
def _tent_cdf(t):
    return 0.0 if t <= -1 else (0.5 * (t + 1) ** 2 if t <= 0 else (1 - 0.5 * (1 - t) ** 2 if t <= 1 else 1.0))


def _ellipse_tap(dx, dy, r, s):
    """``int 1_E(u) tent(u_x - dx) tent(u_y - dy) du`` by adaptive quadrature over ``u_x``, in
    the image's own coordinates (the column's tent integral in closed form)."""
    def column(u):
        hh = s * math.sqrt(max(r * r - u * u, 0.0))
        return _tent_cdf(hh - dy) - _tent_cdf(-hh - dy)
    lo, hi = max(dx - 1, -r), min(dx + 1, r)
    if lo >= hi:
        return 0.0
    pts = [dx] + [g * math.sqrt(r * r - ((dy + e) / s) ** 2) for e in (-1, 0, 1) for g in (-1, 1)
                  if r * r > ((dy + e) / s) ** 2]
    pts = sorted(p for p in pts if lo < p < hi)
    return integrate.quad(lambda u: max(0.0, 1 - abs(u - dx)) * column(u), lo, hi, points=pts or None,
                          epsabs=1e-14, epsrel=1e-13, limit=400)[0]


@pytest.mark.parametrize("r,s", [(2.6, 2.0), (7.5, 0.5), (20.0, 4.0), (1.0, 0.25), (0.3, 4.0)])
def test_squeezed_disk_ray_footprint_is_the_ellipse_smoothed_by_the_tent(r, s):
    ap = dc.Disk(squeeze=s)
    assert ap.ray_footprint_exact
    fp = ap.ray_footprint(r)
    k = fp.weights * (math.pi * r * r * s)   # un-normalised: the integral itself
    assert abs(fp.weights.sum() - 1) < 1e-13 and fp.kind == "spans"
    h = fp.half
    rng = np.random.default_rng(3)
    taps = [(dx, dy) for dy in range(-h, h + 1) for dx in range(-h, h + 1) if 0 < k[dy + h, dx + h] < 1]
    pick = [taps[i] for i in rng.choice(len(taps), min(len(taps), 40), replace=False)] + [(0, 0), (h, 0), (0, h)]
    worst = max(abs(_ellipse_tap(dx, dy, r, s) - k[dy + h, dx + h]) for dx, dy in pick)
    assert worst < 1e-10, worst


def test_the_squeezed_path_is_the_closed_form_at_squeeze_one():
    """Two independent computations of the disk's ray kernel agree: the closed form (second
    differences of the corner moment) and the squeezed path's quadrature, at ``s = 1``."""
    for r in (0.3, 1.0, 2.6, 7.5):
        k = disk_ray_coverage(r)
        h = k.shape[0] // 2
        X, Y = np.meshgrid(np.arange(-h, h + 1.0), np.arange(-h, h + 1.0))
        part = (k > 0) & (k < 1)
        np.testing.assert_allclose(_ellipse_taps(X[part], Y[part], r, 1.0), k[part], rtol=0, atol=1e-12)


def test_rays_converge_to_the_squeezed_ray_footprint():
    rng = np.random.default_rng(9)
    img = rng.random((44, 36, 4))
    img[..., 3] = 1.0
    ap = dc.Disk(squeeze=2.0)
    rays = dc.render(dc.Scene([dc.Layer(img, coc=3.1)]), model="rpb", aperture=ap, samples=8192, backend="numpy")
    be = dc.get_backend("numpy")
    conv, area = be.convolve(img, ap.ray_footprint(3.1)), be.convolve(img, ap.footprint(3.1))
    m = 9
    err_ray = np.abs(rays - conv)[m:-m, m:-m].max()
    err_area = np.abs(rays - area)[m:-m, m:-m].max()
    assert err_ray < 3e-4 and err_ray < err_area / 10, (err_ray, err_area)
    # the polygon's ray kernel is its (squeezed) area kernel, as without squeeze
    poly = dc.Polygon(6, squeeze=2.0)
    assert not poly.ray_footprint_exact
    assert np.array_equal(poly.ray_footprint(-3.1).weights, poly.footprint(-3.1).weights)


# ---------------------------------------------------------------------------
# rendered: a point light becomes an ellipse twice as tall as wide
# ---------------------------------------------------------------------------
H, W, SPOT_COC = 100, 60, 20.0


def _point_light_scene(background):
    light = np.zeros((H, W, 4))
    light[H // 2, W // 2] = 1.0
    layers = [dc.Layer(light, coc=-SPOT_COC)]
    if background == "opaque":   # black, opaque and defocused: auto traces rays around the light
        bg = np.zeros((H, W, 4))
        bg[..., 3] = 1.0
        layers.append(dc.Layer(bg, coc=4.0))
    return dc.Scene(layers)


def _spread(img):
    """Standard deviations (vertical, horizontal) of the red channel about its centroid."""
    w = np.asarray(img, np.float64)[..., 0]
    y, x = np.mgrid[:w.shape[0], :w.shape[1]]
    m = w.sum()
    cy, cx = (w * y).sum() / m, (w * x).sum() / m
    return math.sqrt((w * (y - cy) ** 2).sum() / m), math.sqrt((w * (x - cx) ** 2).sum() / m)


@pytest.mark.parametrize("background", ["opaque", "empty"])
@pytest.mark.parametrize("model", ["coombs", "rpb", "auto"])
def test_a_point_light_blurs_to_an_ellipse_twice_as_tall_as_wide(backend, model, background):
    """The Done-when test: squeeze 2 at |c| = 20 gives a spot whose vertical extent is twice
    its horizontal one within 2 %; its horizontal radius is |c| (a uniform ellipse of radii
    a, b has standard deviations a/2, b/2)."""
    out = dc.render(_point_light_scene(background), model=model, aperture=dc.Disk(squeeze=2), samples=1024,
                    backend=backend)
    out = np.asarray(out, np.float64)
    rgb = out[..., :3]
    assert np.all(rgb[0] == 0) and np.all(rgb[-1] == 0) and np.all(rgb[:, 0] == 0)   # the frame holds it
    sy, sx = _spread(out)
    ratio = sy / sx
    print(f"\nsqueeze 2, |c| = 20, {model}, {background} background, {backend}: vertical/horizontal {ratio:.5f} "
          f"(radii {2 * sx:.3f} x {2 * sy:.3f} px)")
    assert abs(ratio / 2.0 - 1.0) < 0.02, ratio
    assert abs(2 * sx / SPOT_COC - 1.0) < 0.02 and abs(2 * sy / (2 * SPOT_COC) - 1.0) < 0.02, (sx, sy)
    assert abs(out[..., 0].sum() - 1.0) < 1e-5     # normalised: the light's energy is kept


# ---------------------------------------------------------------------------
# the planner's reach follows the support
# ---------------------------------------------------------------------------
def _patch_scene(coc=8.0):
    rng = np.random.default_rng(2)
    img = np.zeros((110, 40, 4))
    img[52:58, 17:23] = rng.random((6, 6, 4))
    img[52:58, 17:23, 3] = 1.0
    return dc.Scene([dc.Layer(img, coc=coc)]), img


@pytest.mark.parametrize("model", ["coombs", "auto"])
def test_the_crops_do_not_cut_a_tall_kernel(backend, model):
    """Squeeze 4 at |c| = 8: the kernel reaches 32 px up and down, four times its width; the
    planner crops each layer to its content grown by ``support * |c|`` (support 4), so the
    render is the plain convolution of the whole frame."""
    sc, img = _patch_scene()
    ap = dc.Disk(squeeze=4)
    assert ap.support == 4.0 and ap.reach(8.0) == 33
    out = np.asarray(dc.render(sc, model=model, aperture=ap, backend=backend), np.float64)
    fp = ap.footprint(8.0) if model == "coombs" else ap.ray_footprint(8.0)
    want = brute_convolve(img, fp)
    assert_close(out, want, backend, what=f"squeeze 4 {model}")
    rows = np.nonzero(out[..., 3].max(axis=1) > 1e-3)[0]
    assert rows[0] < 52 - 28 and rows[-1] > 57 + 28   # the light lands far beyond |c| = 8 vertically


def test_the_ray_crops_do_not_cut_a_tall_kernel():
    """The same with the rays: the patch in front of a defocused opaque background, where
    ``auto`` traces rays.  ``rpb`` cropped and culled as the planner does equals it uncropped
    (``optimise=False``); ``auto`` (whose shortcut estimators only ``optimise`` turns on) meets
    the ray-traced reference everywhere, also where only the tall kernel reaches."""
    sc, img = _patch_scene(coc=-8.0)
    bg = np.zeros(sc.shape + (4,))
    bg[..., 1] = 0.5
    bg[..., 3] = 1.0
    sc = dc.Scene([sc.layers[0], dc.Layer(bg, coc=2.0)])
    ap = dc.Disk(squeeze=4)
    cropped = dc.render(sc, model="rpb", aperture=ap, samples=512, backend="numpy")
    whole = dc.execute(dc.plan(sc, model="rpb", aperture=ap, samples=512, backend="numpy", optimise=False), sc)
    assert np.abs(cropped - whole).max() <= 1e-12
    rows = np.nonzero(whole[..., 0].max(axis=1) > 1e-3)[0]   # red: the patch's light alone
    assert rows[0] < 52 - 28 and rows[-1] > 57 + 28
    far = np.r_[:52 - 10, 58 + 10:sc.height]                  # rows only a kernel taller than |c| reaches
    auto = dc.render(sc, model="auto", aperture=ap, samples=512, backend="numpy")
    assert np.abs(auto - whole).max() < 1e-2      # the sampling noise of 512 samples
    assert abs(auto[far, :, 0].sum() / whole[far, :, 0].sum() - 1) < 0.02   # a cut would leave 0 there


# ---------------------------------------------------------------------------
# fitting with a squeezed aperture
# ---------------------------------------------------------------------------
def test_fit_takes_the_squeeze_and_the_fitted_scene_file_keeps_it(tmp_path):
    require_module("OpenImageIO")
    from defocus_cl import io as dio
    from defocus_cl.fitting import write_fitted_scene
    from defocus_cl.scenefile import load_scene
    rng = np.random.default_rng(1)
    bg = np.ones((40, 40, 4))
    bg[..., :3] = rng.random((40, 40, 3))
    truth = dc.Scene([dc.Layer(bg, coc=3.0)])
    photo = dc.render(truth, model="auto", aperture=dc.Disk(squeeze=2), backend="numpy")
    r = dc.fit(dc.Scene([dc.Layer(bg, coc=1.0)]), photo, backend="numpy", squeeze=2, max_radius=8.0)
    assert r.squeeze == 2.0 and round(r.radii[0], 2) == 3.0 and "aperture disk (squeeze 2)" in r.summary()
    with pytest.raises(ValueError, match="takes no squeeze"):
        dc.fit(truth, photo, aperture="gaussian", squeeze=2, backend="numpy")
    dio.write_image(tmp_path / "bg.exr", bg.astype(np.float32))
    (tmp_path / "s.toml").write_text('[defaults]\nsqueeze = 3.0\n[[layers]]\nimage = "bg.exr"\ncoc = 1.0\n')
    write_fitted_scene(r, tmp_path / "s.toml", tmp_path / "fit.toml")
    assert load_scene(tmp_path / "fit.toml").defaults["squeeze"] == 2.0   # the fit's, not the source's
    write_fitted_scene(r, tmp_path / "s.toml", tmp_path / "fit.exr")
    assert load_scene(tmp_path / "fit.exr").defaults["squeeze"] == 2.0
