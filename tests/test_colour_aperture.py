"""Colour apertures: ``ImageAperture(rgb, channels="rgb")`` (docs/design.md §2 "Aperture", §7).

* ``channels="luminance"`` (the default) is the aperture it always was;
* each colour channel has its own kernel, normalised on its own, all on the luminance's
  centroid; the rays share one set of points whose weights differ per channel;
* a grey image taken per channel renders as its luminance on every model and backend;
* a white point light through an aperture whose red is wider than its blue comes out
  red-rimmed, each channel's spot its own kernel (coombs, rpb, auto; both backends);
* each channel is composited with its own blurred alpha (coombs and mcb against the formula
  computed here), the output alpha is the green channel's, the rays' NumPy reference is the
  per-channel gather and OpenCL matches it; with a lens field too;
* ``rgbimage:PATH`` in ``get_aperture``, scene files and the command line.
"""
from __future__ import annotations

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl.aperture import Disk, ImageAperture, get_aperture
from defocus_cl.backends.numpy_backend import NumpyBackend, ray_gather, ray_gather_colour
from defocus_cl.geometry import Point

from conftest import REL_L2, assert_close, brute_convolve, rel_l2, require_module

LUMA = np.array([0.2126, 0.7152, 0.0722])


def _disk(r, n):
    k = Disk().footprint(r).weights
    k = k / k.max()
    p = (n - k.shape[0]) // 2
    return np.pad(k, p)


@pytest.fixture(scope="module")
def colour_image():
    """Red a disk touching the frame, green a smaller one, blue the smallest (41 x 41)."""
    return np.stack([_disk(20.5, 41), _disk(15.5, 41), _disk(10.5, 41)], axis=-1)


@pytest.fixture(scope="module")
def colour(colour_image):
    return ImageAperture(colour_image, channels="rgb")


def _blobs():
    """Soft (not two-level) channels with different centres and sizes, on a 31 x 37 frame."""
    yy, xx = np.mgrid[:31, :37] + 0.5
    def g(cx, cy, s):
        return np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * s * s))
    return np.stack([g(21.0, 15.0, 4.0), g(18.0, 15.5, 3.0), g(15.0, 18.0, 2.5)], axis=-1)


def _scene(rng, h=32, w=40, cocs=(-3.5, 0.0, 5.0), camera=None):
    yy, xx = np.mgrid[:h, :w]
    fg = rng.random((h, w, 4))
    fg[..., 3] = (((xx - 15) ** 2 + (yy - 14) ** 2) < 8 ** 2) * 1.0
    mid = rng.random((h, w, 4))
    mid[..., 3] = np.clip((xx - 18) / 5.0, 0, 1)
    bg = rng.random((h, w, 4))
    bg[..., 3] = 1.0
    layers = [fg, mid, bg] if len(cocs) == 3 else [fg, bg]
    out = []
    for img, c in zip(layers, cocs):
        img = img.copy()
        img[..., :3] *= img[..., 3:]
        # a tilted camera needs depths: the depth that has this radius at the frame's centre
        out.append(dc.Layer(img, coc=c) if camera is None or not camera.tilted
                   else dc.Layer(img, depth=camera.depth_at_coc(c)))
    return dc.Scene(out, camera=camera)


