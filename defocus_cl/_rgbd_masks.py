"""Masks, box filters, the push-pull fill and the tile map of RGB-D slicing
(:func:`defocus_cl.rgbd.slice_layers`), NumPy only: the host reference the device path
(:mod:`defocus_cl.rgbd_device`) is tested against."""
from __future__ import annotations

import numpy as np


def _ax(arr, axis, start, stop):
    """``arr[start:stop]`` along ``axis`` (0 or 1), a view."""
    return arr[start:stop] if axis == 0 else arr[:, start:stop]


def _box_reduce(x, r, op, fill):
    """``op`` (``np.bitwise_or`` or ``np.maximum``) over a square of half-width ``r``, outside
    the array ``fill``: the reduction over windows of 2^k, two of which cover any window
    (O(log r) passes per axis)."""
    out = x
    for axis in (0, 1):
        n = out.shape[axis]
        width = 2 * r + 1
        pad = [(0, 0), (0, 0)]
        pad[axis] = (r, r)
        t = np.pad(out, pad, constant_values=fill)     # length n + 2r along axis
        span = 1
        while 2 * span <= width:
            m = t.shape[axis]
            t = op(_ax(t, axis, 0, m - span), _ax(t, axis, span, m))   # over [i, i + 2 span)
            span *= 2
        out = op(_ax(t, axis, 0, n), _ax(t, axis, width - span, width - span + n))
    return out


def _dilate(mask, r):
    """Boolean dilation by a square of half-width ``r`` (one byte per pixel per pass)."""
    r = int(r)
    if r <= 0 or not mask.any():
        return mask.copy()
    return _box_reduce(mask, r, np.bitwise_or, False)


def _max_box(x, r):
    """Largest value within a square of half-width ``r`` (outside the array: -inf)."""
    r = int(r)
    if r <= 0:
        return x.copy()
    return _box_reduce(x, r, np.maximum, -np.inf)


def _max_near(c, r):
    """Largest value within a square of half-width ``r`` (edges replicate)."""
    pad = np.pad(c, r, mode="edge")
    return _max_box(pad, r)[r:-r, r:-r]


def _smooth_up(x, shape):
    """2x upsampling (repeat, then a [1 2 1]/4 pass per axis, edges replicated) cut to ``shape``."""
    y = np.repeat(np.repeat(x, 2, axis=0), 2, axis=1)[:shape[0], :shape[1]]
    for axis in (0, 1):
        n = y.shape[axis]
        if n < 3:
            continue
        p = np.concatenate([_ax(y, axis, 0, 1), y, _ax(y, axis, n - 1, n)], axis=axis)
        y = 0.25 * (_ax(p, axis, 0, n) + _ax(p, axis, 2, n + 2)) + 0.5 * y
    return y


def _halve(x):
    """Means of the 2x2 blocks of the plane ``x`` (zero-padded to even sizes)."""
    h, w = x.shape
    if h % 2 or w % 2:
        x = np.pad(x, ((0, h % 2), (0, w % 2)))
    return 0.25 * (x[0::2, 0::2] + x[1::2, 0::2] + x[0::2, 1::2] + x[1::2, 1::2])


def _push_pull(colour, weight):
    """Fill where ``weight`` is 0 from the weighted colours around (a push-pull pyramid):
    each level averages 2x2 blocks of weight and weighted colour; going back up, a pixel
    keeps its own average in proportion to its weight and takes the coarser level's,
    upsampled, for the rest.  Pixels of weight 1 keep their colour exactly.

    ``colour`` is channel-planar, ``(C, H, W)``, and so is the result: every step works on
    whole planes (the same arithmetic per pixel as on interleaved channels, in long runs)."""
    W = [weight.astype(np.float32)]
    S = [[np.asarray(c, np.float32) * W[0] for c in colour]]
    while min(W[-1].shape) > 1 and (W[-1] <= 0).any():
        S.append([_halve(c) for c in S[-1]])
        W.append(_halve(W[-1]))
    with np.errstate(divide="ignore", invalid="ignore"):
        top = W[-1] > 0
        val = [np.where(top, c / W[-1], 0.0) for c in S[-1]]
        if (~top).any() and top.any():  # a coarsest level with holes: its mean
            mean = np.stack(S[-1], axis=-1).sum(axis=(0, 1)) / W[-1].sum()
            for v, m in zip(val, mean):
                v[~top] = m
        for s, w in zip(reversed(S[:-1]), reversed(W[:-1])):
            a = np.clip(w, 0.0, 1.0)
            pos = w > 0
            inv = np.where(pos, w, 1.0)
            val = [a * np.where(pos, c / inv, 0.0) + (1.0 - a) * _smooth_up(v, w.shape) for c, v in zip(s, val)]
    return val


def _fill(res, hidden, src, fallback, reach, push_pull=None):
    """Push-pull fill of ``res`` (premultiplied RGBA, opaque sources) at ``hidden``, from the
    straight colours at ``src`` (``fallback`` if it is empty) within ``reach`` of the holes;
    ``push_pull(colour, weight)`` makes the pyramid (default :func:`_push_pull`; the device
    path passes its kernels')."""
    if not src.any():
        src = fallback
    box = _box_of(hidden, reach, hidden.shape)
    y0, y1, x0, x1 = box
    sl = (slice(y0, y1), slice(x0, x1))
    r, h, s = res[sl], hidden[sl], src[sl]
    if not s.any():
        s = src[sl] | fallback[sl]
    a = r[..., 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        pos = a > 0
        inv = np.where(pos, a, 1.0)
        straight = [np.where(pos, r[..., k] / inv, 0.0) for k in range(3)]
    filled = (push_pull or _push_pull)(straight, s.astype(np.float32))
    for k in range(3):
        np.copyto(r[..., k], filled[k], where=h)
    r[..., 3][h] = 1.0


def _box_of(mask, grow, shape):
    rows = np.nonzero(mask.any(axis=1))[0]
    if rows.size == 0:
        return None
    cols = np.nonzero(mask.any(axis=0))[0]
    H, W = shape
    return (max(0, int(rows[0]) - grow), min(H, int(rows[-1]) + 1 + grow),
            max(0, int(cols[0]) - grow), min(W, int(cols[-1]) + 1 + grow))
