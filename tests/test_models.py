"""The models against the thesis' own claims (Coombs 2007, ch. 2-3, App. A) and
the model rows of the hard cases in docs/guarantees.md, on every backend.

NumPy float64 is exact where the math is exact; OpenCL (float32) is held to
the tolerance table of conftest.  Scenes are 24-112 px so the file runs in
seconds.
"""
from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from scipy.ndimage import gaussian_filter
from scipy.signal import fftconvolve

import defocus_cl as dc
from defocus_cl.aperture import Aperture, Disk, Footprint

dc.available_backends()   # fill the backend registry first: see test_backend_registry_is_import_order_independent
from defocus_cl.backends.numpy_backend import convolve as np_convolve  # noqa: E402
from _support.literal_epc import coombs_literal

from conftest import assert_close, rel_l2

F32 = lambda a: np.asarray(a, np.float32).astype(np.float64)   # noqa: E731  float32-representable copy


def as64(a):
    return np.asarray(a, np.float64)


def assert_exact(actual, expected, backend, *, what=""):
    """Bit-exact on NumPy; within the float32 tolerance on OpenCL."""
    if backend == "numpy":
        assert np.array_equal(actual, expected), f"{what}: max |diff| {np.abs(as64(actual) - expected).max():.3g}"
    else:
        assert_close(actual, expected, backend, what=what)


def abs_tol(backend):
    """Absolute per-pixel slack for values in [0, 1] (float32: a few ulp of 1 after a few ops)."""
    return 1e-13 if backend == "numpy" else 2e-6


def psnr(a, b, border=0):
    d = as64(a) - as64(b)
    if border:
        d = d[border:-border, border:-border]
    mse = float(np.mean(d * d))
    return math.inf if mse == 0 else 10 * math.log10(1.0 / mse)


# ---------------------------------------------------------------------------
# scenes
# ---------------------------------------------------------------------------
SH, SW, EDGE = 32, 96, 47          # step-edge scenes: x <= EDGE is the occluder


def step_scene(c_f, c_b, *, fg=0.75, behind=0.25, open_=0.25):
    """Thesis eq. 2.8 (behind = 0.25) / eq. 2.15 (behind = 1): an opaque grey
    foreground for x <= 0 over a grey background."""
    f = np.zeros((SH, SW, 4))
    f[:, :EDGE + 1] = [fg, fg, fg, 1.0]
    b = np.ones((SH, SW, 4))
    b[:, :EDGE + 1, :3] = behind if np.isscalar(behind) else behind[:, :EDGE + 1]
    b[:, EDGE + 1:, :3] = open_
    return dc.Scene([dc.Layer(f, coc=c_f, name="fg"), dc.Layer(b, coc=c_b, name="bg")])


def textures(seed=7, n=64, smooth=1.5):
    rng = np.random.default_rng(seed)

    def tex():
        x = rng.random((n, n, 3))
        return np.stack([gaussian_filter(x[..., c], smooth) for c in range(3)], -1) * 0.9 + 0.05

    yy, xx = np.mgrid[:n, :n]
    a = (((xx - 0.47 * n) / (0.28 * n)) ** 2 + ((yy - 0.53 * n) / (0.22 * n)) ** 2 <= 1).astype(float)
    a = np.clip(gaussian_filter(a, 0.7), 0, 1)
    fg = F32(np.concatenate([tex() * a[..., None], a[..., None]], -1))
    bg = F32(np.concatenate([tex(), np.ones((n, n, 1))], -1))
    return fg, bg


def two_layer(c_f, c_b, **kw):
    fg, bg = textures(**kw)
    return dc.Scene([dc.Layer(fg, coc=c_f, name="fg"), dc.Layer(bg, coc=c_b, name="bg")])


def segment_fraction(d, r):
    """Fraction of a disk of radius r beyond a chord at distance d from its centre."""
    return (r * r * math.acos(d / r) - d * math.sqrt(r * r - d * d)) / (math.pi * r * r)


