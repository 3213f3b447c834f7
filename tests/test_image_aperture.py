"""ImageAperture (defocus_cl.aperture): an aperture from an image, on every model and backend."""
from __future__ import annotations

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl.aperture import Disk, ImageAperture, Polygon, disk_ray_coverage, get_aperture, polygon_ray_coverage

from conftest import assert_close, brute_convolve, rel_l2, require_module


@pytest.fixture(scope="module")
def disk_image():
    """A 513^2 area-antialiased disk touching the frame (exact pixel coverage)."""
    img = Disk().footprint(256.5).weights
    assert img.shape == (513, 513)
    return img / img.max()


@pytest.fixture(scope="module")
def hexagon_image():
    img = Polygon(6).footprint(256.5).weights
    assert img.shape == (513, 513)
    return img / img.max()


def _padded(a, n):
    h = (n - a.shape[0]) // 2
    return np.pad(a, h)


def _same(k, ref):
    n = max(k.shape[0], ref.shape[0])
    return rel_l2(_padded(k, n), _padded(ref, n))


@pytest.mark.parametrize("coc", [8.0, 8.3, 13.7, 16.0, 32.0, 64.0, 96.0, -8.0, -20.5])
def test_a_rasterised_disk_is_the_disk(disk_image, coc):
    ap = ImageAperture(disk_image)
    assert ap.radius == 256.5                      # in image pixels: the disk image's own radius
    assert _same(ap.footprint(coc).weights, Disk().footprint(coc).weights) < 1e-3
    # the ray kernel: the same rim edges, against the bilinear tent (6.8e-5 at coc = 96)
    assert _same(ap.ray_footprint(coc).weights, Disk().ray_footprint(coc).weights) < 1e-3


def test_polygon_ray_coverage_is_the_polygon_against_the_tent():
    """The exact ray kernel of a polygon: a rectangle's is the product of two 1-D tent integrals,
    and a many-sided polygon's is the disk's (up to the area the polygon misses)."""
    def tent_cdf(t):
        t = np.clip(t, -1.0, 1.0)
        return np.where(t < 0, 0.5 * (t + 1.0) ** 2, 1.0 - 0.5 * (1.0 - t) ** 2)
    a, b = 3.3, 1.7
    k = polygon_ray_coverage([(-a, -b), (a, -b), (a, b), (-a, b)])
    d = np.arange(k.shape[0]) - k.shape[0] // 2
    want = np.outer(tent_cdf(b - d) - tent_cdf(-b - d), tent_cdf(a - d) - tent_cdf(-a - d))
    assert np.abs(k - want).max() < 1e-12 and abs(k.sum() - 4 * a * b) < 1e-12
    assert np.abs(polygon_ray_coverage([(-a, -b), (-a, b), (a, b), (a, -b)]) - k).max() < 1e-12   # either order
    for r in (5.3, 20.0):
        assert _same(polygon_ray_coverage(Polygon(256).vertices(r)), disk_ray_coverage(r)) < 5e-4


@pytest.mark.parametrize("coc", [8.0, 16.0, 21.3, 32.0, 64.0, 96.0, -11.0])
def test_a_rasterised_polygon_is_the_polygon_and_reflects_in_front(hexagon_image, coc):
    ap = ImageAperture(hexagon_image)
    assert _same(ap.footprint(coc).weights, Polygon(6).footprint(coc).weights) < 1e-3
    ray = polygon_ray_coverage(Polygon(6).vertices(coc))
    assert _same(ap.ray_footprint(coc).weights, ray / ray.sum()) < 1e-3
    # in front of the focus plane the kernel is the image rotated by 180 degrees
    assert rel_l2(ap.footprint(-abs(coc)).weights, ap.footprint(abs(coc)).weights[::-1, ::-1]) < 1e-12


def test_uniform_shapes_keep_single_spans(disk_image):
    """Full pixels get exactly one weight: the kernel rows are spans plus O(r) fractional taps."""
    ap = ImageAperture(disk_image)
    for r in (8.0, 32.0, 96.0):
        fp, ref = ap.footprint(r), Disk().footprint(r)
        w = fp.weights
        assert len(np.unique(w[w == w.max()])) == 1
        full_rows = [row for row in fp.rows if row[2] - row[1] + 1 > 4]
        assert len(full_rows) >= len([row for row in ref.rows if row[2] - row[1] + 1 > 4]) - 4
        assert all(row[3] == w.max() for row in full_rows)
        # fractional taps: the rim, O(r) (a kernel pixel that sees a rim pixel of the image is one)
        assert fp.n_fractional_taps <= 1.5 * ref.n_fractional_taps + 16


