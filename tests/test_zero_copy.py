"""Host arrays in and out without copies on a device that works in host memory (PoCL, an
integrated GPU): inputs are wrapped (``CL_MEM_USE_HOST_PTR``), results mapped.  What must hold:
the same images as the copying path, a caller's array is never written, a result never
aliases an input, and a result the caller keeps is never reused by a later render.  The GPU
profile (``host_unified_memory`` off) runs the copying path on the same device."""
from __future__ import annotations

import numpy as np
import pytest

import defocus_cl as dc
from conftest import REL_L2, rel_l2


def _layers(rng, h=40, w=52):
    fg = rng.random((h, w, 4)).astype(np.float32)
    fg[..., 3] = (np.arange(w) < w // 2).astype(np.float32)
    fg[..., :3] *= fg[..., 3:]
    bg = rng.random((h, w, 4)).astype(np.float32)
    bg[..., 3] = 1.0
    return fg, bg


def test_inputs_are_wrapped_only_where_the_device_shares_host_memory(opencl_profiled, rng):
    x = rng.random((16, 24, 4)).astype(np.float32)
    img = opencl_profiled.upload(x)
    assert getattr(img, "host_backed", False) == opencl_profiled.rt.limits.host_unified_memory
    assert np.array_equal(opencl_profiled.download(img), x)


@pytest.mark.parametrize("channels", [1, 2, 3, 4])
def test_blur_of_every_channel_count_matches_numpy_and_never_aliases(opencl_profiled, rng, channels):
    x = rng.random((33, 47, channels)).astype(np.float32)
    keep = x.copy()
    for r in (0.0, 2.5):
        out = dc.blur(x, r, backend=opencl_profiled)
        ref = dc.blur(x, r, backend="numpy")
        assert out.shape == x.shape and out.dtype == np.float32
        assert rel_l2(out, ref) <= REL_L2["opencl"]
        assert not np.shares_memory(out, x)
        out[...] = -1.0                         # the caller owns its result ...
        assert np.array_equal(x, keep)          # ... and its input is untouched
    assert np.array_equal(dc.blur(x[..., 0], 0.0, backend=opencl_profiled), x[..., 0])   # (H, W) too


def test_layers_are_never_written_and_kept_results_are_never_reused(opencl_profiled, rng):
    fg, bg = _layers(rng)
    sc = dc.Scene([dc.Layer(fg, coc=-3.0), dc.Layer(bg, coc=4.0)])
    before = [lay.rgba.copy() for lay in sc.layers]
    results = {}
    for model in ("mcb", "coombs", "rpb", "auto", "convolve"):   # mcb writes its uploaded input
        results[model] = dc.render(sc, model=model, samples=32, backend=opencl_profiled)
        ref = dc.render(sc, model=model, samples=32, backend="numpy")
        assert rel_l2(results[model], ref) <= REL_L2["opencl"], model
    for lay, b in zip(sc.layers, before):
        assert np.array_equal(lay.rgba, b)
    snapshot = {m: r.copy() for m, r in results.items()}
    for _ in range(3):                          # later renders reuse buffers: never a kept result's
        dc.render(sc, model="coombs", backend=opencl_profiled)
        dc.blur(fg, 3.0, backend=opencl_profiled)
    for m in results:
        assert np.array_equal(results[m], snapshot[m]), m


def test_read_only_inputs_are_copied_not_wrapped(opencl_profiled, rng):
    x = rng.random((20, 30, 4)).astype(np.float32)
    x.flags.writeable = False               # pyopencl cannot wrap read-only memory
    for arr in (x, np.ascontiguousarray(x[..., :3])):
        arr.flags.writeable = False
        out = dc.blur(arr, 2.0, backend=opencl_profiled)
        assert rel_l2(out, dc.blur(arr, 2.0, backend="numpy")) <= REL_L2["opencl"]
    sc = dc.Scene([dc.Layer(x, coc=2.0)])
    assert rel_l2(dc.render(sc, backend=opencl_profiled), dc.render(sc, backend="numpy")) <= REL_L2["opencl"]
