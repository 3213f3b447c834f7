"""Depth edges of a photograph with a depth map: the mixed pixels split into the near
surface's colour with a coverage alpha over the far surface's colour (NumPy only).

A photograph's pixel on a depth edge holds light of both surfaces, ``P = a F + (1 - a) B``,
while its depth map gives it the depth of one of them.  Left whole in either slice it is
wrong under blur: in the far slice its share of the near colour spreads into a halo
around a sharp foreground (or stays as a sharp line behind a blurred one); in the near
slice the far colour it holds moves with the near surface and its edge is hard.  Here every
opaque pixel with a neighbour more than ``2 tolerance`` px of blur nearer or farther is
split: ``F`` and ``B`` are the colours of the nearest pixels of the near and the far
surface that are not on the edge themselves (within :data:`SEARCH` px; where a surface has
none there, as a hair-thin strand has, its pixel in that window farthest in colour from the
other surface's), ``a`` is the projection of ``P`` onto the segment from ``B`` to ``F``.
The pixel then belongs to the far surface with colour ``B``, and ``a F`` with alpha ``a``
is laid over it at the near surface's blur.  Where ``F`` and ``B`` are too alike to tell
apart the pixel stays whole where its depth puts it.
"""
from __future__ import annotations

import numpy as np

#: how far (px, Chebyshev) a mixed pixel looks for the clean colours of its two surfaces
SEARCH = 4
#: ``|F - B|^2`` below this (linear RGB) leaves a pixel whole: its split is not determined
MIN_CONTRAST = 1e-4


class _Colours:
    """The colour (float64 RGB) of pixels by flat index, read from the image where it lies:
    only the pixels a search touches are converted, never the frame."""

    def __init__(self, rgba):
        self.px = np.asarray(rgba).reshape(-1, rgba.shape[-1])

    def __getitem__(self, flat):
        return self.px[flat, :3].astype(np.float64)


#: the tile edge of the search for depth edges (tiles whose neighbourhood spans less than the
#: step hold none, and are not looked into pixel by pixel)
EDGE_TILE = 32


def _candidates(c, step):
    """Rows and columns of the pixels that may lie on a depth edge: those of every tile of
    :data:`EDGE_TILE` px whose radii, with its eight neighbour tiles', span more than ``step``
    (one read of ``c``; a smooth surface gives none)."""
    H, W = c.shape
    rows, cols = np.arange(0, H, EDGE_TILE), np.arange(0, W, EDGE_TILE)
    tmin = np.minimum.reduceat(np.minimum.reduceat(c, rows, axis=0), cols, axis=1)
    tmax = np.maximum.reduceat(np.maximum.reduceat(c, rows, axis=0), cols, axis=1)
    busy = _box3(tmax, np.maximum) - _box3(tmin, np.minimum) > step
    ty, tx = np.nonzero(busy)
    if ty.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    dy, dx = np.divmod(np.arange(EDGE_TILE * EDGE_TILE), EDGE_TILE)
    ys = (ty[:, None] * EDGE_TILE + dy[None, :]).ravel()
    xs = (tx[:, None] * EDGE_TILE + dx[None, :]).ravel()
    inside = (ys < H) & (xs < W)
    return ys[inside], xs[inside]


def _neighbours(c, ys, xs):
    """The least and the greatest radius of each pixel's 3 x 3 neighbourhood (edges
    replicated), and its own, at the pixels ``(ys, xs)``."""
    H, W = c.shape
    own = c[ys, xs]
    lo, hi = own.copy(), own.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy or dx:
                v = c[np.clip(ys + dy, 0, H - 1), np.clip(xs + dx, 0, W - 1)]
                np.minimum(lo, v, out=lo)
                np.maximum(hi, v, out=hi)
    return lo, hi, own


def _box3(x, op):
    """``op`` (np.minimum or np.maximum) over each cell's 3 x 3 neighbourhood, edges
    replicated: along rows, then along columns."""
    out = x.copy()
    op(out[1:], x[:-1], out=out[1:])
    op(out[:-1], x[1:], out=out[:-1])
    rows = out.copy()
    op(out[:, 1:], rows[:, :-1], out=out[:, 1:])
    op(out[:, :-1], rows[:, 1:], out=out[:, :-1])
    return out


