"""The lens field's per-pixel disk kernel (defocus_cl/lens_kernel.py, kernels/convolve_field.cl;
docs/design.md §8).

* the converged kernel against the disk's closed forms (no vignetting) and the lens's exact area;
* the NumPy twin against the explicit per-pixel taps it stands for (both boundaries);
* the device kernel against the twin, in both launch profiles (16 pixels in vector lanes; one
  pixel per work-item), with a tilt through focus, squeeze, windows off the 16-pixel grid, the
  pixels ``auto`` needs and an image mostly zeros (the culled work-items), and HDR values;
* the rule at pixels the planner did not probe; the squeeze vignetting can empty, refused
  (the vignetting-only rays are in tests/test_lens.py's field gather test).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl.aperture import Disk
from defocus_cl.aperture.disk import disk_coverage, disk_ray_coverage
from defocus_cl.lens import LensField
from defocus_cl import lens_kernel
from defocus_cl.lens_kernel import FieldDisk, M_REF, convolve_field, exact_weights, kernel_error, weights
from defocus_cl.planner.field import (FIELD_TOLERANCE, LEVEL_MAX_RADIUS, PixelKernel, _level_kernel, radius_levels,
                                     tiling)


def _l1(a, b):
    n = max(a.shape[0], b.shape[0])

    def pad(k):
        h, H = k.shape[0] // 2, n // 2
        out = np.zeros((n, n))
        out[H - h:H + h + 1, H - h:H + h + 1] = k / k.sum()
        return out
    return float(np.abs(pad(a) - pad(b)).sum())


def test_converged_kernel_is_the_disks_closed_forms_without_vignetting():
    """The reference the planner measures against (lens_kernel.M_REF: at most 2.5e-4 in L1)."""
    worst = 0.0
    for r in np.concatenate([np.linspace(0.51, 3.0, 60), np.linspace(3.0, 40.0, 12)]):
        worst = max(worst, _l1(exact_weights(r, (0.0, 0.0), 1.0), disk_coverage(r)),
                    _l1(exact_weights(r, (0.0, 0.0), 1.0, ray=True), disk_ray_coverage(r)))
    assert worst <= 2.5e-4, worst
    for r in (0.7, 3.0, 12.0):
        assert _l1(exact_weights(r, (0.0, 0.0), 2.0, 2.0), disk_coverage(r, squeeze=2.0)) <= 2.5e-4


def test_the_corner_lens_has_the_exact_area_of_two_unit_disks_one_radius_apart():
    lens = (2 * math.pi / 3 - math.sqrt(3) / 2) / math.pi
    for c in (40.0, -40.0):
        w = weights(c, (-0.8, -0.6), 1.0, m=M_REF)
        assert w.sum() / (math.pi * c * c) == pytest.approx(lens, rel=2e-5)


def _spec(**kw):
    base = dict(c0=6.3, gx=0.02, gy=-0.03, o0x=-0.5, o0y=-0.4, kv=0.01, R=1.0, squeeze=1.0, vignetting=True,
                K=48.0, m_max=64, ray=False, epc=False, fx0=0, fy0=0)
    base.update(kw)
    return FieldDisk(**base)


def _explicit(img, spec, y, x, m):
    """Pixel (x, y) of the window from its own taps (``weights``), zero outside, or with epc
    divided by the taps' sum inside the window."""
    X, Y = x + spec.fx0, y + spec.fy0
    c = float(np.float32(spec.c0) + np.float32(spec.gx) * np.float32(X) + np.float32(spec.gy) * np.float32(Y))
    shift = (float(np.float32(spec.o0x)) + float(np.float32(spec.kv)) * X,
             float(np.float32(spec.o0y)) + float(np.float32(spec.kv)) * Y)
    w = weights(c, shift, spec.R, spec.squeeze, ray=spec.ray, m=m)
    h = w.shape[0] // 2
    H, W = img.shape[:2]
    pad = np.zeros((H + 2 * h, W + 2 * h, 4))
    pad[h:h + H, h:h + W] = img
    ones = np.zeros((H + 2 * h, W + 2 * h))
    ones[h:h + H, h:h + W] = 1.0
    num = np.tensordot(w, pad[y:y + 2 * h + 1, x:x + 2 * h + 1], axes=([0, 1], [0, 1]))
    den = (w * ones[y:y + 2 * h + 1, x:x + 2 * h + 1]).sum() if spec.epc else w.sum()
    return num / den


