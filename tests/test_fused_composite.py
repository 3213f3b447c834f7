"""``Backend.convolve_composite`` (the coombs step fused into the convolution's last stage,
``convolve_spans.cl``'s ``DC_FUSE``) and ``Backend.upload_window`` (a window of a host layer
read where it lies): against the float64 NumPy reference and against the unfused OpenCL
path, on every footprint path (spans, direct, separable, identity), zero and EPC, offsets
and crops, with the device's own launch shapes and a GPU's (chunk-outer and chunk-inner
sweeps)."""
from __future__ import annotations

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl.aperture import Disk, Gaussian
from defocus_cl.geometry import Point

from conftest import REL_L2, rel_l2

#: fused against unfused, both float32: the same sums, one rounding apart at most
SAME = 1e-6

FOOTPRINTS = {  # path the engine picks -> footprint
    "direct": lambda: Disk().footprint(1.5),
    "spans": lambda: Disk().footprint(7.3),        # one accumulation chunk (a CPU sweeps chunk-outer)
    "spans_chunks": lambda: Disk().footprint(20.0),  # 3 chunks: partial sums between them
    "separable": lambda: Gaussian().footprint(3.0),
    "identity": lambda: Disk().footprint(0.0),
}


def _layers(rng, shape, n=2):
    out = []
    for _ in range(n):
        a = rng.random(shape + (4,))
        a[..., 3] = np.where(rng.random(shape) < 0.6, rng.random(shape), 1.0)
        a[..., :3] *= a[..., 3:]
        out.append(a)
    return out


def _step(be, acc, img, fp, beta, where, fused):
    if fused:
        return be.convolve_composite(acc, img, fp, beta, **where)
    hp = img if fp.kind == "identity" else be.convolve(img, fp)
    return be.composite(acc, hp, beta, **where)


def _run(be, layers, fp, boundary, where, fused, window=None):
    """Two coombs steps of ``layers`` (each a window of a larger host array when ``window``)."""
    ashape = (40, 52)
    acc = be.zeros(ashape)
    for lay in layers:
        if window is None:
            img = be.upload(lay)
            shape = lay.shape[:2]
        else:
            img = be.upload_window(np.ascontiguousarray(lay, dtype=be.dtype), window)
            shape = (window[1] - window[0], window[3] - window[2])
        beta = be.beta(shape, fp) if (boundary == "epc" and fp.kind != "identity") else None
        _step(be, acc, img, fp, beta, where, fused)
    return be.download(acc)


WHERES = {
    "whole": dict(at=Point(0, 0), src_at=Point(0, 0), size=(37, 45)),
    "offset": dict(at=Point(5, 2), src_at=Point(3, 4), size=(30, 40)),
}


@pytest.mark.parametrize("path", sorted(FOOTPRINTS))
@pytest.mark.parametrize("boundary", ["zero", "epc"])
@pytest.mark.parametrize("place", sorted(WHERES))
def test_fused_matches_unfused_and_reference(opencl_profiled, path, boundary, place):
    be = opencl_profiled
    rng = np.random.default_rng(hash((path, boundary, place)) % 2**32)
    layers = _layers(rng, (37, 45))
    fp = FOOTPRINTS[path]()
    where = WHERES[place]
    ref = _run(dc.get_backend("numpy"), layers, fp, boundary, where, fused=False)
    fused = _run(be, layers, fp, boundary, where, fused=True)
    plain = _run(be, layers, fp, boundary, where, fused=False)
    assert np.abs(fused - plain).max() <= SAME
    assert rel_l2(fused, ref) <= REL_L2["opencl"]
    if path != "identity":
        assert be.conv.last_path == path.split("_")[0]


@pytest.mark.parametrize("path", ["spans", "direct", "separable", "identity"])
@pytest.mark.parametrize("boundary", ["zero", "epc"])
def test_a_window_read_in_place_is_the_window(opencl_profiled, path, boundary):
    """``upload_window`` of a crop gives the same steps as the crop copied out (a view into the
    wrapped rows on a device in host memory)."""
    be = opencl_profiled
    rng = np.random.default_rng(7)
    big = _layers(rng, (50, 61))
    window = (6, 43, 9, 54)
    y0, y1, x0, x1 = window
    fp = FOOTPRINTS[path]()
    where = WHERES["offset"]
    crops = [b[y0:y1, x0:x1] for b in big]
    want = _run(be, crops, fp, boundary, where, fused=True)
    got = _run(be, big, fp, boundary, where, fused=True, window=window)
    assert np.abs(got - want).max() <= SAME
    ref = _run(dc.get_backend("numpy"), crops, fp, boundary, where, fused=False)
    assert rel_l2(got, ref) <= REL_L2["opencl"]
    # the unfused primitives read the window too
    plain = _run(be, big, fp, boundary, where, fused=False, window=window)
    assert np.abs(plain - want).max() <= SAME