def _offsets(r):
    """The offsets of a ``(2r + 1)^2`` window, nearest first (Euclidean, then row-major)."""
    d = [(dy, dx) for dy in range(-r, r + 1) for dx in range(-r, r + 1) if (dy, dx) != (0, 0)]
    return sorted(d, key=lambda o: (o[0] ** 2 + o[1] ** 2, o))


def _nearest(ys, xs, ok, r, H, W):
    """For each query pixel ``(ys[i], xs[i])``, the flat index of the nearest pixel within
    ``r`` px for which ``ok(qi, flat)`` holds (a boolean per query), -1 where none does."""
    found = np.full(ys.size, -1, np.int64)
    for dy, dx in _offsets(r):
        todo = found < 0
        if not todo.any():
            break
        y, x = ys + dy, xs + dx
        inside = todo & (y >= 0) & (y < H) & (x >= 0) & (x < W)
        q = np.nonzero(inside)[0]
        if q.size == 0:
            continue
        flat = y[q] * W + x[q]
        hit = ok(q, flat)
        found[q[hit]] = flat[hit]
    return found


def _window(ys, xs, side, r, H, W):
    """For the queries ``(ys[i], xs[i])``, every pixel within ``r`` px (itself included) on
    the query's ``side`` (``side(q, flat)``: a boolean per query and pixel), as pairs of
    arrays ``(q, flat)``, one pair per offset."""
    for dy, dx in [(0, 0)] + _offsets(r):
        y, x = ys + dy, xs + dx
        q = np.nonzero((y >= 0) & (y < H) & (x >= 0) & (x < W))[0]
        if q.size:
            flat = y[q] * W + x[q]
            hit = side(q, flat)
            yield q[hit], flat[hit]


def _purest(ys, xs, side, colour, other, r, H, W):
    """For each query, the flat index of the pixel within ``r`` px on its ``side`` whose
    colour is farthest from ``other`` (the query's other surface's colour); -1 where the
    window holds none."""
    best = np.full(ys.size, -1, np.int64)
    dist = np.full(ys.size, -1.0)
    for q, flat in _window(ys, xs, side, r, H, W):
        d = np.sum((colour[flat] - other[q]) ** 2, axis=1)
        better = d > dist[q]
        best[q[better]] = flat[better]
        dist[q[better]] = d[better]
    return best


def _range(ys, xs, side, colour, r, H, W):
    """Per query and channel, the least and the greatest colour of the pixels within ``r``
    px on its ``side``; NaN where the window holds none."""
    lo = np.full((ys.size, 3), np.inf)
    hi = np.full((ys.size, 3), -np.inf)
    for q, flat in _window(ys, xs, side, r, H, W):
        np.minimum.at(lo, q, colour[flat])
        np.maximum.at(hi, q, colour[flat])
    none = ~np.isfinite(lo[:, 0])
    lo[none], hi[none] = np.nan, np.nan
    return lo, hi