def test_asymmetric_image_is_centred_on_its_centroid_and_point_reflected():
    img = np.zeros((31, 41))
    img[5:12, 3:30] = 1.0          # a bar, off-centre
    img[5:25, 3:8] = 1.0           # and a leg: an L, asymmetric
    ap = ImageAperture(img, radius=15.0)
    k = ap.footprint(6.0).weights
    h = k.shape[0] // 2
    ys, xs = np.mgrid[-h:h + 1, -h:h + 1]
    assert abs((k * xs).sum()) < 0.02 and abs((k * ys).sum()) < 0.02   # the centroid: the centre
    assert (k[:h, :h].sum() > k[h + 1:, h + 1:].sum())                # the L's corner is top-left
    kf = ap.footprint(-6.0).weights
    assert kf.shape == k.shape and rel_l2(kf, k[::-1, ::-1]) < 1e-12 and rel_l2(kf, k) > 0.1


def test_colour_is_luminance_with_a_warning_and_grey_is_silent(disk_image):
    small = disk_image[::16, ::16]
    rgb = np.stack([small, 0.5 * small, 0.25 * small], axis=2)
    with pytest.warns(RuntimeWarning, match="luminance"):
        ap = ImageAperture(rgb)
    lum = 0.2126 + 0.7152 * 0.5 + 0.0722 * 0.25
    np.testing.assert_allclose(ap.weights, ImageAperture(small * lum).weights, rtol=1e-12, atol=0)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ImageAperture(np.repeat(small[..., None], 4, axis=2))


@pytest.mark.parametrize("bad, err, match", [
    (np.zeros((5, 5)), ValueError, "all zero"),
    (-np.ones((5, 5)), ValueError, "negative"),
    (np.full((5, 5), np.nan), ValueError, "non-finite"),
    (np.ones((5, 5), np.uint8), TypeError, "dtype"),
    (np.ones((5, 5, 7)), ValueError, "shape"),
])
def test_bad_images_are_refused_by_name(bad, err, match):
    with pytest.raises(err, match=match):
        ImageAperture(bad)


@pytest.mark.parametrize("model", ["convolve", "mcb", "coombs", "rpb", "auto"])
def test_every_model_on_both_backends(backend, model, disk_image):
    """An image of a disk renders as the disk does, with every model, on both backends."""
    rng = np.random.default_rng(2)
    fg = np.zeros((40, 48, 4))
    fg[8:30, 6:26] = [0.7, 0.5, 0.2, 1.0]
    bg = np.ones((40, 48, 4))
    bg[..., :3] = rng.random((40, 48, 3))
    sc = dc.Scene([dc.Layer(fg, coc=-5.5), dc.Layer(bg, coc=4.0)])
    ap = ImageAperture(disk_image)
    a = dc.render(sc, model=model, aperture=ap, backend=backend, samples=512)
    b = dc.render(sc, model=model, aperture="disk", backend=backend, samples=512)
    assert np.all(np.isfinite(a))
    # the kernels agree to ~1e-4; the rays sample the image, not the disk's spiral
    assert rel_l2(a, b) < (2e-2 if model in ("rpb", "auto") else 1e-3)


def test_the_convolution_is_the_footprint_on_both_backends(backend):
    img = np.zeros((21, 21))
    yy, xx = np.mgrid[:21, :21]
    img[:] = np.exp(-((xx - 10) ** 2 / 30.0 + (yy - 8) ** 2 / 8.0))   # a soft oval: taps, no spans
    ap = ImageAperture(img)
    x = np.random.default_rng(0).random((30, 34, 4))
    x[..., 3] = 1.0
    for coc in (3.0, -6.5):
        out = dc.render(dc.Scene([dc.Layer(x, coc=coc)]), model="coombs", aperture=ap, backend=backend)
        assert_close(out, brute_convolve(x, ap.footprint(coc)), backend, what=f"soft oval coc={coc}")


def test_ray_samples_converge_to_the_ray_footprint():
    img = np.zeros((21, 21))
    img[3:18, 6:15] = 1.0
    img[8:12, 2:19] = 0.5
    ap = ImageAperture(img)
    plane = np.zeros((41, 41, 4))
    plane[20, 20] = 1.0
    sc = dc.Scene([dc.Layer(plane, coc=7.0)])
    out = dc.render(sc, model="rpb", aperture=ap, backend="numpy", samples=20000)[..., 0]
    k = ap.ray_footprint(7.0).weights
    h = k.shape[0] // 2
    # a point light's image is the kernel mirrored (gather form)
    psf = out[20 - h:20 + h + 1, 20 - h:20 + h + 1][::-1, ::-1]
    assert rel_l2(psf, k) < 0.03