@pytest.mark.parametrize("ray", [False, True])
@pytest.mark.parametrize("epc", [False, True])
def test_the_twin_is_the_explicit_per_pixel_taps(ray, epc):
    rng = np.random.default_rng(3)
    img = rng.random((40, 52, 4))
    spec = _spec(ray=ray, epc=epc, squeeze=1.3, R=1.3, fx0=5, fy0=2)
    out = convolve_field(img, (0, 40, 0, 52), spec)
    from defocus_cl.lens_kernel import segment_radius, subrows
    for y, x in [(0, 0), (20, 26), (39, 51), (5, 47), (33, 3)]:
        XF, YF = np.float32(x + spec.fx0), np.float32(y + spec.fy0)
        m = int(subrows(segment_radius(spec, np.array([XF]), np.array([YF]))[0], spec.K, spec.m_max))
        np.testing.assert_allclose(out[y, x], _explicit(img, spec, y, x, m), atol=1e-12)


def _device_cases():
    yield "tilt through focus", _spec(c0=-3.0, gx=0.11, gy=0.07), (3, 37, 5, 49)
    yield "epc, squeeze", _spec(epc=True, squeeze=2.0, R=2.0, c0=4.0, gx=0.0, gy=0.0), (0, 40, 0, 52)
    yield "ray", _spec(ray=True, c0=5.5), (0, 40, 0, 52)
    yield "ray epc, tilt", _spec(ray=True, epc=True, c0=-2.0, gx=0.09, gy=0.0), (2, 38, 1, 50)
    yield "off the grid", _spec(fx0=7, fy0=3, c0=9.0, gx=-0.05, gy=0.02), (4, 31, 9, 45)
    # a band of rows: the device makes the prefix planes only for the rows its kernels reach
    yield "a band of rows", _spec(c0=6.0, gx=0.03, gy=-0.04, squeeze=1.5), (16, 22, 0, 52)
    # a tilt about the horizontal axis alone: every pixel of a row has the same kernel, which
    # the device computes once per row (FieldDisk.row_shared); with epc the segments whose chords
    # reach the window's sides take the lanes' own path
    flat = dict(vignetting=False, gx=0.0)
    yield "rows share: through focus", _spec(**flat, c0=-3.0, gy=0.21), (0, 40, 0, 52)
    yield "rows share: epc, squeeze", _spec(**flat, c0=4.0, gy=0.05, epc=True, squeeze=2.0), (0, 40, 0, 52)
    yield "rows share: ray", _spec(**flat, c0=-1.0, gy=0.1, ray=True, fx0=3, fy0=5), (2, 37, 4, 50)
    yield "rows share: ray epc", _spec(**flat, c0=3.0, gy=-0.08, ray=True, epc=True), (0, 40, 0, 52)
    # radii 14 to 18: a ray row spans two intervals, its ends spread past 8 slots (it has 12)
    yield "rows share: ray, larger radii", _spec(**flat, c0=14.0, gy=0.1, ray=True), (0, 40, 0, 52)
    yield "rows share: squeeze below 1", _spec(**flat, c0=6.0, gy=0.03, squeeze=0.5, fy0=11), (1, 39, 0, 52)
    # radii past 25: a cap row's ends spread over more than the 8 slots (read sub-row by sub-row),
    # so those rows' pixels take the lanes' own path
    yield "rows share: wide", _spec(**flat, c0=28.0, gy=0.2), (0, 40, 0, 52)
    # a tilt about the vertical axis alone: every pixel of a column has the same kernel
    # (FieldDisk.column_shared); with epc the pixels whose chords leave the window take their own
    col = dict(vignetting=False, gy=0.0)
    yield "columns share: through focus", _spec(**col, c0=-3.0, gx=0.17), (0, 40, 0, 52)
    yield "columns share: epc, squeeze", _spec(**col, c0=2.0, gx=0.05, epc=True, squeeze=0.5, fx0=9), (0, 40, 0, 52)
    yield "columns share: ray", _spec(**col, c0=-1.0, gx=0.1, ray=True, fx0=3, fy0=5), (2, 37, 4, 50)
    yield "columns share: ray epc", _spec(**col, c0=3.0, gx=-0.08, ray=True, epc=True), (0, 40, 0, 52)
    yield "columns share: wide", _spec(**col, c0=28.0, gx=0.2, squeeze=0.5), (0, 40, 0, 52)


