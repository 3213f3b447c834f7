"""RGB-D slicing on the OpenCL device (``defocus_cl.rgbd_device``, ``Scene.from_depth(...,
backend=...)``; docs/rgbd.md §6) against the host's (the reference).

The device makes the maps every slice is made of: each pixel's two levels and its back share
(the same float64 decision as ``Slicing.assign``), the back share's weight, opaque pixels,
depth edges and where each level lies; the edge split (``_matte.split_edges``: its float64
searches and arithmetic in its order); and each slice's continuation and fill masks, their
boxes and the fill's sources.  Tolerance: the level maps, the split's pixels, radii and
colours, and every slice's masks and boxes are *identical* (asserted with ``array_equal``) on
random depths and on values exactly on levels, cluster ends, gaps and one ulp either side, on
occluders, thin strands of either surface, low-contrast and transparent edge pixels; the
float32 weights and fills are the host's bits on these devices (float64 rounded once to
float32 on both sides, float32 division correctly rounded); so the slices' colours and alpha
are the host's to the bit (within float32 rounding is the promise docs/rgbd.md makes; these
devices keep more).  The OpenCL device is the registry's (``DEFOCUS_CL_DEVICE``: CI runs the
file on PoCL 3.0, and locally on PoCL 3.1 and Intel's CPU runtime too).
"""
from __future__ import annotations

import warnings

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl import rgbd

CAM = dc.ThinLens(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=1e-5)
MAP_FIELDS = ("front", "back", "t32", "gain32", "opaque", "edge", "tile_bits")


def _depth_of(c, cam=CAM):
    return 1.0 / (1.0 / cam.focus_distance - np.asarray(c, float) / cam.coc_scale)


@pytest.fixture
def rt(opencl_backend):
    return opencl_backend.rt


def _maps_both(rt, rgba, c, slicing):
    from defocus_cl import rgbd_device
    return rgbd.host_maps(rgba, c, slicing), rgbd_device.device_maps(rt, rgba, c, slicing)


def _assert_same_maps(host, dev):
    for k in MAP_FIELDS:
        a, b = getattr(host, k), getattr(dev, k)
        assert a.dtype == b.dtype and np.array_equal(a, b), k


def _share_bits(maps, n, axis):
    """The host's answer to the device's per-row (axis 1) / per-column (axis 0) share bits."""
    out = np.zeros(maps.front.shape[1 - axis], np.uint64)
    H, W = maps.front.shape
    for m in range(n):
        nz = rgbd._any_channel(maps.share(m, (0, H, 0, W)))
        out |= np.where(nz.any(axis=axis), np.uint64(1) << np.uint64(m), np.uint64(0))
    return out


def _photo(rng, H, W, *, dtype=np.float32, opaque=0.7):
    rgba = rng.random((H, W, 4)).astype(dtype)
    rgba[..., 3] = np.where(rng.random((H, W)) < opaque, 1.0, rgba[..., 3])
    rgba[..., :3] *= rgba[..., 3:]
    rgba[3, 5] = 0.0          # a transparent pixel: a zero share
    return rgba