@pytest.mark.parametrize("c", [16.0, -16.0])
def test_a_coarse_disk_image_magnified_keeps_its_edges_in_rays_and_kernel(c):
    """A 17^2 antialiased disk at c = 16 (an image pixel ~2 kernel pixels): the rim edges keep
    the ray kernel at the disk's, and the ray samples converge to that kernel (taken as uniform
    squares, kernel and samples are 8.5e-2 off the disk)."""
    small = Disk().footprint(8.5).weights
    ap = ImageAperture(small / small.max())
    k, ref = ap.ray_footprint(c).weights, Disk().ray_footprint(c).weights
    assert _same(k, ref) < 0.02
    # what the rays converge to: each sample's bilinear taps at c s (gather form)
    s, w = ap.ray_samples(200000)
    h = k.shape[0] // 2
    p = c * s + h
    i = np.floor(p).astype(np.int64)
    f = p - i
    got = np.zeros_like(k)
    for ox in (0, 1):
        for oy in (0, 1):
            np.add.at(got, (i[:, 1] + oy, i[:, 0] + ox),
                      w * (f[:, 0] if ox else 1 - f[:, 0]) * (f[:, 1] if oy else 1 - f[:, 1]))
    assert rel_l2(got, k) < 5e-3 and _same(got, ref) < 0.02


def test_file_scene_file_and_cli(tmp_path, disk_image, capsys):
    require_module("OpenImageIO")
    from defocus_cl import cli
    from defocus_cl import io as dio
    img = np.repeat(disk_image[::8, ::8][..., None], 4, axis=2).astype(np.float32)
    img[..., 3] = 1.0
    dio.write_image(tmp_path / "bokeh.exr", img)
    ap = get_aperture(str(tmp_path / "bokeh.exr"))
    assert isinstance(ap, ImageAperture) and get_aperture(str(tmp_path / "bokeh.exr")) is ap  # read once
    bg = np.random.default_rng(1).random((16, 20, 4)).astype(np.float32)
    bg[..., 3] = 1.0
    dio.write_image(tmp_path / "bg.exr", bg)
    (tmp_path / "scene.toml").write_text('[defaults]\naperture = "bokeh.exr"\n\n'
                                         '[[layers]]\nimage = "bg.exr"\ncoc = 3.0\n')
    sf = dc.load_scene(tmp_path / "scene.toml")
    assert sf.defaults["aperture"] == str(tmp_path / "bokeh.exr")
    assert cli.main(["render", str(tmp_path / "scene.toml"), "-o", str(tmp_path / "a.exr"),
                     "--backend", "numpy"]) == 0
    assert cli.main(["render", str(tmp_path / "scene.toml"), "-o", str(tmp_path / "b.exr"),
                     "--backend", "numpy", "--aperture", str(tmp_path / "bokeh.exr")]) == 0
    a, b = dio.read_image(tmp_path / "a.exr"), dio.read_image(tmp_path / "b.exr")
    want = dc.render(sf.scene, aperture=ap, backend="numpy")
    assert rel_l2(a, want) < 1e-6 and np.array_equal(a, b)
    (tmp_path / "bad.toml").write_text('[defaults]\naperture = "missing.png"\n\n[[layers]]\nimage = "bg.exr"\n'
                                       'coc = 3.0\n')
    with pytest.raises(dc.scenefile.SceneFileError, match="missing.png"):
        dc.load_scene(tmp_path / "bad.toml")


def test_auto_meets_the_ray_traced_reference_with_an_asymmetric_image():
    """``auto`` convolves with the image's exact ray kernel outside its ray tiles: with an
    asymmetric (half-dimmed) oval it converges to ``rpb`` as the disk does, and ``coombs``'
    area-coverage kernel stays measurably apart."""
    img = np.zeros((41, 41))
    yy, xx = np.mgrid[:41, :41]
    img[((xx - 20) / 20.5) ** 2 + ((yy - 20) / 12.0) ** 2 < 1] = 1.0
    img[20:] *= 0.6
    ap = ImageAperture(img)
    rng = np.random.default_rng(2)
    fg = np.zeros((48, 56, 4))
    fg[8:30, 6:30] = [0.7, 0.5, 0.2, 1.0]
    bg = np.ones((48, 56, 4))
    bg[..., :3] = rng.random((48, 56, 3))
    for cf, cb in ((-5.5, 4.0), (-5.0, 0.0)):
        sc = dc.Scene([dc.Layer(fg, coc=cf), dc.Layer(bg, coc=cb)])
        ref = dc.render(sc, model="rpb", aperture=ap, backend="opencl", samples=8192)
        auto = dc.render(sc, model="auto", aperture=ap, backend="opencl", samples=512)
        coombs = dc.render(sc, model="coombs", aperture=ap, backend="opencl")
        assert rel_l2(auto, ref) < 2e-3 and rel_l2(coombs, ref) > 3 * rel_l2(auto, ref)
