"""RGB-D slicing with its per-pixel pass on the OpenCL device (``defocus_cl.rgbd_device``,
``Scene.from_depth(..., backend=...)``; docs/rgbd.md §6) against the host's (the reference).

The device makes the maps every slice is made of: each pixel's two levels and its back share
(the same float64 decision as ``Slicing.assign``), the back share's weight, opaque pixels,
depth edges and where each level lies.  Tolerance: the level maps are *identical* (asserted
with ``array_equal``) on random depths and on values exactly on levels, cluster ends, gaps
and one ulp either side; the float32 weights are the host's bits on these devices (float64
rounded once to float32 on both sides); so the slices' colours and alpha are the host's to
the bit (within float32 rounding is the promise docs/rgbd.md makes; these devices keep more).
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