def _against_twin(be, spec, region):
    """``(image, twin's result)``: the tests' 40 x 52 image through ``be``'s kernel and its twin,
    which agree within the device's float32."""
    rng = np.random.default_rng(7)
    img = rng.random((40, 52, 4))
    img[10:20, 30:44, 3] = 1.0
    ref = convolve_field(img, region, spec)
    got = be.download(be.convolve_field(be.upload(img), region, spec))
    assert got.shape == ref.shape
    # float32 positions: next to a tilted plane of focus a ray kernel's chords are hundredths of
    # a pixel, whose two ends' rounding is a part in 1e5 of them (5.8e-6 measured at c = -0.02)
    assert np.abs(got - ref).max() < 1e-5
    assert float(np.mean(np.abs(got - ref))) < 3e-7
    return img, ref


def _levelled(spec, region):
    """``spec`` with the planner's levels of ``|c|`` over ``region`` (the level blend)."""
    y0, y1, x0, x1 = region
    X = np.array([x0, x1 - 1] * 2, float) + spec.fx0
    Y = np.array([y0] * 2 + [y1 - 1] * 2, float) + spec.fy0
    c = spec.c0 + spec.gx * X + spec.gy * Y
    rlo = 0.0 if c.min() <= 0.0 <= c.max() else float(np.abs(c).min())
    found = radius_levels(rlo, float(np.abs(c).max()), abs(spec.gx) * lens_kernel.SEGMENT, spec.R, spec.squeeze,
                          spec.ray, FIELD_TOLERANCE - lens_kernel.LEVEL_RULE_ERROR[spec.ray])
    levels, flags, _ = found
    return dataclasses.replace(spec, levels=levels, level_flags=flags, level_K=lens_kernel.LEVEL_K)


def _level_cases():
    # a tilt about both axes, no vignetting: each pixel's kernel is the tent blend in |c| of the
    # levels' kernels (FieldDisk.levels); epc's segments whose chords leave the window, and those
    # that span an interval the planner could not blend, take their own kernel
    lv = dict(vignetting=False)
    yield "levels: through focus", dict(lv, c0=-3.0, gx=0.004, gy=0.09), (0, 40, 0, 52)
    yield "levels: ray through focus", dict(lv, c0=-2.2, gx=0.0041, gy=0.0731, ray=True, fx0=3, fy0=5), (2, 37, 4, 50)
    yield "levels: epc, squeeze 2", dict(lv, c0=4.0, gx=0.005, gy=0.05, epc=True, squeeze=2.0, fx0=7, fy0=3), \
        (0, 40, 0, 52)
    yield "levels: ray epc", dict(lv, c0=6.0, gx=-0.005, gy=0.06, ray=True, epc=True), (0, 40, 0, 52)
    yield "levels: squeeze below 1", dict(lv, c0=5.0, gx=0.004, gy=0.04, squeeze=0.5, fy0=11), (1, 39, 0, 52)
    yield "levels: larger radii", dict(lv, c0=14.0, gx=0.006, gy=0.1), (0, 40, 0, 52)
    # a steep tilt: a segment spans more |c| than the blend allows near focus, so those
    # intervals are flagged and their pixels take their own kernel
    yield "levels: steep, some unflagged", dict(lv, c0=-1.0, gx=0.01, gy=0.25), (3, 37, 5, 49)


@pytest.mark.parametrize("case", list(_level_cases()), ids=lambda c: c[0])
def test_the_device_level_blend_is_its_twin(case, opencl_profiled):
    name, kw, region = case
    spec = _levelled(_spec(**kw), region)
    assert not spec.row_shared and not spec.column_shared and len(spec.levels) >= 2
    assert any(spec.level_flags)
    if name.endswith("some unflagged"):
        assert not all(spec.level_flags)
    img, ref = _against_twin(opencl_profiled, spec, region)
    # the blend is not each pixel's own kernel, but within the planner's bound of it here
    own = convolve_field(img, region, dataclasses.replace(spec, levels=(), level_flags=(), level_K=0.0))
    assert 0.0 < np.abs(ref - own).max() <= FIELD_TOLERANCE