# ---------------------------------------------------------------------------
# thesis eq. 2.8: in-focus occluder
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("r", [5.0, 8.5])
def test_eq28_in_focus_occluder_coombs_and_rpb_give_all_in_focus(backend, r):
    sc = step_scene(0.0, r)
    aif = sc.composite()
    b = int(math.ceil(r)) + 1
    inner = (slice(b, -b), slice(b, -b))         # the frame border (zero padding) aside
    # coombs with EPC: exact over the whole frame (the constant back layer is renormalised exactly)
    out = dc.render(sc, model="coombs", boundary="epc", backend=backend)
    assert_exact(out, aif, backend, what="coombs/epc")
    # coombs with zero padding: exact under the occluder, within 1 ulp elsewhere in the interior
    out = as64(dc.render(sc, model="coombs", boundary="zero", backend=backend))
    assert_exact(out[:, :EDGE + 1], aif[:, :EDGE + 1], backend, what="coombs/zero under the occluder")
    np.testing.assert_allclose(out[inner], aif[inner], rtol=0, atol=abs_tol(backend) * 10)
    # the ray model: exact in the interior
    out = dc.render(sc, model="rpb", backend=backend, samples=256)
    assert_exact(out[inner], aif[inner], backend, what="rpb")


@pytest.mark.parametrize("r", [5.0, 8.5, 12.0])
def test_eq28_mcb_overshoot_and_undershoot(backend, r):
    """Fig. 2.3 right: with the foreground in focus MCB adds the background's
    blurred-out support on both sides of the edge.  Just inside the
    foreground, MCB = 0.75 + 0.25 * (fraction of the disk across the edge);
    the edge is 0.5 px from the pixel centre, so that fraction is the circular
    segment beyond a chord at d = 0.5: about 0.46 here."""
    sc = step_scene(0.0, r)
    out = as64(dc.render(sc, model="mcb", backend=backend))
    row = out[SH // 2, :, 0]
    seg = segment_fraction(0.5, r)
    peak_expected = 0.75 + 0.25 * seg
    under_expected = 0.25 * (1.0 - seg)
    # the analytic values, to the disk's pixel discretisation (stated: 2e-3)
    assert abs(row[EDGE] - peak_expected) < 2e-3, (row[EDGE], peak_expected)
    assert abs(row[EDGE + 1] - under_expected) < 2e-3, (row[EDGE + 1], under_expected)
    assert row[EDGE] - 0.75 > 0.1 and 0.25 - row[EDGE + 1] > 0.1           # a visible Mach-band-like artifact
    # the discrete kernel's own fraction, tightly
    k = Disk().kernel(r)
    h = k.shape[0] // 2
    assert row[EDGE] == pytest.approx(0.75 + 0.25 * k[:, h + 1:].sum(), abs=abs_tol(backend))
    assert row[EDGE + 1] == pytest.approx(0.25 * k[:, h:].sum(), abs=abs_tol(backend))
    # the overshoot is largest at the edge and dies out a radius away from it
    mid = row[EDGE - 2 * h:EDGE + 2 * h]
    assert row[EDGE] == pytest.approx(mid.max(), abs=abs_tol(backend))
    assert row[EDGE + 1] == pytest.approx(mid.min(), abs=abs_tol(backend))
    assert np.allclose(row[EDGE - h - 1:EDGE - h + 1], 0.75, atol=abs_tol(backend))
    assert np.allclose(row[EDGE + h + 1:EDGE + h + 3], 0.25, atol=abs_tol(backend))
    # the all-in-focus truth that coombs/rpb reproduce is far away
    assert np.abs(out - sc.composite()).max() > 0.1


# ---------------------------------------------------------------------------
# thesis eq. 2.15: seeing through a defocused occluder
# ---------------------------------------------------------------------------
def test_eq215_bright_occluded_background_shows_through(backend):
    c_f, c_b = -6.0, 6.0                 # focus between the planes: d_f < d_o < d_b
    bright = step_scene(c_f, c_b, behind=1.0)
    dim = step_scene(c_f, c_b, behind=0.25)
    y = SH // 2
    res = {}
    for name, sc in (("bright", bright), ("dim", dim)):
        for m in ("mcb", "coombs", "rpb"):
            res[name, m] = as64(dc.render(sc, model=m, backend=backend, samples=512))
    fg_side = slice(EDGE - 3, EDGE + 1)          # foreground pixels within 3 px of the edge
    for m in ("coombs", "rpb"):
        seen = res["bright", m][y, fg_side, 0]
        assert np.all(seen > res["bright", "mcb"][y, fg_side, 0] + 0.04), (m, seen)
        assert np.all(seen > res["dim", m][y, fg_side, 0] + 0.04), (m, seen)
    # under rpb the edge is brighter than the foreground itself: light from behind it
    assert res["bright", "rpb"][y, EDGE, 0] > 0.75 + 0.05
    # MCB cannot see behind the occluder at all
    assert res["bright", "mcb"][y, :, 0].max() <= 0.75 + abs_tol(backend)


def test_eq215_mcb_is_independent_of_the_occluded_background(backend, rng):
    """Fig. 2.3 caption: 'These results do not change if the occluded background region is altered.'"""
    for c_f, c_b in ((-6.0, 6.0), (0.0, 7.0), (-4.0, 0.0), (3.0, 9.0)):
        outs = [dc.render(step_scene(c_f, c_b, behind=v), model="mcb", backend=backend)
                for v in (0.25, 1.0, F32(rng.random((SH, SW, 3))))]
        assert np.array_equal(outs[0], outs[1]) and np.array_equal(outs[0], outs[2]), (c_f, c_b)
        if c_f != 0:   # while the physical models do change
            a = dc.render(step_scene(c_f, c_b, behind=0.25), model="coombs", backend=backend)
            b = dc.render(step_scene(c_f, c_b, behind=1.0), model="coombs", backend=backend)
            assert np.abs(as64(a) - as64(b)).max() > 0.05


# ---------------------------------------------------------------------------
# coombs vs the ray model
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("c_f,c_b", [(0.0, 6.0), (0.0, 9.5), (-6.0, 0.0), (-9.5, 0.0)])
def test_coombs_equals_rpb_when_a_plane_is_in_focus(backend, c_f, c_b):
    """Thesis §4.1: with one plane in focus the two models coincide.  What is
    left is rpb's own error as a disk integrator (finite samples, bilinear
    taps), which we measure on the same layer alone and use as the bound:
    fg in focus:  coombs - rpb = (1 - A_f) (h_b*P_b - S_b P_b)
    bg in focus:  coombs - rpb = (h_f*P_f - S_f P_f) - (h_f*A_f - S_f A_f) P_b
    (S = rpb's sample average), pointwise."""
    n = 512
    sc = two_layer(c_f, c_b)
    fg, bg = (l.rgba for l in sc.layers)
    coombs = as64(dc.render(sc, model="coombs", backend=backend))
    rpb = as64(dc.render(sc, model="rpb", backend=backend, samples=n))
    diff = np.abs(coombs - rpb)
    if c_f == 0:
        single = dc.Scene([dc.Layer(bg, coc=c_b)])
        e = np.abs(as64(dc.render(single, model="convolve", backend=backend))
                   - as64(dc.render(single, model="rpb", backend=backend, samples=n)))
        bound = (1.0 - fg[..., 3:]) * e
    else:
        single = dc.Scene([dc.Layer(fg, coc=c_f)])
        e = np.abs(as64(dc.render(single, model="convolve", backend=backend))
                   - as64(dc.render(single, model="rpb", backend=backend, samples=n)))
        bound = e + e[..., 3:] * bg
    slack = 1e-13 if backend == "numpy" else 1e-5
    assert np.all(diff <= bound + slack), float((diff - bound).max())
    # and that error is small in absolute terms: below 1e-3 RMS, 60+ dB
    assert np.sqrt(np.mean(diff ** 2)) < 1e-3
    assert diff.max() > 0     # the bound is met by a real difference, not by two equal images


@pytest.mark.parametrize("c_f,c_b", [(-4.0, 5.0), (4.0, 8.0), (-7.0, -3.0)])
def test_coombs_is_measurably_worse_than_converged_rpb_when_both_defocused(backend, c_f, c_b):
    sc = two_layer(c_f, c_b)
    ref = dc.render(sc, model="rpb", backend=backend, samples=2048)
    half = dc.render(sc, model="rpb", backend=backend, samples=1024)
    b = int(max(abs(c_f), abs(c_b))) + 2
    ref_noise = psnr(half, ref, b)                   # how converged the reference is
    p_coombs = psnr(dc.render(sc, model="coombs", backend=backend), ref, b)
    p_rpb = psnr(dc.render(sc, model="rpb", backend=backend, samples=256), ref, b)
    p_mcb = psnr(dc.render(sc, model="mcb", backend=backend), ref, b)
    assert ref_noise > p_coombs + 30, (ref_noise, p_coombs)
    assert p_coombs < 60, p_coombs                   # measurably approximate (thesis: 'roughly equal' to RPB)
    assert p_rpb > p_coombs + 15, (p_rpb, p_coombs)
    assert p_coombs > p_mcb + 5, (p_coombs, p_mcb)   # yet far better than MCB


# ---------------------------------------------------------------------------
# the ray model converges
# ---------------------------------------------------------------------------
def tent_limit_kernel(r, ov=32):
    """The n -> inf limit of rpb on one plane: the continuous disk convolved with
    the bilinear tent, at integer offsets (supersampled ``ov`` x per pixel)."""
    half = int(math.ceil(r)) + 1
    n = (2 * half + 1) * ov
    c = (np.arange(n) - (n - 1) / 2) / ov
    X, Y = np.meshgrid(c, c)
    disk = (X * X + Y * Y <= r * r).astype(float)
    t = 1.0 - np.abs(np.arange(-ov, ov + 1) / ov)
    dt = fftconvolve(disk, np.outer(t, t), mode="same")
    idx = np.arange(-half, half + 1) * ov + (n - 1) // 2
    k = np.clip(dt[np.ix_(idx, idx)], 0, None)
    return Footprint(k / k.sum(), "spans", None, r, "tent-disk")


def test_rpb_converges_to_disk_convolution_on_one_plane(backend, rng):
    """rpb samples with bilinear taps, so its limit is the disk convolved with a
    bilinear tent, not the area-coverage disk kernel: the two differ by the
    smoothing of a tent (variance 1/6 per axis) against a box (1/12).  On
    white noise, r = 5.3, that is 1.6e-3 relative L2; we assert < 3e-3 against
    the area kernel and 4x closer to the tent limit."""
    r = 5.3
    img = F32(np.concatenate([rng.random((64, 64, 3)), np.ones((64, 64, 1))], -1))
    sc = dc.Scene([dc.Layer(img, coc=r)])
    b = int(math.ceil(r)) + 2
    I = (slice(b, -b), slice(b, -b))
    ref = as64(dc.render(sc, model="rpb", backend=backend, samples=8192))
    area = as64(dc.render(sc, model="convolve", backend=backend))
    tent = np_convolve(img, tent_limit_kernel(r))
    e_area, e_tent = rel_l2(ref[I], area[I]), rel_l2(ref[I], tent[I])
    assert e_area < 3e-3, e_area
    assert e_tent < e_area / 4, (e_tent, e_area)
    errs = [rel_l2(as64(dc.render(sc, model="rpb", backend=backend, samples=n))[I], ref[I]) for n in (16, 64, 256, 1024)]
    assert all(a > b_ for a, b_ in zip(errs, errs[1:])), errs
    assert errs[-1] < errs[0] / 30, errs


def test_rpb_converges_on_two_defocused_layers(backend):
    sc = two_layer(-5.0, 6.0, smooth=0.8)
    ref = dc.render(sc, model="rpb", backend=backend, samples=4096)
    errs = [rel_l2(dc.render(sc, model="rpb", backend=backend, samples=n), ref) for n in (16, 64, 256, 1024)]
    assert all(a > b_ for a, b_ in zip(errs, errs[1:])), errs
    assert errs[-1] < errs[0] / 20, errs
    # default samples (>= 256) are well converged: > 40 dB against the reference everywhere
    assert psnr(dc.render(sc, model="rpb", backend=backend), ref) > 55


# ---------------------------------------------------------------------------
# Appendix A: energy-preserving convolution at the frame border
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("c_f,c_b", [(-6.0, 4.0), (0.0, 8.0), (-3.0, 7.0)])
def test_epc_beats_zero_padding_at_the_border(backend, c_f, c_b):
    """A scene that continues past the frame: render a larger scene and crop it
    (the truth), against the cropped scene rendered with zero padding / EPC.
    Zero padding darkens a band of one radius (Fig. A.3); EPC nearly removes it."""
    n, m = 112, 24
    fg, bg = textures(seed=3, n=n, smooth=2.0)
    big = dc.Scene([dc.Layer(fg, coc=c_f), dc.Layer(bg, coc=c_b)])
    crop = (slice(m, n - m), slice(m, n - m))
    small = dc.Scene([dc.Layer(fg[crop], coc=c_f), dc.Layer(bg[crop], coc=c_b)])
    truth = as64(dc.render(big, model="coombs", backend=backend))[crop]
    R = int(math.ceil(max(abs(c_f), abs(c_b))))
    band = np.zeros(truth.shape[:2], bool)
    band[:R], band[-R:], band[:, :R], band[:, -R:] = True, True, True, True
    err = {}
    for bnd in ("zero", "epc"):
        out = as64(dc.render(small, model="coombs", boundary=bnd, backend=backend))
        err[bnd] = float(np.sqrt(np.mean((out - truth)[band] ** 2)))
        # away from the band the frame does not matter
        np.testing.assert_allclose(out[~band], truth[~band], rtol=0, atol=abs_tol(backend) * 10)
    assert err["zero"] > 0.05, err
    assert err["epc"] < err["zero"] / 10, err


@pytest.mark.parametrize("model", ["rpb", "auto"])
def test_ray_models_with_epc_see_the_scene_continue_past_the_frame(backend, model):
    """For rays, boundary="epc" means rays leaving the frame see its edge pixel: against a
    scene that continues past the frame it beats zero padding in the border band, and
    inside the frame it changes nothing."""
    n, m = 96, 20
    fg, bg = textures(seed=5, n=n, smooth=2.0)
    c_f, c_b = -3.0, 5.0
    big = dc.Scene([dc.Layer(fg, coc=c_f), dc.Layer(bg, coc=c_b)])
    crop = (slice(m, n - m), slice(m, n - m))
    small = dc.Scene([dc.Layer(fg[crop], coc=c_f), dc.Layer(bg[crop], coc=c_b)])
    # the truth is the same model on the larger frame: inside, the boundary must change nothing
    truth = as64(dc.render(big, model=model, samples=256, backend=backend))[crop]
    R = int(math.ceil(max(abs(c_f), abs(c_b)))) + 1
    band = np.zeros(truth.shape[:2], bool)
    band[:R], band[-R:], band[:, :R], band[:, -R:] = True, True, True, True
    err = {}
    for bnd in ("zero", "epc"):
        out = as64(dc.render(small, model=model, boundary=bnd, samples=256, backend=backend))
        err[bnd] = float(np.sqrt(np.mean((out - truth)[band] ** 2)))
        # inside, against the same model and boundary on the larger frame (auto's rays take the
        # convolution shortcut only with zero padding, so the estimator follows the boundary)
        same = as64(dc.render(big, model=model, boundary=bnd, samples=256, backend=backend))[crop]
        inner = np.abs(out - same)[~band]
        assert inner.max() < 1e-6, (bnd, inner.max())
    assert err["zero"] > 0.05, err
    assert err["epc"] < err["zero"] / 4, err


# ---------------------------------------------------------------------------
# hard cases (docs/guarantees.md): layers and compositing
# ---------------------------------------------------------------------------
ALL = [("coombs", "zero"), ("coombs", "epc"), ("mcb", "zero"), ("mcb", "epc"), ("rpb", "zero"),
       ("convolve", "zero"), ("convolve", "epc")]


@pytest.mark.parametrize("model,boundary", ALL)
def test_transparent_layers_leave_the_background_render(backend, model, boundary):
    _, bg = textures(seed=11, n=48)
    z = np.zeros_like(bg)
    sc = dc.Scene([dc.Layer(z, coc=-5.0), dc.Layer(z, coc=2.0), dc.Layer(bg, coc=4.0)])
    alone = dc.Scene([dc.Layer(bg, coc=4.0)])
    kw = dict(model=model, boundary=boundary, backend=backend, samples=64)
    out, ref = dc.render(sc, **kw), dc.render(alone, **kw)
    assert np.array_equal(out, ref)
    # and if every layer is transparent the image is exactly empty
    empty = dc.render(dc.Scene([dc.Layer(z, coc=-5.0), dc.Layer(z, coc=4.0)]), **kw)
    assert np.array_equal(empty, np.zeros_like(empty))


@pytest.mark.parametrize("model,boundary", [("coombs", "zero"), ("coombs", "epc"), ("rpb", "zero"),
                                            ("convolve", "zero"), ("convolve", "epc")])
def test_opaque_in_focus_front_layer_is_exact(backend, model, boundary):
    fg, bg = textures(seed=5, n=48)
    fg[..., 3] = 1.0                                     # opaque everywhere (colour stays float32-exact)
    sc = dc.Scene([dc.Layer(fg, coc=0.0), dc.Layer(bg, coc=7.0)])
    out = dc.render(sc, model=model, boundary=boundary, backend=backend, samples=100)
    assert np.array_equal(as64(out), fg), float(np.abs(as64(out) - fg).max())


def test_zero_aperture_ray_model_is_the_in_focus_composite(backend, rng):
    fg, bg = textures(seed=9, n=48)
    mid = F32(rng.random((48, 48, 4)) * 0.5)
    mid[..., :3] *= mid[..., 3:]
    layers = [dc.Layer(fg, coc=0.0), dc.Layer(mid, coc=0.0), dc.Layer(bg, coc=0.0)]
    sc = dc.Scene(layers)
    assert_exact(dc.render(sc, model="rpb", backend=backend), sc.composite(), backend, what="all coc 0")
    # through a camera: every plane at the focus distance
    cam = dc.ThinLens(focal_length=0.05, f_number=1.4, focus_distance=3.0, pixel_pitch=5e-6)
    sc2 = dc.Scene([dc.Layer(fg, depth=3.0), dc.Layer(mid, depth=3.0), dc.Layer(bg, depth=3.0)], camera=cam)
    assert sc2.cocs == [0.0]
    assert_exact(dc.render(sc2, model="rpb", backend=backend), sc.composite(), backend, what="camera")


class Pinhole(Aperture):
    """A vanishing aperture: the single ray through the lens centre."""
    name = "pinhole"

    def coverage(self, c):
        return Footprint(np.ones((1, 1)), "identity", np.ones(1), c, self.name)

    def samples(self, n, coc_sign=1.0):
        return np.zeros((1, 2)), np.ones(1)


def test_pinhole_ray_model_is_the_in_focus_composite_at_any_coc(backend, rng):
    fg, bg = textures(seed=9, n=48)
    sc = dc.Scene([dc.Layer(fg, coc=-8.0), dc.Layer(bg, coc=5.0)])
    assert_exact(dc.render(sc, model="rpb", aperture=Pinhole(), backend=backend), sc.composite(), backend,
                 what="pinhole, 2 layers")
    mid = F32(rng.random((48, 48, 4)) * 0.5)
    mid[..., :3] *= mid[..., 3:]
    sc3 = dc.Scene([dc.Layer(fg, coc=-8.0), dc.Layer(mid, coc=1.0), dc.Layer(bg, coc=5.0)])
    out = as64(dc.render(sc3, model="rpb", aperture=Pinhole(), backend=backend))
    # three layers: the same products, associated differently -> equal to rounding
    np.testing.assert_allclose(out, sc3.composite(), rtol=0, atol=abs_tol(backend))


# ---------------------------------------------------------------------------
# hard cases (docs/guarantees.md): radius 0, the literal EPC form, names
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("shape", [(17, 23), (17, 23, 1), (17, 23, 3), (17, 23, 4), (1, 1, 4), (1, 9)])
@pytest.mark.parametrize("aperture", ["disk", "gaussian", "polygon:5"])
def test_blur_radius_zero_is_bit_for_bit(backend, rng, shape, aperture):
    img = F32(rng.random(shape) * 1e4 - 10.0)            # HDR, negative values too: a copy, not arithmetic
    for boundary in ("zero", "epc"):
        out = dc.blur(img, 0.0, aperture=aperture, boundary=boundary, backend=backend)
        assert out.shape == img.shape
        assert np.array_equal(as64(out), img)
    out = dc.blur(img, 0.0, aperture=aperture, mode="full", backend=backend)
    assert np.array_equal(as64(out), img)


def _literal_scene():
    rng = np.random.default_rng(3)
    n = 64
    yy, xx = np.mgrid[:n, :n]
    a = ((xx - 32) ** 2 + (yy - 32) ** 2 <= 10 ** 2).astype(float)
    fg = F32(np.concatenate([(rng.random((n, n, 3)) * 0.8 + 0.1) * a[..., None], a[..., None]], -1))
    bg = F32(np.concatenate([rng.random((n, n, 3)), np.ones((n, n, 1))], -1))
    sc = dc.Scene([dc.Layer(fg, coc=-5.0), dc.Layer(bg, coc=3.0)])
    alpha = np_convolve(fg, Disk().footprint(-5.0))[..., 3]
    return sc, alpha


def test_literal_epc_form_agrees_where_alpha_is_not_tiny(backend):
    sc, alpha = _literal_scene()
    ref = as64(dc.render(sc, model="coombs", backend=backend))
    with np.errstate(all="ignore"):
        lit, epcs = coombs_literal(sc)
    ok = alpha > 1e-6
    assert ok.sum() > 500 and (~ok).sum() > 500
    np.testing.assert_allclose(lit[ok], ref[ok], rtol=0, atol=1e-13 if backend == "numpy" else 2e-6)
    # unguarded, the literal form is NaN exactly where alpha == 0
    assert np.array_equal(np.isnan(lit).any(axis=-1), alpha == 0)
    assert np.all(np.isfinite(ref))
    # guarded, it agrees everywhere
    lit_g, _ = coombs_literal(sc, guard=True)
    np.testing.assert_allclose(lit_g, ref, rtol=0, atol=1e-13 if backend == "numpy" else 2e-6)


def test_literal_epc_form_explodes_on_fft_noise():
    sc, alpha = _literal_scene()
    lit, epcs = coombs_literal(sc, conv="fft")
    epc = epcs[0]
    far = alpha == 0                                    # exactly no foreground under the footprint
    assert np.all(np.isfinite(epc))                     # FFT noise is never exactly 0 ...
    assert np.abs(epc[far]).max() > 100                 # ... so noise / noise: far outside the input range [0, 1]
    assert np.abs(epc[~far & (alpha > 1e-3)]).max() <= 1 + 1e-9
    # the division-free form is immune: alpha * EPC = h * P_f, which is just noise-sized here
    ref = dc.render(sc, model="coombs", backend="numpy")
    np.testing.assert_allclose(lit, ref, rtol=0, atol=1e-12)


def test_invalid_names_raise_listing_valid_ones(backend):
    sc = two_layer(-2.0, 3.0, n=16)
    cases = [
        (dict(model="gather"), r"model must be one of \['auto', 'convolve', 'coombs', 'mcb', 'rpb'\], got 'gather'"),
        (dict(boundary="mirror"), r"boundary must be one of \['epc', 'zero'\], got 'mirror'"),
        (dict(aperture="hexagon"), r"aperture must be one of \['disk', 'gaussian', 'polygon'\].*got 'hexagon'"),
        (dict(aperture="polygon:2"), r"'polygon:2'"),
        (dict(model="rpb", samples=0), r"samples must be a positive integer or None, got 0"),
        (dict(model="rpb", samples=1.5), r"samples must be a positive integer or None, got 1\.5"),
        (dict(model="rpb", samples=-4), r"got -4"),
    ]
    for kw, pat in cases:
        with pytest.raises(ValueError, match=pat):
            dc.render(sc, backend=backend, **kw)
    with pytest.raises(ValueError, match=r"backend must be one of \['auto', 'numpy', 'opencl'\], got 'cuda'"):
        dc.render(sc, backend="cuda")
    with pytest.raises(ValueError, match=r"boundary must be one of \['epc', 'zero'\], got 'wrap'"):
        dc.blur(np.ones((8, 8)), 2.0, boundary="wrap", backend=backend)
    with pytest.raises(ValueError, match=r"mode must be one of \['full', 'same'\], got 'valid'"):
        dc.blur(np.ones((8, 8)), 2.0, mode="valid", backend=backend)
    with pytest.raises(ValueError, match=r"aperture must be one of"):
        dc.blur(np.ones((8, 8)), 2.0, aperture="star", backend=backend)


# ---------------------------------------------------------------------------
# dc.blur invariants (property tests, few examples: they run on every backend)
# ---------------------------------------------------------------------------
PROP = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
APS = st.sampled_from(["disk", "gaussian", "polygon:6"])


@PROP
@given(h=st.integers(1, 40), w=st.integers(1, 40), r=st.floats(0.0, 12.0), value=st.floats(0.01, 100.0), ap=APS)
def test_blur_keeps_a_constant(backend, h, w, r, value, ap):
    img = np.full((h, w, 3), F32(value))
    rtol = 1e-13 if backend == "numpy" else 2e-6
    epc = as64(dc.blur(img, r, aperture=ap, boundary="epc", backend=backend))
    np.testing.assert_allclose(epc, img, rtol=rtol)                 # EPC: everywhere, border included
    zero = as64(dc.blur(img, r, aperture=ap, backend=backend))
    k = dc.get_aperture(ap).footprint(r).half
    inner = zero[k:h - k, k:w - k]
    np.testing.assert_allclose(inner, img[k:h - k, k:w - k], rtol=rtol)   # zero padding: a radius away from it
    assert np.all(zero <= img * (1 + rtol))


@PROP
@given(h=st.integers(1, 32), w=st.integers(1, 32), r=st.floats(0.0, 10.0), seed=st.integers(0, 2 ** 31), ap=APS)
def test_blur_full_mode_conserves_the_sum(backend, h, w, r, seed, ap):
    img = F32(np.random.default_rng(seed).random((h, w, 2)) * 10)
    out = as64(dc.blur(img, r, aperture=ap, mode="full", backend=backend))
    k = dc.get_aperture(ap).footprint(r).half
    assert out.shape == (h + 2 * k, w + 2 * k, 2)
    np.testing.assert_allclose(out.sum(axis=(0, 1)), img.sum(axis=(0, 1)), rtol=1e-12 if backend == "numpy" else 1e-5)


@PROP
@given(h=st.integers(1, 32), w=st.integers(1, 32), r=st.floats(0.0, 10.0), seed=st.integers(0, 2 ** 31),
       lo=st.floats(-5, 5), span=st.floats(0.0, 50.0), ap=APS)
def test_blur_stays_in_the_input_range(backend, h, w, r, seed, lo, span, ap):
    img = F32(lo + span * np.random.default_rng(seed).random((h, w)))
    a, b = img.min(), img.max()
    eps = 1e-12 * (abs(a) + abs(b) + 1) if backend == "numpy" else 1e-5 * (abs(a) + abs(b) + 1)
    epc = as64(dc.blur(img, r, aperture=ap, boundary="epc", backend=backend))
    assert epc.min() >= a - eps and epc.max() <= b + eps
    zero = as64(dc.blur(img, r, aperture=ap, backend=backend))       # zero padding mixes in 0
    assert zero.min() >= min(a, 0) - eps and zero.max() <= max(b, 0) + eps


@PROP
@given(seed=st.integers(0, 2 ** 31), c=st.lists(st.floats(-9, 9), min_size=1, max_size=3),
       model=st.sampled_from(["coombs", "rpb", "convolve", "auto"]), boundary=st.sampled_from(["zero", "epc"]))
def test_rendered_alpha_stays_in_unit_interval(backend, seed, c, model, boundary):
    # (mcb is left out on purpose: sum_k h_k * (T_k A_k) exceeds 1 next to a
    # sharp occluder -- the alpha side of its Mach-band artifact, 1.46 at the
    # eq. 2.8 edge with r = 8; reported, not asserted either way)
    if model in ("rpb", "auto"):       # the ray model (and auto, which may use it) is zero-padded only
        boundary = "zero"
    rng = np.random.default_rng(seed)
    layers = []
    for ci in c:
        x = rng.random((20, 24, 4))
        x[..., 3] = np.where(rng.random((20, 24)) < 0.3, 1.0, x[..., 3])   # plenty of exactly opaque pixels
        x[..., :3] *= x[..., 3:]
        layers.append(dc.Layer(F32(x), coc=ci))
    out = as64(dc.render(dc.Scene(layers), model=model, boundary=boundary, backend=backend, samples=32))
    assert np.all(np.isfinite(out))
    assert out[..., 3].min() >= 0.0 and out[..., 3].max() <= 1.0


@pytest.mark.parametrize("c_f,c_b", [(0.0, 1.0), (0.0, 3.0), (-2.0, 3.0)])
def test_rpb_alpha_never_exceeds_one(backend, c_f, c_b):
    """Over an opaque back plane the ray model's alpha is exactly 1 in the
    math; rounding must not push it above 1 (hard cases, docs/guarantees.md: 'alpha must not
    exceed 1').  The reference ray gather returned 1 + 9e-16 here when the
    front layer is in focus (its c = 0 layers are factored out of the sample
    sum and added back, unclamped)."""
    rng = np.random.default_rng(0)
    f = rng.random((20, 24, 4))
    f[..., :3] *= f[..., 3:]
    sc = dc.Scene([dc.Layer(f, coc=c_f), dc.Layer(np.ones((20, 24, 4)), coc=c_b)])
    out = as64(dc.render(sc, model="rpb", backend=backend, samples=32))
    assert out[..., 3].max() <= 1.0, repr(out[..., 3].max())
    b = int(math.ceil(max(abs(c_f), abs(c_b)))) + 1       # the frame's zero padding aside
    np.testing.assert_allclose(out[b:-b, b:-b, 3], 1.0, rtol=0, atol=abs_tol(backend))


def test_backend_registry_is_import_order_independent():
    """Importing the NumPy backend module first (as a test or a user reaching
    for its ``convolve`` does) registered only 'numpy': ``_ensure_registered``
    skips the import as soon as the registry is non-empty, so
    ``unavailable_reason('opencl')`` raised ``KeyError: 'opencl'`` and
    ``available_backends()`` forgot OpenCL."""
    import subprocess
    code = ("import defocus_cl.backends.numpy_backend\n"
            "import defocus_cl as dc\n"
            "from defocus_cl.backends import registry\n"
            "registry.unavailable_reason('opencl')\n"
            "print(sorted(registry.backend_names()))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "['numpy', 'opencl']", r.stdout