# ---------------------------------------------------------------------------
# the aperture
# ---------------------------------------------------------------------------
def test_luminance_is_the_default_and_unchanged(colour_image):
    grey = colour_image[..., 0]
    ap, lum = ImageAperture(grey), ImageAperture(grey, channels="luminance")
    assert ap.channels == lum.channels == "luminance" and ap.channel_apertures is None
    assert ap.key() == lum.key() and repr(ap) == repr(lum) and "channels" not in repr(ap)
    assert ap.channel_samples(64) is None
    for c in (6.0, -4.3):
        assert np.array_equal(ap.footprint(c).weights, lum.footprint(c).weights)
        assert all(f is ap.footprint(c) for f in ap.channel_footprints(c))
        assert all(f is ap.ray_footprint(c) for f in ap.channel_ray_footprints(c))
    s, w = ap.ray_samples(200)
    s3, w3 = ap.channel_ray_samples(200)
    assert np.array_equal(s, s3) and w3.shape == (len(w), 3) and all(np.array_equal(w, w3[:, k]) for k in range(3))
    # a colour image in luminance mode: its luminance, with a warning, as before
    with pytest.warns(RuntimeWarning, match="luminance"):
        warm = ImageAperture(colour_image)
    want = ImageAperture(colour_image @ LUMA)
    assert warm.channel_apertures is None and np.array_equal(warm.footprint(7.0).weights, want.footprint(7.0).weights)
    with pytest.raises(ValueError, match="channels must be one of"):
        ImageAperture(grey, channels="RGB")


def test_channel_kernels_are_normalised_and_centred_on_the_luminance_centroid():
    img = _blobs()
    ap = ImageAperture(img, channels="rgb", radius=10.0)
    assert ap.channels == "rgb" and len(ap.channel_apertures) == 3
    assert "channels='rgb'" in repr(ap) and ap.key() != ImageAperture(img @ LUMA, radius=10.0).key()
    yy, xx = np.mgrid[:31, :37] + 0.5

    def centroid(a):
        return np.array([(a * xx).sum() / a.sum(), (a * yy).sum() / a.sum()])
    lum = img @ LUMA
    centre = centroid(lum)
    for c in (7.0, -5.0):
        fps, rays = ap.channel_footprints(c), ap.channel_ray_footprints(c)
        moments = []
        for k in range(3):
            for fp in (fps[k], rays[k]):
                assert abs(fp.weights.sum() - 1.0) < 1e-12
            # the ray kernel keeps the first moment exactly: each image pixel's square against the tent
            w = rays[k].weights
            h = w.shape[0] // 2
            d = np.arange(-h, h + 1)
            m = np.array([(w.sum(axis=0) * d).sum(), (w.sum(axis=1) * d).sum()])
            want = (centroid(img[..., k]) - centre) * abs(c) / 10.0 * np.sign(c)   # point-reflected for c < 0
            assert np.abs(m - want).max() < 1e-9, (c, k, m, want)
            moments.append(m * LUMA[k] * img[..., k].sum())
        # the luminance's centroid is the centre: the channels' moments, weighted as it weighs them
        assert np.abs(np.sum(moments, axis=0)).max() < 1e-9 * lum.sum()
    # one set of sample points, a column of weights per channel, each summing to 1
    s, w = ap.channel_ray_samples(4000)
    assert s.shape == (w.shape[0], 2) and w.shape[1] == 3 and np.allclose(w.sum(axis=0), 1.0, rtol=0, atol=1e-12)
    for k in range(3):
        mean = (s * w[:, k:k + 1]).sum(axis=0)
        assert np.abs(mean - (centroid(img[..., k]) - centre) / 10.0).max() < 2e-2
    # the channels share the colour aperture's support (one vignetting disk, one reach)
    assert all(a.support == ap.support for a in ap.channel_apertures)


def test_bad_colour_images_are_refused_by_name(colour_image):
    red = colour_image.copy()
    red[..., 2] = 0.0
    with pytest.raises(ValueError, match="B channel is all zero"):
        ImageAperture(red, channels="rgb")
    neg = colour_image.copy()
    neg[3, 3, 1] = -1.0
    with pytest.raises(ValueError, match="negative"):
        ImageAperture(neg, channels="rgb")
    with pytest.raises(TypeError, match="dtype"):
        ImageAperture((colour_image * 255).astype(np.uint8), channels="rgb")


