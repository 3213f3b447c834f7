"""The input policy on premultiplied RGBA pixels, shared by every kind of layer.

:mod:`defocus_cl.scene` states the policy (its module docs) and its layers apply it
through these: the dtypes a layer accepts and keeps, the placement (``depth`` or ``coc``),
the alpha range and NaN/Inf colour, and which pixels hold anything (the content mask and
its box).  In-memory layers check their pixels once; lazy ones check each region they read.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from . import _threads
from ._arrays import all_finite, is_device_array
from .geometry import Box
from ._validate import finite_real

__all__ = ["ALPHA_TOLERANCE", "storage_dtype", "as_float_image", "placement", "check_alpha", "check_colour",
           "nonzero", "content_box", "Ingested", "ingest"]

#: alpha this far outside ``[0, 1]`` is clamped with a warning; further outside it raises
ALPHA_TOLERANCE = 1e-3
_FLOAT_KINDS = (np.float16, np.float32, np.float64)


def as_float_image(name: str, arr, what: str) -> np.ndarray:
    """``arr`` as a float16/32/64 array (a device array is downloaded); integers and bools raise
    ``TypeError`` (their encoding is ambiguous)."""
    if is_device_array(arr):
        arr = arr.get()
    a = np.asarray(arr)
    if a.dtype == np.bool_ or np.issubdtype(a.dtype, np.integer):
        raise TypeError(
            f"{name}: {what} has dtype {a.dtype}; pass linear float data (float16/32/64): decode sRGB "
            "integers with defocus_cl.io.srgb_to_linear(arr / 255) (or / 65535), or read 8/16-bit files "
            "with defocus_cl.io.read_image, which converts sRGB to linear once")
    if not np.issubdtype(a.dtype, np.floating) or a.dtype.type not in _FLOAT_KINDS:
        raise TypeError(f"{name}: {what} has unsupported dtype {a.dtype}; use float16, float32 or float64")
    return a  # converted once, when copied into the layer (big-endian / strided / Fortran are fine)


def storage_dtype(*dtypes) -> np.dtype:
    """The precision a layer keeps: float64 if any input is float64, else float32."""
    return np.dtype(np.float64 if any(np.dtype(d).itemsize == 8 for d in dtypes) else np.float32)


def placement(label, depth, coc):
    """Validated ``(depth, coc)``: exactly one given."""
    if (depth is None) == (coc is None):
        raise ValueError(f"{label}: give exactly one of depth= (metres) or coc= (signed pixels), "
                         f"got depth={depth!r}, coc={coc!r}")
    if depth is not None:
        d = finite_real(f"{label}: depth", depth)
        if d <= 0:
            raise ValueError(f"{label}: depth must be > 0 metres, got {depth!r}")
        depth = d
    if coc is not None:
        coc = finite_real(f"{label}: coc", coc)
    return depth, coc


def check_alpha(label, out, *, warn=True, where="") -> bool:
    """The alpha rules on premultiplied RGBA ``out``, in place: non-finite alpha, or alpha
    beyond ``ALPHA_TOLERANCE`` outside ``[0, 1]``, raises ``ValueError``; alpha within it is
    clamped (with a ``RuntimeWarning`` when ``warn``).  True when something was clamped.  One
    min and one max over alpha decide the common case (NaN and Inf show in them)."""
    alpha_v = out[..., 3]
    ranges = _threads.map_bands(lambda a, b: (float(alpha_v[a:b].min()), float(alpha_v[a:b].max())),
                                alpha_v.shape[0], alpha_v.size)
    lo, hi = min(r[0] for r in ranges), max(r[1] for r in ranges)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        n = int(np.count_nonzero(~np.isfinite(alpha_v)))
        raise ValueError(f"{label}: alpha has {n} non-finite pixel(s){where}")
    if lo < -ALPHA_TOLERANCE or hi > 1 + ALPHA_TOLERANCE:
        raise ValueError(f"{label}: alpha must lie in [0, 1], got range [{lo:.6g}, {hi:.6g}]{where}")
    if lo < 0 or hi > 1:
        if warn:
            n = int(np.count_nonzero((alpha_v < 0) | (alpha_v > 1)))
            warnings.warn(f"{label}: {n} alpha value(s) within {ALPHA_TOLERANCE} outside [0, 1] clamped{where}",
                          RuntimeWarning, stacklevel=3)
        np.clip(alpha_v, 0.0, 1.0, out=alpha_v)
        return True
    return False


def check_colour(label, out, nonfinite, *, warn=True, where="") -> bool:
    """The NaN/Inf rules on premultiplied RGBA ``out`` (finite alpha), in place: non-finite
    colour under alpha 0 becomes 0; where alpha > 0 it raises ``ValueError`` for
    ``nonfinite="raise"`` and becomes 0 for ``"zero"`` (with a ``RuntimeWarning`` when
    ``warn``).  True when colour under alpha > 0 was set to 0."""
    if all_finite(out):  # the common case, in one reading pass (alpha is finite already)
        return False
    alpha_v = out[..., 3]
    bad = ~np.isfinite(out[..., :3])
    if bad.any():
        under = bad & (alpha_v[..., None] == 0)
        out[..., :3][under] = 0.0
        rest = bad & ~under
        if rest.any():
            n = int(np.count_nonzero(rest.any(axis=2)))
            if nonfinite == "raise":
                raise ValueError(f"{label}: {n} pixel(s) with alpha > 0 have NaN/Inf colour{where} "
                                 "(pass nonfinite='zero' to replace them with 0)")
            if warn:
                warnings.warn(f"{label}: {n} pixel(s) with NaN/Inf colour set to 0{where}", RuntimeWarning,
                              stacklevel=3)
            out[..., :3][rest] = 0.0
            return True
    return False


_MAGNITUDE = {4: np.uint64(0x7FFFFFFF7FFFFFFF), 8: np.uint64(0x7FFFFFFFFFFFFFFF)}


def _bits_ok(px) -> bool:
    size = px.dtype.itemsize
    return (px.ndim >= 2 and px.dtype.kind == "f" and size in _MAGNITUDE and px.strides[-1] == size
            and px.dtype.isnative)


def _nonzero_bits(px: np.ndarray, out=None) -> np.ndarray:
    """:func:`nonzero` of ``px`` on this thread (no bands)."""
    if not _bits_ok(px):
        m = (px[..., 0] != 0) | (px[..., 1] != 0) | (px[..., 2] != 0) | (px[..., 3] != 0)
        if out is None:
            return m
        out[...] = m
        return out
    v = px.view(np.uint64)                  # (..., 2) for float32, (..., 4) for float64
    o = v[..., 0] | v[..., 1]
    for k in range(2, v.shape[-1]):
        o |= v[..., k]
    o &= _MAGNITUDE[px.dtype.itemsize]
    return np.not_equal(o, 0, out=out)


def nonzero(px: np.ndarray) -> np.ndarray:
    """Pixels of ``px`` (``(..., 4)``) with any channel non-zero (colour under alpha 0 counts;
    -0.0 is zero).  On the bits: the channels OR-ed as 64-bit words, sign bits masked off
    (one pass where four comparisons and three ORs took 2.5x as long)."""
    if not _bits_ok(px):
        return _nonzero_bits(px)
    mask = np.empty(px.shape[:-1], dtype=bool)
    _threads.map_bands(lambda a, b: _nonzero_bits(px[a:b], out=mask[a:b]), px.shape[0], px.size)
    return mask


def content_box(rows_any: np.ndarray, cols_any: np.ndarray):
    """The :class:`~defocus_cl.geometry.Box` of the rows and columns flagged (None: none)."""
    rows = np.nonzero(rows_any)[0]
    if rows.size == 0:
        return None
    cols = np.nonzero(cols_any)[0]
    return Box(int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1)


#: bytes of the output one step of :func:`ingest` writes and then reads back while cached
#: (measured on the 2-core EPYC, 4 layers of 2048^2: 256 KiB chunks 190 ms, 1 MiB 155 ms, 4 MiB 74 ms,
#: 16 MiB 86 ms: below 4 MiB the calls per chunk cost more than the cache saves)
INGEST_CHUNK_BYTES = 1 << 22


@dataclass
class Ingested:
    """What :func:`ingest` learnt of the pixels on its one pass."""

    #: alpha's smallest and largest value (NaN when some alpha is NaN)
    alpha_range: tuple
    #: a finite sum per chunk proved every value finite (False: some chunk's was not)
    finite: bool
    #: :func:`nonzero` of the pixels, and the box around it (None: empty)
    content: np.ndarray
    bbox: object

    @property
    def clean(self) -> bool:
        """Nothing for :func:`check_alpha` and :func:`check_colour` to raise, clamp or zero."""
        lo, hi = self.alpha_range
        return self.finite and 0.0 <= lo and hi <= 1.0


def ingest(src: np.ndarray, out: np.ndarray) -> Ingested:
    """Copy ``src`` (``(H, W, 4)``, any float dtype and layout) into ``out`` (C-contiguous,
    the layer's precision) and, in the same pass, learn what the input policy and the planner
    need: alpha's range, whether every value is finite, the content mask and its box.

    One band of rows per core, each worked through in chunks of about
    :data:`INGEST_CHUNK_BYTES`: a chunk is converted, then read while it is still in cache
    (alpha min and max, a sum, the mask on the bits), so the layer's memory is crossed once
    where the copy and three later passes crossed it four times."""
    H, W = out.shape[:2]
    mask = np.empty((H, W), dtype=bool)
    rows_any = np.empty(H, dtype=bool)
    step = max(1, INGEST_CHUNK_BYTES // max(1, W * 4 * out.dtype.itemsize))

    def band(r0, r1):
        lo, hi, finite = math.inf, -math.inf, True
        cols = np.zeros(W, dtype=bool)
        for a in range(r0, r1, step):
            b = min(a + step, r1)
            chunk = out[a:b]
            np.copyto(chunk, src[a:b], casting="unsafe")
            alpha = chunk[..., 3]
            lo, hi = min(lo, float(alpha.min())), max(hi, float(alpha.max()))
            with np.errstate(invalid="ignore", over="ignore"):
                finite = finite and math.isfinite(float(np.sum(chunk)))
            m = _nonzero_bits(chunk, out=mask[a:b])
            rows_any[a:b] = m.any(axis=1)
            cols |= m.any(axis=0)
        return lo, hi, finite, cols

    parts = _threads.map_bands(band, H, out.size)
    lo = min(p[0] for p in parts)
    hi = max(p[1] for p in parts)
    if any(math.isnan(p[0]) or math.isnan(p[1]) for p in parts):
        lo = hi = math.nan
    cols = parts[0][3]
    for p in parts[1:]:
        cols |= p[3]
    return Ingested((lo, hi), all(p[2] for p in parts), mask, content_box(rows_any, cols))
