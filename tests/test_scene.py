"""Layer / Scene validation and compositing (docs/guarantees.md, hard cases: "Layers and compositing",
the scene-layer rows of "Arrays and devices"; docs/design.md §2 "Layers", "Order")."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl.scene import ALPHA_TOLERANCE


H, W = 48, 56


def rgba(rng, h=H, w=W, alpha=None):
    """Premultiplied RGBA with float32-representable values (so both backends see the same input)."""
    a = rng.random((h, w)) if alpha is None else np.broadcast_to(alpha, (h, w))
    col = rng.random((h, w, 3)) * a[..., None]
    return np.concatenate([col, a[..., None]], axis=2).astype(np.float32).astype(np.float64)


# ---------------------------------------------------------------------------
# shapes
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("shape,pattern", [
    ((H, W), r"layer 'fg': rgba must have shape \(H, W, C\).*got shape \(48, 56\)"),
    ((2, H, W, 4), r"layer 'fg': rgba must have shape \(H, W, C\).*got shape \(2, 48, 56, 4\)"),
    ((H, W, 2), r"layer 'fg': rgba must have 1, 3 or 4 channels, got shape \(48, 56, 2\)"),
    ((H, W, 5), r"layer 'fg': rgba must have 1, 3 or 4 channels, got shape \(48, 56, 5\)"),
    ((0, W, 4), r"layer 'fg': rgba is empty, shape \(0, 56, 4\)"),
    ((H, 0, 4), r"layer 'fg': rgba is empty, shape \(48, 0, 4\)"),
])
def test_bad_shapes_name_layer_and_shape(shape, pattern):
    with pytest.raises(ValueError, match=pattern):
        dc.Layer(np.zeros(shape), coc=1.0, name="fg")


def test_mismatched_layers_name_both():
    a = dc.Layer(np.zeros((H, W, 4)), coc=1.0, name="front")
    b = dc.Layer(np.zeros((H, W + 1, 4)), coc=2.0, name="back")
    with pytest.raises(ValueError, match=r"layer 'back': shape \(48, 57, 4\) differs from layer 'front'.*\(48, 56, 4\)"):
        dc.Scene([a, b])


def test_alpha_argument_shapes():
    with pytest.raises(ValueError, match=r"layer 'x': alpha shape \(48, 55\) does not match rgba shape \(48, 56, 3\)"):
        dc.Layer(np.zeros((H, W, 3)), alpha=np.zeros((H, W - 1)), coc=0.0, name="x")
    with pytest.raises(ValueError, match=r"layer 'x': alpha= given for a 4-channel rgba"):
        dc.Layer(np.zeros((H, W, 4)), alpha=np.zeros((H, W)), coc=0.0, name="x")
    # (H, W, 1) alpha is accepted like (H, W)
    a = np.full((H, W), 0.5)
    l1 = dc.Layer(np.ones((H, W, 3)) * 0.5, alpha=a, coc=0.0)
    l2 = dc.Layer(np.ones((H, W, 3)) * 0.5, alpha=a[..., None], coc=0.0)
    assert np.array_equal(l1.rgba, l2.rgba)


def test_channel_layouts():
    grey = np.full((H, W, 1), 0.25)
    lay = dc.Layer(grey, coc=0.0)
    assert lay.rgba.shape == (H, W, 4)
    assert np.all(lay.rgba[..., :3] == 0.25) and np.all(lay.rgba[..., 3] == 1.0)   # grey, opaque
    rgb = np.full((H, W, 3), 0.5)
    assert np.all(dc.Layer(rgb, coc=0.0).rgba[..., 3] == 1.0)                      # RGB is opaque


def test_empty_scene_and_wrong_types():
    with pytest.raises(ValueError, match=r"at least one layer"):
        dc.Scene([])
    with pytest.raises(TypeError, match=r"layer 1 is ndarray"):
        dc.Scene([dc.Layer(np.zeros((4, 4, 4)), coc=0.0), np.zeros((4, 4, 4))])
    with pytest.raises(TypeError, match=r"camera must be a ThinLens"):
        dc.Scene([dc.Layer(np.zeros((4, 4, 4)), coc=0.0)], camera="50mm")


def test_depth_and_coc_arguments():
    z = np.zeros((4, 4, 4))
    with pytest.raises(ValueError, match=r"exactly one of depth.*got depth=None, coc=None"):
        dc.Layer(z)
    with pytest.raises(ValueError, match=r"exactly one of depth.*got depth=2\.0, coc=1\.0"):
        dc.Layer(z, depth=2.0, coc=1.0)
    for bad, pat in [(float("nan"), r"depth must be finite, got nan"), (-1.0, r"depth must be > 0 metres, got -1\.0"),
                     (0.0, r"depth must be > 0 metres, got 0\.0"), (float("inf"), r"depth must be finite, got inf")]:
        with pytest.raises(ValueError, match=r"layer 'L': " + pat):
            dc.Layer(z, depth=bad, name="L")
    with pytest.raises(ValueError, match=r"layer 'L': coc must be finite, got nan"):
        dc.Layer(z, coc=float("nan"), name="L")
    with pytest.raises(ValueError, match=r"no camera"):
        dc.Scene([dc.Layer(z, depth=2.0)])


def test_policy_names_are_checked():
    with pytest.raises(ValueError, match=r"alpha_mode must be one of \['premultiplied', 'straight'\], got 'linear'"):
        dc.Layer(np.zeros((4, 4, 4)), coc=0.0, alpha_mode="linear")
    with pytest.raises(ValueError, match=r"nonfinite must be one of \['raise', 'zero'\], got 'ignore'"):
        dc.Layer(np.zeros((4, 4, 4)), coc=0.0, nonfinite="ignore")


# ---------------------------------------------------------------------------
# dtypes
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("dtype,kept", [(np.float16, np.float32), (np.float32, np.float32), (np.float64, np.float64)])
def test_float_dtypes_kept_exactly_without_a_float64_copy_of_float32(rng, dtype, kept):
    x = rng.random((H, W, 4)).astype(dtype)
    x[..., :3] *= x[..., 3:]                        # premultiplied in the input precision
    lay = dc.Layer(x, coc=1.0)
    assert lay.rgba.dtype == kept and lay.rgba.flags.c_contiguous
    assert np.array_equal(lay.rgba.astype(np.float64), x.astype(np.float64))   # the conversion is exact


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.int32, np.int64, np.bool_])
def test_integer_and_bool_are_type_errors(dtype):
    with pytest.raises(TypeError, match=r"layer 'img': rgba has dtype " + np.dtype(dtype).name):
        dc.Layer(np.zeros((H, W, 4), dtype=dtype), coc=0.0, name="img")


def test_integer_alpha_and_complex_are_type_errors():
    with pytest.raises(TypeError, match=r"alpha has dtype uint8"):
        dc.Layer(np.zeros((H, W, 3)), alpha=np.zeros((H, W), np.uint8), coc=0.0)
    with pytest.raises(TypeError, match=r"unsupported dtype complex128"):
        dc.Layer(np.zeros((H, W, 4), complex), coc=0.0)


# ---------------------------------------------------------------------------
# NaN / Inf policy
# ---------------------------------------------------------------------------
def test_nonfinite_colour_under_alpha_raises_with_count(rng):
    x = rgba(rng, alpha=0.5)
    x[3, 4, 0] = np.nan
    x[5, 6, 1] = np.inf
    x[5, 6, 2] = -np.inf                             # same pixel: counted once
    x[7, 8, 2] = np.nan
    with pytest.raises(ValueError, match=r"layer 'fg': 3 pixel\(s\) with alpha > 0 have NaN/Inf colour"):
        dc.Layer(x, coc=2.0, name="fg")


def test_nonfinite_zero_policy_warns_and_zeroes(rng):
    x = rgba(rng, alpha=0.5)
    x[3, 4, 0] = np.nan
    with pytest.warns(RuntimeWarning, match=r"layer 'fg': 1 pixel\(s\) with NaN/Inf colour set to 0"):
        lay = dc.Layer(x, coc=2.0, name="fg", nonfinite="zero")
    assert lay.rgba[3, 4, 0] == 0.0 and np.all(np.isfinite(lay.rgba))


def test_nonfinite_alpha_raises_with_count(rng):
    x = rgba(rng)
    x[1, 1, 3] = np.nan
    x[2, 2, 3] = np.inf
    with pytest.raises(ValueError, match=r"layer 'fg': alpha has 2 non-finite pixel\(s\)"):
        dc.Layer(x, coc=2.0, name="fg")


def test_nan_under_alpha_zero_is_sanitised_and_does_not_leak(rng, backend):
    x = rgba(rng)
    hole = np.zeros((H, W), bool)
    hole[10:20, 10:30] = True
    x[hole, 3] = 0.0
    x[hole, :3] = 0.0
    clean = x.copy()
    x[12, 12, :3] = np.nan
    x[15, 20, 1] = np.inf
    x[18, 25, 2] = -np.inf
    with warnings.catch_warnings():
        warnings.simplefilter("error")              # sanitising carries no light: no warning
        lay = dc.Layer(x, coc=3.0)
    assert np.array_equal(lay.rgba, clean)
    bg = dc.Layer(rgba(rng, alpha=1.0), coc=-2.0)
    out = dc.render(dc.Scene([lay, bg]), model="coombs", backend=backend)
    ref = dc.render(dc.Scene([dc.Layer(clean, coc=3.0), bg]), model="coombs", backend=backend)
    assert np.all(np.isfinite(out))
    assert np.array_equal(out, ref)


def test_straight_alpha_nan_under_zero_alpha():
    col = np.ones((4, 4, 3))
    col[0, 0] = np.nan
    a = np.ones((4, 4))
    a[0, 0] = 0.0
    lay = dc.Layer(col, alpha=a, alpha_mode="straight", coc=0.0)
    assert np.all(lay.rgba[0, 0] == 0.0) and np.all(np.isfinite(lay.rgba))


# ---------------------------------------------------------------------------
# alpha range policy: clamp with a warning within ALPHA_TOLERANCE, else raise
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("value,clamped", [(1 + 0.5 * ALPHA_TOLERANCE, 1.0), (-0.5 * ALPHA_TOLERANCE, 0.0)])
def test_alpha_slightly_outside_is_clamped_with_warning(value, clamped):
    x = np.full((4, 5, 4), 0.5)
    x[1, 2, 3] = value
    x[3, 3, 3] = value
    with pytest.warns(RuntimeWarning, match=r"layer 'a': 2 alpha value\(s\) within 0\.001 outside \[0, 1\] clamped"):
        lay = dc.Layer(x, coc=0.0, name="a")
    assert lay.rgba[1, 2, 3] == clamped and lay.rgba[3, 3, 3] == clamped
    assert lay.rgba[..., 3].min() >= 0.0 and lay.rgba[..., 3].max() <= 1.0


@pytest.mark.parametrize("value,pattern", [(1.01, r"\[0\.5, 1\.01\]"), (-0.2, r"\[-0\.2, 0\.5\]"),
                                           (1 + 2 * ALPHA_TOLERANCE, r"\[0\.5, 1\.002\]")])
def test_alpha_far_outside_raises(value, pattern):
    x = np.full((4, 5, 4), 0.5)
    x[1, 2, 3] = value
    with pytest.raises(ValueError, match=r"layer 'a': alpha must lie in \[0, 1\], got range " + pattern):
        dc.Layer(x, coc=0.0, name="a")


def test_alpha_exactly_in_range_does_not_warn():
    x = np.zeros((4, 4, 4))
    x[:2, :, 3] = 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        dc.Layer(x, coc=0.0)


# ---------------------------------------------------------------------------
# straight alpha: converted once, no dark fringe after blur
# ---------------------------------------------------------------------------
def _white_disk_straight(n=64, radius=14.3):
    from defocus_cl.aperture import disk_coverage
    cov = disk_coverage(radius, half=n // 2)[:n, :n]    # antialiased edge: fractional alpha
    col = np.where(cov[..., None] > 0, 1.0, 0.0) * np.ones((n, n, 3))   # white where any coverage, black outside
    return col, cov


def test_straight_alpha_is_premultiplied_once():
    col, a = _white_disk_straight()
    lay = dc.Layer(col, alpha=a, alpha_mode="straight", coc=0.0)
    assert np.array_equal(lay.rgba[..., 0], a) and np.array_equal(lay.rgba[..., 3], a)
    four = np.concatenate([col, a[..., None]], axis=2)
    assert np.array_equal(dc.Layer(four, alpha_mode="straight", coc=0.0).rgba, lay.rgba)
    # premultiplied input is left alone (the default; no silent second multiplication)
    assert np.array_equal(dc.Layer(lay.rgba, coc=0.0).rgba, lay.rgba)


@pytest.mark.parametrize("model,radius", [("convolve", 5.5), ("coombs", 5.5), ("rpb", 5.5), ("convolve", 0.7)])
def test_straight_white_disk_blurs_without_dark_fringe(backend, model, radius):
    col, a = _white_disk_straight()
    scene = dc.Scene([dc.Layer(col, alpha=a, alpha_mode="straight", coc=radius)])
    out = np.asarray(dc.render(scene, model=model, backend=backend, samples=64), np.float64)
    A = out[..., 3]
    assert A.max() > 0.99 and np.count_nonzero((A > 0) & (A < 0.5)) > 50   # a real soft edge was made
    tol = 1e-12 if backend == "numpy" else 1e-5
    on = A > 1e-4
    ratio = out[..., :3][on] / A[on, None]             # un-premultiplied colour: white everywhere
    np.testing.assert_allclose(ratio, 1.0, rtol=0, atol=tol)
    assert np.all(out[..., :3] <= A[..., None] + tol)  # never brighter than its coverage either
    assert np.all(out[A == 0, :3] == 0)


# ---------------------------------------------------------------------------
# order and merging
# ---------------------------------------------------------------------------
def test_sorted_front_to_back_by_depth(rng):
    cam = dc.ThinLens(focal_length=0.05, f_number=2.8, focus_distance=2.0, pixel_pitch=1e-4)
    ls = [dc.Layer(rgba(rng, 8, 8), depth=d, name=n) for d, n in [(5.0, "far"), (1.0, "near"), (2.0, "focus"), (3.0, "mid")]]
    s = dc.Scene(ls, camera=cam)
    assert [l.name for l in s.layers] == ["near", "focus", "mid", "far"]
    assert s.cocs == sorted(s.cocs) and s.cocs[1] == 0.0 and s.cocs[0] < 0 < s.cocs[2]
    assert s.cocs == [cam.coc(z) for z in (1.0, 2.0, 3.0, 5.0)]
    # a refocused scene re-sorts the same layers
    s2 = s.with_camera(cam.with_focus(5.0))
    assert [l.name for l in s2.layers] == ["near", "focus", "mid", "far"] and s2.cocs[-1] == 0.0


def test_sorted_by_signed_coc():
    z = np.zeros((4, 4, 4))
    s = dc.Scene([dc.Layer(z, coc=3.0, name="b"), dc.Layer(z, coc=-7.0, name="f"), dc.Layer(z, coc=0.5, name="m")])
    assert [l.name for l in s.layers] == ["f", "m", "b"] and s.cocs == [-7.0, 0.5, 3.0]


def _halves(v=0.6):
    left = np.zeros((H, W, 4))
    left[:, : W // 2] = [v * 0.9, v, v * 0.5, 1.0]
    right = np.zeros((H, W, 4))
    right[:, W // 2:] = [v * 0.4, v * 0.7, v, 1.0]
    return left, right


def test_equal_coc_layers_are_merged_in_given_order(rng):
    a, b = rgba(rng), rgba(rng)
    s = dc.Scene([dc.Layer(a, coc=2.0, name="A"), dc.Layer(b, coc=2.0, name="B"), dc.Layer(rgba(rng), coc=5.0, name="C")])
    assert len(s) == 2 and [l.name for l in s.layers] == ["A+B", "C"] and s.cocs == [2.0, 5.0]
    assert np.array_equal(s.layers[0].rgba, a + (1.0 - a[..., 3:]) * b)   # first given is in front
    s2 = dc.Scene([dc.Layer(b, coc=2.0), dc.Layer(a, coc=2.0)])
    assert np.array_equal(s2.layers[0].rgba, b + (1.0 - b[..., 3:]) * a)


@pytest.mark.parametrize("model", ["coombs", "mcb", "rpb", "convolve"])
def test_equal_depth_disjoint_layers_blur_like_one_layer(backend, model):
    left, right = _halves()
    cam = dc.ThinLens(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=1.5e-5)
    r = cam.coc(1.5)
    assert -9 < r < -5
    split = dc.Scene([dc.Layer(left, depth=1.5), dc.Layer(right, depth=1.5)], camera=cam)
    merged = dc.Scene([dc.Layer(left + right, depth=1.5)], camera=cam)
    kw = dict(model=model, backend=backend, samples=64)
    if model != "rpb":
        kw["boundary"] = "epc"
    out, ref = dc.render(split, **kw), dc.render(merged, **kw)
    assert np.array_equal(out, ref)
    # and no alpha dip on the seam: the plane is opaque everywhere (EPC) / in the interior (rpb)
    b = 10
    A = np.asarray(out, np.float64)[b:-b, b:-b, 3]
    np.testing.assert_allclose(A, 1.0, rtol=0, atol=1e-12 if backend == "numpy" else 1e-6)


# ---------------------------------------------------------------------------
# memory layouts: strided, negative-stride, Fortran, big-endian == contiguous float
# ---------------------------------------------------------------------------
def _layouts(x):
    big = np.zeros((2 * H, 2 * W + 3, 6))
    big[::2, 1:2 * W:2, 1:5] = x
    rev = np.ascontiguousarray(x[::-1, ::-1])
    yield "strided", big[::2, 1:2 * W:2, 1:5]
    yield "negative-stride", rev[::-1, ::-1]
    yield "fortran", np.asfortranarray(x)
    yield "big-endian-f8", x.astype(">f8")
    yield "big-endian-f4", x.astype(">f4")
    yield "transposed", np.ascontiguousarray(x.transpose(1, 0, 2)).transpose(1, 0, 2)


def test_memory_layouts_give_the_same_layer(rng):
    x = rgba(rng)
    ref = dc.Layer(np.ascontiguousarray(x, dtype="<f4"), coc=1.0).rgba
    for name, y in _layouts(x):
        got = dc.Layer(y, coc=1.0).rgba
        kept = np.float64 if y.dtype.itemsize == 8 else np.float32   # the input's precision, native order
        assert got.dtype == kept and got.dtype.isnative and got.flags.c_contiguous, name
        assert np.array_equal(got.astype(np.float64), ref.astype(np.float64)), name


def test_memory_layouts_render_the_same(rng, backend):
    fg, bg = rgba(rng), rgba(rng, alpha=1.0)
    ref = dc.render(dc.Scene([dc.Layer(np.ascontiguousarray(fg, dtype="<f4"), coc=-3.0),
                              dc.Layer(np.ascontiguousarray(bg, dtype="<f4"), coc=2.0)]),
                    model="coombs", backend=backend)
    for (name, f), (_, b) in zip(_layouts(fg), _layouts(bg)):
        out = dc.render(dc.Scene([dc.Layer(f, coc=-3.0), dc.Layer(b, coc=2.0)]), model="coombs", backend=backend)
        assert np.array_equal(out, ref), name


def test_big_endian_alpha_and_blur(rng, backend):
    col = rng.random((H, W, 3))
    a = rng.random((H, W))
    l1 = dc.Layer(col, alpha=a, alpha_mode="straight", coc=0.0)
    l2 = dc.Layer(col.astype(">f8"), alpha=np.asfortranarray(a).astype(">f8"), alpha_mode="straight", coc=0.0)
    assert np.array_equal(l1.rgba, l2.rgba)
    img = rng.random((H, W, 3)).astype(np.float32)
    ref = dc.blur(img, 3.5, backend=backend)
    assert np.array_equal(dc.blur(img.astype(">f4")[::-1, ::-1][::-1, ::-1], 3.5, backend=backend), ref)
    assert np.array_equal(dc.blur(np.asfortranarray(img.astype(">f4")), 3.5, backend=backend), ref)


def test_composite_is_front_over_back(rng):
    a, b, c = rgba(rng), rgba(rng), rgba(rng, alpha=1.0)
    s = dc.Scene([dc.Layer(c, coc=4.0), dc.Layer(a, coc=-1.0), dc.Layer(b, coc=1.0)])
    exp = a + (1 - a[..., 3:]) * (b + (1 - b[..., 3:]) * c)
    assert np.array_equal(s.composite(), exp)


def test_scene_names_unnamed_layers_without_touching_the_callers():
    a = dc.Layer(np.ones((2, 2, 4)), coc=1.0)
    b = dc.Layer(np.ones((2, 2, 4)), coc=-1.0, name="front")
    sc = dc.Scene([a, b])
    assert a.name is None                       # the caller's object is unchanged
    assert [l.name for l in sc.layers] == ["front", "0"]


# ---------------------------------------------------------------------------
# a lazy layer written outside the package (dc.LazyLayer: the public hook)
# ---------------------------------------------------------------------------
class Checkerboard(dc.LazyLayer):
    """A procedurally generated plane: a checkerboard of two premultiplied colours inside a
    disk of alpha 1 (0 outside), made per region and never whole; it records what was read."""

    def __init__(self, shape, cell, *, coc=None, depth=None, bbox=None, dtype=np.float32, **kw):
        super().__init__(shape=shape, coc=coc, depth=depth, bbox=bbox, name="checker", **kw)
        self.cell, self.dtype, self.reads = cell, dtype, []

    def read(self, box):
        self.reads.append(tuple(box))
        y0, y1, x0, x1 = box
        y, x = np.mgrid[y0:y1, x0:x1]
        H, W = self.shape
        a = (np.hypot(y - H / 2 + 0.5, x - W / 2 + 0.5) < 0.4 * min(H, W)).astype(np.float64)
        odd = ((y // self.cell + x // self.cell) % 2).astype(np.float64)
        px = np.stack([0.9 * odd + 0.1, 0.2 + 0.5 * (1 - odd), 0.3 + 0.0 * odd, np.ones_like(odd)], axis=-1)
        return (px * a[..., None]).astype(self.dtype)


def test_outside_lazy_layer_renders_as_the_same_pixels_in_memory():
    lazy = Checkerboard((H, W), 5, coc=3.5)
    assert isinstance(lazy, dc.Layer) and lazy.shape == (H, W) and lazy.coc == 3.5 and lazy.name == "checker"
    whole = lazy.rgba
    assert whole.shape == (H, W, 4) and whole.dtype == np.float32 and lazy.reads == [(0, H, 0, W)]
    mem = dc.Layer(whole, coc=3.5, name="checker")
    back = dc.Layer(rgba(np.random.default_rng(0), alpha=1.0), coc=-2.0, name="back")
    assert lazy.content_bbox() == mem.content_bbox() and isinstance(lazy.content_bbox(), dc.geometry.Box)
    b, n0 = lazy.content_bbox(), len(lazy.reads)
    assert b != (0, H, 0, W)               # the disk leaves a margin: reads are cropped to it
    for model in ("convolve", "mcb", "coombs", "rpb"):
        opts = {"samples": 64} if model == "rpb" else {}
        got = dc.render(dc.Scene([lazy, back]), model=model, backend="numpy", **opts)
        want = dc.render(dc.Scene([mem, back]), model=model, backend="numpy", **opts)
        assert np.array_equal(got, want), model
    # once the content box is known, every read lies inside it
    assert len(lazy.reads) > n0
    assert all(b.y0 <= y0 < y1 <= b.y1 and b.x0 <= x0 < x1 <= b.x1 for y0, y1, x0, x1 in lazy.reads[n0:])


def test_outside_lazy_layer_streams_through_render_to_file(tmp_path):
    from conftest import require_module
    require_module("OpenImageIO")
    lazy = Checkerboard((H, W), 4, coc=-3.0)
    lazy.BAND_ROWS = 8                  # the content box's scan, in bands of 8 rows
    mem = dc.Layer(lazy.rgba, coc=-3.0, name="checker")
    back = dc.Layer(rgba(np.random.default_rng(1), alpha=1.0), coc=2.0, name="back")
    lazy.reads.clear()
    path = dc.render_to_file(dc.Scene([lazy, back]), tmp_path / "out.exr", max_pass=16, model="coombs",
                             backend="numpy")
    want = dc.render(dc.Scene([mem, back]), model="coombs", backend="numpy")
    np.testing.assert_allclose(dc.io.read_image(path), want.astype(np.float32), rtol=0, atol=0)
    # read region by region: many windows, none the whole frame
    assert len(lazy.reads) > 4 and (0, H, 0, W) not in lazy.reads
    assert max((y1 - y0) * (x1 - x0) for y0, y1, x0, x1 in lazy.reads) < H * W


def test_lazy_layer_bbox_given_skips_reads_and_equal_depth_merges():
    box = dc.geometry.Box(8, 40, 10, 46)
    lazy = Checkerboard((H, W), 3, coc=1.0, bbox=box)
    assert lazy.content_bbox() == box and lazy.reads == []          # no scan: the constructor said
    assert np.array_equal(lazy.region((0, 4, 0, 4)), np.zeros((4, 4, 4))) and lazy.reads == []
    part = lazy.region((4, 12, 40, 50))
    assert lazy.reads == [(8, 12, 40, 46)] and part.shape == (8, 10, 4) and not part[:4].any()
    empty = Checkerboard((H, W), 3, coc=1.0, bbox=(5, 5, 0, W))
    assert empty.content_bbox() is None and not empty.rgba.any() and empty.reads == []
    # merged with an in-memory layer at the same coc: a lazy over, pixel for pixel
    lazy2 = Checkerboard((H, W), 3, coc=1.0, bbox=box)
    front = dc.Layer(rgba(np.random.default_rng(2), alpha=0.5), coc=1.0, name="front")
    merged = dc.Scene([front, lazy2]).layers[0]
    assert isinstance(merged, dc.LazyLayer) and merged.name == "front+checker"
    want = front.rgba + (1 - front.rgba[..., 3:]) * lazy2.rgba
    np.testing.assert_array_equal(merged.rgba, want)


def test_lazy_layer_applies_the_input_policy_and_checks_read():
    class Bad(Checkerboard):
        def read(self, box):
            px = super().read(box).astype(np.float64)
            px[..., 3] = np.where(px[..., 3] > 0, 1 + 0.5 * ALPHA_TOLERANCE, 0.0)   # clamped, warned once
            y0, y1, x0, x1 = box
            if y0 <= 24 < y1 and x0 <= 24 < x1:
                px[24 - y0, 24 - x0, 0] = np.nan                      # one NaN, where alpha > 0
            return px
    lay = Bad((H, W), 4, depth=3.0, dtype=np.float64)
    with pytest.warns(RuntimeWarning, match=r"layer 'checker': .*alpha value\(s\) within .* clamped in rows 20:24"):
        px = lay.region((20, 24, 20, 30))
    assert px.dtype == np.float64 and px[..., 3].max() == 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lay.region((10, 20, 20, 30))                                  # once per layer
    with pytest.raises(ValueError, match=r"layer 'checker': 1 pixel\(s\) with alpha > 0 have NaN/Inf colour in rows 24:25"):
        lay.region((24, 25, 24, 25))
    z = Bad((H, W), 4, coc=0.0, nonfinite="zero")
    with pytest.warns(RuntimeWarning):
        assert z.region((24, 25, 24, 25))[0, 0, 0] == 0.0

    class Wrong(dc.LazyLayer):
        def read(self, box):
            return np.zeros((2, 2, 4), np.float32)
    with pytest.raises(ValueError, match=r"layer 'w': read\(Box\(y0=0, y1=4, x0=0, x1=4\)\) returned shape \(2, 2, 4\)"):
        Wrong(shape=(8, 8), coc=0.0, name="w").region((0, 4, 0, 4))

    class Ints(Wrong):
        def read(self, box):
            return np.zeros((box[1] - box[0], box[3] - box[2], 4), np.uint8)
    with pytest.raises(TypeError, match=r"layer 'i': read\(box\) has dtype uint8"):
        Ints(shape=(8, 8), coc=0.0, name="i").region((0, 4, 0, 4))
    with pytest.raises(NotImplementedError, match="must implement read"):
        dc.LazyLayer(shape=(4, 4), coc=0.0).region((0, 1, 0, 1))
    with pytest.raises(ValueError, match="exactly one of depth"):
        dc.LazyLayer(shape=(4, 4))
    with pytest.raises(ValueError, match=r"shape must be \(H, W\), two integers"):
        dc.LazyLayer(shape=(4.5, 4), coc=0.0)
    with pytest.raises(ValueError, match=r"nonfinite must be one of"):
        dc.LazyLayer(shape=(4, 4), coc=0.0, nonfinite="drop")
