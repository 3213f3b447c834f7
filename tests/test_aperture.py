"""Apertures: exact-area kernels, their fast-path structure, and ray samples
(docs/design.md §2 "Aperture"; docs/guarantees.md, hard cases "Convolution")."""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy import integrate

import defocus_cl as dc
from defocus_cl.aperture import Aperture, Disk, Footprint, disk_coverage

from conftest import REL_L2, assert_close, rel_l2

SUBPIXEL_RADII = [1e-6, 0.0625, 0.3, 0.5, 0.999, 1.0, 1.001, math.sqrt(2) - 1e-6, math.sqrt(2), math.sqrt(2) + 1e-6]


def embed(k, n):
    """Centre kernel ``k`` (odd size) in an ``n x n`` zero array."""
    out = np.zeros((n, n))
    o = (n - k.shape[0]) // 2
    out[o:o + k.shape[0], o:o + k.shape[1]] = k
    return out


def pixel_area_in_disk(dx, dy, r):
    """Area of the unit pixel centred at (dx, dy) inside the disk of radius r, by 1-D quadrature."""
    x0, x1, y0, y1 = dx - 0.5, dx + 0.5, dy - 0.5, dy + 0.5
    a, b = max(x0, -r), min(x1, r)
    if a >= b:
        return 0.0

    def chord(x):
        h = math.sqrt(max(r * r - x * x, 0.0))
        return max(0.0, min(y1, h) - max(y0, -h))

    pts = [p for p in (-r, r, -math.sqrt(max(r * r - y0 * y0, 0)), math.sqrt(max(r * r - y0 * y0, 0)),
                       -math.sqrt(max(r * r - y1 * y1, 0)), math.sqrt(max(r * r - y1 * y1, 0))) if a < p < b]
    val, _ = integrate.quad(chord, a, b, points=pts or None, epsabs=1e-13, epsrel=1e-12, limit=200)
    return val


# ---------------------------------------------------------------------------
# disk
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("r", [0.3, 0.75, 1.0, 2.5, 4.7])
def test_disk_coverage_is_exact_area(r):
    cov = disk_coverage(r)
    h = cov.shape[0] // 2
    exact = np.array([[pixel_area_in_disk(dx, dy, r) for dx in range(-h, h + 1)] for dy in range(-h, h + 1)])
    np.testing.assert_allclose(cov, exact, rtol=0, atol=1e-10)
    assert cov.sum() == pytest.approx(math.pi * r * r, rel=1e-12)       # the pieces add up to the disk
    k = dc.Disk().kernel(r)
    np.testing.assert_allclose(embed(k, cov.shape[0]), exact / exact.sum(), rtol=0, atol=1e-10)


def test_disk_coverage_exact_zeros_and_ones():
    cov = disk_coverage(6.3)
    h = cov.shape[0] // 2
    d = np.arange(-h, h + 1)
    X, Y = np.meshgrid(d, d)
    inside = (np.abs(X) + 0.5) ** 2 + (np.abs(Y) + 0.5) ** 2 <= 6.3 ** 2
    outside = np.maximum(np.abs(X) - 0.5, 0) ** 2 + np.maximum(np.abs(Y) - 0.5, 0) ** 2 >= 6.3 ** 2
    assert np.all(cov[inside] == 1.0) and np.all(cov[outside] == 0.0)
    assert np.all((cov >= 0) & (cov <= 1))


@pytest.mark.parametrize("r", [0.7, 1.5, 3.2, 9.9, 17.0, 40.5])
def test_kernels_sum_to_one_in_float64(r):
    for ap in (dc.Disk(), dc.Gaussian(), dc.Polygon(6), dc.Polygon(5, rotation=0.3)):
        k = ap.kernel(r)
        assert k.dtype == np.float64 and k.shape[0] == k.shape[1] and k.shape[0] % 2 == 1
        assert abs(k.sum() - 1.0) <= 4e-15, (ap, r, k.sum() - 1.0)
        assert np.all(k >= 0)
        assert math.fsum(k.astype(np.float32).astype(np.float64).ravel()) <= 1 + 1e-6   # float32 copy cannot push alpha over 1 by much


@pytest.mark.parametrize("r", SUBPIXEL_RADII)
def test_subpixel_radii_finite_and_normalised(r):
    for ap in (dc.Disk(), dc.Gaussian(), dc.Polygon(6)):
        for c in (r, -r):
            k = ap.kernel(c)
            assert np.all(np.isfinite(k)), (ap, c)
            assert abs(k.sum() - 1.0) <= 4e-15, (ap, c)
            assert np.all(k >= 0)


