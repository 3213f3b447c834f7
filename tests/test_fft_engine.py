"""The host FFT engine (defocus_cl.backends.fft_engine) and the planner's engine choice
(defocus_cl.planner.engine): the per-pixel error bound holds on adversarial inputs, exact zeros
per channel, the range clamp, the gather orientation, dark HDR pixels, pixels at risk taken from
the spatial path, and the choice with its reason in the plan."""
from __future__ import annotations

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl.backends import fft_engine
from defocus_cl.backends.numpy_backend import NumpyBackend
from defocus_cl.planner.engine import choose, pixel_tolerance

from conftest import REL_L2, brute_convolve


def _exact(img, fp):
    """Long-double brute-force convolution: exact far below float64's FFT error."""
    w = np.asarray(fp.weights, np.longdouble)
    h = w.shape[0] // 2
    H, W = img.shape[:2]
    pad = np.zeros((H + 2 * h, W + 2 * h) + img.shape[2:], np.longdouble)
    pad[h:h + H, h:h + W] = img
    out = np.zeros(img.shape, np.longdouble)
    for i, j in zip(*np.nonzero(w)):
        out += w[i, j] * pad[i:i + H, j:j + W]
    return out


def _adversarial(n, rng):
    sparse = np.full((n, n), 1e-3) + 1e-4 * rng.random((n, n))
    sparse[n // 4::n // 2, n // 4::n // 2] = 1e4
    impulse = np.zeros((n, n))
    impulse[n // 2, n // 3] = 1.0
    half = rng.random((n, n))
    half[:, : n // 2] = 0
    return {"uniform": rng.random((n, n)), "sparse HDR": sparse, "impulse": impulse, "half zero": half,
            "checker": (np.indices((n, n)).sum(0) % 2).astype(float), "lognormal": np.exp(rng.normal(0, 4, (n, n)))}


@pytest.mark.parametrize("r", [3.0, 11.5])
def test_error_bound_holds_on_adversarial_inputs(rng, r):
    """The per-pixel bound E (module docs) is above the measured error on every case, per
    channel, and the bound is not vacuous (it is within 1e4 of the error on some case)."""
    fp = dc.get_aperture("disk").footprint(r)
    n = 72
    cases = _adversarial(n, rng)
    img = np.stack(list(cases.values())[:4], axis=2)
    img2 = np.stack(list(cases.values())[2:], axis=2)
    ratios = []
    for x in (img, img2):
        rep = {}
        out = fft_engine.convolve(x, fp, rel_tol=1.0, report=rep)  # no pixel at risk at rel_tol 1
        exact = _exact(x, fp)
        L0, L1 = rep["grid"]
        for c in range(4):
            rms = np.sqrt(np.sum(x[..., c] ** 2) / (L0 * L1))
            bound = fft_engine.error_bound(rms, L0, L1)
            err = float(np.max(np.abs(out[..., c].astype(np.longdouble) - exact[..., c])))
            assert err <= bound, (c, err, bound)
            ratios.append(err / bound)
    assert max(ratios) > 1e-4


@pytest.mark.parametrize("aperture", ["disk", "polygon:5", "gaussian"])
def test_fft_matches_the_spatial_reference_and_keeps_exact_zeros_per_channel(rng, aperture):
    """A pure-green patch: red and blue stay exactly 0 everywhere; every pixel whose exact value
    is 0 is 0; non-negative input gives non-negative output; an asymmetric kernel gathers."""
    img = np.zeros((50, 70, 4))
    img[10:30, 10:25] = rng.random((20, 15, 4))
    img[20:40, 40:60, 1] = rng.random((20, 20))
    img[20:40, 40:60, 3] = 1.0
    fp = dc.get_aperture(aperture).footprint(6.3)
    ref = brute_convolve(img, fp)
    out = fft_engine.convolve(img, fp, rel_tol=pixel_tolerance(np.float64))
    assert np.all(out[ref == 0] == 0)
    assert np.all(out[:, 35:, 0] == 0) and np.all(out[:, 35:, 2] == 0)
    assert out.min() >= 0
    assert np.linalg.norm(out - ref) / np.linalg.norm(ref) <= REL_L2["numpy"]


def test_signed_input_is_clamped_to_the_range_it_implies(rng):
    img = rng.normal(size=(40, 40, 1))
    fp = dc.get_aperture("disk").footprint(5.0)
    out = fft_engine.convolve(img, fp, rel_tol=1e-12)
    s = fp.weights.sum()
    assert out.min() >= min(0, img.min()) * s and out.max() <= max(0, img.max()) * s
    assert np.linalg.norm(out - brute_convolve(img, fp)) <= 1e-12 * np.linalg.norm(out)


def sparse_hdr(n, step, seed=0):
    """Issue 22's sparse HDR case: 1e-3 plus up to 1e-4 of noise, points of 1e4 at
    (step/2 + step i, step/2 + step j), all four channels alike."""
    rng = np.random.default_rng(seed)
    x = np.repeat(1e-3 + 1e-4 * rng.random((n, n, 1)), 4, axis=2)
    x[step // 2::step, step // 2::step] = 1e4
    return x


@pytest.mark.parametrize("r", [16.0, 40.0])
def test_sparse_hdr_dark_pixels_keep_float32_accuracy(r):
    """Dark pixels (exact value < 1e-2) next to 1e4 points: the FFT adds at most the float32
    tolerance, and the float32 result is within that plus its rounding."""
    x = sparse_hdr(192, 96)
    fp = dc.get_aperture("disk").footprint(r)
    exact = brute_convolve(x, fp)
    dark = exact < 1e-2
    assert dark.sum() > 10000
    tol = pixel_tolerance(np.float32)
    out = fft_engine.convolve(x.astype(np.float32), fp, rel_tol=tol, dtype=np.float32)
    rel = np.abs(out - exact)[dark] / exact[dark]
    assert rel.max() <= tol + 2.0 ** -24 * 2, rel.max()


@pytest.mark.parametrize("boundary", ["zero", "epc"])
def test_pixels_at_risk_come_from_the_spatial_path(boundary):
    """A 1e12 point beside 1e-6 pixels at float64's tolerance: the FFT's error would swamp the
    dark pixels, the engine takes them from ``spatial()`` and every pixel keeps the tolerance
    (with EPC too, where the frame's edge divides the sums by beta < 1)."""
    x = np.full((64, 64, 1), 1e-6)
    x[32, 32] = 1e12
    fp = dc.get_aperture("disk").footprint(8.0)
    exact = brute_convolve(x, fp)
    if boundary == "epc":
        exact = exact / brute_convolve(np.ones((64, 64, 1)), fp)
    calls = []

    def spatial():
        calls.append(1)
        return exact
    rep = {}
    tol = pixel_tolerance(np.float64)
    out = fft_engine.convolve(x, fp, rel_tol=tol, spatial=spatial, report=rep, boundary=boundary)
    assert calls == [1] and rep["at_risk"] > 1000
    assert np.max(np.abs(out - exact) / exact) <= tol
    # without the fallback the dark pixels are far off: the recomputation is what holds them
    raw = fft_engine.convolve(x, fp, rel_tol=tol, boundary=boundary)
    assert np.max(np.abs(raw - exact) / exact) > 100 * tol


class _CPUish(NumpyBackend):
    """The NumPy reference with a cost model, as a CPU OpenCL device has."""

    def convolution_seconds(self, shape, footprint):
        return shape[0] * shape[1] * footprint.weights.size * 1e-9


def test_auto_chooses_from_radius_size_and_data(rng):
    be = _CPUish()
    small = dc.get_aperture("disk").footprint(2.0)
    big = dc.get_aperture("disk").footprint(60.0)
    img = rng.random((512, 512, 4))
    assert choose(be, small, (512, 512), lambda: img)[0] == "spatial"
    engine, why = choose(be, big, (512, 512), lambda: img)
    assert engine == "fft" and "fft ~" in why
    # the same radius on sparse HDR data in float64: the FFT cannot keep 1e-12 on dark pixels
    engine, why = choose(be, big, (512, 512), lambda: sparse_hdr(512, 256))
    assert engine == "spatial" and why.startswith("HDR")
    assert choose(NumpyBackend(), big, (512, 512), lambda: img)[0] == "spatial"   # the reference
    assert choose(be, big, (512, 512), lambda: img, "spatial")[0] == "spatial"
    assert choose(NumpyBackend(), small, (512, 512), lambda: img, "fft")[0] == "fft"
    with pytest.raises(ValueError, match=r"engine must be one of .*'fft'.*, got 'gpu'"):
        choose(be, big, (512, 512), lambda: img, "gpu")


def test_the_plan_names_each_layers_engine_and_why(rng):
    fg = np.zeros((96, 96, 4))
    fg[:, :48] = [0.2, 0.4, 0.1, 1.0]
    sc = dc.Scene([dc.Layer(fg, coc=2.0), dc.Layer(rng.random((96, 96, 4)) * [1, 1, 1, 0] + [0, 0, 0, 1], coc=30.0)])
    p = dc.plan(sc, backend="numpy", engine="fft")
    assert [o.engine for o in p.ops if o.op == "convolve"] == ["fft", "fft"]
    assert "engine fft: engine='fft' asked" in str(p)
    p = dc.plan(sc, backend="numpy")
    assert {o.engine for o in p.ops if o.op == "convolve"} == {"spatial"}
    with pytest.raises(ValueError, match="engine must be one of"):
        dc.plan(sc, engine="vkfft")


@pytest.mark.parametrize("model", ["convolve", "mcb", "coombs", "auto"])
@pytest.mark.parametrize("boundary", ["zero", "epc"])
def test_every_convolution_model_renders_alike_on_both_engines(backend, rng, model, boundary):
    fg = np.zeros((60, 80, 4))
    fg[10:50, 5:45] = [0.5, 0.2, 0.0, 1.0]
    fg[20:30, 50:70] = [0.0, 0.3, 0.0, 0.6]
    bg = rng.random((60, 80, 4)) * [1, 1, 1, 0] + [0, 0, 0, 1]
    sc = dc.Scene([dc.Layer(fg, coc=-7.0), dc.Layer(bg, coc=12.0)])
    kw = dict(model=model, boundary=boundary, backend=backend, samples=64)
    ref = np.asarray(dc.render(sc, engine="spatial", **kw), np.float64)
    out = np.asarray(dc.render(sc, engine="fft", **kw), np.float64)
    assert np.all(out[ref == 0] == 0)
    assert np.linalg.norm(out - ref) / np.linalg.norm(ref) <= REL_L2[backend] * 2
    assert 0 <= out[..., 3].min() and out[..., 3].max() <= 1


def test_opencl_cpu_device_predicts_its_convolutions(opencl_backend):
    """A CPU OpenCL device has a cost model, so ``auto`` may choose the FFT there."""
    be = opencl_backend
    t = be.convolution_seconds((1024, 1024), dc.get_aperture("disk").footprint(32.0))
    if be.rt.is_cpu:
        assert t is not None and t > 0
    else:
        assert t is None


def test_kept_spectra_give_the_same_result_and_go_at_the_end(rng):
    """A fit's renders reuse each layer window's forward transform (keep_spectra): the results
    are those of fresh transforms, bit for bit, one transform is kept per source, none after."""
    img = rng.random((70, 90, 4))
    img[:, :30] = 0
    fps = [dc.get_aperture("disk").footprint(r) for r in (4.0, 9.5, 4.0)]
    fresh = [fft_engine.convolve(img, fp, rel_tol=1e-12) for fp in fps]
    with fft_engine.keep_spectra():
        with fft_engine.keep_spectra():       # nested: the outermost block owns the cache
            kept = [fft_engine.convolve(img, fp, rel_tol=1e-12, source=(img, "w")) for fp in fps]
        assert len(fft_engine._kept.cache) == 1
    assert fft_engine._kept.cache is None
    for a, b in zip(fresh, kept):
        assert np.array_equal(a, b)


def test_a_corner_of_zeros_as_big_as_a_corners_taps_is_exactly_zero(rng):
    """The support is skipped only when a channel has fewer zeros than any pixel's in-image taps:
    a 2 x 2 block of zeros in a corner (the corner pixel's 4 taps of a 3 x 3 kernel) is exactly
    0 there; three zeros leave no pixel without a non-zero tap."""
    fp = dc.get_aperture("disk").footprint(0.9)
    assert fp.weights.shape == (3, 3) and np.all(fp.weights > 0)
    img = rng.random((20, 30, 1)) + 0.5
    img[:2, :2] = 0
    out = fft_engine.convolve(img, fp, rel_tol=1e-12)
    assert out[0, 0, 0] == 0
    assert np.count_nonzero(out == 0) == 1
    img[1, 1] = 1.0
    out = fft_engine.convolve(img, fp, rel_tol=1e-12)
    assert np.count_nonzero(out == 0) == 0