def test_the_twin_level_blend_is_the_tent_blend_of_the_levels_explicit_taps():
    rng = np.random.default_rng(5)
    img = rng.random((40, 52, 4))
    for ray in (False, True):
        spec = _levelled(_spec(vignetting=False, o0x=0.0, o0y=0.0, kv=0.0, c0=6.0, gx=0.004, gy=0.05, ray=ray,
                               squeeze=1.3, R=1.3), (0, 40, 0, 52))
        assert all(spec.level_flags)
        out = convolve_field(img, (0, 40, 0, 52), spec)
        L = np.array(spec.levels, np.float32).astype(float)
        for y, x in [(20, 26), (12, 30), (30, 20)]:
            c = float(np.float32(spec.c0) + np.float32(spec.gx) * np.float32(x) + np.float32(spec.gy) * np.float32(y))
            r = abs(c)
            i = int(np.searchsorted(L, r, side="right")) - 1
            t = (r - L[i]) / (L[i + 1] - L[i])
            want = 0.0
            for lvl, wt in ((i, 1 - t), (i + 1, t)):
                one = dataclasses.replace(spec, c0=float(L[lvl]), gx=0.0, gy=0.0, levels=(), level_flags=(),
                                          level_K=0.0, K=spec.level_K)
                from defocus_cl.lens_kernel import segment_radius, subrows
                m = int(subrows(segment_radius(one, np.array([np.float32(x)]), np.array([np.float32(y)]))[0],
                                one.K, one.m_max))
                want = want + wt * _explicit(img, one, y, x, m)
            np.testing.assert_allclose(out[y, x], want, atol=1e-12)


@pytest.mark.parametrize("model", ["coombs", "auto"])
def test_the_level_blend_is_within_the_tolerance_at_radii_between_its_levels(model):
    """The planner measures each interval at its quarter points; at random radii between (a tilt
    about both axes, squeeze 1, 2 and 0.5, through focus to 17 px) the blend of the levels'
    kernels is still within the tolerance of the converged kernel."""
    rng = np.random.default_rng(3)
    ray = model == "auto"
    for s in (1.0, 2.0, 0.5):
        f = LensField((300, 400), gx=0.004, gy=-0.003)
        ap = Disk(squeeze=s)
        for c in (-9.0, 2.5, 14.0):
            t = tiling(f, ap, model, c, (0, 300, 0, 400))
            assert isinstance(t, PixelKernel)
            if not t.radius_levels:   # past the radii the kernel table serves: each pixel's own kernel
                assert 17.0 * max(s, 1 / s) > LEVEL_MAX_RADIUS[ray], (s, c)
                continue
            assert "blended in |c|" in t.describe()
            L = np.array(t.radius_levels)
            for r in rng.uniform(L[0], L[-1], 8):
                i = min(int(np.searchsorted(L, r, side="right")) - 1, L.size - 2)
                if not t.level_flags[i]:
                    continue
                w = (r - L[i]) / (L[i + 1] - L[i])
                ka, kb = (_level_kernel(float(L[j]), ap.support, s, ray) for j in (i, i + 1))
                n = max(ka.shape[0], kb.shape[0])
                blend = (1 - w) * lens_kernel.centred(ka, n) + w * lens_kernel.centred(kb, n)
                err = lens_kernel.l1_distance(blend, exact_weights(r, (0.0, 0.0), ap.support, s, ray=ray,
                                                                   vignetting=False))
                assert err <= FIELD_TOLERANCE, (s, c, r, err)


@pytest.mark.parametrize("case", list(_device_cases()), ids=lambda c: c[0])
def test_the_device_kernel_is_its_twin(case, opencl_profiled):
    name, spec, region = case
    assert spec.row_shared == name.startswith("rows share")
    assert spec.column_shared == name.startswith("columns share")
    _against_twin(opencl_profiled, spec, region)


@pytest.mark.parametrize("r", [1e-6, 1e-5, 3e-4, 9.9e-4])
def test_a_ray_kernel_within_a_hair_of_focus_is_the_pixel_itself(r, opencl_profiled):
    """Below lens_kernel.RAY_IDENTITY the ray kernel is the identity on both backends: a float32
    chord that short had lost its length to its ends' rounding (0.19 off at 1e-6, a speck on a
    pixel next to a tilted plane of focus), while the kernel itself is within 1.7 |c| of it in L1."""
    rng = np.random.default_rng(11)
    img = rng.random((24, 40, 4))
    spec = _spec(c0=r, gx=1e-9, gy=1e-9, vignetting=False, ray=True, K=32.0, m_max=128)
    be = opencl_profiled
    got = be.download(be.convolve_field(be.upload(img), (0, 24, 0, 40), spec))
    np.testing.assert_allclose(got, img, atol=1e-6)
    np.testing.assert_allclose(convolve_field(img, (0, 24, 0, 40), spec), img, atol=0)
    assert _l1(exact_weights(r, (0.0, 0.0), 1.0, ray=True), np.ones((1, 1))) <= 1.75 * r