def test_disk_kernel_is_continuous_in_r():
    # the kernel as a function of r: a step of dr changes it by O(dr)
    # (near sqrt(2) the corner pixels appear with weight ~ dr^2; near 0.5 the
    # four edge neighbours appear with weight ~ dr^1.5)
    n = 9
    for r in SUBPIXEL_RADII + [0.5 + 1e-9, 1.5, 2.5 - 1e-9]:
        for dr in (1e-5, 1e-7):
            a = embed(dc.Disk().kernel(r), n)
            b = embed(dc.Disk().kernel(r + dr), n)
            assert np.abs(a - b).sum() <= 10 * dr + 1e-14, (r, dr, np.abs(a - b).sum())


def test_tiny_disk_is_the_identity_not_nan():
    with warnings.catch_warnings():
        warnings.simplefilter("error")          # no 0/0 when r**2 underflows
        for r in (1e-300, 1e-170, 1e-12, 1e-6, 0.0625, 0.3, 0.5):
            assert dc.Disk().kernel(r).tolist() == [[1.0]]
            assert dc.Polygon(6).kernel(r).tolist() == [[1.0]]
            if r <= 1e-6:                       # sigma = r/2: not a single pixel at r = 0.3
                assert dc.Gaussian().kernel(r).tolist() == [[1.0]]
    assert dc.Disk().kernel(0.5 + 1e-6).shape == (3, 3)          # neighbours appear continuously


@pytest.mark.parametrize("ap", [dc.Disk(), dc.Gaussian(), dc.Polygon(6)])
def test_radius_zero_is_identity(ap):
    fp = ap.footprint(0.0)
    assert fp.kind == "identity" and fp.weights.tolist() == [[1.0]]
    assert ap.footprint(-0.0).kind == "identity"


@pytest.mark.parametrize("r,aperture", [(0.0, "disk"), (0.0, "gaussian"), (0.0, "polygon"),
                                        (1e-6, "disk"), (1e-6, "gaussian"), (1e-6, "polygon"),
                                        (0.3, "disk"), (0.3, "polygon:6")])   # footprint inside one pixel
def test_blur_identity_is_bit_for_bit(rng, r, aperture):
    img = rng.random((16, 17, 3)) * 1e3
    out = dc.blur(img, r, aperture=aperture, backend="numpy")
    assert np.array_equal(out, img)


@pytest.mark.parametrize("bad,pattern", [(-1.0, r"radius must be >= 0 pixels, got -1\.0"),
                                         (-1e-9, r"got -1e-09"),
                                         (float("nan"), r"radius must be finite, got nan"),
                                         (float("inf"), r"radius must be finite, got inf"),
                                         (float("-inf"), r"radius must be finite, got -inf")])
def test_blur_rejects_bad_radius_naming_it(bad, pattern):
    with pytest.raises(ValueError, match=pattern):
        dc.blur(np.ones((8, 8)), bad)


@pytest.mark.parametrize("ap", [dc.Disk(), dc.Gaussian(), dc.Polygon(7)])
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_kernel_rejects_nonfinite_coc_naming_it(ap, bad):
    with pytest.raises(ValueError, match=r"coc must be finite, got " + repr(bad)):
        ap.kernel(bad)
    with pytest.raises(ValueError, match=r"coc must be finite"):
        ap.footprint(bad)
    with pytest.raises(ValueError, match=r"coc must be finite"):
        ap.ray_footprint(bad)


def test_kernel_radius_keyword_is_a_deprecated_alias_of_coc():
    ap = dc.Polygon(5)
    with pytest.warns(DeprecationWarning, match=r"kernel\(radius=\) is deprecated"):
        k = ap.kernel(radius=-3.5)
    assert np.array_equal(k, ap.kernel(-3.5)) and np.array_equal(k, ap.kernel(coc=-3.5))
    assert not np.array_equal(k, ap.kernel(3.5))        # the signed coc, as before: not |radius|
    with pytest.raises(TypeError):
        ap.kernel(1.0, radius=1.0)
    with pytest.raises(TypeError):
        ap.kernel()