def test_window_without_unified_memory_is_one_rectangular_copy(monkeypatch):
    """Where host memory cannot be wrapped the window comes over in one rectangular copy: a
    dense image equal to the crop, no host copy made."""
    from conftest import new_opencl_backend
    be = new_opencl_backend()
    monkeypatch.setattr(be.mem, "_wrappable", lambda host: False)
    rng = np.random.default_rng(1)
    big = rng.random((30, 41, 4)).astype(np.float32)
    img = be.upload_window(big, (3, 27, 5, 33))
    assert img.shape == (24, 28, 4) and img.flags.c_contiguous and not getattr(img, "host_backed", False)
    assert np.array_equal(be.download(img), big[3:27, 5:33])


def test_window_on_unified_memory_is_not_copied():
    from conftest import new_opencl_backend
    be = new_opencl_backend()
    if not be.rt.limits.host_unified_memory:
        pytest.skip("the device does not share host memory: the window is copied (tested above)")
    big = np.random.default_rng(2).random((30, 41, 4)).astype(np.float32)
    img = be.upload_window(big, (3, 27, 5, 33))
    assert img.host_backed and img.offset == 5 * 16 and img.strides[0] == 41 * 16
    assert be.mem.where(img)[1:] == (41, 5)  # rows 3:27 wrapped, the window 5 pixels in


def test_a_float64_or_strided_layer_is_converted_once():
    """Not float32 C-contiguous: the window is converted (one copy), same values."""
    from conftest import new_opencl_backend
    be = new_opencl_backend()
    big = np.random.default_rng(3).random((20, 24, 4))
    for arr in (big, np.asfortranarray(big.astype(np.float32))):
        img = be.upload_window(arr, (2, 18, 4, 20))
        assert np.array_equal(be.download(img), arr[2:18, 4:20].astype(np.float32))


def test_default_convolve_composite_is_the_two_primitives():
    """The base class's default (what a backend without a fused kernel runs): NumPy's result is
    exactly convolve then composite."""
    be = dc.get_backend("numpy")
    rng = np.random.default_rng(4)
    lay = _layers(rng, (21, 23), 1)[0]
    fp = Disk().footprint(2.5)
    where = WHERES["offset"] | dict(size=(15, 17))
    a = be.convolve_composite(be.zeros((40, 52)), be.upload(lay), fp, None, **where)
    b = be.composite(be.zeros((40, 52)), be.convolve(be.upload(lay), fp), None, **where)
    assert np.array_equal(a, b)


def test_identity_plan_is_composited_directly(opencl_backend):
    fp = dc.aperture.Footprint(np.ones((1, 1)), "spans")  # a 1x1 kernel of weight 1: the engine's identity
    rng = np.random.default_rng(5)
    lay = _layers(rng, (9, 11), 1)[0]
    be = opencl_backend
    got = be.download(be.convolve_composite(be.zeros((9, 11)), be.upload(lay), fp))
    want = be.download(be.composite(be.zeros((9, 11)), be.upload(lay)))
    assert np.array_equal(got, want)


@pytest.mark.parametrize("boundary", ["zero", "epc"])
def test_a_coombs_render_reads_cropped_windows_in_place(monkeypatch, opencl_backend, boundary):
    """In-memory layers whose windows are crops of the frame are never copied out
    (``Layer.region`` is not called during the render) and the image is the reference's."""
    rng = np.random.default_rng(6)
    layers = []
    for k, c in enumerate((-4.0, 0.0, 6.5)):
        a = _layers(rng, (64, 72), 1)[0]
        a[:10 + 5 * k] = 0.0
        a[:, 50 + 4 * k:] = 0.0
        layers.append(dc.Layer(a, coc=c))
    sc = dc.Scene(layers)
    ref = dc.render(sc, backend="numpy", boundary=boundary)
    p = dc.plan(sc, backend=opencl_backend, boundary=boundary)
    assert any(tuple(op.window) != (0, 64, 0, 72) for op in p.passes[0].ops if op.window is not None)

    def no_copy(self, box):
        raise AssertionError(f"region({box}) copied a window out")
    monkeypatch.setattr(dc.Layer, "region", no_copy)
    out = dc.execute(p, sc, opencl_backend)
    assert rel_l2(out, ref) <= REL_L2["opencl"]


def test_engine_refuses_nowhere_to_go_and_bad_pitch(opencl_backend):
    import pyopencl as cl
    eng = opencl_backend.conv
    src = cl.Buffer(opencl_backend.rt.context, cl.mem_flags.READ_WRITE, 4 * 4 * 16)
    fp = Disk().footprint(2.0)
    with pytest.raises(ValueError, match="dst is None"):
        eng.convolve(src, None, 4, 4, fp)
    with pytest.raises(ValueError, match="src_pitch must be >= the width 4"):
        eng.convolve(src, None, 4, 4, fp, src_pitch=3)
    with pytest.raises(ValueError, match="src holds 256 bytes"):
        eng.convolve(src, None, 4, 4, fp, src_pitch=5, src_origin=1)


