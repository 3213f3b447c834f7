"""The scheduler: what the plan skips is skipped, and the image does not change."""
from __future__ import annotations

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl.planner import AUTO_TILE, classify_tiles

from conftest import REL_L2, rel_l2


def _layer(rng, mask, coc, name=None):
    a = rng.random(mask.shape + (4,))
    a[..., 3] = mask
    a[..., :3] *= mask[..., None]
    return dc.Layer(a, coc=coc, name=name)


def _grid(h, w):
    return np.mgrid[:h, :w]


class CountingBackend:
    """Wraps a backend and counts the primitive calls a render makes."""

    def __init__(self, inner):
        self.inner, self.calls = inner, []
        self.name, self.dtype = inner.name, inner.dtype

    def __getattr__(self, item):
        fn = getattr(self.inner, item)
        if not callable(fn):  # properties (pixel_bytes, scratch_bytes, ...) pass through
            return fn

        def wrapped(*a, **k):
            self.calls.append((item, a, k))
            return fn(*a, **k)
        return wrapped

    def count(self, item):
        return sum(1 for c in self.calls if c[0] == item)


@pytest.fixture
def be(backend):
    return dc.get_backend(backend)


def test_plan_prints_and_counts(rng):
    yy, xx = _grid(64, 80)
    sc = dc.Scene([_layer(rng, (xx < 40).astype(float), -3.0, "fg"), _layer(rng, np.ones((64, 80)), 4.0, "bg")])
    p = dc.plan(sc, model="auto", samples=32, backend="numpy")
    text = str(p)
    assert "Plan: auto on 80x64" in text and "'fg'" in text and "MiB" in text
    counts = p.model_counts
    assert set(counts) >= {"convolve", "coombs", "rpb"}
    assert sum(counts.values()) == (-(-64 // AUTO_TILE)) * (-(-80 // AUTO_TILE))
    assert counts["rpb"] > 0 and counts["convolve"] > 0
    assert p.peak_device_bytes > 0 and p.estimated_cost > 0


def test_radius_zero_runs_no_convolution(be, rng):
    yy, xx = _grid(40, 40)
    sc = dc.Scene([_layer(rng, (xx < 20).astype(float), 0.0), _layer(rng, np.ones((40, 40)), 0.0 + 3.0)])
    cb = CountingBackend(be)
    out = dc.render(sc, model="coombs", backend=cb)
    assert cb.count("convolve") + cb.count("convolve_composite") == 1  # only the defocused background
    p = dc.plan(sc, model="coombs", backend="numpy")
    assert [op.op for op in p.ops] == ["composite", "convolve"]
    ref = dc.render(sc, model="coombs", backend=be.name)
    assert np.array_equal(out, ref)


def test_equal_depth_layers_are_merged_before_planning(rng):
    yy, xx = _grid(32, 32)
    a = _layer(rng, (xx < 16).astype(float), 2.0)
    b = _layer(rng, (xx >= 16).astype(float), 2.0)
    p = dc.plan(dc.Scene([a, b]), model="coombs", backend="numpy")
    assert len(p.ops) == 1


def test_hidden_layer_is_culled_and_image_unchanged(be, rng):
    h = w = 96
    yy, xx = _grid(h, w)
    front = _layer(rng, np.ones((h, w)), -2.0, "wall")  # opaque everywhere
    hidden = _layer(rng, (((xx - 48) ** 2 + (yy - 48) ** 2) < 15 ** 2).astype(float), 3.0, "hidden")
    back = _layer(rng, np.ones((h, w)), 5.0, "back")
    sc = dc.Scene([front, hidden, back])
    p = dc.plan(sc, model="coombs", backend=be.name)
    ops = {op.name: op.op for op in p.ops}
    # the hidden disk is covered by the wall over its whole reach; the back layer reaches the frame edge
    assert ops["hidden"] == "cull"
    cb = CountingBackend(be)
    out = dc.render(sc, model="coombs", backend=cb)
    full = dc.execute(dc.plan(sc, model="coombs", optimise=False, backend=be.name), sc, be)
    assert cb.count("upload") < 3
    assert rel_l2(out, full) <= REL_L2[be.name]


def test_work_is_cropped_to_content_and_image_unchanged(be, rng):
    h, w = 120, 140
    yy, xx = _grid(h, w)
    small = _layer(rng, (((xx - 30) ** 2 + (yy - 30) ** 2) < 10 ** 2).astype(float), -4.0, "small")
    back = _layer(rng, np.ones((h, w)), 2.5, "back")
    sc = dc.Scene([small, back])
    for model in ("coombs", "convolve"):
        p = dc.plan(sc, model=model, backend=be.name)
        if model == "coombs":
            op = [o for o in p.ops if o.name == "small"][0]
            y0, y1, x0, x1 = op.window
            assert (y1 - y0) * (x1 - x0) < 0.1 * h * w, op.window
        out = dc.render(sc, model=model, backend=be.name)
        full = dc.execute(dc.plan(sc, model=model, optimise=False, backend=be.name), sc, be)
        assert rel_l2(out, full) <= REL_L2[be.name], model


def test_transparent_tiles_get_no_rays(be, rng):
    h, w = 96, 96
    yy, xx = _grid(h, w)
    blob = _layer(rng, (((xx - 20) ** 2 + (yy - 20) ** 2) < 8 ** 2).astype(float), -3.0)
    blob2 = _layer(rng, (((xx - 24) ** 2 + (yy - 24) ** 2) < 10 ** 2).astype(float), 3.0)
    sc = dc.Scene([blob, blob2])
    p = dc.plan(sc, model="rpb", samples=32, backend=be.name)
    assert 0 < len(p.passes[0].rpb_tiles) < (h // AUTO_TILE) * (w // AUTO_TILE) // 2
    out = dc.render(sc, model="rpb", samples=32, backend=be.name)
    full = dc.execute(dc.plan(sc, model="rpb", samples=32, optimise=False, backend=be.name), sc, be)
    assert rel_l2(out, full) <= REL_L2[be.name]
    assert np.all(out[60:, 60:] == 0)


def _smooth(h, w, phase):
    yy, xx = _grid(h, w).astype(float)
    img = np.ones((h, w, 4))
    img[..., 0] = 0.5 + 0.4 * np.sin(yy / 7.0 + phase)
    img[..., 1] = 0.5 + 0.3 * np.cos((xx + yy) / 11.0 + phase)
    img[..., 2] = 0.5 + 0.4 * np.cos(xx / 9.0 - phase)
    return img


def test_auto_with_in_focus_occluder_runs_no_rays_and_equals_rpb(be):
    h, w = 96, 112
    yy, xx = _grid(h, w)
    fg = _smooth(h, w, 0.3) * (((xx - 50) ** 2 + (yy - 45) ** 2) < 25 ** 2)[..., None]
    sc = dc.Scene([dc.Layer(fg, coc=0.0), dc.Layer(_smooth(h, w, 1.1), coc=5.0)])
    p = dc.plan(sc, model="auto", backend=be.name)
    assert p.model_counts["rpb"] == 0
    auto = dc.render(sc, model="auto", backend=be.name)
    rpb = dc.render(sc, model="rpb", samples=1024, backend=be.name)
    rpb2 = dc.render(sc, model="rpb", samples=4096, backend=be.name)
    m = 8
    sampling = np.abs(rpb - rpb2)[m:-m, m:-m].max()
    assert np.abs(auto - rpb)[m:-m, m:-m].max() <= 2 * sampling


@pytest.mark.parametrize("boundary", ["zero", "epc"])
def test_auto_has_no_seams_between_tiles_of_different_models(be, boundary):
    # smooth textures so that the ray model converges quickly; both planes defocused
    h, w = 96, 96
    yy, xx = _grid(h, w)
    fg = _smooth(h, w, 0.0) * (xx < 48)[..., None]
    sc = dc.Scene([dc.Layer(fg, coc=-3.0), dc.Layer(_smooth(h, w, 2.0), coc=4.0)])
    labels = classify_tiles(sc, boundary=boundary)
    assert {"rpb", "convolve"} <= set(labels.ravel().tolist())
    auto = dc.render(sc, model="auto", boundary=boundary, samples=512, backend=be.name)
    ref = dc.render(sc, model="rpb", boundary=boundary, samples=512, backend=be.name)
    ref4 = dc.render(sc, model="rpb", boundary=boundary, samples=2048, backend=be.name)
    # auto and rpb agree everywhere within the rays' own sampling error (rpb at 512 against
    # 2048 samples): no jump where a convolved tile meets a ray tile.  With zero padding the
    # frame edge is left out (the convolution and the rays treat it alike, but rays that leave
    # the frame sample it coarsely); with epc the border band is where the rules could differ,
    # so it is included
    m = 8 if boundary == "zero" else 0
    sl = (slice(m, h - m), slice(m, w - m))
    sampling = np.abs(ref - ref4)[sl].max()
    d = np.abs(auto - ref)[sl]
    assert 0 < sampling and d.max() <= 3 * sampling, (d.max(), sampling)


def test_auto_with_epc_has_no_seam_along_the_frame(be):
    """A front edge at x = 30 (c = -5) over a gradient (c = +6): with boundary="epc" the ray
    pixels see past the frame (its edge pixel) and the convolution pixels beside them divided
    by beta, so row 0 jumped from 0.0199 to 0.036 in green at x = 35..36 and the border band
    differed from rpb by up to 0.018 (interior 2e-5).  auto must equal rpb + epc everywhere."""
    h = w = 64
    yy, xx = _grid(h, w)
    a = (xx < 30).astype(float)
    fg = np.stack([0.8 * a, 0.3 * a, 0.1 * a, a], axis=2)
    bg = np.stack([xx / w, yy / h * 0.5 + 0.01, np.full((h, w), 0.2), np.ones((h, w))], axis=2)
    sc = dc.Scene([dc.Layer(fg, coc=-5.0), dc.Layer(bg, coc=6.0)])
    auto = dc.render(sc, model="auto", boundary="epc", samples=2048, backend=be.name)
    ref = dc.render(sc, model="rpb", boundary="epc", samples=2048, backend=be.name)
    ref2 = dc.render(sc, model="rpb", boundary="epc", samples=4096, backend=be.name)
    sampling = np.abs(ref - ref2).max()
    band = np.zeros((h, w), bool)
    band[:8], band[-8:], band[:, :8], band[:, -8:] = True, True, True, True
    d = np.abs(auto - ref).max(axis=2)
    assert d[band].max() <= 2 * sampling, (d[band].max(), sampling)
    assert d[~band].max() <= 2 * sampling


def test_tiled_render_equals_untiled(be, rng):
    h, w = 100, 90
    yy, xx = _grid(h, w)
    layers = [_layer(rng, (((xx - 40) ** 2 + (yy - 50) ** 2) < 20 ** 2).astype(float), -3.5),
              _layer(rng, ((xx > 50) & (yy > 20)).astype(float) * 0.8, 0.0),
              _layer(rng, np.ones((h, w)), 4.5)]
    sc = dc.Scene(layers)
    for model, bd in (("coombs", "zero"), ("coombs", "epc"), ("mcb", "zero"), ("rpb", "zero"), ("rpb", "epc"),
                      ("auto", "zero"), ("auto", "epc")):
        untiled = dc.render(sc, model=model, boundary=bd, samples=48, backend=be.name)
        budget = dc.plan(sc, model=model, boundary=bd, samples=48, backend=be.name).peak_device_bytes // 3
        p = dc.plan(sc, model=model, boundary=bd, samples=48, backend=be.name, max_device_bytes=budget)
        assert len(p.passes) > 1 and p.peak_device_bytes <= budget
        tiled = dc.execute(p, sc, be)
        assert rel_l2(tiled, untiled) <= REL_L2[be.name], model


def test_budget_too_small_names_the_bytes(rng):
    sc = dc.Scene([_layer(rng, np.ones((64, 64)), 3.0)])
    with pytest.raises(dc.DeviceMemoryError, match="bytes"):
        dc.plan(sc, model="coombs", max_device_bytes=1000, backend="numpy")


def test_disk_reach_holds_every_tap_and_matches_brute_force(rng):
    from defocus_cl.aperture import Disk, Gaussian, Polygon
    from defocus_cl.planner.classify import bool_reach_disk as _bool_reach_disk, disk_rows as _disk_rows
    for radius in (0.3, 1.0, 2.5, 6.0, 9.0, 13.7, 40.0):  # 40: far past the shapes below
        rows = dict(_disk_rows(radius))
        # every bilinear tap of every aperture point within the radius is in the reach
        for ap in (Disk(), Gaussian(), Polygon(5)):
            s, _ = ap.samples(2048)
            off = np.floor(s * radius / ap.support)
            for ex, ey in ((0, 0), (1, 0), (0, 1), (1, 1)):
                for dx, dy in zip((off[:, 0] + ex).astype(int), (off[:, 1] + ey).astype(int)):
                    assert dy in rows and abs(dx) <= rows[dy], (radius, ap, dx, dy)
        # and the filter is the OR over exactly those offsets
        for shape in ((37, 53), (1, 9), (9, 1), (20, 3)):
            m = rng.random(shape) > 0.97
            n = max(abs(dy) for dy in rows)
            wmax = max(rows.values())
            pad = np.pad(m, ((n, n), (wmax, wmax)), mode="edge")
            brute = np.zeros(shape, bool)
            for dy, w in rows.items():
                for dx in range(-w, w + 1):
                    brute |= pad[n + dy:n + dy + shape[0], wmax + dx:wmax + dx + shape[1]]
            assert np.array_equal(_bool_reach_disk(m, radius), brute), (shape, radius)


@pytest.mark.parametrize("model,boundary,aperture,vignetting", [
    ("coombs", "zero", "disk", 0.0), ("coombs", "epc", "gaussian", 0.0), ("mcb", "epc", "disk", 0.0),
    ("auto", "zero", "disk", 0.0), ("rpb", "epc", "polygon:6", 0.0),
    # the lens field's per-pixel disk kernel and its prefix planes
    ("coombs", "epc", "disk", 1.0), ("mcb", "zero", "disk", 1.0), ("auto", "zero", "disk", 1.0)])
def test_measured_device_peak_stays_under_the_plans_estimate(model, boundary, aperture, vignetting, rng):
    from conftest import require_opencl
    require_opencl()
    import gc
    be = dc.backends.opencl_backend.OpenCLBackend()
    h, w = 120, 150
    yy, xx = _grid(h, w)
    cam = dc.ThinLens(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=2e-5,
                      vignetting=vignetting) if vignetting else None
    sc = dc.Scene([_layer(rng, (((xx - 60) ** 2 + (yy - 50) ** 2) < 30 ** 2).astype(float), -3.0),
                   _layer(rng, ((xx > 80) & (yy > 30)).astype(float) * 0.6, 0.0),
                   _layer(rng, np.ones((h, w)), 9.0)], camera=cam)
    for budget in (None, 1_500_000):
        kw = dict(model=model, boundary=boundary, aperture=aperture, samples=16, max_device_bytes=budget)
        p = dc.plan(sc, backend=be, **kw)
        be.release_scratch()
        gc.collect()
        be.reset_peak()
        dc.execute(p, sc, be)
        assert be.peak_bytes <= p.peak_device_bytes, (budget, be.peak_bytes, p.peak_device_bytes)
        if budget is not None:
            assert len(p.passes) > 1 and p.peak_device_bytes <= budget