def test_signed_radius_mirrors_the_footprint():
    # Footprints are signed (a ray x + c s): c < 0 is the point reflection.
    for ap in (dc.Disk(), dc.Gaussian(), dc.Polygon(5, rotation=0.2)):
        k, km = ap.kernel(4.3), ap.kernel(-4.3)
        np.testing.assert_allclose(km, k[::-1, ::-1], rtol=0, atol=1e-15)
    k5 = dc.Polygon(5).kernel(4.3)
    assert not np.allclose(k5, k5[::-1, ::-1])                      # a pentagon really is asymmetric


# ---------------------------------------------------------------------------
# Gaussian: sigma = r / 2 (the per-axis standard deviation of the disk of radius r)
# ---------------------------------------------------------------------------
def second_moments(k):
    h = k.shape[0] // 2
    d = np.arange(-h, h + 1)
    X, Y = np.meshgrid(d, d)
    return (k * X * X).sum(), (k * Y * Y).sum(), (k * X * Y).sum(), (k * X).sum(), (k * Y).sum()


@pytest.mark.parametrize("r", [2.0, 4.0, 7.3, 12.0])
def test_gaussian_sigma_is_half_the_radius(r):
    k = dc.Gaussian().kernel(r)
    vx, vy, cxy, mx, my = second_moments(k)
    sigma = r / 2
    # the pixel-integrated Gaussian has variance sigma^2 + 1/12 (the box), minus
    # what truncation at 3 sigma cuts away (2.7 % of sigma^2 for a continuous
    # Gaussian; the pixel edges sit a little further out)
    assert vx == pytest.approx(vy, rel=1e-13) and abs(cxy) < 1e-13 and abs(mx) < 1e-13 and abs(my) < 1e-13
    expected = sigma ** 2 + 1 / 12
    assert 0.96 * expected <= vx <= expected, (vx, expected)
    # and the same per-axis second moment as the disk kernel of the same radius
    dvx = second_moments(dc.Disk().kernel(r))[0]
    # (sampling disk * box at the integers adds an Euler-Maclaurin term that is 3 % at r = 2)
    assert dvx == pytest.approx(r * r / 4 + 1 / 12, rel=0.035 if r < 3 else 6e-3)
    assert vx == pytest.approx(dvx, rel=0.06)
    assert k.shape[0] == 2 * math.ceil(1.5 * r) + 1                    # truncated at 3 sigma


def test_gaussian_is_separable():
    fp = dc.Gaussian().footprint(5.0)
    assert fp.kind == "separable"
    assert np.array_equal(fp.weights, np.outer(fp.w1d, fp.w1d))
    assert abs(fp.w1d.sum() - 1) < 4e-16


# ---------------------------------------------------------------------------
# Polygon
# ---------------------------------------------------------------------------
def supersampled_polygon(poly, c, half, ss=64):
    """Coverage by ``ss x ss`` point samples per pixel (error ~ perimeter / ss)."""
    verts = poly.vertices(c)
    n = 2 * half + 1
    u = (np.arange(ss) + 0.5) / ss - 0.5
    d = np.arange(-half, half + 1)
    xs = (d[:, None] + u[None, :]).ravel()
    X, Y = np.meshgrid(xs, xs)
    inside = np.ones_like(X, bool)
    # scaling by c < 0 is a point reflection: the orientation is kept, so one sign for both
    for i in range(len(verts)):
        a, b = verts[i], verts[(i + 1) % len(verts)]
        cross = (b[0] - a[0]) * (Y - a[1]) - (b[1] - a[1]) * (X - a[0])
        inside &= cross >= 0
    return inside.reshape(n, ss, n, ss).mean(axis=(1, 3))


@pytest.mark.parametrize("blades,rotation,c", [(6, 0.0, 4.0), (5, 0.4, 3.3), (3, 1.0, -5.5), (8, 0.1, 2.2)])
def test_polygon_coverage_matches_supersampling(blades, rotation, c):
    poly = dc.Polygon(blades, rotation=rotation)
    k = poly.kernel(c)
    half = k.shape[0] // 2
    cov = supersampled_polygon(poly, c, half)
    np.testing.assert_allclose(k, cov / cov.sum(), rtol=0, atol=3e-3 / (math.pi * c * c) * 4)
    # the coverage total is the polygon's area
    area = 0.5 * blades * c * c * math.sin(2 * math.pi / blades)
    assert cov.sum() == pytest.approx(area, rel=3e-3)


