"""Every hard case of docs/guarantees.md ("Hard cases") as a test, named by its row.

Test ids read ``<section>-<row>``: ``conv-`` (Convolution), ``epc-``
(Energy-preserving convolution), ``layers-`` (Layers and compositing),
``arrays-`` (Arrays and devices), ``files-`` (Files).  Each test asserts the
exact value, the tolerance against a float64 reference (conftest's
``REL_L2``/``HDR_REL`` table), or the error type and message, on both
backends wherever the row concerns computation.  Where a row is already
covered in depth elsewhere the test here is a cheap re-assertion and its
docstring names the thorough test.  Where our policy differs from the row's
"expected" (alpha clamping, dtype conversion, the NaN policy) the test
asserts our policy, which ``docs/guarantees.md`` documents.

Oclgrind runs of the same rows (no out-of-bounds reads, GPU work-group
limits) live in ``tests/test_oclgrind.py``; property tests in
``tests/test_properties.py``; the literal EPC measurement in
``tests/test_epc_literal.py``; file and scene-file fuzzing in
``tests/test_fuzz.py``.
"""
from __future__ import annotations

import math
import types
import warnings

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl.aperture import Aperture, Footprint

from conftest import HDR_REL, REL_L2, assert_close, brute_convolve, rel_l2, require_opencl

F32 = lambda a: np.asarray(a, np.float32).astype(np.float64)   # noqa: E731  float32-representable copy


def as64(a):
    return np.asarray(a, np.float64)


def rgba(rng, h, w, alpha=None):
    x = rng.random((h, w, 4))
    if alpha is not None:
        x[..., 3] = alpha
    x[..., :3] *= x[..., 3:]
    return F32(x)                      # float32-representable: exact comparisons hold on OpenCL


# ===========================================================================
# Convolution
# ===========================================================================
@pytest.mark.parametrize("aperture", ["disk", "gaussian", "polygon:5"])
def test_conv_radius0_sigma0_is_bit_identical(backend, rng, aperture):
    """Row 'radius 0 (disk) / sigma 0 (Gaussian)'.  Thorough: test_models::test_blur_radius_zero_is_bit_for_bit."""
    img = F32(rng.random((13, 17, 4)) * 1e4 - 5.0)
    for boundary in ("zero", "epc"):
        assert np.array_equal(as64(dc.blur(img, 0.0, aperture=aperture, boundary=boundary, backend=backend)), img)
    sc = dc.Scene([dc.Layer(rgba(rng, 13, 17), coc=0.0)])
    assert np.array_equal(as64(dc.render(sc, aperture=aperture, backend=backend)), sc.layers[0].rgba)


SUBPIXEL = [1e-6, 0.0625, 0.3, 0.5, 0.999, 1.0, 1.001, math.sqrt(2) - 1e-6, math.sqrt(2), math.sqrt(2) + 1e-6]


