"""Which convolution engine runs a layer: the backend's spatial kernels or the host FFT
(:mod:`defocus_cl.backends.fft_engine`), chosen from the radius, the size and the data.

``engine="auto"`` (the default) takes the FFT where both hold:

* **it is faster**: the FFT's predicted seconds (:func:`~defocus_cl.backends.fft_engine.seconds`)
  at most :data:`FFT_MARGIN` of the spatial kernels'
  (:meth:`~defocus_cl.backends.base.Backend.convolution_seconds`);
  a backend that cannot predict its own (a GPU, whose images would make a host round trip;
  the NumPy reference) is never sent to the FFT by ``auto``;
* **it keeps the per-pixel accuracy**: the smallest result the FFT gives to the backend's
  tolerance (:func:`~defocus_cl.backends.fft_engine.predicted_bound`, from the layer's root
  mean square: its dynamic range) lies below the layer's dark level (the 1st percentile of its
  non-zero values, per channel).  A sparse HDR layer whose dark pixels the FFT's absolute
  error would swamp stays spatial.  The few pixels still at risk in an FFT layer (the soft
  rim of a support) are recomputed on the spatial path by the engine itself.

``engine="spatial"`` and ``engine="fft"`` force one engine (``"fft"`` keeps every guarantee
too: pixels at risk are recomputed), except for the convolutions ``auto``'s rays take (the ray
shortcut), which the planner keeps spatial.  Each choice carries its reason, printed in the plan.
"""
from __future__ import annotations

import numpy as np

from ..backends import fft_engine
from .memory import available_host_bytes, format_gib
from ..options import resolve_engine

__all__ = ["choose", "pixel_tolerance", "layer_statistics", "source_of", "DARK_QUANTILE", "SUBSAMPLE"]

#: the FFT is taken where its predicted time is at most this share of the spatial kernels': the
#: predictions' own error is 0.9-1.3x (FFT) and 1.1-1.8x (spatial) of what was measured
#: (benchmarks/results/bench_fft.md, section 3), and inside a render the FFT's result takes a
#: composite pass the spatial kernels fuse; in the band between, the two are within that error
FFT_MARGIN = 0.75
#: the dark level of a channel: this quantile of its non-zero magnitudes
DARK_QUANTILE = 0.01
#: the statistics read every SUBSAMPLE-th row and column of the window
SUBSAMPLE = 6
_stats: list = []   # (weak owner, window, statistics) of recent in-memory layers


def pixel_tolerance(dtype) -> float:
    """The per-pixel relative error the FFT engine may add for results of ``dtype``: below
    float32's spatial sums (2.4e-7 to 3.2e-7 on dark HDR pixels) and its rounding (6e-8)
    together for float32; for float64, the NumPy reference's 1e-12 relative L2."""
    return 1e-7 if np.dtype(dtype).itemsize <= 4 else 1e-12


def layer_statistics(pixels) -> tuple:
    """``(mean square, dark level)`` per channel of ``pixels`` (``(h, w, C)``), read on every
    :data:`SUBSAMPLE`-th row and column; the dark level is ``inf`` for an all-zero channel."""
    sub = np.asarray(pixels[::SUBSAMPLE, ::SUBSAMPLE], np.float64)
    C = sub.shape[2]
    flat = sub.reshape(-1, C)
    msq = np.einsum("ij,ij->j", flat, flat) / max(flat.shape[0], 1)
    dark = np.full(C, np.inf)
    for c in range(C):
        mag = np.abs(flat[:, c])
        mag = mag[mag > 0]
        if mag.size:
            k = int(DARK_QUANTILE * (mag.size - 1))
            dark[c] = float(np.partition(mag, k)[k])
    return msq, dark


def source_of(layer, window):
    """What a layer window's statistics and FFT transform may be kept by: its pixel array (an
    in-memory layer's never change) and the window; None for a layer that reads its pixels
    anew (a :class:`~defocus_cl.LazyLayer`)."""
    rgba = vars(layer).get("rgba")  # held whole; a lazy layer's ``rgba`` would read the frame
    return (rgba, tuple(int(v) for v in window)) if isinstance(rgba, np.ndarray) else None


def _statistics(pixels, source):
    """:func:`layer_statistics`, kept per in-memory layer window (``source``: its pixel array
    and the window, as the renderer names it for the FFT engine; None: not kept)."""
    if source is None:
        return layer_statistics(pixels())
    owner, key = source
    for ref, k, st in _stats:
        if ref() is owner and k == key:
            return st
    import weakref
    st = layer_statistics(pixels())
    _stats.append((weakref.ref(owner), key, st))
    del _stats[:-32]
    return st


def choose(backend, footprint, shape, pixels, engine=None, source=None, spatial_shape=None) -> tuple:
    """``(engine, why)`` for convolving an image of ``shape = (h, w)`` with ``footprint``;
    ``pixels()`` gives the image's host pixels (read only when the data decides; ``source``:
    where they come from, to keep their statistics).  ``engine`` as :func:`defocus_cl.plan`
    takes it.  ``spatial_shape``: the image the spatial kernels would convolve instead, where
    it is smaller (a colour aperture's channel, folded to about half the width)."""
    engine = resolve_engine(engine)
    if footprint.kind == "identity":
        return "spatial", "radius 0: no convolution"
    h, w = (int(v) for v in shape)
    L0, L1 = fft_engine.grid(h, w, footprint.half)
    t_fft = fft_engine.seconds(h, w, footprint.half)
    if engine == "spatial":
        return "spatial", "engine='spatial' asked"
    if engine == "fft":
        return "fft", f"engine='fft' asked ({L1}x{L0} grid, ~{t_fft * 1e3:.0f} ms)"
    t_sp = backend.convolution_seconds((h, w) if spatial_shape is None else tuple(spatial_shape), footprint)
    if t_sp is None:
        return "spatial", f"{backend.name}: spatial kernels (no host FFT for this backend)"
    if t_fft > FFT_MARGIN * t_sp:
        return "spatial", (f"spatial ~{t_sp * 1e3:.0f} ms, fft ~{t_fft * 1e3:.0f} ms"
                           + (" (not below 3/4 of it)" if t_fft < t_sp else ""))
    need, have = fft_engine.host_bytes(h, w, footprint.half), available_host_bytes()
    if have is not None and need > have // 2:
        return "spatial", f"the FFT would hold {format_gib(need)} of host memory, {format_gib(have)} is free"
    msq, dark = _statistics(pixels, source)
    tol = pixel_tolerance(backend.dtype)
    scale = h * w / (L0 * L1)  # the grid's zeros lower its mean square
    for c, (m, d) in enumerate(zip(msq, dark)):
        need = fft_engine.predicted_bound(np.sqrt(m * scale), L0, L1, tol)
        if need > d:
            return "spatial", (f"HDR: the FFT keeps {tol:.0e} relative only above {need:.1e}, channel {c}'s "
                               f"dark level is {d:.1e}")
    return "fft", f"fft ~{t_fft * 1e3:.0f} ms < 3/4 of spatial ~{t_sp * 1e3:.0f} ms ({L1}x{L0} grid)"