def split_edges(rgba, coc, tolerance):
    """The mixed pixels of the depth edges of ``rgba`` (premultiplied, (H, W, 4)) whose
    pixels have signed radii ``coc``, split as the module says.

    Returns ``(rgba, coc, edges)``: the image and radii with every split pixel given to its
    far surface (colour ``B``, that surface's radius), and ``edges = (ys, xs, share,
    near_coc)``, the split pixels' rows and columns, the premultiplied RGBA laid over them
    (``a F``, alpha ``a``; float32, (n, 4)) and the near surface's radius there.  With no
    depth edge the inputs come back and ``edges`` is None.

    >>> import numpy as np
    >>> img = np.zeros((1, 8, 4)); img[..., 3] = 1.0
    >>> img[0, :4, 0] = 1.0; img[0, 4:, 2] = 1.0      # red near, blue far
    >>> img[0, 4, :3] = [0.25, 0.0, 0.75]             # a quarter of the edge pixel is red
    >>> c = np.array([[-5.0] * 4 + [5.0] * 4])
    >>> out, c2, (ys, xs, share, near) = split_edges(img, c, 0.5)
    >>> out[0, 3:5, :3].tolist(), c2[0, 3:5].tolist()
    ([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]], [5.0, 5.0])
    >>> xs.tolist(), share.round(3).tolist(), near.tolist()
    ([3, 4], [[1.0, 0.0, 0.0, 1.0], [0.25, 0.0, 0.0, 0.25]], [-5.0, -5.0])
    """
    H, W = coc.shape
    step = 2.0 * tolerance
    c = np.asarray(coc, np.float64)
    opaque = np.asarray(rgba[..., 3]) >= 1.0
    ys, xs = _candidates(c, step)
    lo, hi, own = _neighbours(c, ys, xs)
    far = own - lo > step                          # a nearer neighbour: the far side of an edge
    near = (hi - own > step) & ~far
    keep = opaque[ys, xs] & (far | near)
    if not keep.any():
        return rgba, coc, None
    ys, xs, far, lo, hi, own = ys[keep], xs[keep], far[keep], lo[keep], hi[keep], own[keep]
    mixed = np.zeros((H, W), bool)
    mixed[ys, xs] = True
    c_near = np.where(far, lo, own)
    c_far = np.where(far, own, hi)
    flat_c = c.ravel()
    colour = _Colours(rgba)
    clean = (opaque & ~mixed).ravel()
    opaque_f = opaque.ravel()

    def on(target, need_clean):
        def ok(q, flat):
            good = np.abs(flat_c[flat] - target[q]) <= step
            return good & (clean[flat] if need_clean else opaque_f[flat])
        return ok

    iF = _nearest(ys, xs, on(c_near, True), SEARCH, H, W)
    iB = _nearest(ys, xs, on(c_far, True), SEARCH, H, W)
    P = colour[ys * W + xs]
    B = np.where((iB >= 0)[:, None], colour[np.maximum(iB, 0)], np.nan)
    F = np.where((iF >= 0)[:, None], colour[np.maximum(iF, 0)], np.nan)
    # a surface with no clean pixel near (a thin strand): its purest pixel in the window
    for target, idx, known, other in ((c_near, iF, F, B), (c_far, iB, B, F)):
        miss = idx < 0
        if miss.any():
            ref = np.where(np.isnan(other[miss]), P[miss], other[miss])
            alt = _purest(ys[miss], xs[miss], on(target[miss], False), colour, ref, SEARCH, H, W)
            known[miss] = np.where((alt >= 0)[:, None], colour[np.maximum(alt, 0)], P[miss])
    d = F - B
    dd = np.sum(d * d, axis=1)
    split = dd > MIN_CONTRAST
    a = np.clip(np.sum((P - B) * d, axis=1) / np.where(split, dd, 1.0), 0.0, 1.0)
    ys, xs, a, F, B, P = ys[split], xs[split], a[split], F[split], B[split], P[split]
    c_near, c_far = c_near[split], c_far[split]
    # the far colour: of a pixel mostly far, its own light less the near share (the far
    # surface under it is seen, not guessed); kept within the colours of the far surface's
    # clean pixels around it, so it takes none of the near surface's colour, and no brighter
    # than the pixel's light allows; the near share is what is left, so the split composites
    # back to the photograph's pixel exactly
    with np.errstate(divide="ignore", invalid="ignore"):
        B = np.where((a < 0.5)[:, None], (P - a[:, None] * F) / (1.0 - a[:, None]), B)
        lo, hi = _range(ys, xs, on(c_far, True), colour, SEARCH, H, W)
        B = np.clip(B, np.where(np.isnan(lo), 0.0, lo), np.where(np.isnan(hi), np.inf, hi))
        B = np.where((a < 1.0)[:, None], np.minimum(B, P / (1.0 - a[:, None])), B)
    near_share = np.maximum(P - (1.0 - a[:, None]) * B, 0.0)
    out = np.array(rgba, copy=True)
    out[ys, xs, :3] = B
    out[ys, xs, 3] = 1.0
    c_out = np.array(coc, dtype=np.float64, copy=True)
    c_out[ys, xs] = c_far
    share = np.concatenate([near_share, a[:, None]], axis=1).astype(np.float32)
    return out, c_out, (ys, xs, share, c_near)