# ---------------------------------------------------------------------------
# renders
# ---------------------------------------------------------------------------
def _render(sc, model, ap, backend, boundary="zero", samples=256):
    if model == "auto":  # without the ray shortcut, which a colour aperture does not take
        p = dc.plan(sc, model=model, aperture=ap, boundary=boundary, backend=backend, samples=samples, optimise=False)
        return np.asarray(dc.execute(p, sc, backend), np.float64)
    return np.asarray(dc.render(sc, model=model, aperture=ap, boundary=boundary, backend=backend, samples=samples),
                      np.float64)


@pytest.mark.parametrize("boundary", ["zero", "epc"])
@pytest.mark.parametrize("model", dc.MODELS)
def test_a_grey_image_in_rgb_renders_as_its_luminance(backend, model, boundary, rng, colour_image):
    grey = colour_image[..., 1]
    lum = ImageAperture(grey)
    rgb = ImageAperture(np.repeat(grey[..., None], 3, axis=2), channels="rgb")
    sc = _scene(rng)
    a = _render(sc, model, lum, backend, boundary)
    b = _render(sc, model, rgb, backend, boundary)
    assert rel_l2(b, a) <= REL_L2[backend], (model, boundary)


def test_a_plan_takes_no_ray_shortcut_with_a_colour_aperture(rng, colour):
    sc = _scene(rng, cocs=(-3.5, 5.0))
    assert dc.plan(sc, model="auto", aperture=colour).ray_front == -1
    assert dc.plan(sc, model="auto", aperture=ImageAperture(_disk(20.5, 41))).ray_front == 0


