"""Property tests (hypothesis) over random small scenes and radii, sub-pixel ones included.

Issue 7, item 2.  Derandomised (CI is reproducible), few examples, no
deadline; the whole file stays well under a minute on both backends.

Properties already held by test_models (not repeated here): a constant stays
constant under normalised convolution (``test_blur_keeps_a_constant``),
energy is conserved in full mode (``test_blur_full_mode_conserves_the_sum``),
``dc.blur`` stays in the input range (``test_blur_stays_in_the_input_range``).
This file adds: radius -> 0 tends continuously to the identity; rendered
alpha in [0, 1] exactly for every model (mcb included) and sub-pixel cocs;
rendered colour inside the inputs' straight-colour range; equal-depth layers
equal one merged layer; tiled equals untiled; OpenCL equals NumPy within the
tolerance table; memory layouts and byte orders give identical results.
"""
from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, event, given, settings, strategies as st

import defocus_cl as dc

from conftest import REL_L2, assert_close, rel_l2, require_opencl

PROP = settings(max_examples=30, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
APS = st.sampled_from(["disk", "gaussian", "polygon:5", "polygon:6"])
#: radii with the sub-pixel and corner cases weighted in
RADII = st.one_of(st.floats(0.0, 1.5), st.sampled_from([1e-9, 1e-6, 0.0625, 0.5, 0.999, 1.0, 1.001, 2 ** 0.5]),
                  st.floats(1.5, 9.0))
COCS = st.one_of(st.floats(-6.0, 6.0), st.sampled_from([0.0, 0.3, -0.3, 1e-6, -0.999]))
MODELS = st.sampled_from([("convolve", "zero"), ("convolve", "epc"), ("mcb", "zero"), ("mcb", "epc"),
                          ("coombs", "zero"), ("coombs", "epc"), ("rpb", "zero"), ("rpb", "epc"),
                          ("auto", "zero"), ("auto", "epc")])


def as64(a):
    return np.asarray(a, np.float64)


def F32(a):
    return np.asarray(a, np.float32).astype(np.float64)


def random_layers(seed, cocs, h, w, *, lo=0.0, hi=1.0, opaque_back=True):
    """Premultiplied layers with straight colour in [lo, hi]; alpha mixes 0, 1 and fractions."""
    rng = np.random.default_rng(seed)
    layers = []
    for i, c in enumerate(cocs):
        col = lo + (hi - lo) * rng.random((h, w, 3))
        a = rng.random((h, w))
        a = np.where(rng.random((h, w)) < 0.3, 1.0, np.where(rng.random((h, w)) < 0.3, 0.0, a))
        if opaque_back and i == len(cocs) - 1:
            a[:] = 1.0
        layers.append(dc.Layer(F32(np.concatenate([col * a[..., None], a[..., None]], -1)), coc=c))
    return layers


# ---------------------------------------------------------------------------
# radius -> 0 tends continuously to the identity
# ---------------------------------------------------------------------------
@PROP
@given(h=st.integers(1, 12), w=st.integers(1, 12), seed=st.integers(0, 2 ** 31),
       r=st.floats(0.0, 2.0), shrink=st.floats(0.0, 1.0), ap=APS)
def test_radius_to_zero_tends_to_the_identity(backend, h, w, seed, r, shrink, ap):
    aperture = dc.get_aperture(ap)
    img = F32(np.random.default_rng(seed).random((h, w, 3)) * 4 - 1)
    # the kernel's off-centre mass m(r) = 1 - centre weight bounds the change: |K*x - x| <= 2 m max|x|
    def mass(rr):
        k = aperture.kernel(rr)
        return 1.0 - k[k.shape[0] // 2, k.shape[1] // 2]
    r2 = r * shrink                                     # a smaller radius ...
    assert mass(r2) <= mass(r) + 1e-12                  # ... never moves more mass off-centre
    for rr in (r, r2):
        out = as64(dc.blur(img, rr, aperture=ap, backend=backend))
        slack = 1e-12 if backend == "numpy" else 4e-6
        assert np.abs(out - img).max() <= 2 * mass(rr) * np.abs(img).max() + slack
    # and the limit is reached: at r <= 0.5 the disk and the polygons fit in one pixel (exact identity);
    # the Gaussian (sigma = r / 2) moves less than 1e-12 of its mass below r = 0.1
    tiny = 0.5 * shrink if ap != "gaussian" else 0.1 * shrink
    assert mass(tiny) <= 1e-12
    out = as64(dc.blur(img, tiny, aperture=ap, backend=backend))
    assert np.abs(out - img).max() <= (1e-12 if backend == "numpy" else 4e-6) * (1 + np.abs(img).max())


# ---------------------------------------------------------------------------
# alpha in [0, 1] exactly, colour inside the inputs' range
# ---------------------------------------------------------------------------
@PROP
@given(seed=st.integers(0, 2 ** 31), cocs=st.lists(COCS, min_size=1, max_size=4), mb=MODELS, ap=APS,
       h=st.integers(1, 20), w=st.integers(1, 20), lo=st.floats(0.0, 1.0), span=st.floats(0.0, 1.0),
       opaque_back=st.booleans())
def test_render_alpha_in_unit_interval_and_colour_in_input_range(backend, seed, cocs, mb, ap, h, w, lo, span,
                                                                 opaque_back):
    model, boundary = mb
    hi = min(1.0, lo + span)
    sc = dc.Scene(random_layers(seed, cocs, h, w, lo=lo, hi=hi, opaque_back=opaque_back))
    out = as64(dc.render(sc, model=model, boundary=boundary, aperture=ap, backend=backend, samples=16))
    assert out.shape == (h, w, 4) and np.all(np.isfinite(out))
    A = out[..., 3]
    assert A.min() >= 0.0 and A.max() <= 1.0                      # exactly: every path clamps alpha
    if model == "mcb":      # its summed alpha is clamped to 1 but its colour is not: only the absolute range
        assert out[..., :3].min() >= -1e-6 and out[..., :3].max() <= hi * (1 + 1e-6) * len(cocs) + 1e-6
        return
    # coombs/convolve/rpb/auto mix straight colours in [lo, hi] with the weights that make alpha:
    # premultiplied colour lies in [lo * A, hi * A] (non-negative apertures)
    # (inputs are rounded to float32 separately in colour and alpha: 2e-7 relative of slack)
    slack = (1e-12 if backend == "numpy" else 4e-6) + 2e-7 * A[..., None]
    assert np.all(out[..., :3] <= hi * A[..., None] + slack)
    assert np.all(out[..., :3] >= lo * A[..., None] - slack)


# ---------------------------------------------------------------------------
# two layers at equal depth equal one merged layer
# ---------------------------------------------------------------------------
@PROP
@given(seed=st.integers(0, 2 ** 31), c=COCS, c_back=COCS, mb=MODELS, h=st.integers(1, 16), w=st.integers(1, 16))
def test_equal_depth_layers_equal_one_merged_layer(backend, seed, c, c_back, mb, h, w):
    model, boundary = mb
    a, b, back = random_layers(seed, [c, c, c_back], h, w)
    merged = dc.Layer(a.rgba + (1.0 - a.rgba[..., 3:]) * b.rgba, coc=c)     # premultiplied over, first in front
    kw = dict(model=model, boundary=boundary, backend=backend, samples=16)
    layers = [a, b] if c == c_back else [a, b, back]
    ref_layers = [merged] if c == c_back else [merged, back]
    out = dc.render(dc.Scene(layers), **kw)
    ref = dc.render(dc.Scene(ref_layers), **kw)
    assert np.array_equal(out, ref)


# ---------------------------------------------------------------------------
# tiled equals untiled
# ---------------------------------------------------------------------------
@settings(PROP, max_examples=15)
@given(seed=st.integers(0, 2 ** 31), cocs=st.lists(COCS, min_size=1, max_size=3), mb=MODELS,
       h=st.integers(17, 48), w=st.integers(17, 48), divisor=st.integers(2, 5))
def test_tiled_equals_untiled(backend, seed, cocs, mb, h, w, divisor):
    model, boundary = mb
    sc = dc.Scene(random_layers(seed, cocs, h, w))
    kw = dict(model=model, boundary=boundary, samples=16, backend=backend)
    whole = dc.plan(sc, **kw)
    untiled = dc.execute(whole, sc, backend)
    try:
        p = dc.plan(sc, max_device_bytes=whole.peak_device_bytes // divisor, **kw)
    except dc.DeviceMemoryError:
        event("budget below one pass")           # the halo alone exceeds that budget: a clear error, not a wrong image
        return
    assert len(p.passes) > 1                     # the budget did split the frame
    tiled = dc.execute(p, sc, backend)
    assert rel_l2(tiled, untiled) <= REL_L2[backend], (len(p.passes), model, boundary)
    assert np.array_equal(tiled[..., 3] <= 1.0, np.ones((h, w), bool))


# ---------------------------------------------------------------------------
# OpenCL equals NumPy within the tolerance table
# ---------------------------------------------------------------------------
@settings(PROP, max_examples=40)
@given(seed=st.integers(0, 2 ** 31), cocs=st.lists(COCS, min_size=1, max_size=3), mb=MODELS, ap=APS,
       h=st.integers(1, 24), w=st.integers(1, 24))
def test_opencl_equals_numpy_render(seed, cocs, mb, ap, h, w):
    require_opencl()
    model, boundary = mb
    sc = dc.Scene(random_layers(seed, cocs, h, w))
    kw = dict(model=model, boundary=boundary, aperture=ap, samples=16)
    ref = dc.render(sc, backend="numpy", **kw)
    out = dc.render(sc, backend="opencl", **kw)
    assert out.dtype == np.float32 and ref.dtype == np.float64
    assert_close(out, ref, "opencl", what=f"{model}/{boundary}/{ap} cocs={cocs}")


@settings(PROP, max_examples=40)
@given(seed=st.integers(0, 2 ** 31), r=RADII, ap=APS, h=st.integers(1, 40), w=st.integers(1, 70),
       c=st.sampled_from([1, 3, 4]), boundary=st.sampled_from(["zero", "epc"]), hdr=st.booleans())
def test_opencl_equals_numpy_blur(seed, r, ap, h, w, c, boundary, hdr):
    require_opencl()
    img = np.random.default_rng(seed).random((h, w, c))
    if hdr:
        img = np.where(img > 0.97, 1e4, 1e-3 + img * 1e-3)
    img = F32(img)
    ref = dc.blur(img, r, aperture=ap, boundary=boundary, backend="numpy")
    out = dc.blur(img, r, aperture=ap, boundary=boundary, backend="opencl")
    assert_close(out, ref, "opencl", what=f"r={r} {ap} {boundary}")


# ---------------------------------------------------------------------------
# memory layouts and byte orders
# ---------------------------------------------------------------------------
LAYOUTS = st.sampled_from(["strided", "negative-stride", "fortran", ">f4", ">f8", "<f8", "f2", "transposed-view"])


def relayout(x, how):
    if how == "strided":
        big = np.zeros((2 * x.shape[0], 3 * x.shape[1], x.shape[2] + 2), x.dtype)
        big[::2, 1::3, 1:-1] = x
        return big[::2, 1::3, 1:-1]
    if how == "negative-stride":
        return np.ascontiguousarray(x[::-1, ::-1, ::-1])[::-1, ::-1, ::-1]
    if how == "fortran":
        return np.asfortranarray(x)
    if how == "transposed-view":
        return np.ascontiguousarray(x.transpose(1, 0, 2)).transpose(1, 0, 2)
    return x.astype(how)


@PROP
@given(seed=st.integers(0, 2 ** 31), how=LAYOUTS, r=RADII, ap=APS, h=st.integers(1, 16), w=st.integers(1, 16),
       c_f=COCS, c_b=COCS, mb=MODELS)
def test_layouts_and_byte_orders_give_identical_results(backend, seed, how, r, ap, h, w, c_f, c_b, mb):
    model, boundary = mb
    rng = np.random.default_rng(seed)
    x = rng.random((h, w, 4))
    x[..., :3] *= x[..., 3:]
    x = np.asarray(x, np.float16).astype(np.float32)         # representable in every dtype tried
    ref = dc.blur(np.ascontiguousarray(x, dtype="<f4"), r, aperture=ap, backend=backend)
    assert np.array_equal(dc.blur(relayout(x, how), r, aperture=ap, backend=backend), ref)
    bg = np.ascontiguousarray(rng.random((h, w, 4)), dtype=np.float16).astype(np.float32)
    bg[..., 3] = 1.0
    kw = dict(model=model, boundary=boundary, aperture=ap, backend=backend, samples=8)
    ref = dc.render(dc.Scene([dc.Layer(np.ascontiguousarray(x, dtype="<f4"), coc=c_f),
                              dc.Layer(np.ascontiguousarray(bg, dtype="<f4"), coc=c_b)]), **kw)
    out = dc.render(dc.Scene([dc.Layer(relayout(x, how), coc=c_f), dc.Layer(relayout(bg, how), coc=c_b)]), **kw)
    assert np.array_equal(out, ref)