def _adversarial(rng, H, W):
    """Radii on and around every decision of the assignment: levels, cluster ends, the focus
    plane, one ulp either side, and values in the gaps between clusters."""
    c = rng.uniform(-6.0, 8.0, (H, W))
    c[20:60, 30:90] = -8.0                        # an occluder, its own cluster
    c[70:100, 100:150] = 1.5
    c[110:, :40] = 20.0 + rng.uniform(0, 0.6, (H - 110, 40))   # a snapped cluster (width < 2 tol)
    s = rgbd.coc_slices(c)
    probes = np.concatenate([s.levels, np.nextafter(s.levels, -np.inf), np.nextafter(s.levels, np.inf),
                             s.lower, s.upper, 0.5 * (s.levels[1:] + s.levels[:-1]), [0.0, -0.0]])
    flat = c.reshape(-1)
    idx = rng.choice(flat.size, probes.size, replace=False)
    flat[idx] = probes
    return c


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_device_maps_are_the_host_maps_on_random_and_adversarial_radii(rt, seed):
    rng = np.random.default_rng(seed)
    H, W = 131, 173
    c = _adversarial(rng, H, W)
    rgba = _photo(rng, H, W)
    s = rgbd.coc_slices(c)
    host, dev = _maps_both(rt, rgba, c, s)
    _assert_same_maps(host, dev)
    assert np.array_equal(dev.share_rows, _share_bits(host, len(s), 1))
    assert np.array_equal(dev.share_cols, _share_bits(host, len(s), 0))
    # the decisions were exercised: shared pixels, whole ones, pixels in a gap, edges
    assert (host.front != host.back).any() and (host.front == host.back).any() and host.edge.any()


def test_values_outside_every_cluster_go_to_the_nearest_level_on_both(rt):
    # the slicing is made from some values; the others (in its gaps, beyond its ends) are assigned
    rng = np.random.default_rng(5)
    s = rgbd.coc_slices(np.r_[np.linspace(-3, -1, 9), 4.0, 4.3, 9.0])
    c = rng.uniform(-12.0, 14.0, (40, 64))
    c[0, :s.levels.size] = s.levels
    c[1, :s.levels.size - 1] = 0.5 * (s.levels[1:] + s.levels[:-1])   # ties between two levels
    rgba = _photo(rng, 40, 64)
    host, dev = _maps_both(rt, rgba, c, s)
    _assert_same_maps(host, dev)
    f, b, t = s.assign(c)
    assert np.array_equal(dev.front, f) and np.array_equal(dev.back, b)
    assert np.array_equal(dev.t32, t.astype(np.float32))


def test_a_float64_photo_reads_its_alpha_in_float64(rt):
    # an alpha a rounding below 1 is not opaque; float32 would round it to 1
    rng = np.random.default_rng(3)
    c = rng.uniform(-4.0, 6.0, (48, 50))
    rgba = _photo(rng, 48, 50, dtype=np.float64)
    rgba[:10, :10, 3] = np.nextafter(1.0, 0.0)
    s = rgbd.coc_slices(c)
    host, dev = _maps_both(rt, rgba, c, s)
    _assert_same_maps(host, dev)
    assert not dev.opaque[:10, :10].any()
    assert dev.rgba32.dtype == np.float32 and np.array_equal(dev.rgba32, host.rgba32)


def _layers(scene):
    return [(lay.coc, lay.content_bbox(), lay.rgba) for lay in scene.layers]


def _assert_same_scene(a, b):
    assert a.cocs == b.cocs
    assert np.array_equal(a.slicing.levels, b.slicing.levels)
    for (ca, ba, pa), (cb, bb, pb) in zip(_layers(a), _layers(b)):
        assert ca == cb and ba == bb
        assert pa.dtype == pb.dtype == np.float32
        assert np.array_equal(pa, pb), f"slice at {ca}: largest difference {np.abs(pa - pb).max():.3g}"


def _hard_photo(H=96, W=128):
    """A textured wall at +5 px behind a card at -6 px with a hair-thin strand (1 px) and a
    plane exactly in focus, depth holes (NaN) and anti-aliased edge pixels."""
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    c = np.full((H, W), 5.0)
    c[20:70, 15:60] = -6.0                   # the card
    c[:, 90] = -6.0                          # a hair-thin strand
    c[75:, 60:] = 0.0                        # a plane exactly at focus
    c[40:44, 100:104] = np.nan               # holes in the depth
    img = np.stack([0.5 + 0.4 * np.sin(xx / 3.0), 0.5 + 0.4 * np.cos(yy / 4.0), 0.3 + 0.0 * xx], axis=2)
    img[20:70, 15:60] = (0.9, 0.1, 0.8)
    img[:, 90] = (0.1, 0.9, 0.2)
    img[20:70, 60] = 0.5 * (img[20:70, 59] + img[20:70, 61])   # mixed pixels on the card's edge
    return img, _depth_of(np.where(np.isnan(c), 0.0, c)) * np.where(np.isnan(c), np.nan, 1.0)