# ------------------------------------------------------------------ out=
def _scene(rng):
    a = _layers(rng, (24, 30), 2)
    return dc.Scene([dc.Layer(a[0], coc=-2.0), dc.Layer(a[1], coc=3.5)])


def test_render_into_out(backend):
    be = dc.get_backend(backend)
    sc = _scene(np.random.default_rng(8))
    want = dc.render(sc, backend=backend)
    out = np.full((24, 30, 4), np.nan, be.dtype)
    got = dc.render(sc, backend=backend, out=out)
    assert got is out and np.array_equal(out, want)


def test_blur_into_out(backend):
    be = dc.get_backend(backend)
    img = np.random.default_rng(9).random((17, 19, 3))
    for mode, shape in (("same", (17, 19, 3)), ("full", (17 + 2 * 3, 19 + 2 * 3, 3))):
        want = dc.blur(img, 2.6, backend=backend, mode=mode)
        out = np.empty(shape, be.dtype)
        assert dc.blur(img, 2.6, backend=backend, mode=mode, out=out) is out
        assert np.array_equal(out, want)
    grey = np.empty((17, 19), be.dtype)
    assert np.array_equal(dc.blur(img[..., 0], 1.5, backend=backend, out=grey), dc.blur(img[..., 0], 1.5, backend=backend))


@pytest.mark.parametrize("bad, message", [
    (np.zeros((24, 31, 4)), r"out must have shape \(24, 30, 4\) and dtype {dt} \(the result's\), got shape \(24, 31, 4\)"),
    (np.zeros((24, 30, 4), np.float16), r"got shape \(24, 30, 4\) and dtype float16"),
    (np.zeros((24, 30, 3)), r"got shape \(24, 30, 3\)"),
])
def test_out_that_does_not_fit_is_named(backend, bad, message):
    be = dc.get_backend(backend)
    sc = _scene(np.random.default_rng(10))
    with pytest.raises(ValueError, match=message.format(dt=be.dtype)):
        dc.render(sc, backend=backend, out=bad)
    with pytest.raises(ValueError, match="out must have shape"):
        dc.blur(np.zeros((5, 6, 4)), 1.0, backend=backend, out=np.zeros((5, 7, 4), be.dtype))


def test_out_wrong_dtype_read_only_and_not_an_array(backend):
    be = dc.get_backend(backend)
    sc = _scene(np.random.default_rng(11))
    other = np.float64 if be.dtype == np.float32 else np.float32
    with pytest.raises(ValueError, match=f"dtype {be.dtype} .*got shape \\(24, 30, 4\\) and dtype {np.dtype(other)}"):
        dc.render(sc, backend=backend, out=np.zeros((24, 30, 4), other))
    ro = np.zeros((24, 30, 4), be.dtype)
    ro.flags.writeable = False
    with pytest.raises(ValueError, match="read-only"):
        dc.render(sc, backend=backend, out=ro)
    with pytest.raises(TypeError, match="out must be a NumPy array of shape \\(24, 30, 4\\)"):
        dc.render(sc, backend=backend, out=[[0.0]])
    with pytest.raises(ValueError, match="device_output"):
        dc.render(sc, backend=backend, out=np.zeros((24, 30, 4), be.dtype), device_output=True)


def test_zeros_clears_a_reused_buffer(opencl_backend):
    """``zeros`` (the ``zero_fill`` kernel) on a pooled buffer that held data: every value 0."""
    be = opencl_backend
    junk = be.upload(np.full((33, 35, 4), 7.0, np.float32))
    junk = be.convolve(junk, Disk().footprint(1.0))  # a pooled (not host-wrapped) buffer
    del junk
    z = be.zeros((33, 35))
    assert np.array_equal(be.download(z), np.zeros((33, 35, 4), np.float32))
    assert be.download(be.zeros((1, 1))).shape == (1, 1, 4)


def test_composite_of_a_window_with_beta(opencl_backend):
    """``composite`` of a window image with ``beta`` (laid out as the window) reads the window
    right: the same as of the window copied out."""
    be = opencl_backend
    rng = np.random.default_rng(12)
    big = _layers(rng, (30, 34), 1)[0].astype(np.float32)
    box = (4, 26, 3, 31)
    fp = Disk().footprint(2.0)
    beta = be.beta((22, 28), fp)
    where = dict(at=Point(1, 2), src_at=Point(2, 1), size=(18, 24))
    got = be.download(be.composite(be.zeros((30, 34)), be.upload_window(big, box), beta, **where))
    want = be.download(be.composite(be.zeros((30, 34)), be.upload(big[4:26, 3:31]), beta, **where))
    assert np.array_equal(got, want)