def test_polygon_rotation():
    p0 = dc.Polygon(6).kernel(5.0)
    np.testing.assert_allclose(dc.Polygon(6, rotation=math.pi / 3).kernel(5.0), p0, atol=1e-14)   # symmetry
    np.testing.assert_allclose(p0, p0[::-1], atol=1e-14)                     # mirror symmetries of a hexagon
    np.testing.assert_allclose(p0, p0[:, ::-1], atol=1e-14)                  # with a vertex on the x axis
    # turning the blades by +90 degrees (x -> -y, y -> x with y down) turns the kernel:
    # K'[y', x'] = K[-x', y'], i.e. np.rot90(K, -1)
    k = dc.Polygon(5, rotation=0.25).kernel(5.0)
    kr = dc.Polygon(5, rotation=0.25 + math.pi / 2).kernel(5.0)
    np.testing.assert_allclose(kr, np.rot90(k, -1), atol=1e-14)
    assert not np.allclose(kr, k, atol=1e-6)
    # a many-bladed polygon approaches the disk
    np.testing.assert_allclose(dc.Polygon(64).kernel(6.0), dc.Disk().kernel(6.0), atol=2e-4)


@pytest.mark.parametrize("bad", [2, 0, -6, 2.5, True, "6", None])
def test_polygon_blades_validation(bad):
    with pytest.raises(ValueError, match=r"blades must be an integer >= 3, got " + repr(bad).replace(".", r"\.")):
        dc.Polygon(bad)


def test_polygon_rotation_validation_and_names():
    with pytest.raises(ValueError, match=r"rotation must be finite, got nan"):
        dc.Polygon(6, rotation=float("nan"))
    assert dc.get_aperture("polygon:7").blades == 7
    for bad in ("polygon:2", "polygon:x", "gaussian:3", "hexagon", ""):
        with pytest.raises(ValueError, match=repr(bad)):
            dc.get_aperture(bad)
    with pytest.raises(ValueError, match=r"\['disk', 'gaussian', 'polygon'\]"):
        dc.get_aperture("hexagon")


# ---------------------------------------------------------------------------
# aperture samples for the ray model
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("ap", [dc.Disk(), dc.Gaussian(), dc.Polygon(6), dc.Polygon(5, rotation=0.7)])
@pytest.mark.parametrize("n", [1, 7, 64, 1000])
def test_samples_weights_and_support(ap, n):
    s, w = ap.samples(n)
    assert s.ndim == 2 and s.shape[1] == 2 and s.shape[0] == w.shape[0] >= 1
    assert np.all(w > 0) and abs(w.sum() - 1) < 1e-12
    rho = np.hypot(s[:, 0], s[:, 1])
    assert np.all(rho <= ap.support + 1e-12)
    if isinstance(ap, dc.Polygon):
        v = ap.vertices()
        for i in range(ap.blades):
            a, b = v[i], v[(i + 1) % ap.blades]
            assert np.all((b[0] - a[0]) * (s[:, 1] - a[1]) - (b[1] - a[1]) * (s[:, 0] - a[0]) >= -1e-12)
        if n >= 64:
            assert abs(len(s) - n) <= 0.1 * n + 8


@pytest.mark.parametrize("ap", [dc.Disk(), dc.Gaussian(), dc.Polygon(6)])
def test_samples_represent_the_aperture(ap):
    # the weighted sample cloud has the aperture's centroid (0) and per-axis second moment
    s, w = ap.samples(4000)
    assert abs((w * s[:, 0]).sum()) < 2e-3 and abs((w * s[:, 1]).sum()) < 2e-3
    m2 = (w * s[:, 0] ** 2).sum()
    # disk: 1/4.  Gaussian (sigma 1/2 in aperture units) truncated *radially* at
    # 3 sigma: E[r^2 | r < 3 sigma] / 2 = sigma^2 (1 - 4.5 e^-4.5 / (1 - e^-4.5)).
    # Regular hexagon inscribed in the unit circle: 5/24 per axis.
    g = 0.25 * (1 - 4.5 * math.exp(-4.5) / (1 - math.exp(-4.5)))
    expected = {"disk": 0.25, "gaussian": g, "polygon": 5 / 24}[ap.name]
    assert m2 == pytest.approx(expected, rel=0.01)


@pytest.mark.parametrize("bad", [0, -3, 2.0, True, None])
def test_samples_count_validation(bad):
    with pytest.raises(ValueError, match=r"samples must be a positive integer, got " + repr(bad).replace(".", r"\.")):
        dc.Disk().samples(bad)