@pytest.mark.parametrize("split_edges", [True, False])
@pytest.mark.parametrize("fill", [True, False])
def test_from_depth_on_the_device_is_the_host_scene(opencl_backend, split_edges, fill):
    img, z = _hard_photo()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # the NaN holes are reported on both
        host = dc.Scene.from_depth(img, z, camera=CAM, fill=fill, split_edges=split_edges)
        dev = dc.Scene.from_depth(img, z, camera=CAM, fill=fill, split_edges=split_edges, backend=opencl_backend)
    assert dev.rgbd.backend is opencl_backend and host.rgbd.backend is None
    assert 0.0 in dev.cocs                   # the focused plane is a slice of its own
    _assert_same_scene(host, dev)


def test_highlights_and_an_8_bit_photo_slice_alike(opencl_backend):
    rng = np.random.default_rng(7)
    img = (rng.random((64, 80, 3)) * 255).astype(np.uint8)
    img[10:20, 10:30] = 255                 # clipped
    c = np.where(np.arange(80)[None, :] < 40, -5.0, 7.0) + 0.0 * np.arange(64)[:, None]
    kw = dict(camera=CAM, encoding="srgb", highlights=True)
    host = dc.Scene.from_depth(img, _depth_of(c), **kw)
    dev = dc.Scene.from_depth(img, _depth_of(c), backend="opencl", **kw)
    _assert_same_scene(host, dev)


def test_a_new_camera_slices_again_on_the_same_device(opencl_backend):
    img, z = _hard_photo()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        dev = dc.Scene.from_depth(img, z, camera=CAM, backend=opencl_backend)
        host = dc.Scene.from_depth(img, z, camera=CAM)
    cam2 = CAM.with_focus(1.5)
    d2, h2 = dev.with_camera(cam2), host.with_camera(cam2)
    assert d2.rgbd.backend is opencl_backend
    _assert_same_scene(h2, d2)


def test_more_levels_than_the_device_pass_takes_slice_on_the_host(opencl_backend):
    from defocus_cl import rgbd_device
    c = np.linspace(-40.0, 40.0, 90)[None, :] * np.ones((8, 1))
    s = rgbd.coc_slices(c)
    assert len(s) > rgbd_device.MAX_LEVELS
    assert "levels" in rgbd_device.device_reason(opencl_backend.rt, s)
    img = np.random.default_rng(0).random((8, 90, 4)).astype(np.float32)
    img[..., 3] = 1.0
    dev = rgbd_device.slice_layers(img, c, s, backend=opencl_backend)
    host = rgbd.slice_layers(img, c, s)
    assert [lv for lv, _ in dev] == [lv for lv, _ in host]
    assert all(np.array_equal(a.rgba, b.rgba) for (_, a), (_, b) in zip(dev, host))


def test_from_depth_names_a_backend_it_cannot_slice_on():
    z = np.full((4, 4), 2.0)
    with pytest.raises(ValueError, match="backend"):
        dc.Scene.from_depth(np.full((4, 4, 3), 0.5), z, camera=CAM, backend="nonsense")
    s = dc.Scene.from_depth(np.full((4, 4, 3), 0.5), z, camera=CAM, backend="numpy")
    assert s.rgbd.backend is None