def test_the_device_kernel_keeps_hdr_darks_next_to_highlights(opencl_profiled):
    """A 1e4 highlight beside 1e-3 darks: the compensated prefix keeps each pixel to float32's
    relative precision of what its kernel covers."""
    img = np.full((48, 300, 4), 1e-3)
    img[20:28, 150:158] = 1e4
    spec = _spec(c0=5.0, gx=0.0, gy=0.0, kv=0.003, fx0=0, fy0=0)   # shifts within (-0.5, 0.4) .. (0.4, -0.26)
    be = opencl_profiled
    ref = convolve_field(img, (0, 48, 0, 300), spec)
    got = be.download(be.convolve_field(be.upload(img), (0, 48, 0, 300), spec))
    far = np.ones(ref.shape[:2], bool)
    far[10:38, 135:173] = False  # the darks beyond the highlight's reach
    assert np.abs(got - ref)[far].max() / 1e-3 < 1e-5
    assert np.abs(got - ref).max() / ref.max() < 1e-6


def test_pixels_auto_does_not_need_and_empty_reaches_are_zeros(opencl_profiled):
    img = np.zeros((64, 96, 4))
    img[40:48, 70:80] = (0.5, 0.2, 0.1, 1.0)     # content in one corner only
    spec = _spec(c0=4.0, gx=0.0, gy=0.0)
    need = np.ones((64, 96), bool)
    need[:, :20] = False
    be = opencl_profiled
    ref = convolve_field(img, (0, 64, 0, 96), spec, need)
    got = be.download(be.convolve_field(be.upload(img), (0, 64, 0, 96), spec, need))
    assert np.all(ref[:, :20] == 0) and np.all(got[:, :16] == 0)
    np.testing.assert_allclose(got[:, 20:], ref[:, 20:], atol=3e-6)
    assert np.abs(ref[36:52, 60:90]).max() > 0.1   # the content's blur is there


@pytest.mark.parametrize("model", ["coombs", "auto"])
@pytest.mark.parametrize("v", [1.0, 1.9])
def test_the_rule_is_within_the_tolerance_at_pixels_the_planner_did_not_probe(model, v):
    """The planner measures its rule at a few probes; at other pixels (random, a tilt and strong
    vignetting, radii through focus to 17 px, squeeze 1 and 2) the rule's kernel is still within
    the tolerance of the converged one."""
    rng = np.random.default_rng(int(v * 10))
    for s in (1.0, 2.0):
        f = LensField((300, 400), gx=0.004, gy=-0.003, vignetting=v)
        ap = Disk(squeeze=s)
        for c in (-9.0, 2.5, 14.0):
            t = tiling(f, ap, model, c, (0, 300, 0, 400))
            assert isinstance(t, PixelKernel) and t.bound <= FIELD_TOLERANCE
            assert t.K == (lens_kernel.RULE_K_RAY if model == "auto" else lens_kernel.RULE_K)  # each kernel's own rule
            for X, Y in rng.integers(0, [400, 300], size=(6, 2)):
                cc, o = f.at(c, float(X), float(Y))
                if abs(cc) * s <= 0.5:
                    continue
                err = kernel_error(cc, o, ap.support, s, model == "auto", t.K, t.m_max)
                assert err <= FIELD_TOLERANCE, (s, c, X, Y, err)


def test_a_squeeze_the_vignetting_disk_can_miss_is_refused_with_the_values():
    cam = dc.ThinLens(focal_length=0.05, f_number=1.4, focus_distance=2.0, pixel_pitch=3e-5, vignetting=1.6)
    sc = dc.Scene([dc.Layer(np.ones((20, 24, 4)), depth=4.0)], camera=cam)
    with pytest.raises(ValueError, match=r"vignetting 1.6 with the aperture's squeeze 0.5.*1 \+ squeeze = 1.5"):
        dc.render(sc, aperture=Disk(squeeze=0.5), backend="numpy")
    assert np.isfinite(dc.render(sc, aperture=Disk(squeeze=0.7), backend="numpy")).all()


