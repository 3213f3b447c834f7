"""``Layer`` construction in one pass (``_policy.ingest``): the conversion copy, the input
policy's reductions and the content mask together, so that planning reads no pixel again."""
from __future__ import annotations

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl import _policy


def _rgba(rng, shape, dtype=np.float32):
    a = rng.random(shape + (4,)).astype(dtype)
    a[..., 3] = np.where(rng.random(shape) < 0.5, 0.0, a[..., 3])
    a[..., :3] *= a[..., 3:]
    a[:5] = 0.0
    a[:, -7:] = 0.0
    a[9, 3, 1] = -0.0  # a negative zero is no content
    return a


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.float16])
@pytest.mark.parametrize("chunk", [1 << 22, 64])  # one chunk, and a chunk per row or less
def test_the_mask_and_box_are_those_of_the_pixels(monkeypatch, dtype, chunk):
    monkeypatch.setattr(_policy, "INGEST_CHUNK_BYTES", chunk)
    rng = np.random.default_rng(0)
    a = _rgba(rng, (37, 29), dtype)
    lay = dc.Layer(a, coc=1.0)
    assert np.array_equal(lay.rgba, a.astype(lay.rgba.dtype))
    want = (lay.rgba != 0).any(axis=2)
    assert np.array_equal(lay.content(), want)
    ys, xs = np.nonzero(want)
    assert tuple(lay.content_bbox()) == (ys.min(), ys.max() + 1, xs.min(), xs.max() + 1)


def test_a_strided_big_endian_input_is_read_once_and_right():
    rng = np.random.default_rng(1)
    a = _rgba(rng, (40, 60), np.float64)
    b = a.astype(">f4")[::2, ::3]
    lay = dc.Layer(b, coc=0.0)
    assert lay.rgba.dtype == np.float32 and np.array_equal(lay.rgba, b.astype(np.float32))
    assert np.array_equal(lay.content(), (lay.rgba != 0).any(axis=2))


def test_planning_reads_no_pixel_for_the_masks(monkeypatch):
    rng = np.random.default_rng(2)
    sc = dc.Scene([dc.Layer(_rgba(rng, (48, 52)), coc=c) for c in (-3.0, 0.0, 5.0)])

    def reads(*a, **k):
        raise AssertionError("a content mask was computed again")
    monkeypatch.setattr(dc.scene, "nonzero", reads)
    monkeypatch.setattr(dc.scene, "content_box", reads)
    p = dc.plan(sc, model="coombs", backend="numpy")
    assert len(p.passes) == 1


@pytest.mark.parametrize("case, error", [
    ("alpha_nan", "alpha has 1 non-finite pixel"),
    ("alpha_big", r"alpha must lie in \[0, 1\], got range \[0, 1.5\]"),
    ("colour_inf", "1 pixel\\(s\\) with alpha > 0 have NaN/Inf colour"),
])
def test_the_policy_still_raises(case, error):
    a = _rgba(np.random.default_rng(3), (20, 21))
    if case == "alpha_nan":
        a[10, 10, 3] = np.nan
    elif case == "alpha_big":
        a[10, 10, 3] = 1.5
    else:
        a[10, 10] = [np.inf, 0.0, 0.0, 0.5]
    with pytest.raises(ValueError, match=error):
        dc.Layer(a, coc=0.0)


def test_fixed_pixels_and_straight_alpha_get_a_fresh_mask():
    """Where the policy changes pixels (clamped alpha, zeroed NaN colour) or straight colour is
    multiplied by alpha, the mask is made from the stored pixels, not the input's."""
    rng = np.random.default_rng(4)
    a = _rgba(rng, (20, 21))
    a[12, 12] = [np.nan, 0.0, 0.0, 0.0]  # NaN colour under alpha 0: becomes 0, no content
    lay = dc.Layer(a, coc=0.0)
    assert not lay.content()[12, 12] and np.array_equal(lay.content(), (lay.rgba != 0).any(axis=2))
    s = rng.random((20, 21, 4)).astype(np.float32)
    s[..., 3] = np.where(rng.random((20, 21)) < 0.5, 0.0, 1.0)
    lay = dc.Layer(s, coc=0.0, alpha_mode="straight")
    assert np.array_equal(lay.content(), (lay.rgba != 0).any(axis=2))
    assert np.array_equal(lay.rgba[..., :3], s[..., :3] * s[..., 3:])
    with pytest.warns(RuntimeWarning, match="clamped"):
        c = a.copy()
        c[12, 12] = 0.0
        c[3, 3, 3] = 1.0005
        lay = dc.Layer(c, coc=0.0)
    assert lay.rgba[3, 3, 3] == 1.0 and np.array_equal(lay.content(), (lay.rgba != 0).any(axis=2))