# ---------------------------------------------------------------------------
# Footprint.rows: the span structure reconstructs the kernel exactly
# ---------------------------------------------------------------------------
def rebuild(fp: Footprint):
    h = fp.half
    k = np.zeros_like(fp.weights)
    for dy, lo, hi, w, tdx, tw in fp.rows:
        if hi >= lo:
            k[dy + h, lo + h:hi + h + 1] = w
        for dx, t in zip(tdx, tw):
            assert k[dy + h, dx + h] == 0.0     # no tap overlaps the span or another tap
            k[dy + h, dx + h] = t
    return k


@pytest.mark.parametrize("c", [0.7, 1.0, 1.5, math.sqrt(2), 3.3, -6.0, 11.25, 24.0])
def test_footprint_rows_reconstruct_kernel(c):
    for ap in (dc.Disk(), dc.Polygon(6), dc.Polygon(5, rotation=0.3), dc.Gaussian()):
        fp = ap.footprint(c)
        assert np.array_equal(rebuild(fp), fp.weights), (ap, c)
        if isinstance(ap, dc.Disk) and abs(c) >= 3:
            assert fp.kind == "spans"
            # O(r) fractional taps, not O(r^2)
            assert fp.n_fractional_taps <= 12 * abs(c) + 8, (c, fp.n_fractional_taps)


@pytest.mark.parametrize("make", [lambda **k: dc.Disk(**k), lambda **k: dc.Gaussian(**k),
                                  lambda **k: dc.Polygon(5, 0.3, **k)])
def test_sample_rotation_turns_only_the_ray_samples(make):
    a, b = make(), make(sample_rotation=1.0)
    assert np.array_equal(a.footprint(4.5).weights, b.footprint(4.5).weights)
    sa, wa = a.samples(200)
    sb, wb = b.samples(200)
    assert abs(wb.sum() - 1) < 1e-12 and not np.allclose(sa[: min(len(sa), len(sb))], sb[: min(len(sa), len(sb))])
    # same radial distribution: the spiral is turned, not reshaped
    if type(a) is not dc.Polygon:
        np.testing.assert_allclose(np.sort(np.hypot(*sa.T)), np.sort(np.hypot(*sb.T)), atol=1e-12)
    with pytest.raises(ValueError, match="sample_rotation"):
        make(sample_rotation=float("nan"))


@pytest.mark.parametrize("r", [0.3, 1.0, 2.6, 7.5])
def test_disk_ray_footprint_is_the_disk_smoothed_by_the_bilinear_tent(r):
    """What rays with bilinear taps converge to: K(d) = integral of 1_disk(u) tent(u - d)."""
    fp = dc.Disk().ray_footprint(r)
    k = fp.weights * math.pi * r * r      # un-normalised: the integral itself
    assert abs(fp.weights.sum() - 1) < 1e-12 and fp.kind == "spans"
    h = fp.half

    def tent_cdf(t):  # integral of the tent from -inf to t
        return 0.0 if t <= -1 else (0.5 * (t + 1) ** 2 if t <= 0 else (1 - 0.5 * (1 - t) ** 2 if t <= 1 else 1.0))

    def column(u, dy):  # integral over the disk's column at u of tent(v - dy), exactly
        hh = math.sqrt(max(r * r - u * u, 0.0))
        return tent_cdf(hh - dy) - tent_cdf(-hh - dy)

    for dx, dy in [(0, 0), (1, 0), (int(r), 1), (int(r) + 1, 0), (1, int(r)), (1, 1)]:
        if max(abs(dx), abs(dy)) > h:
            continue
        lo, hi = max(dx - 1, -r), min(dx + 1, r)
        if lo >= hi:
            continue
        # breakpoints: the tent's kink at dx, and where the column's ends cross dy - 1, dy, dy + 1
        pts = [dx] + [s * math.sqrt(r * r - (dy + e) ** 2) for e in (-1, 0, 1) for s in (-1, 1)
                      if r * r > (dy + e) ** 2]
        pts = sorted(p for p in pts if lo < p < hi)
        val = integrate.quad(lambda u: max(0.0, 1 - abs(u - dx)) * column(u, dy), lo, hi, points=pts or None,
                             epsabs=1e-13, epsrel=1e-12, limit=200)[0]
        assert abs(val - k[dy + h, dx + h]) < 1e-9, (r, dx, dy, val, k[dy + h, dx + h])