def test_the_plan_says_where_a_row_or_a_column_shares_one_kernel():
    """A tilt about one axis alone gives a row (a column) one kernel, which the device computes
    once (FieldDisk.row_shared / column_shared); the plan says so, and not under vignetting."""
    ap = Disk()
    for field, words in ((LensField((300, 400), gx=0.0, gy=-0.003), "one kernel per row"),
                         (LensField((300, 400), gx=0.004, gy=0.0), "one kernel per column"),
                         (LensField((300, 400), gx=0.004, gy=-0.003), None),
                         (LensField((300, 400), gx=0.0, gy=-0.003, vignetting=1.0), None)):
        t = tiling(field, ap, "coombs", 6.0, (0, 300, 0, 400))
        spec = t.spec((0, 300, 0, 400), "zero")
        assert spec.row_shared == (words == "one kernel per row")
        assert spec.column_shared == (words == "one kernel per column")
        text = t.describe()
        assert (words in text) if words else ("one kernel per" not in text), text


def _table_flags(be, spec, shape):
    """The usable flag of each key of the kernel table ``be.convolve_field`` writes for ``spec``
    over a window of ``shape`` (the table read back: the one 1-D float32 array it allocates)."""
    made = []
    new = be.mem.new

    def record(shape_, dtype=np.float32):
        a = new(shape_, dtype)
        if len(a.shape) == 1:
            made.append(a)
        return a
    be.mem.new = record
    try:
        img = np.random.default_rng(0).random(shape + (4,))
        be.download(be.convolve_field(be.upload(img), (0, shape[0], 0, shape[1]), spec))
    finally:
        be.mem.new = new
    (table,) = made
    lanes = 16 if be.rt.is_cpu else 1
    stride = spec.table_floats(shape, lanes if spec.column_shared else 1)
    return table.get()[::stride]


@pytest.mark.parametrize("ray, c, used", [(False, 40.0, True), (False, 60.0, False), (True, 25.0, True),
                                          (True, 40.0, False)])
def test_the_kernel_table_serves_the_radii_the_docs_give(opencl_profiled, ray, c, used):
    """docs/design.md §8: a row whose ends spread past the slots keeps its key off the table,
    which starts past |c| 50 for the area kernels and 30 for the ray kernel; below, every key
    is served (so a host whose slot count went stale, sizing too small a table, fails here)."""
    spec = FieldDisk(c0=c, gx=0.0, gy=1e-4, o0x=0.0, o0y=0.0, kv=0.0, R=1.0, squeeze=1.0, vignetting=False,
                     K=64.0, m_max=128, ray=ray, epc=False)
    assert spec.row_shared
    flags = _table_flags(opencl_profiled, spec, (120, 96))
    assert flags.size == 120
    assert bool(np.all(flags == 1.0)) if used else bool(np.all(flags == 0.0)), flags


def test_the_host_sizes_the_table_for_the_kernels_slot_counts():
    """lens_kernel.SLOTS mirrors convolve_field.cl's DC_SLOTS (8 area, 12 ray)."""
    import re
    from pathlib import Path
    from defocus_cl import lens_kernel
    src = (Path(__file__).resolve().parents[1] / "kernels" / "convolve_field.cl").read_text()
    block = re.search(r"#ifndef DC_SLOTS\n#if DC_RAY\n#define DC_SLOTS (\d+)\n#else\n#define DC_SLOTS (\d+)", src)
    assert block, "DC_SLOTS's definition moved: update this test and lens_kernel.SLOTS together"
    assert lens_kernel.SLOTS == {True: int(block.group(1)), False: int(block.group(2))}


def test_the_plan_says_where_a_tilt_about_both_axes_blends_levels():
    cam = dc.ThinLens(focal_length=0.05, f_number=1.4, focus_distance=2.0, pixel_pitch=3e-5, focus_tilt=(-2.0, -2.0))
    sc = dc.Scene([dc.Layer(np.ones((48, 64, 4)), depth=4.0)], camera=cam)
    text = str(dc.plan(sc, model="coombs"))
    assert "a blend of levels of |c| at every pixel" in text and "blended in |c| between" in text
    vig = str(dc.plan(sc.with_camera(cam.with_lens(focus_tilt=(0.0, 0.0), vignetting=1.0)), model="coombs"))
    assert "its own at every pixel" in vig and "blended in |c|" not in vig