@pytest.mark.parametrize("model", ["coombs", "rpb", "auto"])
def test_a_white_point_light_blurs_to_a_red_rimmed_spot(backend, model, colour):
    n, c = 41, 9.0
    pt = np.zeros((n, n, 4))
    pt[n // 2, n // 2] = 1.0
    out = _render(dc.Scene([dc.Layer(pt, coc=c)]), model, colour, backend, samples=4096)
    kernels = colour.channel_ray_footprints(c) if model != "coombs" else colour.channel_footprints(c)
    row = out[n // 2]
    extent = []
    for k, fp in enumerate(kernels):
        h = fp.half
        want = np.zeros((n, n))
        want[n // 2 - h:n // 2 + h + 1, n // 2 - h:n // 2 + h + 1] = fp.weights[::-1, ::-1]  # gather: reflected
        got = out[..., k]
        if model == "rpb":   # sampled: its kernel's within the sampling error, nothing beyond its reach
            assert rel_l2(got, want) < 3e-2, k
            assert np.all(got[want == 0] < 2e-3 * want.max()), k
        else:
            assert_close(got, want, backend, what=f"channel {k}")
        # each channel's spot reaches as far as its kernel: red 9, green 9 * 15.5/20.5, blue 9 * 10.5/20.5
        reach = np.nonzero(row[:, k] > 1e-3 * row[:, k].max())[0]
        extent.append((reach[-1] - reach[0]) / 2)
        assert abs(extent[-1] - c * [20.5, 15.5, 10.5][k] / 20.5) <= 1.5, (k, extent[-1])
    assert extent[0] > extent[1] > extent[2]
    # the rim is red: beyond the blue's reach there is red and no blue
    rim = (np.hypot(*np.mgrid[-(n // 2):n // 2 + 1, -(n // 2):n // 2 + 1]) > c * 10.5 / 20.5 + 1.5) & (out[..., 0] > 0)
    assert rim.any() and np.all(out[rim][:, 2] == 0) and np.all(out[rim][:, 0] > out[rim][:, 2])
    # the alpha is the green channel's
    np.testing.assert_allclose(out[..., 3], out[..., 1], rtol=0, atol=1e-12 if backend == "numpy" else 1e-7)


def _per_channel(front, back, cf, cb, ap, boundary):
    """Coombs' and MCB's formulas per channel, computed here with brute-force convolutions:
    coombs ``C_ch = h_ch,f*P_f,ch + (1 - h_ch,f*A_f) h_ch,b*P_b,ch``, mcb ``h_ch,f*P_f,ch +
    h_ch,b*((1 - A_f) P_b,ch)``; the alpha the green channel's."""
    H, W = front.shape[:2]
    coombs, mcb = np.zeros((H, W, 4)), np.zeros((H, W, 4))
    for ch in range(3):
        kf, kb = ap.channel_footprints(cf)[ch], ap.channel_footprints(cb)[ch]

        def conv(img, k):
            v = brute_convolve(img, k)
            if boundary == "epc":
                beta = brute_convolve(np.ones((H, W, 1)), k)
                v = v / beta
            return v
        F = conv(front[..., [ch, 3]], kf)
        B = conv(back[..., [ch, 3]], kb)
        M = conv((1.0 - front[..., 3:]) * back[..., [ch, 3]], kb)
        a = np.clip(F[..., 1], 0.0, 1.0)
        coombs[..., ch] = F[..., 0] + (1.0 - a) * B[..., 0]
        mcb[..., ch] = F[..., 0] + M[..., 0]
        if ch == 1:
            coombs[..., 3] = a + (1.0 - a) * np.clip(B[..., 1], 0.0, 1.0)
            mcb[..., 3] = np.clip(np.clip(F[..., 1], 0, 1) + M[..., 1], 0.0, 1.0)
    return coombs, mcb


@pytest.mark.parametrize("boundary", ["zero", "epc"])
def test_each_channel_is_composited_with_its_own_blurred_alpha(backend, boundary, rng, colour):
    """An opaque front with an edge over a textured back: coombs and mcb against the formula."""
    H, W = 36, 48
    front = np.zeros((H, W, 4))
    front[:, :22] = [0.2, 0.5, 0.9, 1.0]
    back = np.ones((H, W, 4))
    back[..., :3] = rng.random((H, W, 3))
    cf, cb = -4.0, 6.0
    sc = dc.Scene([dc.Layer(front, coc=cf), dc.Layer(back, coc=cb)])
    coombs, mcb = _per_channel(front, back, cf, cb, colour, boundary)
    got = _render(sc, "coombs", colour, backend, boundary)
    assert_close(got, coombs, backend, what="coombs")
    assert_close(_render(sc, "mcb", colour, backend, boundary), mcb, backend, what="mcb")
    # the channels differ where the kernels do: across the edge the red reaches farthest
    lum = _render(sc, "coombs", ImageAperture(colour.channel_apertures[1].weights), backend, boundary)
    assert rel_l2(got[..., 0], lum[..., 0]) > 1e-3


def test_the_output_alpha_is_the_green_channels(backend, rng, colour_image, colour):
    sc = _scene(rng, cocs=(-3.5, 5.0))   # both defocused (convolve blurs by the back's, which covers most)
    green = ImageAperture(colour_image[..., 1])   # the green channel alone, a monochrome aperture
    for model in ("convolve", "mcb", "coombs"):
        got = _render(sc, model, colour, backend)
        want = _render(sc, model, green, backend)
        assert_close(got[..., 3], want[..., 3], backend, what=model)
        assert_close(got[..., 1], want[..., 1], backend, what=model)
        assert rel_l2(got[..., 0], want[..., 0]) > 1e-3


def test_the_rays_reference_is_the_per_channel_gather(rng, colour):
    """``ray_gather_colour`` is, channel by channel, the gather with that channel's weights (one
    transmittance, each channel normalised by its own weights), its alpha the green's."""
    sc = _scene(rng)
    layers = [l.rgba for l in sc.layers]
    s, w = colour.channel_ray_samples(300)
    for boundary in ("zero", "epc"):
        got = ray_gather_colour(layers, sc.cocs, s, w, boundary)
        for ch in range(3):
            one = ray_gather(layers, sc.cocs, s, np.ascontiguousarray(w[:, ch]), boundary)
            np.testing.assert_allclose(got[..., ch], one[..., ch], rtol=1e-12, atol=1e-14)
            if ch == 1:
                np.testing.assert_allclose(got[..., 3], one[..., 3], rtol=1e-12, atol=1e-14)
    be = NumpyBackend()
    with pytest.raises(ValueError, match=r"weights must have shape \(\d+,\) or \(\d+, 3\)"):
        be.rpb(layers, sc.cocs, s, w[:, :2])


@pytest.mark.parametrize("model", ["rpb", "auto", "coombs", "mcb"])
@pytest.mark.parametrize("boundary", ["zero", "epc"])
def test_opencl_matches_the_numpy_reference(model, boundary, rng, colour):
    from conftest import require_opencl
    require_opencl()
    sc = _scene(rng)
    ref = dc.render(sc, model=model, aperture=colour, boundary=boundary, backend="numpy", samples=300)
    got = dc.render(sc, model=model, aperture=colour, boundary=boundary, backend="opencl", samples=300)
    assert_close(got, ref, "opencl", what=f"{model} {boundary}")


def test_a_colour_aperture_under_a_lens_field(backend, rng, colour_image):
    """Tilt and vignetting: a grey image per channel renders as its luminance, and a colour one
    the same on both backends (each channel's own knot grid; the rays' per-channel weights)."""
    cam = dc.ThinLens(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=2e-5, focus_tilt=(3.0, 5.0),
                      vignetting=0.6)
    sc = _scene(rng, h=24, w=32, cocs=(-2.0, 3.0), camera=cam)
    grey = colour_image[..., 1]
    lum, rgb = ImageAperture(grey), ImageAperture(np.repeat(grey[..., None], 3, axis=2), channels="rgb")
    colour = ImageAperture(colour_image, channels="rgb")
    p = dc.plan(sc, model="coombs", aperture=colour)
    assert p.field is not None and "r: lens field" in str(p)
    for model in ("coombs", "rpb"):
        a = _render(sc, model, lum, backend, samples=200)
        b = _render(sc, model, rgb, backend, samples=200)
        assert rel_l2(b, a) <= REL_L2[backend], model
        got = _render(sc, model, colour, backend, samples=200)
        if backend == "opencl":
            assert_close(got, _render(sc, model, colour, "numpy", samples=200), backend, what=model)
        assert rel_l2(got[..., 0], b[..., 0]) > 1e-3


# ---------------------------------------------------------------------------
# names, scene files, the command line
# ---------------------------------------------------------------------------
def test_rgbimage_names_scene_files_and_the_cli(tmp_path, colour_image):
    require_module("OpenImageIO")
    from defocus_cl import cli
    from defocus_cl import io as dio
    dio.write_image(tmp_path / "bokeh.exr", colour_image.astype(np.float32))
    path = str(tmp_path / "bokeh.exr")
    ap = get_aperture("rgbimage:" + path)
    assert ap.channels == "rgb" and get_aperture("rgbimage:" + path) is ap        # read once
    with pytest.warns(RuntimeWarning, match="luminance"):
        assert get_aperture("image:" + path).channels == "luminance"
    assert np.array_equal(ap.channel_footprints(5.0)[2].weights,
                          ImageAperture(colour_image.astype(np.float32), channels="rgb").channel_footprints(5.0)[2].weights)
    bg = np.random.default_rng(1).random((16, 20, 4)).astype(np.float32)
    bg[..., 3] = 1.0
    dio.write_image(tmp_path / "bg.exr", bg)
    (tmp_path / "scene.toml").write_text('[defaults]\naperture = "rgbimage:bokeh.exr"\n\n'
                                         '[[layers]]\nimage = "bg.exr"\ncoc = 3.0\n')
    sf = dc.load_scene(tmp_path / "scene.toml")
    assert sf.defaults["aperture"] == "rgbimage:" + path
    assert cli.main(["render", str(tmp_path / "scene.toml"), "-o", str(tmp_path / "a.exr"), "--backend", "numpy"]) == 0
    assert cli.main(["render", str(tmp_path / "scene.toml"), "-o", str(tmp_path / "b.exr"), "--backend", "numpy",
                     "--aperture", "rgbimage:" + path]) == 0
    a, b = dio.read_image(tmp_path / "a.exr"), dio.read_image(tmp_path / "b.exr")
    want = dc.render(sf.scene, aperture=ap, backend="numpy")
    assert rel_l2(a, want) < 1e-6 and np.array_equal(a, b)
    assert rel_l2(a, dc.render(sf.scene, aperture=ImageAperture(colour_image @ LUMA), backend="numpy")) > 1e-4
    (tmp_path / "bad.toml").write_text('[defaults]\naperture = "rgbimage:missing.png"\n\n[[layers]]\n'
                                       'image = "bg.exr"\ncoc = 3.0\n')
    with pytest.raises(dc.scenefile.SceneFileError, match="missing.png"):
        dc.load_scene(tmp_path / "bad.toml")


@pytest.mark.parametrize("coc", [3.0, -6.5, 14.0])   # 14: too wide for a fold of the 26-px window
@pytest.mark.parametrize("add", [False, True])
def test_the_channel_step_on_opencl_is_the_numpy_one(coc, add, rng, colour):
    """``convolve_composite_channel`` (a fold, or the whole image where the kernel is too wide)
    and ``composite_channel`` on a region of a window read in place, with beta, against NumPy."""
    from conftest import new_opencl_backend
    cl, ref = new_opencl_backend(), NumpyBackend()
    layer = rng.random((30, 34, 4))
    box = (2, 28, 5, 31)                      # a 26 x 26 window of the layer
    acc0 = rng.random((20, 22, 4))
    fps = colour.channel_footprints(coc)
    win = layer[box[0]:box[1], box[2]:box[3]]
    where = dict(at=Point(3, 1), src_at=Point(4, 6), size=(17, 18))
    for be in (cl, ref):
        acc = be.upload(acc0)
        img = be.upload_window(np.ascontiguousarray(layer, dtype=be.dtype), box)
        for ch, fp in enumerate(fps):
            beta = be.beta(win.shape[:2], fp) if ch != 1 else None
            be.convolve_composite_channel(acc, img, fp, ch, beta, alpha=ch == 1, add=add, **where)
        be.composite_channel(acc, be.upload(win), 2, None, alpha=False, add=add, **where)
        if be is cl:
            got = cl.download(acc).astype(np.float64)
        else:
            want = acc
    assert_close(got, want, "opencl", what=f"coc {coc} add {add}")
    assert np.array_equal(got[:1], acc0[:1].astype(np.float32))   # outside the region: untouched


@pytest.mark.parametrize("model,boundary", [("coombs", "epc"), ("mcb", "zero"), ("auto", "zero"), ("rpb", "epc")])
def test_the_measured_device_peak_stays_under_the_plans_estimate(model, boundary, rng, colour):
    """A colour aperture's channel steps (a fold and its convolution each) within the plan's bytes."""
    import gc
    from conftest import new_opencl_backend
    be = new_opencl_backend()
    sc = _scene(rng, h=90, w=110, cocs=(-3.0, 0.0, 9.0))
    for budget in (None, 700_000):
        p = dc.plan(sc, backend=be, model=model, boundary=boundary, aperture=colour, samples=16,
                    max_device_bytes=budget)
        be.release_scratch()
        gc.collect()
        be.reset_peak()
        dc.execute(p, sc, be)
        assert be.peak_bytes <= p.peak_device_bytes, (budget, be.peak_bytes, p.peak_device_bytes)
        if budget is not None:
            assert len(p.passes) > 1 and p.peak_device_bytes <= budget


@pytest.mark.parametrize("model,boundary", [("coombs", "zero"), ("coombs", "epc"), ("mcb", "epc"), ("auto", "zero")])
def test_the_fft_engine_convolves_each_channel(backend, model, boundary, rng, colour):
    """``engine="fft"``: each channel's kernel through the host FFT engine, the same image."""
    sc = _scene(rng, cocs=(-3.5, 0.0, 9.0))
    want = _render(sc, model, colour, backend, boundary)
    p = dc.plan(sc, model=model, aperture=colour, boundary=boundary, backend=backend, samples=256, engine="fft",
                optimise=model != "auto")
    assert any(op.engine == "fft" for op in p.ops)
    assert_close(dc.execute(p, sc, backend), want, backend, factor=2, what=f"{model} {boundary}")


def test_a_layer_takes_the_fft_only_where_every_channel_would(colour):
    """The engine is chosen per channel kernel, the spatial side costed on the folded width."""
    from defocus_cl.planner.engine import choose as choose_engine
    from defocus_cl.planner.schedule import _choose_channels
    from conftest import new_opencl_backend
    be = new_opencl_backend()
    if be.convolution_seconds((64, 64), colour.footprint(5.0)) is None:
        pytest.skip("no cost model on this device (not a CPU)")
    pixels = lambda: np.ones((2048, 2048, 4))   # noqa: E731
    fps = colour.channel_footprints(60.0)
    how, why = _choose_channels(be, fps, (2048, 2048), pixels, "auto", None)
    picks = [choose_engine(be, f, (2048, 2048), pixels, "auto", None, spatial_shape=(2048, 1024 + f.half))
             for f in fps]
    assert how == ("fft" if all(h == "fft" for h, _ in picks) else "spatial"), (how, why, picks)
    assert why.split(": ", 1)[0] in "RGB"
    assert be.convolution_seconds((2048, 1024 + fps[0].half), fps[0]) < be.convolution_seconds((2048, 2048), fps[0])
    assert _choose_channels(be, fps, (2048, 2048), pixels, "spatial", None) == ("spatial", "R: engine='spatial' asked")
    how, why = _choose_channels(be, fps, (2048, 2048), pixels, "fft", None)
    assert how == "fft" and why.count("engine='fft' asked") == 3


def test_a_squeezed_colour_aperture_squeezes_every_channel(colour_image, colour):
    made = ImageAperture(colour_image, channels="rgb", squeeze=2.0)
    for ap in (made, colour.with_squeeze(2.0), get_aperture(colour, squeeze=2.0)):
        assert ap.squeeze == 2.0 and all(a.squeeze == 2.0 for a in ap.channel_apertures)
        assert ap.support == 2.0 * colour.support and all(a.support == ap.support for a in ap.channel_apertures)
        for f, g, one in zip(ap.channel_footprints(6.0), made.channel_footprints(6.0), colour.channel_footprints(6.0)):
            assert np.array_equal(f.weights, g.weights) and f.half > one.half
        s, w = ap.channel_ray_samples(200)
        s1, w1 = colour.channel_ray_samples(200)
        assert np.array_equal(s[:, 1], 2.0 * s1[:, 1]) and np.array_equal(w, w1)
    assert colour.squeeze == 1.0 and all(a.squeeze == 1.0 for a in colour.channel_apertures)


@pytest.mark.parametrize("model", dc.MODELS)
def test_an_outside_backend_renders_a_colour_aperture_as_numpy_does(model, rng, colour):
    """A backend of the primitives only (test_backend_interface's): the channel steps come from
    the defaults (a host-memory composite_channel), the rays' (m, 3) weights from its rpb."""
    from test_backend_interface import Delegating
    sc = _scene(rng)
    got = dc.render(sc, model=model, aperture=colour, backend=Delegating(), samples=64)
    want = dc.render(sc, model=model, aperture=colour, backend="numpy", samples=64)
    assert np.array_equal(got, want), model