@pytest.mark.parametrize("r", SUBPIXEL, ids=lambda r: f"r={r:.7g}")
@pytest.mark.parametrize("aperture", ["disk", "gaussian", "polygon:6"])
def test_conv_subpixel_radii_finite_normalised_continuous(backend, rng, r, aperture):
    """Row 'sub-pixel radii ...': finite; kernel sums to 1; output continuous in r."""
    ap = dc.get_aperture(aperture)
    k = ap.kernel(r)
    assert np.all(np.isfinite(k)) and k.min() >= 0
    assert abs(k.sum() - 1.0) <= 4e-16 * k.size
    img = F32(rng.random((9, 11, 3)))
    out = as64(dc.blur(img, r, aperture=aperture, backend=backend))
    assert np.all(np.isfinite(out))
    assert_close(out, brute_convolve(img, ap.footprint(r)), backend, what=f"r={r}")
    # continuity: a relative change of 1e-9 in r moves the kernel by O(1e-9 ^ (1/2)) at most
    # (coverage near a tangent pixel corner grows like (dr)^(3/2); normalisation is smooth)
    for dr in (-1e-9, 1e-9):
        k2 = ap.kernel(r * (1 + dr)) if r * (1 + dr) > 0 else np.ones((1, 1))
        n = max(k.shape[0], k2.shape[0])
        pa, pb = [np.pad(x, (n - x.shape[0]) // 2) for x in (k, k2)]
        assert np.abs(pa - pb).max() <= 1e-4, (r, dr, np.abs(pa - pb).max())
    out2 = as64(dc.blur(img, r * (1 + 1e-9), aperture=aperture, backend=backend))
    assert np.abs(out2 - out).max() <= 1e-4


@pytest.mark.parametrize("shape", [(1, 1), (1, 9), (9, 1), (2, 2), (3, 5)], ids=lambda s: f"{s[0]}x{s[1]}")
@pytest.mark.parametrize("aperture,r", [("disk", 7.5), ("disk", 40.0), ("gaussian", 9.0), ("polygon:6", 12.0)])
def test_conv_radius_larger_than_image_and_tiny_images(backend, rng, shape, aperture, r):
    """Row 'radius larger than the image; 1x1, 1xN, Nx1, 2x2 images' (Oclgrind: test_oclgrind)."""
    img = F32(rng.random(shape + (4,)))
    ap = dc.get_aperture(aperture)
    for boundary in ("zero", "epc"):
        out = as64(dc.blur(img, r, aperture=aperture, boundary=boundary, backend=backend))
        ref = brute_convolve(img, ap.footprint(r))
        if boundary == "epc":
            ref = ref / brute_convolve(np.ones(shape + (1,)), ap.footprint(r))
        assert out.shape == img.shape
        assert_close(out, ref, backend, what=f"{shape} {aperture} r={r} {boundary}")
    full = as64(dc.blur(img, r, aperture=aperture, mode="full", backend=backend))
    np.testing.assert_allclose(full.sum(axis=(0, 1)), img.sum(axis=(0, 1)),
                               rtol=1e-12 if backend == "numpy" else 1e-5)


@pytest.mark.parametrize("width", [1, 7, 8, 9, 63, 64, 65, 1023, 1025])
def test_conv_widths_not_multiple_of_workgroup(backend, rng, width):
    """Row 'widths 1, 7, 8, ... 1025': equal to the reference on every tail
    (the last 16 columns, checked separately from the rest)."""
    img = F32(rng.random((5, width, 4)))
    for aperture, r in (("disk", 3.3), ("gaussian", 2.0), ("polygon:5", 5.0), ("disk", 0.7)):
        fp = dc.get_aperture(aperture).footprint(r)
        out = as64(dc.blur(img, r, aperture=aperture, backend=backend))
        ref = brute_convolve(img, fp)
        tail = slice(max(0, width - 16), width)
        assert_close(out[:, tail], ref[:, tail], backend, what=f"tail w={width} {aperture}")
        assert_close(out, ref, backend, what=f"w={width} {aperture}")


def _hdr_image(H=24, W=1025, seed=1):
    """1e-3 background; 1e4 highlights (2 % of the pixels) in three bands of
    columns, so dark pixels sit both beside them and far along the same rows
    (where a running row prefix has summed them all)."""
    rng = np.random.default_rng(seed)
    x = np.full((H, W, 4), 1e-3)
    hl = rng.random((H, W)) < 0.06
    hl[:, 120:400] = hl[:, 520:800] = hl[:, 840:] = False
    x[hl, :3] = 1e4
    x[..., 3] = 1.0
    return x


@pytest.mark.parametrize("aperture,r", [("disk", 6.3), ("disk", 20.0), ("gaussian", 6.0), ("polygon:6", 9.0)])
def test_conv_hdr_dark_pixels_keep_relative_accuracy(backend, aperture, r):
    """Row 'HDR: 1e-3 background with 1e4 highlights' and issue item 4: dark
    pixels within HDR_REL relative (OpenCL 1e-5; measured 2.8e-7 to 4.9e-7 on
    PoCL, NumPy 1e-14).  Thorough (engine level): test_cl_convolve::test_hdr_dark_pixels."""
    x = F32(_hdr_image())                               # the same float32 data for both backends
    fp = dc.get_aperture(aperture).footprint(r)
    ref = brute_convolve(x, fp)
    out = as64(dc.blur(x, r, aperture=aperture, backend=backend))
    dark = ref[..., :3] < 1e-2
    assert dark.sum() > 500
    rel = np.abs(out[..., :3] - ref[..., :3])[dark] / ref[..., :3][dark]
    assert rel.max() <= HDR_REL[backend], f"max relative error in dark pixels {rel.max():.3g}"
    # and through the renderer (float32 device path end to end)
    sc = dc.Scene([dc.Layer(x, coc=r)])
    out = as64(dc.render(sc, aperture=aperture, backend=backend))
    rel = np.abs(out[..., :3] - ref[..., :3])[dark] / ref[..., :3][dark]
    assert rel.max() <= HDR_REL[backend]


@pytest.mark.parametrize("engine", ["spatial", "fft"])
def test_conv_no_fft_path_exact_zeros_stay_zero(backend, rng, engine):
    """Row 'FFT path': on both engines pixels whose exact value is 0 are exactly 0 (the FFT's
    support is per channel: the green-only patch leaves red and blue exactly 0 around it) and
    nothing is negative (per-pixel accuracy of dark pixels: tests/test_fft_engine.py)."""
    img = np.zeros((40, 120, 4))
    img[15:25, 5:25] = F32(rng.random((10, 20, 4))) * 1e4
    img[10:30, 70:90, 1] = F32(rng.random((20, 20))) * 1e-3    # green only, dark
    img[10:30, 70:90, 3] = 1.0
    for aperture, r in (("disk", 6.5), ("gaussian", 5.0), ("polygon:7", 8.0)):
        fp = dc.get_aperture(aperture).footprint(r)
        ref = brute_convolve(img, fp)
        for boundary in ("zero", "epc"):
            out = as64(dc.blur(img, r, aperture=aperture, boundary=boundary, backend=backend, engine=engine))
            assert np.all(out[ref == 0] == 0), (aperture, boundary)
            assert out.min() >= 0
            if boundary == "zero":
                assert_close(out, ref, backend, what=f"{aperture} {engine}")
        lay = img.copy()
        lay[..., 3] = lay[..., 3] > 0     # a layer's alpha lies in [0, 1]
        out = as64(dc.render(dc.Scene([dc.Layer(lay, coc=r)]), aperture=aperture, backend=backend, engine=engine))
        assert np.all(out[brute_convolve(lay, fp) == 0] == 0)
        assert np.all(out[..., 0][:, 60:] == 0) and np.all(out[..., 2][:, 60:] == 0)


@pytest.mark.parametrize("r", [0.7, 1.5, 3.3, 7.77, 15.5, 31.0])
def test_conv_float32_normalised_disk_alpha_never_exceeds_one(backend, r):
    """Row 'float32 sum of a normalised disk: alpha must not exceed 1'."""
    one = np.ones((40, 40, 4))
    blurred = as64(dc.blur(one, r, boundary="epc", backend=backend))
    assert blurred.max() <= 1.0 + REL_L2[backend] * 4      # float32 kernel weights: a few ulp of 1
    for model in ("convolve", "coombs", "mcb"):
        for boundary in ("zero", "epc"):
            out = as64(dc.render(dc.Scene([dc.Layer(one, coc=r)]), model=model, boundary=boundary, backend=backend))
            assert out[..., 3].max() <= 1.0, (model, boundary, out[..., 3].max())
    out = as64(dc.render(dc.Scene([dc.Layer(one, coc=r)]), model="rpb", samples=64, backend=backend))
    assert out[..., 3].max() <= 1.0


class _NegativeAperture(Aperture):
    name = "negative"

    def coverage(self, c):
        w = np.array([[0, -0.1, 0], [-0.1, 1.4, -0.1], [0, -0.1, 0]])
        return Footprint(w, "spans", None, c, self.name)


class _NaNAperture(Aperture):
    name = "nan"

    def coverage(self, c):
        return Footprint(np.full((3, 3), np.nan), "spans", None, c, self.name)


@pytest.mark.parametrize("bad,pattern", [(-1.0, r"radius must be >= 0 pixels, got -1\.0"),
                                         (float("nan"), r"radius must be finite, got nan"),
                                         (float("inf"), r"radius must be finite, got inf"),
                                         (-float("inf"), r"radius must be finite, got -inf")])
def test_conv_bad_radius_is_value_error_naming_it(backend, bad, pattern):
    """Row 'negative / NaN / inf radius'.  Also: test_aperture::test_blur_rejects_bad_radius_naming_it."""
    with pytest.raises(ValueError, match=pattern):
        dc.blur(np.ones((4, 4)), bad, backend=backend)
    if not (isinstance(bad, float) and bad < 0 and math.isfinite(bad)):   # a negative coc is a valid layer
        with pytest.raises(ValueError, match=r"coc must be finite"):
            dc.Layer(np.ones((4, 4, 4)), coc=bad)


def test_conv_negative_or_nan_kernel_weights_are_value_errors(backend):
    """Row 'negative kernel weights -> ValueError naming the value' (was silent on NumPy)."""
    with pytest.raises(ValueError, match=r"aperture 'negative'.*negative weight -0\.1"):
        dc.blur(np.ones((6, 6)), 1.0, aperture=_NegativeAperture(), backend=backend)
    with pytest.raises(ValueError, match=r"aperture 'nan'.*9 non-finite weight"):
        dc.blur(np.ones((6, 6)), 1.0, aperture=_NaNAperture(), backend=backend)
    sc = dc.Scene([dc.Layer(np.ones((6, 6, 4)), coc=1.0)])
    with pytest.raises(ValueError, match=r"negative weight"):
        dc.render(sc, aperture=_NegativeAperture(), backend=backend)


# ===========================================================================
# Energy-preserving (normalised) convolution
# ===========================================================================
def test_epc_normaliser_exactly_zero_gives_exact_zero(backend):
    """Row 'normaliser exactly 0': the primitives divide only where the
    normaliser is > 0 and write exactly 0 elsewhere, without a warning; the
    coombs model never divides by its alpha (a layer with no support adds nothing)."""
    be = dc.get_backend(backend)
    hp = np.zeros((5, 7, 4))
    hp[:, :3] = 0.25                                  # support only on the left
    beta = np.zeros((5, 7, 1) if backend == "numpy" else (5, 7))
    beta[:, :3] = 0.5
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with np.errstate(all="raise"):
            out = as64(be.download(be.epc_divide(be.upload(hp), _beta(be, beta))))
            acc = be.upload(np.full((5, 7, 4), 0.125))
            comp = as64(be.download(be.composite(acc, be.upload(hp), _beta(be, beta))))
    assert np.all(out[:, 3:] == 0) and np.all(np.isfinite(out))
    assert np.all(out[:, :3, :3] == 0.5) and np.all(out[:, :3, 3] == 0.5)
    assert np.all(comp[:, 3:] == 0.125)             # no support: the accumulator is unchanged, exactly
    # and end to end: a transparent front layer has exactly zero alpha map, no NaN
    bg = np.full((12, 12, 4), 0.5)
    bg[..., 3] = 1.0
    sc = dc.Scene([dc.Layer(np.zeros((12, 12, 4)), coc=-3.0), dc.Layer(bg, coc=2.0)])
    for boundary in ("zero", "epc"):
        # the reference first: it builds the kernels, whose compiler notes are warnings
        ref = as64(dc.render(dc.Scene([dc.Layer(bg, coc=2.0)]), model="coombs", boundary=boundary, backend=backend))
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            out = as64(dc.render(sc, model="coombs", boundary=boundary, backend=backend))
        assert np.array_equal(out, ref)


def _beta(be, beta):
    if be.name == "numpy":
        return beta
    import pyopencl.array as cla
    return cla.to_device(be.queue, np.ascontiguousarray(beta, np.float32))


@pytest.mark.parametrize("tiny", [1e-30, 1e-38, 1e-45])
def test_epc_normaliser_tiny_but_nonzero_stays_in_range(backend, tiny):
    """Row 'normaliser tiny but non-zero': finite and within the supported values' range
    (float32 denormals included).  The FFT version of this failure is measured in test_epc_literal."""
    be = dc.get_backend(backend)
    if backend == "opencl":
        tiny = float(np.float32(tiny))  # 1e-45 becomes float32's smallest denormal, 1.4e-45
    val = np.array([0.2, 0.6, 0.9, 1.0])
    hp = np.broadcast_to(val * tiny, (3, 4, 4)).copy()
    beta = np.full((3, 4, 1) if backend == "numpy" else (3, 4), tiny)
    out = as64(be.download(be.epc_divide(be.upload(hp), _beta(be, beta))))
    assert np.all(np.isfinite(out))
    # on a device that flushes denormals, hp may be 0 while beta is not: then 0, still in range
    assert out.min() >= 0 and out.max() <= 1.0
    # a huge radius on a tiny image: beta ~ 1 / (pi r^2) at the corners, EPC stays in range
    img = F32(np.random.default_rng(0).random((3, 4, 4)) * 0.5 + 0.25)
    out = as64(dc.blur(img, 200.0, boundary="epc", backend=backend))
    assert out.min() >= img.min() * (1 - 1e-6) and out.max() <= img.max() * (1 + 1e-6)


def test_epc_nonfinite_colour_where_support_is_zero_does_not_leak(backend, rng):
    """Row 'NaN/Inf in colour where support is 0': sanitised in Layer (alpha 0
    carries no light).  Thorough: test_scene::test_nan_under_alpha_zero_is_sanitised_and_does_not_leak."""
    x = rgba(rng, 16, 16)
    x[4:12, 4:12] = 0.0
    clean = x.copy()
    x[6, 6, :3] = np.nan
    x[8, 9, 1] = np.inf
    x[10, 5, 2] = -np.inf
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lay = dc.Layer(x, coc=3.0)
    bg = dc.Layer(rgba(rng, 16, 16, alpha=1.0), coc=-1.0)
    for model in ("coombs", "mcb", "rpb"):
        out = dc.render(dc.Scene([lay, bg]), model=model, backend=backend, samples=16)
        ref = dc.render(dc.Scene([dc.Layer(clean, coc=3.0), bg]), model=model, backend=backend, samples=16)
        assert np.all(np.isfinite(out)) and np.array_equal(out, ref), model


def test_epc_nonfinite_where_support_is_one_raises_naming_layer_and_count(backend, rng):
    """Row 'NaN/Inf where support is 1': raise by default, naming layer and pixel
    count; ``nonfinite="zero"`` is the explicit opt-in.  ``dc.blur`` raises with the count.
    Thorough: test_scene::test_nonfinite_*."""
    x = rgba(rng, 10, 10, alpha=1.0)
    x[2, 3, 0] = np.nan
    x[5, 5, :] = np.inf                                # alpha non-finite too: the alpha check fires first
    with pytest.raises(ValueError, match=r"layer 'sky': alpha has 1 non-finite pixel\(s\)"):
        dc.Layer(x, coc=2.0, name="sky")
    x[5, 5, 3] = 1.0
    with pytest.raises(ValueError, match=r"layer 'sky': 2 pixel\(s\) with alpha > 0 have NaN/Inf colour"):
        dc.Layer(x, coc=2.0, name="sky")
    with pytest.warns(RuntimeWarning, match=r"layer 'sky': 2 pixel\(s\) with NaN/Inf colour set to 0"):
        lay = dc.Layer(x, coc=2.0, name="sky", nonfinite="zero")
    assert np.all(np.isfinite(dc.render(dc.Scene([lay]), backend=backend)))
    img = np.ones((6, 6, 3))
    img[1, 1, 1] = np.nan
    img[2, 2, 0] = -np.inf
    with pytest.raises(ValueError, match=r"image has 2 pixel\(s\) with non-finite \(NaN/Inf\) values"):
        dc.blur(img, 2.0, backend=backend)


def test_epc_nonfinite_policy_holds_for_device_arrays():
    require_opencl()
    import pyopencl.array as cla
    be = dc.get_backend("opencl")
    x = np.ones((8, 8, 4), np.float32)
    x[3, 3, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        dc.blur(cla.to_device(be.queue, x), 2.0, backend="opencl")


@pytest.mark.parametrize("aperture,r", [("disk", 4.5), ("gaussian", 3.0), ("polygon:5", 6.0)])
def test_epc_support_all_ones_is_plain_convolution_inside_renormalised_at_border(backend, rng, aperture, r):
    """Row 'support all ones': inside, EPC == zero-padded convolution; at the
    border, the convolution divided by beta = h * 1."""
    img = F32(rng.random((30, 37, 4)))
    fp = dc.get_aperture(aperture).footprint(r)
    h = fp.half
    epc = as64(dc.blur(img, r, aperture=aperture, boundary="epc", backend=backend))
    zero = as64(dc.blur(img, r, aperture=aperture, boundary="zero", backend=backend))
    inner = (slice(h, -h), slice(h, -h))
    tol = 1e-15 if backend == "numpy" else 1e-6
    np.testing.assert_allclose(epc[inner], zero[inner], rtol=0, atol=tol)
    beta = brute_convolve(np.ones((30, 37, 1)), fp)
    assert_close(epc, brute_convolve(img, fp) / beta, backend, what="epc = (h*P)/beta")
    assert beta.min() >= 0.24                          # docs/design.md §3: beta >= ~1/4 inside the image


# ===========================================================================
# Layers and compositing
# ===========================================================================
MODELS_BOUNDARIES = [("convolve", "zero"), ("mcb", "zero"), ("mcb", "epc"), ("coombs", "zero"),
                     ("coombs", "epc"), ("rpb", "zero"), ("auto", "zero")]


@pytest.mark.parametrize("model,boundary", MODELS_BOUNDARIES)
def test_layers_every_front_layer_alpha0_equals_background(backend, rng, model, boundary):
    """Row 'every layer alpha 0': the background's render, exactly.
    Thorough: test_models::test_transparent_layers_leave_the_background_render."""
    bg = rgba(rng, 24, 28, alpha=1.0)
    empty = [dc.Layer(np.zeros((24, 28, 4)), coc=c) for c in (-4.0, 0.0, 1.5)]
    kw = dict(model=model, boundary=boundary, backend=backend, samples=24)
    out = dc.render(dc.Scene(empty + [dc.Layer(bg, coc=3.0)]), **kw)
    ref = dc.render(dc.Scene([dc.Layer(bg, coc=3.0)]), **kw)
    assert np.array_equal(out, ref)
    # all layers transparent: exactly zero
    assert not np.any(as64(dc.render(dc.Scene(empty), **kw)))


@pytest.mark.parametrize("model,boundary", MODELS_BOUNDARIES)
def test_layers_front_opaque_in_focus_equals_front_exactly(backend, rng, model, boundary):
    """Row 'front layer opaque and in focus'.  Thorough: test_models::test_opaque_in_focus_front_layer_is_exact."""
    fg = rgba(rng, 20, 22, alpha=1.0)
    sc = dc.Scene([dc.Layer(fg, coc=0.0), dc.Layer(rgba(rng, 20, 22), coc=5.0)])
    out = as64(dc.render(sc, model=model, boundary=boundary, backend=backend, samples=24))
    if model == "convolve":                  # the flattened image at the dominant (in-focus) plane
        assert np.array_equal(out, fg)
    elif backend == "numpy":
        assert np.array_equal(out, fg), np.abs(out - fg).max()
    else:
        np.testing.assert_array_equal(out, F32(fg))


@pytest.mark.parametrize("model", ["coombs", "mcb", "rpb", "auto"])
def test_layers_equal_depth_disjoint_equals_one_merged_layer(backend, model):
    """Row 'two layers at equal depth, disjoint': merged before blurring, no seam.
    Thorough: test_scene::test_equal_depth_disjoint_layers_blur_like_one_layer."""
    left = np.zeros((20, 30, 4))
    left[:, :15] = [0.5, 0.4, 0.3, 1.0]
    right = np.zeros((20, 30, 4))
    right[:, 15:] = [0.2, 0.3, 0.6, 1.0]
    kw = dict(model=model, backend=backend, samples=32)
    out = dc.render(dc.Scene([dc.Layer(left, coc=-4.0), dc.Layer(right, coc=-4.0)]), **kw)
    ref = dc.render(dc.Scene([dc.Layer(left + right, coc=-4.0)]), **kw)
    assert np.array_equal(out, ref)
    A = as64(out)[6:-6, 6:-6, 3]
    np.testing.assert_allclose(A, 1.0, rtol=0, atol=1e-12 if backend == "numpy" else 1e-6)   # no 0.75 dip


@pytest.mark.parametrize("make,exc,pattern", [
    (lambda: dc.Scene([dc.Layer(np.zeros((4, 5, 4)), coc=0, name="a"), dc.Layer(np.zeros((4, 6, 4)), coc=1, name="b")]),
     ValueError, r"layer 'b': shape \(4, 6, 4\) differs from layer 'a' \(shape \(4, 5, 4\)\)"),
    (lambda: dc.Layer(np.zeros((4, 5, 2)), coc=0, name="c"), ValueError, r"layer 'c': rgba must have 1, 3 or 4 channels, got shape \(4, 5, 2\)"),
    (lambda: dc.Layer(np.zeros((4, 5, 5)), coc=0, name="c"), ValueError, r"layer 'c'.*got shape \(4, 5, 5\)"),
    (lambda: dc.Layer(np.zeros((0, 5, 4)), coc=0, name="e"), ValueError, r"layer 'e': rgba is empty, shape \(0, 5, 4\)"),
    (lambda: dc.Layer(np.zeros((4, 0, 4)), coc=0, name="e"), ValueError, r"layer 'e': rgba is empty"),
    (lambda: dc.Layer(np.zeros((4, 5)), coc=0, name="d"), ValueError, r"layer 'd': rgba must have shape \(H, W, C\).*got shape \(4, 5\)"),
    (lambda: dc.Layer(np.zeros((2, 4, 5, 4)), coc=0, name="d"), ValueError, r"layer 'd'.*got shape \(2, 4, 5, 4\)"),
    (lambda: dc.Layer(np.zeros((4, 5, 3)), alpha=np.zeros((4, 6)), coc=0, name="f"), ValueError,
     r"layer 'f': alpha shape \(4, 6\) does not match rgba shape \(4, 5, 3\)"),
    (lambda: dc.Scene([]), ValueError, r"at least one layer"),
], ids=["different-shapes", "channels-2", "channels-5", "zero-height", "zero-width", "ndim-2", "ndim-4",
        "alpha-shape", "no-layers"])
def test_layers_bad_shapes_name_layer_and_shapes(make, exc, pattern):
    """Row 'layers of different shapes, channels not in {1, 3, 4}, 0-size, ndim not 3'.
    Also: test_scene::test_bad_shapes_name_layer_and_shape."""
    with pytest.raises(exc, match=pattern):
        make()


CAM = dict(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=1e-5)


@pytest.mark.parametrize("make,pattern", [
    (lambda: dc.Layer(np.zeros((2, 2, 4)), depth=float("nan")), r"depth must be finite, got nan"),
    (lambda: dc.Layer(np.zeros((2, 2, 4)), depth=-1.0), r"depth must be > 0 metres, got -1\.0"),
    (lambda: dc.Layer(np.zeros((2, 2, 4)), depth=0.0), r"depth must be > 0 metres, got 0\.0"),
    (lambda: dc.ThinLens(**{**CAM, "focus_distance": 0.05}), r"focus_distance must exceed focal_length \(0\.05 m\), got 0\.05"),
    (lambda: dc.ThinLens(**{**CAM, "focus_distance": 0.01}), r"focus_distance must exceed focal_length"),
    (lambda: dc.ThinLens(**{**CAM, "f_number": 0.0}), r"f_number must be > 0, got 0\.0"),
    (lambda: dc.ThinLens(**{**CAM, "f_number": -2.8}), r"f_number must be > 0, got -2\.8"),
    (lambda: dc.ThinLens(**CAM).coc(float("nan")), r"depth must be finite and > 0"),
    (lambda: dc.ThinLens(**CAM).coc(0.0), r"depth must be finite and > 0"),
], ids=["depth-nan", "depth-negative", "depth-zero", "focus-equals-f", "focus-below-f", "fnumber-zero",
        "fnumber-negative", "coc-of-nan-depth", "coc-of-zero-depth"])
def test_layers_bad_depth_and_camera_are_value_errors(make, pattern):
    """Row 'NaN / negative / zero depth, focus distance <= focal length, f-number <= 0'.
    Also: test_camera::test_invalid_camera_raises_naming_value."""
    with pytest.raises(ValueError, match=pattern):
        make()


@pytest.mark.parametrize("value,outcome", [(1.0 + 5e-4, "clamp"), (-5e-4, "clamp"), (1.0 + 1e-3, "clamp"),
                                           (1.0 + 2e-3, "raise"), (-0.01, "raise"), (1.5, "raise")])
def test_layers_alpha_slightly_outside_unit_interval_policy(backend, value, outcome):
    """Row 'alpha slightly outside [0, 1]': our policy is clamp with a
    RuntimeWarning within ALPHA_TOLERANCE = 1e-3, ValueError beyond.
    Also: test_scene::test_alpha_slightly_outside_is_clamped_with_warning."""
    from defocus_cl.scene import ALPHA_TOLERANCE
    assert ALPHA_TOLERANCE == 1e-3
    x = np.full((6, 6, 4), 0.5)
    x[2, 2, 3] = value
    if outcome == "raise":
        with pytest.raises(ValueError, match=r"layer 'a': alpha must lie in \[0, 1\], got range"):
            dc.Layer(x, coc=1.0, name="a")
        return
    with pytest.warns(RuntimeWarning, match=r"layer 'a': 1 alpha value\(s\) within 0\.001 outside \[0, 1\] clamped"):
        lay = dc.Layer(x, coc=1.0, name="a")
    assert lay.rgba[2, 2, 3] == min(max(value, 0.0), 1.0)
    out = as64(dc.render(dc.Scene([lay]), backend=backend))
    assert 0.0 <= out[..., 3].min() and out[..., 3].max() <= 1.0


def test_layers_straight_alpha_is_never_silently_taken_as_premultiplied(backend, tmp_path):
    """Row 'straight alpha passed as premultiplied': the API asks which
    (``Layer(alpha_mode=...)``, default premultiplied, OpenEXR's convention;
    ``read_image`` follows each format's rule: PNG straight, EXR premultiplied)
    and converts once; a white straight-alpha disk blurs with no dark fringe.
    Thorough: test_scene::test_straight_white_disk_blurs_without_dark_fringe,
    test_io::test_white_disk_png_with_straight_alpha_has_no_dark_fringe_after_blur."""
    import inspect
    from defocus_cl.aperture import disk_coverage
    assert inspect.signature(dc.Layer).parameters["alpha_mode"].default == "premultiplied"
    with pytest.raises(ValueError, match=r"alpha_mode must be one of \['premultiplied', 'straight'\]"):
        dc.Layer(np.ones((4, 4, 4)), coc=0.0, alpha_mode="auto")
    cov = disk_coverage(9.3, half=16)[:32, :32]
    white = np.ones((32, 32, 3))
    lay = dc.Layer(np.concatenate([white, cov[..., None]], -1), alpha_mode="straight", coc=4.5)
    assert np.array_equal(lay.rgba[..., 0], cov)
    out = as64(dc.render(dc.Scene([lay]), backend=backend))
    A = out[..., 3]
    on = A > 1e-4
    np.testing.assert_allclose(out[..., :3][on] / A[on, None], 1.0, rtol=0, atol=1e-12 if backend == "numpy" else 1e-5)


def test_layers_ray_model_zero_aperture_is_the_in_focus_composite(backend, rng):
    """Row 'ray model with zero aperture': every coc 0 -> the in-focus composite exactly.
    Thorough: test_models::test_zero_aperture_ray_model_is_the_in_focus_composite and the pinhole test."""
    sc = dc.Scene([dc.Layer(rgba(rng, 14, 18), coc=0.0), dc.Layer(rgba(rng, 14, 18), coc=0.0),
                   dc.Layer(rgba(rng, 14, 18, alpha=1.0), coc=0.0)])
    out = as64(dc.render(sc, model="rpb", samples=64, backend=backend))
    exp = sc.composite()
    if backend == "numpy":
        assert np.array_equal(out, exp)
    else:
        np.testing.assert_array_equal(out, F32(exp))


# ===========================================================================
# Arrays and devices
# ===========================================================================
def _layouts(x):
    H, W, C = x.shape
    big = np.zeros((2 * H, 2 * W + 3, C + 2))
    big[::2, 1:2 * W:2, 1:C + 1] = x
    yield "strided", big[::2, 1:2 * W:2, 1:C + 1]
    yield "negative-stride", np.ascontiguousarray(x[::-1, ::-1])[::-1, ::-1]
    yield "fortran", np.asfortranarray(x)
    yield "big-endian-f8", x.astype(">f8")
    yield "big-endian-f4", x.astype(">f4")
    yield "float64", x.astype("<f8")


def test_arrays_layouts_equal_contiguous_little_endian_float32(backend, rng):
    """Row 'non-contiguous, negative-stride, Fortran-order, big-endian arrays'.
    Thorough: test_scene::test_memory_layouts_*; random shapes: test_properties."""
    x = F32(rng.random((11, 13, 4)))
    ref_blur = dc.blur(np.ascontiguousarray(x, dtype="<f4"), 2.5, backend=backend)
    ref_render = dc.render(dc.Scene([dc.Layer(np.ascontiguousarray(x, dtype="<f4"), coc=2.5)]), backend=backend)
    for name, y in _layouts(x):
        assert np.array_equal(dc.blur(y, 2.5, backend=backend), ref_blur), name
        assert np.array_equal(dc.render(dc.Scene([dc.Layer(y, coc=2.5)]), backend=backend), ref_render), name


@pytest.mark.parametrize("dtype,outcome", [("float64", "ok"), ("float32", "ok"), ("float16", "ok"),
                                           (">f4", "ok"), ("uint8", TypeError), ("uint16", TypeError),
                                           ("int32", TypeError), ("bool", TypeError), ("complex128", TypeError)])
def test_arrays_dtypes_documented_conversion_or_type_error(backend, rng, dtype, outcome):
    """Row 'float64, float16, uint8, uint16, bool input': floats are widened
    exactly to float64 (then float32 on the device); integer and bool raise
    TypeError (their encoding is ambiguous: read files with defocus_cl.io);
    never silent garbage.  Also: test_scene::test_integer_and_bool_are_type_errors."""
    x = (rng.random((6, 7, 4)) * 0.9).astype(np.float16).astype(np.float64)
    arr = x.astype(dtype) if dtype != "bool" else x > 0.5
    if outcome == "ok":
        lay = dc.Layer(arr, coc=1.5)
        assert np.array_equal(lay.rgba, x)
        if dtype != "float64":  # (float64 is x itself)
            assert np.array_equal(dc.blur(arr, 1.5, backend=backend), dc.blur(x, 1.5, backend=backend))
        return
    name = np.dtype(dtype).name
    with pytest.raises(outcome, match=r"layer 'q': rgba has (unsupported )?dtype " + name):
        dc.Layer(arr, coc=1.5, name="q")
    with pytest.raises(outcome, match=name):
        dc.blur(arr, 1.5, backend=backend)


def _budget_view(name, global_mem, max_alloc):
    """Plan-time stand-in for a device with the given limits (the planner asks the backend's
    ``device_limits``; pixel and scratch sizes are the real backend's)."""
    real = dc.get_backend(name)

    class BudgetView:
        """The real backend with the device limits of a smaller device (a proxy: every other
        member is the real backend's)."""
        dtype = real.dtype

        def device_limits(self):
            return global_mem, max_alloc

        def __getattr__(self, attr):
            return getattr(real, attr)
    return BudgetView()


@pytest.mark.parametrize("model,boundary", [("coombs", "zero"), ("coombs", "epc"), ("mcb", "zero"), ("auto", "zero")])
def test_arrays_image_larger_than_max_allocation_is_tiled_with_halos(backend, rng, model, boundary):
    """Row 'image larger than the device's max allocation': tiled
    automatically with halos, same result as untiled.  Both routes to a split:
    ``max_device_bytes`` and a device whose ``max_mem_alloc_size`` (per buffer)
    is smaller than one layer.  Also: test_plan::test_tiled_render_equals_untiled."""
    h, w = 70, 90
    yy, xx = np.mgrid[:h, :w]
    fg = rgba(rng, h, w, alpha=(((xx - 40) ** 2 + (yy - 30) ** 2) < 18 ** 2).astype(float))
    sc = dc.Scene([dc.Layer(fg, coc=-3.5), dc.Layer(rgba(rng, h, w, alpha=1.0), coc=4.0)])
    kw = dict(model=model, boundary=boundary, samples=24)
    be = dc.get_backend(backend)
    untiled = dc.render(sc, backend=backend, **kw)
    whole = dc.plan(sc, backend=backend, **kw)
    assert len(whole.passes) == 1
    by_budget = dc.plan(sc, backend=backend, max_device_bytes=whole.peak_device_bytes // 3, **kw)
    layer_bytes = h * w * (16 if backend == "opencl" else 32)
    by_alloc = dc.plan(sc, backend=_budget_view(backend, 2 ** 40, layer_bytes // 2), **kw)
    for p in (by_budget, by_alloc):
        assert len(p.passes) > 1
        tiled = dc.execute(p, sc, be)
        assert tiled.shape == untiled.shape
        assert rel_l2(tiled, untiled) <= REL_L2[backend], (model, boundary)
    with pytest.raises(dc.DeviceMemoryError, match=r"still needs \d+ bytes.*budget is 100 bytes"):
        dc.plan(sc, backend=backend, max_device_bytes=100, **kw)


class _Limits:
    """CLRuntime's local-size helpers under a device with other limits."""

    def __init__(self, max_wg, dims):
        from defocus_cl.backends.cl_runtime import CLRuntime
        self.rt = CLRuntime.__new__(CLRuntime)
        self.max_wg, self.dims = max_wg, dims

    def size_2d(self, preferred):
        from defocus_cl.backends.cl_runtime import CLRuntime
        fake = types.SimpleNamespace(max_work_group_size=lambda k: self.max_wg,
                                     limits=types.SimpleNamespace(max_work_item_sizes=self.dims))
        return CLRuntime.local_size_2d(fake, None, preferred)

    def size_1d(self, preferred):
        from defocus_cl.backends.cl_runtime import CLRuntime
        fake = types.SimpleNamespace(max_work_group_size=lambda k: self.max_wg,
                                     limits=types.SimpleNamespace(max_work_item_sizes=self.dims))
        return CLRuntime.local_size_1d(fake, None, preferred)


@pytest.mark.parametrize("max_wg", [1, 2, 3, 7, 32, 100, 128, 256, 1024, 4096])
@pytest.mark.parametrize("dims", [(1024, 1024, 64), (256, 256, 256), (64, 4, 1), (1, 1, 1)])
def test_arrays_workgroup_size_chosen_within_device_limits(max_wg, dims):
    """Row 'work-group size or local memory larger than the device allows':
    the runtime's helpers pick a size within the kernel's and the device's
    limits for every shape the backends ask for.  The same kernels under
    Oclgrind's GPU limits (OCLGRIND_MAX_WGSIZE=256, 48 KiB local memory):
    test_oclgrind."""
    lim = _Limits(max_wg, dims)
    for pref in [(16, 16), (16, 8), (16, 4), (8, 1), (64, 1), (4, 4), (1, 64)]:
        lx, ly = lim.size_2d(pref)
        assert 1 <= lx <= min(pref[0], dims[0]) and 1 <= ly <= min(pref[1], dims[1])
        assert lx * ly <= max_wg, (pref, lx, ly)
    for pref in (1, 4, 64, 256):
        ls = lim.size_1d(pref)
        assert 1 <= ls <= min(pref, max_wg, dims[0])


@pytest.mark.parametrize("profile", [None, "gpu,max_work_group_size=64"], ids=["device", "gpu-64"])
def test_arrays_every_launch_fits_the_kernel_and_device_limits(profile, monkeypatch, rng):
    """Row 'work-group size or local memory larger than the device allows': every kernel
    launch a render makes (every model and boundary, each convolution path, the rays) asks
    for a work-group the kernel and the device (as the profile lowers it) accept, a global size
    that is a multiple of it, and no more local memory than the device has.  Launches are
    recorded where pyopencl enqueues them, so a size the backends compute wrongly fails here
    (PoCL itself accepts sizes a GPU refuses)."""
    require_opencl()
    import pyopencl as cl
    from pyopencl import _cl
    from defocus_cl.backends.opencl_backend import OpenCLBackend
    be = OpenCLBackend(profile=profile)
    launches = []
    real = _cl.enqueue_nd_range_kernel

    def recording(queue, kernel, global_size, local_size, *a, **k):
        launches.append((kernel, tuple(global_size), None if local_size is None else tuple(local_size)))
        return real(queue, kernel, global_size, local_size, *a, **k)
    monkeypatch.setattr(_cl, "enqueue_nd_range_kernel", recording)
    h, w = 37, 45
    yy, xx = np.mgrid[:h, :w]
    fg = rgba(rng, h, w, alpha=(((xx - 20) ** 2 + (yy - 18) ** 2) < 11 ** 2).astype(float))
    sc = dc.Scene([dc.Layer(fg, coc=-3.5), dc.Layer(rgba(rng, h, w, alpha=1.0), coc=5.0)])
    for model in dc.MODELS:
        for boundary in dc.BOUNDARIES:
            dc.render(sc, model=model, boundary=boundary, samples=32, backend=be)
    for aperture, r in (("disk", 1.2), ("disk", 9.0), ("gaussian", 3.0), ("polygon:6", 6.0)):
        dc.blur(rng.random((h, w, 4)), r, aperture=aperture, backend=be)
    assert len({k.function_name for k, _, _ in launches}) >= 6, sorted({k.function_name for k, _, _ in launches})
    lim = be.rt.limits
    dev = be.rt.device
    for kernel, gsize, lsize in launches:
        name = kernel.function_name
        assert lsize is not None, f"{name}: launched without a work-group size"
        wg = kernel.get_work_group_info(cl.kernel_work_group_info.WORK_GROUP_SIZE, dev)
        assert int(np.prod(lsize)) <= min(wg, lim.max_work_group_size), (name, lsize, wg, lim.max_work_group_size)
        assert all(l <= m for l, m in zip(lsize, lim.max_work_item_sizes)), (name, lsize)
        assert all(g % l == 0 for g, l in zip(gsize, lsize)), (name, gsize, lsize)
        local = kernel.get_work_group_info(cl.kernel_work_group_info.LOCAL_MEM_SIZE, dev)
        assert local <= lim.local_mem_size, (name, local, lim.local_mem_size)


def test_arrays_kernel_build_failure_is_our_error_with_log_and_device(monkeypatch):
    """Row 'kernel build failure'.  Thorough: test_opencl_backend::test_build_failure_raises_our_error_with_log_and_device."""
    require_opencl()
    from defocus_cl.backends import cl_runtime
    from defocus_cl.backends.cl_runtime import CLRuntime
    rt = CLRuntime()
    monkeypatch.setattr(cl_runtime, "kernel_source", lambda f: "__kernel void k(__global float *x) { x[0] = undefined_name; }")
    with pytest.raises(dc.KernelBuildError) as ei:
        rt.program("composite.cl", ("-DX=1",))
    e = ei.value
    assert e.filename == "composite.cl" and e.options == ("-DX=1",) and "undefined_name" in e.log
    assert rt.device.name.strip() in str(e) and "-DX=1" in str(e)
    assert e.__cause__ is not None


def test_arrays_no_opencl_platform(no_opencl_platform, capsys):
    """Row 'no OpenCL platform': ``backend="opencl"`` raises
    BackendUnavailableError; ``"auto"`` says it fell back to NumPy.
    Thorough: test_opencl_backend::test_auto_falls_back_to_numpy_with_a_notice."""
    sc = dc.Scene([dc.Layer(np.ones((4, 4, 4)), coc=1.0)])
    with pytest.raises(dc.BackendUnavailableError, match="backend 'opencl' is not available: no OpenCL platform found"):
        dc.render(sc, backend="opencl")
    out = dc.render(sc, backend="auto")
    assert out.dtype == np.float64
    assert "fell back to NumPy" in capsys.readouterr().err
    assert dc.available_backends() == ["numpy"]


# ===========================================================================
# Files (OpenImageIO)
# ===========================================================================
def test_files_missing_truncated_garbage_name_the_file(tmp_path):
    """Row 'missing, truncated or garbage file'.  Thorough: test_io (missing,
    garbage, empty, truncated EXR/PNG); random bytes: test_fuzz."""
    from defocus_cl import io as dio
    with pytest.raises(dio.ImageIOError, match=r"gone\.exr: no such file"):
        dio.read_image(tmp_path / "gone.exr")
    (tmp_path / "junk.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00garbage" * 20)
    with pytest.raises(dio.ImageIOError, match=r"junk\.png"):
        dio.read_image(tmp_path / "junk.png")
    dio.write_image(tmp_path / "ok.exr", np.random.default_rng(0).random((32, 32, 4)).astype(np.float32))
    data = (tmp_path / "ok.exr").read_bytes()
    (tmp_path / "cut.exr").write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(dio.ImageIOError, match=r"cut\.exr"):
        dio.read_image(tmp_path / "cut.exr")


def test_files_exr_nan_inf_big_roundtrip_and_half_limit(tmp_path):
    """Row 'EXR with NaN/Inf/1e5'.  Thorough: test_io::test_exr_*."""
    from defocus_cl import io as dio
    a = np.zeros((3, 4, 4), np.float32)
    a[0, 0] = [np.nan, np.inf, -np.inf, 1e5]
    a[1, 1] = [1e30, -1e-30, 0.5, 1.0]
    dio.write_image(tmp_path / "f.exr", a)
    b = dio.read_image(tmp_path / "f.exr")
    assert np.array_equal(a.view(np.uint32), b.view(np.uint32))       # bit for bit, NaN payload included
    with pytest.raises(ValueError, match=r"do not fit a half EXR"):
        dio.write_image(tmp_path / "h.exr", a, half=True)
    assert not (tmp_path / "h.exr").exists()
    dio.write_image(tmp_path / "h.exr", a, half="clip")
    assert dio.read_image(tmp_path / "h.exr")[0, 0, 3] == 65504.0


def test_files_png_straight_alpha_premultiplied_exactly_once(tmp_path):
    """Row 'PNG with straight alpha'.  Thorough: test_io::test_png_straight_alpha_is_linearised_then_premultiplied_exactly_once."""
    from defocus_cl import io as dio
    import OpenImageIO as oiio
    px = np.array([[[255, 255, 255, 128], [255, 0, 0, 0], [64, 128, 255, 255]]], np.uint8)
    out = oiio.ImageOutput.create(str(tmp_path / "s.png"))
    spec = oiio.ImageSpec(3, 1, 4, "uint8")
    spec.attribute("oiio:UnassociatedAlpha", 1)
    assert out.open(str(tmp_path / "s.png"), spec) and out.write_image(px)
    out.close()
    got = dio.read_image(tmp_path / "s.png").astype(np.float64)
    lin = dio.srgb_to_linear(px[..., :3] / 255.0)
    a = px[..., 3] / 255.0
    np.testing.assert_allclose(got[..., :3], lin * a[..., None], rtol=0, atol=1e-6)
    np.testing.assert_allclose(got[..., 3], a, rtol=0, atol=1e-7)


def test_files_single_channel_output_not_transposed(tmp_path):
    """Row 'single-channel output'.  Thorough: test_io::test_single_channel_output_is_not_transposed."""
    from defocus_cl import io as dio
    g = np.arange(12, dtype=np.float32).reshape(3, 4) / 12
    for arr in (g, g[..., None]):
        dio.write_image(tmp_path / "g.exr", arr)
        back = dio.read_image(tmp_path / "g.exr")
        assert back.shape == (3, 4, 4) and np.array_equal(back[..., 0], g)


def test_files_failed_write_leaves_old_file_untouched(tmp_path, monkeypatch):
    """Row 'output path exists, render fails halfway'.  Thorough:
    test_io::test_failed_write_leaves_existing_file_untouched, test_cli::test_failed_or_interrupted_render_leaves_the_old_output."""
    from defocus_cl import io as dio
    p = tmp_path / "out.exr"
    dio.write_image(p, np.ones((4, 4, 4), np.float32))
    before = p.read_bytes()
    with pytest.raises(RuntimeError, match="halfway"):
        with dio.atomic_path(p) as tmp:
            with open(tmp, "wb") as fh:
                fh.write(b"partial")
            raise RuntimeError("render failed halfway")
    assert p.read_bytes() == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out.exr"]