def test_rays_converge_to_the_ray_footprint():
    rng = np.random.default_rng(9)
    img = rng.random((40, 44, 4))
    img[..., 3] = 1.0
    sc = dc.Scene([dc.Layer(img, coc=4.3)])
    rays = dc.render(sc, model="rpb", samples=8192, backend="numpy")
    conv = dc.get_backend("numpy").convolve(img, dc.Disk().ray_footprint(4.3))
    area = dc.get_backend("numpy").convolve(img, dc.Disk().footprint(4.3))
    m = 6
    err_ray = np.abs(rays - conv)[m:-m, m:-m].max()
    err_area = np.abs(rays - area)[m:-m, m:-m].max()
    assert err_ray < 2e-4 and err_ray < err_area / 10, (err_ray, err_area)


class _WideDisk(Aperture):
    """A user's aperture whose kernel is a disk of radius 2|c|: it must declare support 2."""
    name = "wide"

    def __init__(self, support=1.0):
        self.support = support

    def coverage(self, coc):
        return disk_coverage(2 * abs(coc))

    def samples(self, n):
        return Disk().samples(n)[0] * 2.0, Disk().samples(n)[1]


def _wide_scene():
    rng = np.random.default_rng(4)
    img = rng.random((40, 40, 4))
    img[..., 3] = 0.0
    img[14:26, 14:26, 3] = 1.0
    img[..., :3] *= img[..., 3:]
    return dc.Scene([dc.Layer(img, coc=3.0), dc.Layer(np.full((40, 40, 4), 0.25), coc=-1.0)])


def test_a_kernel_beyond_its_declared_support_is_refused():
    """The planner crops each layer to its content grown by its reach (``support * |c|``);
    a kernel reaching further rendered a wrong image silently (cropping on and off differed by
    0.029).  It is refused, naming the aperture and the support it needs."""
    sc = _wide_scene()
    with pytest.raises(ValueError, match=r"aperture 'wide': kernel at coc 3\.0 reaches 6 px, beyond its "
                                         r"declared support \(1\.0 x \|c\| -> 4 px\); set support >= 2"):
        dc.render(sc, model="coombs", aperture=_WideDisk(), backend="numpy")


def test_a_sample_beyond_its_declared_support_is_refused():
    ap = _WideDisk(support=1.5)  # its samples reach |s| = 2
    with pytest.raises(ValueError, match=r"aperture 'wide': a sample lies at \|s\| = 1\.9\d*, beyond its declared support 1\.5"):
        ap.ray_samples(64)


def test_a_declared_support_makes_cropping_exact():
    sc = _wide_scene()
    ap = _WideDisk(support=2.0)
    for model in ("coombs", "mcb", "rpb"):
        cropped = dc.render(sc, model=model, aperture=ap, samples=64, backend="numpy")
        whole = dc.execute(dc.plan(sc, model=model, aperture=ap, samples=64, backend="numpy", optimise=False), sc)
        assert np.abs(cropped - whole).max() <= 1e-12, model


# ---------------------------------------------------------------------------
# an aperture written outside the package, with public names only
# ---------------------------------------------------------------------------
class _Box(Aperture):
    """A square box: ``coverage`` is ``(2 |c| + 1)^2`` equal weights; the samples are the 5 x 5
    lattice points of ``[-1, 1]^2``, so at ``|c| = 2`` every ray lands on a pixel centre."""
    name = "box"
    support = math.sqrt(2.0)

    def coverage(self, coc):
        h = int(round(abs(coc)))
        return np.ones((2 * h + 1, 2 * h + 1))

    def samples(self, n):
        u = np.linspace(-1.0, 1.0, 5)
        x, y = np.meshgrid(u, u)
        return np.stack([x.ravel(), y.ravel()], axis=1), np.full(25, 1.0 / 25)


def _box_mean(img, h):
    """The mean over the ``(2 h + 1)^2`` box around each pixel, zero outside the frame, by hand."""
    H, W = img.shape[:2]
    pad = np.pad(img, ((h, h), (h, h), (0, 0)))
    return sum(pad[dy:dy + H, dx:dx + W] for dy in range(2 * h + 1) for dx in range(2 * h + 1)) / (2 * h + 1) ** 2


