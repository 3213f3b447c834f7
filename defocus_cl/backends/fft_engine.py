"""The FFT engine: same-size, zero-padded gather convolution of RGBA planes on the host by a
float64 FFT, keeping every guarantee of the spatial engines.

``out[y, x] = sum_{dy, dx} F[dy + h, dx + h] * P[y + dy, x + dx]`` (zero outside the image),
computed as one cyclic convolution per channel on an ``L0 x L1`` grid with ``L0 >= H + h`` and
``L1 >= W + h`` (5-smooth lengths): no value wrapped around the grid reaches an output pixel.
The transforms are ``ducc0``'s (the FFT library NumPy's and SciPy's pocketfft grew into; it
took about half SciPy's CPU time on this project's machine, ``benchmarks/results/bench_fft.md``)
on every core.

What it keeps (each tested in ``tests/test_fft_engine.py``):

* **exact zeros.**  Per channel, the *support* -- the channel's non-zero pixels dilated by the
  footprint's non-zero taps -- is computed exactly (a float32 FFT of the 0/1 indicator against
  the 0/1 taps gives tap counts with an error far below 0.5), and every pixel outside it is
  exactly 0.  It is per channel: a pure-green layer's red channel stays 0.
* **range.**  The result is clamped to ``[min(0, lo), max(0, hi)] * sum(F)`` with ``lo``/``hi``
  the channel's extremes: non-negative input gives non-negative output.
* **per-pixel accuracy.**  The FFT's absolute error at any pixel is below
  ``E = FFT_ERROR_FACTOR * u * log2(L0 L1) * rms`` (``u = 2^-53``, ``rms`` the channel's root
  mean square over the grid; the largest ratio measured on adversarial inputs is 0.73, in
  ``benchmarks/bench_fft.py``).  A pixel inside the support whose result is below
  ``E (1 + 1 / rel_tol)`` could miss ``rel_tol`` relative: such pixels are *at risk* and are
  taken from the spatial path (``spatial=``), so every pixel keeps ``rel_tol``.  The planner
  predicts the at-risk pixels from the layer's dynamic range (:func:`predicted_bound`) and
  does not choose the FFT where many would be.
"""
from __future__ import annotations

import math
import os
import threading

import numpy as np

import ducc0.fft as _ducc

from .._arrays import host_empty as empty
from .._cache import LRU

__all__ = ["convolve", "grid", "beta", "error_bound", "predicted_bound", "seconds", "host_bytes", "library",
           "keep_spectra", "FFT_ERROR_FACTOR"]

#: the per-pixel error bound's factor over ``u log2(n) rms``: 11x the largest ratio measured
#: (0.73: half the image zero, r = 16; benchmarks/bench_fft.py runs the adversarial set)
FFT_ERROR_FACTOR = 8.0
#: float64 unit roundoff
_U64 = 2.0 ** -53

def library() -> str:
    """The FFT library in use: ``"ducc0 X.Y"``."""
    import ducc0
    return f"ducc0 {ducc0.__version__}"


_CORES = max(1, os.cpu_count() or 1)


def _good(n: int) -> int:
    """The smallest 5-smooth length >= n (fast for a real FFT)."""
    return int(_ducc.good_size(int(n), True))


#: the grid's margin is the footprint's half-width rounded up to a multiple of this, so that
#: nearby radii share a grid (and a fit's kept transforms)
GRID_STEP = 32