def test_the_launchers_match_the_kernel_signatures():
    """rgbd_device declares every ``__kernel`` of ``kernels/rgbd_*.cl`` once, with the
    source's argument names, order and scalar types (test_kernel_sources checks the rest)."""
    from test_kernel_sources import KERNELS, kernel_signatures
    from defocus_cl import rgbd_device
    from defocus_cl.backends import cl_launch
    declared = {(f.name, k): sig for f in sorted(KERNELS.glob("rgbd_*.cl"))
                for k, sig in kernel_signatures(f.read_text()).items()}
    assert set(rgbd_device.LAUNCHERS) == set(declared)
    for key, launcher in rgbd_device.LAUNCHERS.items():
        got = [(n, None if t is cl_launch.BUFFER else np.dtype(t).name) for n, t in launcher.args]
        assert got == declared[key], key


def _same_slicing(a, b):
    for k in ("levels", "snapped", "cluster", "lower", "upper"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert a.tolerance == b.tolerance


@pytest.mark.parametrize("tol", [0.5, 0.2, 3.0])
def test_device_clusters_are_the_host_clusters(opencl_backend, tol):
    from defocus_cl import rgbd_device
    rng = np.random.default_rng(11)
    cases = [_adversarial(rng, 131, 173),
             rng.normal(2.0, 5.0, (64, 100)),
             np.r_[np.linspace(-3, -1.2, 50), 4.0, 4.3, 9.0][None, :],
             np.full((5, 7), 3.25),
             np.r_[-2.0, -2.0 + 2 * tol, -2.0 + 4 * tol + 1e-12, np.nan, np.inf, -np.inf][None, :]]
    # gaps of exactly 2 tol (no break), a rounding more (a break), each with its ulp neighbours
    edge = np.array([0.0, 2 * tol, np.nextafter(4 * tol, np.inf) + 2 * tol, 7.0])
    cases.append(np.r_[edge, np.nextafter(edge, np.inf), np.nextafter(edge, -np.inf)][None, :])
    for c in cases:
        _same_slicing(rgbd.coc_slices(c, tol), rgbd_device.coc_slices(c, tol, backend=opencl_backend))


def test_device_clusters_fall_back_to_the_host_beyond_their_bins(opencl_backend, monkeypatch):
    from defocus_cl import rgbd_device
    c = np.r_[0.0, 1e6][None, :]
    _same_slicing(rgbd.coc_slices(c), rgbd_device.coc_slices(c, backend=opencl_backend))
    with pytest.raises(ValueError, match="no finite"):
        rgbd_device.coc_slices(np.full((2, 2), np.nan), backend=opencl_backend)


@pytest.mark.parametrize("shape,share", [((37, 53), 0.3), ((1, 40), 0.5), ((90, 1), 0.5), ((2, 2), 0.5),
                                         ((300, 211), 0.01), ((200, 300), 0.0005), ((64, 64), 1.0)])
def test_the_push_pull_kernels_are_the_host_pyramid(rt, shape, share):
    # every level shape (odd edges, strips, a coarsest level with holes, none to fill)
    from defocus_cl import _rgbd_masks, rgbd_device
    rng = np.random.default_rng(sum(shape))
    colour = rng.random((3,) + shape).astype(np.float32)
    weight = (rng.random(shape) < share).astype(np.float32)
    weight.flat[0] = 1.0
    host = np.stack(_rgbd_masks._push_pull(list(colour), weight))
    dev = rgbd_device.push_pull(rt, colour, weight)
    assert dev.dtype == np.float32 and np.array_equal(host, dev), np.abs(host - dev).max()


def test_progress_counts_every_slice_on_the_device_path(opencl_backend):
    img, z = _hard_photo()
    seen = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        s = dc.Scene.from_depth(img, z, camera=CAM, backend=opencl_backend,
                                progress=lambda done, total, what: seen.append((done, total, what)))
    total = len(s.slicing)
    assert seen[-1] == (total, total, "sliced")
    assert sorted(d for d, _, w in seen if w != "sliced") == list(range(1, total + 1))


def test_a_device_without_float64_slices_on_the_host(opencl_backend, monkeypatch):
    from defocus_cl import rgbd_device
    monkeypatch.setattr(rgbd_device, "device_maps", lambda *a, **k: pytest.fail("the device was used"))
    monkeypatch.setattr(rgbd_device, "device_reason", lambda rt, slicing: "no float64 (made up)")
    img, z = _hard_photo()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        host = dc.Scene.from_depth(img, z, camera=CAM)
        dev = dc.Scene.from_depth(img, z, camera=CAM, backend=opencl_backend)
    _assert_same_scene(host, dev)


# ---------------------------------------------------------------------------
# the edge split, each slice's masks and boxes, and its fill on the device
# ---------------------------------------------------------------------------
def _blocks(rng, H, W, n=7, cocs=(-7.0, -3.0, 0.0, 2.5, 6.0)):
    """Radii of a wall (a gentle slope) with ``n`` random rectangles nearer or farther, and a photo
    with anti-aliased (mixed) edge pixels and a few transparent ones: depth edges the split and
    the occluder test see, at tile borders and at the frame's."""
    c = 4.0 + 2.0 * np.linspace(0.0, 1.0, W)[None, :] + 0.0 * np.arange(H)[:, None]
    img = rng.random((H, W, 4))
    img[..., 3] = 1.0
    for _ in range(n):
        y0, x0 = rng.integers(-10, H - 5), rng.integers(-10, W - 5)
        y1, x1 = y0 + rng.integers(4, H // 2), x0 + rng.integers(4, W // 2)
        sl = (slice(max(y0, 0), y1), slice(max(x0, 0), x1))
        c[sl] = rng.choice(cocs)
        img[sl][..., :3] = rng.random(3)
    # mixed pixels: every pixel beside a depth step takes the mean of its neighbours' colours
    step = (np.abs(np.diff(c, axis=1, prepend=c[:, :1])) > 1.0) | (np.abs(np.diff(c, axis=0, prepend=c[:1])) > 1.0)
    blur = 0.25 * (np.roll(img, 1, 0) + np.roll(img, -1, 0) + np.roll(img, 1, 1) + np.roll(img, -1, 1))
    img[step, :3] = blur[step, :3]
    img[rng.random((H, W)) < 0.01, 3] = 0.5       # a few pixels not opaque: never split, never continued
    img[..., :3] *= img[..., 3:]
    return img, c


def _strands(H=60, W=90):
    """Thin surfaces whose clean pixels the split cannot find (its 'purest pixel' branch for the
    near surface and for the far one: a near strand on the wall, a far one between two nearer
    blocks), beside low-contrast edges (left whole)."""
    c = np.full((H, W), 4.0)
    img = np.zeros((H, W, 4))
    img[..., 3] = 1.0
    img[..., 0] = 0.8
    c[:, 20] = -5.0                         # a near strand, 1 px: every pixel of it is mixed
    img[:, 20, :3] = (0.1, 0.7, 0.2)
    c[:, 40:50] = -5.0                      # two near blocks with a far strand between them
    c[:, 51:60] = -5.0
    img[:, 40:60, :3] = (0.2, 0.2, 0.9)
    img[:, 50, :3] = (0.5, 0.45, 0.55)      # the far strand, mixed with both
    c[10:30, 70:80] = -2.0                  # a card of (almost) the wall's colour: no contrast
    img[10:30, 70:80, :3] = (0.8, 0.0, 0.001)
    return img, c


def _far_strand(H=50, W=70):
    """A far strand, 1 px, in a nearer surface that covers the rest of the frame: every pixel of
    it is within 1 px of a seed and none of the hidden pixels is continued, so its fill has no
    sources but its fallback (its own pixels)."""
    c = np.full((H, W), -5.0)
    c[:, 33] = 4.0
    img = np.zeros((H, W, 4))
    img[..., 3] = 1.0
    img[..., :3] = np.random.default_rng(2).random((H, W, 3))
    return img, c


def _edge_cases():
    rng = np.random.default_rng(23)
    img, c = _blocks(rng, 97, 131)
    yield "blocks", img.astype(np.float32), c
    img2, c2 = _blocks(np.random.default_rng(5), 70, 65)
    yield "blocks float64", img2, c2
    yield "strands", *_strands()
    yield "far strand", *_far_strand()
    himg, z = _hard_photo()
    zz = np.where(np.isnan(z), 1e3, z)
    hc = CAM.coc_of_inverse_depth(1.0 / zz)
    yield "card and strand", np.concatenate([himg, np.ones(himg.shape[:2] + (1,))], axis=2).astype(np.float32), hc


def _assert_same_edges(a, b):
    (ra, ca, ea), (rb, cb, eb) = a, b
    assert ra.dtype == rb.dtype and np.array_equal(ra, rb)
    assert np.array_equal(ca, cb)
    assert (ea is None) == (eb is None)
    if ea is not None:
        for x, y in zip(ea, eb):
            assert x.dtype == y.dtype and np.array_equal(x, y)


@pytest.mark.parametrize("tol", [0.5, 0.3])
def test_the_device_edge_split_is_the_host_split(opencl_backend, tol):
    """The same pixels split, the same far colours and radii, the same near shares: the split's
    float64 arithmetic in the host's order, on mixed pixels of every kind (a thin strand of
    either surface, low contrast, transparency, edges at tile borders and the frame's)."""
    from defocus_cl import _matte, rgbd_device
    split = 0
    for name, img, c in _edge_cases():
        host = _matte.split_edges(img, c, tol)
        dev = rgbd_device.split_edges(img, c, tol, backend=opencl_backend)
        _assert_same_edges(host, dev)
        split += 0 if host[2] is None else host[2][0].size
    assert split > 500
    # and where nothing is split the inputs come back, as on the host
    flat = np.ones((40, 40, 4), np.float32)
    c = np.full((40, 40), 3.0)
    out = rgbd_device.split_edges(flat, c, tol, backend=opencl_backend)
    assert out[0] is flat and out[1] is c and out[2] is None


def test_the_split_meets_both_of_its_fallbacks(opencl_backend):
    """The strands case reaches the branches where a surface has no clean pixel near (near and
    far), and leaves low-contrast edge pixels whole, on both paths alike."""
    from defocus_cl import _matte, rgbd_device
    img, c = _strands()
    calls = []
    purest = _matte._purest

    def spy(ys, *a, **k):
        calls.append(ys.size)
        return purest(ys, *a, **k)
    orig, _matte._purest = _matte._purest, spy
    try:
        host = _matte.split_edges(img, c, 0.5)
    finally:
        _matte._purest = orig
    assert len(calls) == 2 and min(calls) > 0            # the near surface's misses, then the far one's
    whole = (np.abs(img[10:30, 69:81, 0] - 0.8) < 1e-9) & (host[0][10:30, 69:81, 3] == 1.0)
    assert whole.any()
    _assert_same_edges(host, rgbd_device.split_edges(img, c, 0.5, backend=opencl_backend))


def _assert_same_slices(host, dev):
    """Slice by slice: the same level, bounding box, runs, patch boxes and masks (bit for bit),
    and the same pixels (the fill where it is laid, and every region)."""
    assert [lv for lv, _ in host] == [lv for lv, _ in dev]
    for (lv, a), (_, b) in zip(host, dev):
        assert a.bbox == b.bbox and a._runs == b._runs, lv
        pa, pb = a._patch or [], b._patch or []
        assert [p[0] for p in pa] == [p[0] for p in pb], lv
        for (box, va, ma), (_, vb, mb) in zip(pa, pb):
            assert ma.dtype == mb.dtype == bool and np.array_equal(ma, mb), (lv, box)
            assert (va is None) == (vb is None), (lv, box)
            if va is not None:
                assert vb.dtype == np.float32 and np.array_equal(va[ma], vb[mb]), \
                    (lv, box, np.abs(va[ma] - vb[mb]).max())
        pa, pb = a.rgba, b.rgba
        assert pa.dtype == pb.dtype == np.float32
        assert np.array_equal(pa, pb), f"slice at {lv}: largest difference {np.abs(pa - pb).max():.3g}"


@pytest.mark.parametrize("fill", [True, False])
def test_device_slices_are_the_host_slices_mask_for_mask(opencl_backend, fill):
    """Each slice's continuation mask and box, its fill's holes and box, and its bounding box
    made by the kernels are the host's; its fill's colours too (float32, the host's bits here),
    with and without the edge split, on photos with occluders, strands and transparency."""
    from defocus_cl import rgbd_device
    kinds = {True: 0, False: 0}
    for name, img, c in _edge_cases():
        s = rgbd.coc_slices(c)
        for split in (True, False):
            hs, he = rgbd_device.slice_photo(img, c.copy(), s, split_edges=split, fill=fill, backend=None)
            ds, de = rgbd_device.slice_photo(img, c.copy(), s, split_edges=split, fill=fill, backend=opencl_backend)
            _assert_same_slices(hs, ds)
            assert (he is None) == (de is None)
            if he is not None:
                assert all(np.array_equal(x, y) for x, y in zip(he, de))
            for _, sl in hs:
                for _, values, _ in sl._patch or ():
                    kinds[values is None] += 1
    assert kinds[True] > 4 and (kinds[False] > 4 if fill else kinds[False] == 0)   # continued; filled


def test_a_fill_without_sources_takes_its_fallback_on_both(opencl_backend):
    """A far strand in a nearer surface: its fill's sources are its fallback (its own pixels),
    on the device as on the host."""
    from defocus_cl import _rgbd_masks, rgbd_device
    img, c = _far_strand()
    s = rgbd.coc_slices(c)
    used = []
    fill = _rgbd_masks._fill

    def spy(res, hidden, src, fallback, reach, **k):
        used.append(bool(src.any()))
        return fill(res, hidden, src, fallback, reach, **k)
    orig, rgbd._fill = rgbd._fill, spy
    try:
        host = rgbd.slice_layers(img, c, s)
    finally:
        rgbd._fill = orig
    assert used == [False]
    _assert_same_slices(host, rgbd_device.slice_layers(img, c, s, backend=opencl_backend))


def test_slice_photo_may_split_in_place_of_its_coc(opencl_backend):
    """``slice_photo`` may overwrite its radii (``Scene.from_depth`` hands it its own): where the
    device works in the host's memory the split pixels take their far surface's radius there,
    else the array is left as it was; no other value is written."""
    from defocus_cl import _matte, rgbd_device
    img, c = _strands()
    s = rgbd.coc_slices(c)
    host_c = _matte.split_edges(img, c, 0.5)[1]
    assert not np.array_equal(host_c, c)
    for mine in (c.copy(), np.asarray(host_empty_like(c))):
        mine[...] = c
        rgbd_device.slice_photo(img, mine, s, backend=opencl_backend)
        assert np.array_equal(mine, host_c) or np.array_equal(mine, c)


def host_empty_like(a):
    from defocus_cl._arrays import host_empty
    return host_empty(a.shape, a.dtype)


def test_the_floor_and_occluders_of_the_benchmark_slice_alike(opencl_backend):
    """bench_rgbd's 12-megapixel scene (a floor through depth, two occluders) at 400 x 300."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import bench_rgbd
    img, z = bench_rgbd.cost_inputs(400, 300)
    host = dc.Scene.from_depth(img, z, camera=bench_rgbd.CAM)
    dev = dc.Scene.from_depth(img, z, camera=bench_rgbd.CAM, backend=opencl_backend)
    _assert_same_scene(host, dev)
    for h, d in zip(host.layers, dev.layers):
        if h.slice is not None:
            assert [p[0] for p in h.slice._patch or ()] == [p[0] for p in d.slice._patch or ()]
