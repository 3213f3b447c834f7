"""The literal EPC division of thesis eq. 3.5, measured (issue 7, item 3).

Eq. 3.5 as written divides the blurred front layer by its own alpha map,
``EPC = (h * P_f) / alpha`` with ``alpha = h * A_f``, and composites
``alpha * EPC + (1 - alpha) * C``.  The shipped models use the division-free
form ``h * P_f + (1 - alpha) C`` (docs/design.md §3), which is the same in exact
arithmetic.  Here the literal form (``coombs_literal`` in ``tests/_support/literal_epc.py``)
runs on a scene whose front layer has constant straight colour and alpha in
bands of ``10**-k`` (k = 0..20, then 1e-30, 1e-45 and exactly 0), so every
band has one exact EPC value: the straight colour (0.5, 0.25, 0.75).

Measured (NumPy 2.x pocketfft; numbers in docs/guarantees.md):

* spatial convolution (the NumPy reference's), unguarded: error ~ 2e-15 /
  alpha (float64 row-prefix rounding), inside [0, 1] for every alpha > 0
  down to 1e-45, but 0/0 = NaN where alpha is exactly 0;
* float64 FFT (``conv="fft"``): error ~ 2e-16 / alpha (FFT noise over a
  normaliser of that size); above 1e-6 for alpha <= 1e-10, leaves the
  colour range for alpha <= 1e-13, leaves [0, 1] (or is NaN: the noise is
  exactly 0 somewhere) for alpha <= 1e-16;
* float32 FFT (what a GPU FFT path would give; computed here with
  ``scipy.fft`` in single precision): error ~ 1e-7 / alpha; above 1e-6 for
  alpha <= 1e-2, leaves [0, 1] for alpha <= 1e-7.

The shipped path (``dc.render(model="coombs")``, both boundaries, both
backends) is finite, inside the input range and within the tolerance table
of the float64 reference on every band, alpha = 0 and float32 denormals
included.  The shipped FFT engine never feeds its noise to a division: its support is exact, so
pixels whose exact value is 0 are 0 (test_hard_cases::test_conv_no_fft_path_exact_zeros_stay_zero),
and coombs multiplies rather than divides by alpha.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import defocus_cl as dc
from _support.literal_epc import coombs_literal

from conftest import REL_L2, assert_close

COL = np.array([0.5, 0.25, 0.75])        # straight colour of the front layer: the exact EPC value
ALPHAS = [10.0 ** -k for k in range(21)] + [1e-30, 1e-45, 0.0]
BW, H = 20, 16                           # band width, height
C_FRONT, C_BACK = -3.0, 4.0              # front layer in front of the focus plane, background behind


def band_scene():
    W = BW * len(ALPHAS)
    fg = np.zeros((H, W, 4))
    for i, a in enumerate(ALPHAS):
        fg[:, i * BW:(i + 1) * BW, :3] = COL * a
        fg[:, i * BW:(i + 1) * BW, 3] = a
    bg = np.ones((H, W, 4))
    bg[..., :3] = 0.3
    return dc.Scene([dc.Layer(fg, coc=C_FRONT, name="front"), dc.Layer(bg, coc=C_BACK, name="back")])


def interior(i, h):
    """Pixels of band i whose whole footprint lies in the band (and in the frame)."""
    return slice(h, H - h), slice(i * BW + h + 1, (i + 1) * BW - h - 1)


def fft32_convolve(img, fp):
    """Zero-padded gather convolution by a single-precision FFT (scipy.fft keeps float32)."""
    import scipy.fft as sf
    h = fp.half
    Hh, Ww, _ = img.shape
    sh = (Hh + 2 * h, Ww + 2 * h)
    k = np.ascontiguousarray(fp.weights[::-1, ::-1], np.float32)
    F = sf.rfft2(img.astype(np.float32), s=sh, axes=(0, 1)) * sf.rfft2(k, s=sh)[..., None]
    full = sf.irfft2(F, s=sh, axes=(0, 1))
    assert full.dtype == np.float32
    return full[h:h + Hh, h:h + Ww].astype(np.float64)


def per_band(epc, h):
    """(alpha, max |EPC colour - exact|, EPC inside [0, 1] and finite) per band."""
    rows = []
    for i, a in enumerate(ALPHAS):
        e = epc[interior(i, h)]
        with np.errstate(invalid="ignore"):
            err = float(np.abs(e[..., :3] - COL).max()) if np.all(np.isfinite(e)) else math.inf
            inside = bool(np.all(np.isfinite(e)) and e.min() >= 0 and e.max() <= 1)
        rows.append((a, err, inside))
    return rows


def threshold(rows):
    """The largest alpha whose EPC leaves [0, 1] (or is not finite); every larger alpha stays inside."""
    bad = [a for a, _, inside in rows if not inside]
    return max(bad) if bad else None


@pytest.fixture(scope="module")
def measured():
    sc = band_scene()
    fp = dc.Disk().footprint(C_FRONT)
    with np.errstate(all="ignore"):
        spatial, (epc_s,) = coombs_literal(sc, conv="spatial")
        fft, (epc_f,) = coombs_literal(sc, conv="fft")
        guarded, _ = coombs_literal(sc, conv="spatial", guard=True)
        hp32 = fft32_convolve(sc.layers[0].rgba, fp)
        epc_32 = hp32 / hp32[..., 3:4]
    return dict(scene=sc, h=fp.half, spatial=spatial, fft=fft, guarded=guarded,
                epc_spatial=epc_s, epc_fft=epc_f, epc_fft32=epc_32)


def test_literal_spatial_is_nan_exactly_where_alpha_is_zero(measured):
    h = measured["h"]
    rows = per_band(measured["epc_spatial"], h)
    for a, err, inside in rows:
        if a == 0.0:
            assert not inside and math.isinf(err)                 # 0 / 0
            assert np.isnan(measured["spatial"][interior(len(ALPHAS) - 1, h)]).all()
        else:   # float64 row-prefix rounding ~ 2e-15 absolute over alpha, but inside [0, 1] down to 1e-45
            assert inside and err * a <= 1e-14, (a, err)


def test_literal_fft_float64_epc_threshold(measured):
    rows = per_band(measured["epc_fft"], measured["h"])
    t = threshold(rows)
    assert t is not None and 1e-17 <= t <= 1e-14, f"float64-FFT EPC leaves [0, 1] below alpha {t}"
    for a, err, inside in rows:
        if a > 1e-14:
            assert inside, a
            assert err * a <= 1e-14, (a, err)                      # noise ~ 2e-16 over alpha
        if a >= 1e-8:
            assert err <= 1e-6, (a, err)                           # float32-grade only down to here
    # the colour range [0.25, 0.75] is left (by > 1e-3) already near alpha 1e-13
    first_off = max(a for a, err, _ in rows if err > 1e-3)
    assert 1e-15 <= first_off <= 1e-12, first_off


def test_literal_fft_float32_epc_threshold(measured):
    rows = per_band(measured["epc_fft32"], measured["h"])
    t = threshold(rows)
    assert t is not None and 1e-9 <= t <= 1e-6, f"float32-FFT EPC leaves [0, 1] below alpha {t}"
    for a, err, inside in rows:
        if a > 1e-6:
            assert inside, a
            assert err * a <= 1e-5, (a, err)
    off6 = max(a for a, err, _ in rows if err > 1e-6)
    assert off6 >= 1e-3, off6            # float32 tolerance is lost already at alpha ~ 1e-2


def test_literal_forms_agree_with_the_shipped_form_where_alpha_is_not_tiny(measured):
    """Where alpha is well above the thresholds the literal form equals the shipped one."""
    ref = dc.render(measured["scene"], model="coombs", backend="numpy")
    h = measured["h"]
    for i, a in enumerate(ALPHAS):
        if a >= 1e-8:
            sl = interior(i, h)
            np.testing.assert_allclose(measured["spatial"][sl], ref[sl], rtol=0, atol=1e-13)
            np.testing.assert_allclose(measured["fft"][sl], ref[sl], rtol=0, atol=1e-13)
    np.testing.assert_allclose(measured["guarded"], ref, rtol=0, atol=1e-13)


@pytest.mark.parametrize("boundary", ["zero", "epc"])
def test_shipped_coombs_is_finite_and_in_range_on_every_band(backend, measured, boundary):
    sc = measured["scene"]
    out = np.asarray(dc.render(sc, model="coombs", boundary=boundary, backend=backend), np.float64)
    assert np.all(np.isfinite(out))
    A = out[..., 3]
    assert A.min() >= 0 and A.max() <= 1
    # inputs: colour in [0, 1], straight colours 0.25..0.75 (front) and 0.3 (back)
    slack = 1e-12 if backend == "numpy" else 1e-6
    assert out[..., :3].min() >= 0 and out[..., :3].max() <= 1 + slack
    assert np.all(out[..., :3] <= 0.75 * A[..., None] + slack)
    assert np.all(out[..., :3] >= 0.25 * A[..., None] - slack)
    if backend == "numpy":
        return  # the NumPy render is the reference itself: the range checks above are its test
    ref = np.asarray(dc.render(sc, model="coombs", boundary=boundary, backend="numpy"), np.float64)
    assert_close(out, ref, backend, what=f"coombs {boundary}")
    # per band, too: the tiny-alpha bands are the background blurred, to the same tolerance
    h = measured["h"]
    for i, a in enumerate(ALPHAS):
        sl = interior(i, h)
        err = float(np.abs(out[sl] - ref[sl]).max())
        assert err <= 10 * REL_L2[backend], (a, err)