def grid(height: int, width: int, half: int) -> tuple:
    """``(L0, L1)``: the FFT grid of an ``height x width`` image and a footprint of half-width
    ``half`` (each at least the side plus ``half``: enough for a same-size result)."""
    m = -(-int(half) // GRID_STEP) * GRID_STEP
    return _good(int(height) + m), _good(int(width) + m)


def _r2c(x, out=None):
    return _ducc.r2c(x, axes=(-2, -1), nthreads=_CORES, out=out)


def _c2r(X, shape, out=None):
    return _ducc.c2r(X, axes=(-2, -1), lastsize=shape[-1], forward=False, inorm=2, nthreads=_CORES,
                     allow_overwriting_input=True, out=out)


_spectra = LRU(16)


def _wrapped(weights, L0, L1, dtype):
    """The footprint placed on the grid for a cyclic convolution that gathers: tap ``(dy, dx)``
    at ``(-dy mod L0, -dx mod L1)``."""
    h = weights.shape[0] // 2
    k = np.zeros((L0, L1), dtype)
    idx = (h - np.arange(weights.shape[0])) % np.array([[L0], [L1]])
    k[np.ix_(idx[0], idx[1])] = weights
    return k


def _spectrum(fp, L0, L1, binary=False):
    """Cached spectrum of the footprint on the grid (``binary``: of its 0/1 taps, float32)."""
    w = np.asarray(fp.weights, np.float64)
    key = (w.shape, hash(w.tobytes()), L0, L1, binary)
    s = _spectra.get(key)
    if s is None:
        s = _r2c(_wrapped((w != 0).astype(np.float32), L0, L1, np.float32) if binary else
                 _wrapped(w, L0, L1, np.float64))
        _spectra.put(key, s)
    return s


def error_bound(rms, L0, L1) -> float:
    """The per-pixel absolute error bound of a float64 FFT convolution on an ``L0 x L1`` grid of a
    channel with root mean square ``rms`` over the grid (kernel weights summing to at most 1)."""
    return FFT_ERROR_FACTOR * _U64 * math.log2(max(L0 * L1, 2)) * float(rms)


def predicted_bound(rms, L0, L1, rel_tol) -> float:
    """The smallest result the FFT gives to ``rel_tol`` relative: ``E (1 + 1 / rel_tol)``."""
    return error_bound(rms, L0, L1) * (1.0 + 1.0 / float(rel_tol))


#: cost model (seconds), measured on the project's 2-core AMD EPYC (Zen 4), ducc0 on both cores:
#: a forward and inverse real transform per channel per grid point per log2 of the grid, and the
#: engine's passes over the image (planar copy, statistics, support, clamp, interleave) per pixel
SECONDS_PER_POINT_LOG = 4.5e-10
SECONDS_PER_PIXEL = 2.0e-8
#: ... and per call (the transforms' set-up, the first touch of fresh arrays)
SECONDS_PER_CALL = 4e-3


def seconds(height, width, half, channels=4) -> float:
    """Predicted seconds of :func:`convolve` for an image of this size (host to host)."""
    L0, L1 = grid(height, width, half)
    n = L0 * L1
    return channels * n * math.log2(n) * SECONDS_PER_POINT_LOG + height * width * SECONDS_PER_PIXEL + SECONDS_PER_CALL


def host_bytes(height, width, half, channels=4) -> int:
    """Host memory :func:`convolve` holds at its peak: the float64 grid, its spectrum and the
    result grid, and the output."""
    L0, L1 = grid(height, width, half)
    return int(channels * (L0 * L1 * 8 * 2 + L0 * (L1 // 2 + 1) * 16) + height * width * channels * 8)


#: rows per step of the passes before and after the transforms (a step's planes stay in cache)
_STEP = 64


def _steps(r0, r1):
    return ((a, min(a + _STEP, r1)) for a in range(r0, r1, _STEP))


def beta(height, width, fp, weights=None) -> np.ndarray:
    """The EPC normaliser ``fp * 1_image`` (``(H, W)`` float64) from the footprint's summed-area
    table: the weights of the taps inside the image (``weights``: other weights of the same
    size instead, e.g. 0/1 taps to count them)."""
    w = np.asarray(fp.weights if weights is None else weights, np.float64)
    h = w.shape[0] // 2
    sat = np.zeros((w.shape[0] + 1, w.shape[1] + 1))
    sat[1:, 1:] = np.cumsum(np.cumsum(w, axis=0), axis=1)

    def limits(n):
        i = np.arange(n)
        return np.maximum(h - i, 0), np.minimum(2 * h + 1, n - i + h)
    i0, i1 = limits(int(height))
    j0, j1 = limits(int(width))
    return (sat[i1][:, j1] - sat[i0][:, j1]) - (sat[i1][:, j0] - sat[i0][:, j0])


class _Prepared:
    """An image on the grid: its forward transform, the statistics the guarantees need, and the
    transforms of its 0/1 masks (made on first use).  Nothing in it depends on the footprint
    but the grid, so a fit's renders at many radii reuse it (:func:`keep_spectra`)."""

    def __init__(self, x_in, L0, L1, x, keep=False):
        from .. import _threads
        H, W, C = x_in.shape
        self.shape, self.grid = (H, W, C), (L0, L1)
        x[:, H:] = 0.0
        x[:, :H, W:] = 0.0

        def pre(r0, r1):
            """Planar float64 copy, sum of squares, extremes, zeros and maxima counted: one pass."""
            acc = np.zeros((5, C))
            acc[1:3] = 0.0
            for a, b in _steps(r0, r1):
                v = x[:, a:b, :W]
                np.copyto(v, x_in[a:b].transpose(2, 0, 1))
                acc[0] += np.einsum("cij,cij->c", v, v)
                acc[1] = np.minimum(acc[1], v.min(axis=(1, 2)))
                top = v.max(axis=(1, 2))
                at = np.count_nonzero(v == top[:, None, None], axis=(1, 2))
                acc[4] = np.where(top > acc[2], at, np.where(top == acc[2], acc[4] + at, acc[4]))
                acc[2] = np.maximum(acc[2], top)
                acc[3] += np.count_nonzero(v == 0, axis=(1, 2))
            return acc
        parts = _threads.map_bands(pre, H, H * W * C)
        self.rms = np.sqrt(sum(p[0] for p in parts) / (L0 * L1))
        self.lo = np.min([p[1] for p in parts], axis=0)  # both include 0
        self.hi = np.max([p[2] for p in parts], axis=0)
        self.zeros = sum(p[3] for p in parts)
        at_max = sum(np.where(p[2] == self.hi, p[4], 0) for p in parts)
        # the 0/1 masks the supports and tops are made of, kept small (bits) until transformed
        self.nonzero = [np.packbits(x[c, :H, :W] != 0) if self.zeros[c] else None for c in range(C)]
        #: per channel: (the pixels *not* at the channel's maximum, packed; how many are at it),
        #: made only where a footprint of some size could lie wholly at the maximum
        self.below_max = [(np.packbits(x[c, :H, :W] != self.hi[c]), int(at_max[c]))
                          if self.hi[c] > 0 and at_max[c] >= MIN_TOP else (None, 0) for c in range(C)]
        spec = (C, L0, L1 // 2 + 1)  # kept: an array of its own; else the thread's scratch
        self.X = _r2c(x, out=empty(spec, np.complex128) if keep else _grid_buffer(spec, "spectrum", np.complex128))
        self._masks = []   # (bits, outside, float32 spectrum)

    @property
    def nbytes(self) -> int:
        return int(self.X.nbytes + sum(m[2].nbytes for m in self._masks))

    def mask(self, bits, outside):
        """The unpacked mask of ``bits`` and its float32 transform (the padding ``outside``)."""
        H, W, _ = self.shape
        for b, o, spec in self._masks:
            if o == outside and (b is bits or np.array_equal(b, bits)):
                return spec
        L0, L1 = self.grid
        ind = np.full((L0, L1), outside, np.float32)
        ind[:H, :W] = np.unpackbits(bits, count=H * W).reshape(H, W)
        spec = _r2c(ind)
        self._masks.append((bits, outside, spec))
        return spec


#: the fewest maxima a channel needs for its tops to be looked for (a 3 x 3 footprint's taps)
MIN_TOP = 9

_kept = threading.local()   # per thread: depth (of nested blocks), cache
#: one float64 grid per thread reused from call to call (fresh arrays of this size cost their
#: page faults); a thread's calls run one after the other
_scratch = threading.local()


def _grid_buffer(shape, name="grid", dtype=np.float64):
    """The thread's scratch array ``name`` of this shape (made anew when the shape changes)."""
    buf = getattr(_scratch, name, None)
    if buf is None or buf.shape != shape or buf.dtype != dtype:
        setattr(_scratch, name, None)
        buf = empty(shape, dtype)
        setattr(_scratch, name, buf)
    return buf
#: bytes of prepared images :func:`keep_spectra` holds at most (the least recent go first)
KEEP_BYTES = 1 << 30


class keep_spectra:
    """Inside ``with keep_spectra():`` the engine keeps the forward transforms of the images it
    convolves, keyed by their source (``convolve(source=...)``: the renderer passes the
    layer's pixel array and window), so rendering the same layers again at other radii
    transforms only back.  The pixels of a kept source must not change inside the block (an
    in-memory layer's never do).  Per thread; cleared when the thread's outermost block ends."""

    def __enter__(self):
        if getattr(_kept, "depth", 0) == 0:
            _kept.depth, _kept.cache = 0, []
        _kept.depth += 1
        return self

    def __exit__(self, *exc):
        _kept.depth -= 1
        if _kept.depth == 0:
            _kept.cache = None
        return False


def _prepared(x_in, L0, L1, source):
    """``(prepared image, kept)``: from the kept ones when ``source`` names one (its spectrum must
    then not be changed), else made on the scratch grid."""
    cache = getattr(_kept, "cache", None)
    grid_shape = (x_in.shape[2], L0, L1)
    if cache is None or source is None:
        return _Prepared(x_in, L0, L1, _grid_buffer(grid_shape)), False
    owner, key = source
    for i, (ref, k, prep) in enumerate(cache):
        if ref() is owner and k == key and prep.grid == (L0, L1) and prep.shape == x_in.shape:
            cache.append(cache.pop(i))
            return prep, True
    prep = _Prepared(x_in, L0, L1, _grid_buffer(grid_shape), keep=True)
    import weakref
    cache.append((weakref.ref(owner), key, prep))
    while len(cache) > 1 and sum(p.nbytes for _, _, p in cache) > KEEP_BYTES:
        cache.pop(0)
    return prep, True


_fewest = LRU(16)


def _fewest_taps(fp, H, W) -> int:
    """The fewest non-zero taps any pixel of an ``H x W`` image has inside the image."""
    w = np.asarray(fp.weights)
    key = (w.shape, hash(w.tobytes()), H, W)
    n = _fewest.get(key)
    if n is None:
        h = w.shape[0] // 2
        # rows and columns farther than h from every edge see the same taps: keep one of them
        ys = np.unique(np.r_[np.arange(min(H, h + 1)), np.arange(max(H - h - 1, 0), H)])
        xs = np.unique(np.r_[np.arange(min(W, h + 1)), np.arange(max(W - h - 1, 0), W)])
        counts = beta(H, W, fp, weights=(w != 0).astype(np.float64))[np.ix_(ys, xs)]
        n = int(round(float(counts.min())))
        _fewest.put(key, n)
    return n


def convolve(rgba, fp, *, rel_tol, dtype=np.float64, spatial=None, report=None, boundary="zero", source=None):
    """``fp * rgba`` (zero padding) by a float64 FFT, as an ``(H, W, C)`` array of ``dtype``;
    with ``boundary="epc"``, divided by :func:`beta` (the padding then never counts: a pixel
    whose taps inside the image all read the channel's maximum is that maximum, exactly).

    ``rgba``: host ``(H, W, C)`` float array (any layout).  ``rel_tol``: the per-pixel relative
    accuracy every pixel keeps; pixels at risk (see the module docs) are taken from
    ``spatial()``, a callable returning the same operation on the spatial path as an
    ``(H, W, C)`` host array (called at most once, and only when some pixel is at risk; without
    it they stay as the FFT gave them and are counted).  ``report``: a dict given ``grid``,
    ``bound`` (the largest ``E``), ``at_risk`` (pixels taken from the spatial path) and
    ``library``.  ``source``: ``(owner, key)`` naming where ``rgba`` came from, for
    :func:`keep_spectra` (``owner`` an object whose lifetime is the pixels')."""
    from .. import _threads
    epc = boundary == "epc"
    x_in = np.asarray(rgba)
    H, W, C = x_in.shape
    L0, L1 = grid(H, W, fp.half)
    w = np.asarray(fp.weights, np.float64)
    wsum = float(w.sum())
    taps = int(np.count_nonzero(w))
    prep, kept = _prepared(x_in, L0, L1, source)
    rms, lo, hi = prep.rms, prep.lo * wsum, prep.hi * wsum
    binary = _spectrum(fp, L0, L1, binary=True)
    done = []

    def dilated(bits, outside):  # the mask dilated by the footprint's taps (once per mask)
        for b, o, d in done:
            if o == outside and (b is bits or np.array_equal(b, bits)):
                return d
        d = _c2r(prep.mask(bits, outside) * binary, (L0, L1))[:H, :W] > 0.5
        done.append((bits, outside, d))
        return d
    # supports: where a channel's exact value may be non-zero; none for a channel with fewer
    # zeros than any pixel has taps inside the image (each pixel then reads a non-zero one)
    fewest = _fewest_taps(fp, H, W)
    support = [None if (bits is None or prep.zeros[c] < fewest) else dilated(bits, 0.0)
               for c, bits in enumerate(prep.nonzero)]
    # tops: where every tap reads the channel's maximum, so the exact value is that maximum (an
    # opaque layer's alpha is exactly 1 inside); zero padding: only where every tap is inside
    # the image (none for a channel with fewer maxima than taps); epc: the padding never counts
    top_value = prep.hi if (epc or abs(wsum - 1.0) <= 1e-9) else hi
    top = [None] * C
    for c, (bits, n) in enumerate(prep.below_max):
        if bits is not None and n >= taps:
            top[c] = ~dilated(bits, 0.0 if epc else 1.0)
    if kept:  # the kept spectrum stays as it is
        X = prep.X * _spectrum(fp, L0, L1)
    else:
        X, prep.X = prep.X, None
        X *= _spectrum(fp, L0, L1)
    y = _c2r(X, (C, L0, L1), out=_grid_buffer((C, L0, L1)))
    del X
    bnorm = beta(H, W, fp) if epc else None
    if epc:
        lo, hi = prep.lo, prep.hi  # a weighted mean's range
    out = empty((H, W, C), dtype)
    thr = np.array([predicted_bound(r, L0, L1, rel_tol) for r in rms])[:, None, None]
    lo3, hi3 = lo[:, None, None], hi[:, None, None]
    signed = bool((lo < 0).any())
    shared = len({id(m) for m in support}) == 1 and support[0] is not None
    tops = [c for c in range(C) if top[c] is not None]

    def post(r0, r1):
        """Pixels at risk (on the sums, before any division), beta, clamp, exact zeros and tops,
        interleave: one pass."""
        risky = np.zeros((r1 - r0, W), bool)
        for a, b in _steps(r0, r1):
            v = y[:, a:b, :W]
            if not signed and (v.min(axis=(1, 2)) >= thr[:, 0, 0]).all():
                risk = np.zeros(v.shape, bool)  # the common case: nothing near 0 in this step
            else:
                risk = (np.abs(v) if signed else v) < thr
            if epc:
                np.divide(v, bnorm[a:b], out=v)
            np.clip(v, lo3, hi3, out=v)
            if shared:
                m = support[0][a:b]
                v *= m
                risk &= m
            else:
                for c in range(C):
                    if support[c] is not None:
                        v[c] *= support[c][a:b]
                        risk[c] &= support[c][a:b]
            for c in tops:
                np.copyto(v[c], top_value[c], where=top[c][a:b])
                risk[c] &= ~top[c][a:b]
            np.any(risk, axis=0, out=risky[a - r0:b - r0])
            np.copyto(out[a:b], v.transpose(1, 2, 0), casting="same_kind")
        return risky
    risky = np.concatenate(_threads.map_bands(post, H, H * W * C), axis=0)
    n_risk = int(np.count_nonzero(risky))
    if n_risk and spatial is not None:
        exact = np.asarray(spatial())
        out[risky] = exact[risky]
    if report is not None:
        report.update(grid=(L0, L1), bound=max([error_bound(r, L0, L1) for r in rms] + [0.0]),
                      at_risk=n_risk, library=library())
    return out