@pytest.mark.parametrize("model", ["convolve", "coombs", "mcb", "rpb", "auto"])
@pytest.mark.parametrize("coc", [2.0, -2.0])
def test_an_outside_aperture_renders_as_its_kernel(backend, model, coc):
    """Row 'a user aperture'.  ``coverage`` and ``samples`` are all a user writes: every model
    renders the box mean, on both backends (the rays in the interior, where none leaves the
    frame: they land on pixel centres there, so they are the box exactly)."""
    img = np.random.default_rng(5).random((30, 34, 4))
    img[..., 3] = 1.0
    out = np.asarray(dc.render(dc.Scene([dc.Layer(img, coc=coc)]), model=model, aperture=_Box(), samples=25,
                               backend=backend), np.float64)
    want = _box_mean(img, 2)
    if model in ("rpb", "auto"):
        out, want = out[2:-2, 2:-2], want[2:-2, 2:-2]
    assert_close(out, want, backend, what=f"box {model} coc={coc}")
    # the ray model is not a blur that ignored the aperture: a disk differs by far more
    disk = np.asarray(dc.render(dc.Scene([dc.Layer(img, coc=coc)]), model=model, samples=25, backend=backend))
    if model in ("rpb", "auto"):
        disk = disk[2:-2, 2:-2]
    assert rel_l2(disk, want) > 1e3 * REL_L2[backend]


def test_an_outside_aperture_is_checked_not_cached():
    ap = _Box()
    assert ap.footprint(2.0) is not ap.footprint(2.0) and ap.footprint(2.0).weights.flags.writeable
    assert dc.Disk().footprint(2.0) is dc.Disk().footprint(2.0)
    assert ap.ray_footprint(2.0).kind == "spans" and np.array_equal(ap.ray_footprint(2.0).weights,
                                                                     np.full((5, 5), 1 / 25))
    assert ap.footprint(0.0).kind == "identity" and ap.footprint(0.4).kind == "identity"

    class Even(_Box):
        def coverage(self, coc):
            return np.ones((4, 4))
    with pytest.raises(ValueError, match=r"aperture 'box': kernel at coc 2\.0 must be a square array of odd side"):
        Even().footprint(2.0)

    class BadKind(_Box):
        def coverage(self, coc):
            return Footprint(np.ones((3, 3)) / 9, "round", None, coc, self.name)
    with pytest.raises(ValueError, match=r"footprint kind must be one of"):
        BadKind().footprint(1.0)

    class Unscaled(_Box):   # a Footprint whose weights do not sum to 1 is scaled to
        def coverage(self, coc):
            g = np.ones(3)
            return Footprint(np.outer(g, g), "separable", g, coc, self.name)
    fp = Unscaled().footprint(1.0)
    assert fp.kind == "separable" and np.allclose(fp.weights, 1 / 9) and np.allclose(np.outer(fp.w1d, fp.w1d), 1 / 9)
    with pytest.raises(NotImplementedError, match=r"implement coverage\(coc\)"):
        Aperture().footprint(1.0)


def test_cacheable_is_declared_per_class():
    class MyDisk(dc.Disk):
        pass
    assert dc.Disk.cacheable and not MyDisk.cacheable and not Aperture.cacheable
    assert MyDisk().footprint(3.0) is not MyDisk().footprint(3.0)


def test_the_old_private_hook_still_works_with_a_deprecation_warning():
    """``_footprint(c)`` was the documented hook: for one release it stands in for ``coverage``."""
    with pytest.warns(DeprecationWarning, match=r"_Old\._footprint\(c\) is deprecated.*coverage\(coc\)") as rec:
        class _Old(Aperture):
            name = "old"

            def _footprint(self, c):
                w = disk_coverage(c)
                return Footprint(w / w.sum(), "spans", None, c, self.name)

        class _BigDisk(Disk):   # a built-in's subclass: its own hook wins over the parent's
            support = 2.0

            def _footprint(self, c):
                w = disk_coverage(2 * c)
                return Footprint(w / w.sum(), "spans", None, c, self.name)
    assert {r.filename for r in rec} == {__file__}       # the warning points at the class statement
    assert np.array_equal(_Old().kernel(2.5), Disk().kernel(2.5))
    assert np.array_equal(_BigDisk().kernel(2.5), Disk().kernel(5.0))
    img = np.random.default_rng(3).random((20, 22, 4))
    a = dc.render(dc.Scene([dc.Layer(img, coc=2.5)]), model="coombs", aperture=_Old(), backend="numpy")
    b = dc.render(dc.Scene([dc.Layer(img, coc=2.5)]), model="coombs", aperture="disk", backend="numpy")
    assert np.array_equal(a, b)
