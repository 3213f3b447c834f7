"""Polygon clipping and integrals over many polygons at once (padded vertex arrays).

The polygon aperture clips itself to pixel squares with them, and the image aperture's rim
pixels (``_rim``) are polygons that go through the same clipping and the same moments.
"""
from __future__ import annotations

import numpy as np


def _clip_halfplane(px, py, cnt, a, b, c):
    """Clip many polygons (padded vertex arrays) to ``a x + b y <= c``."""
    P, V = px.shape
    nx = np.zeros((P, V + 1))
    ny = np.zeros((P, V + 1))
    ncnt = np.zeros(P, dtype=np.int64)
    rows = np.arange(P)
    for i in range(V):
        valid = i < cnt
        j = np.where(i + 1 < cnt, i + 1, 0)
        x0, y0 = px[:, i], py[:, i]
        x1, y1 = px[rows, j], py[rows, j]
        d0 = a * x0 + b * y0 - c
        d1 = a * x1 + b * y1 - c
        in0, in1 = d0 <= 0, d1 <= 0
        # keep the start vertex when inside
        k = valid & in0
        nx[rows[k], ncnt[k]] = x0[k]
        ny[rows[k], ncnt[k]] = y0[k]
        ncnt += k
        # add the crossing when the edge crosses the line
        cross = valid & (in0 != in1)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(cross, d0 / (d0 - d1), 0.0)
        nx[rows[cross], ncnt[cross]] = (x0 + t * (x1 - x0))[cross]
        ny[rows[cross], ncnt[cross]] = (y0 + t * (y1 - y0))[cross]
        ncnt += cross
    return nx, ny, ncnt


def _shoelace(px, py, cnt):
    P, V = px.shape
    idx = np.arange(V)
    nxt = np.where(idx[None, :] + 1 < cnt[:, None], idx[None, :] + 1, 0)
    rows = np.arange(P)[:, None]
    x1, y1 = px[rows, nxt], py[rows, nxt]
    term = px * y1 - x1 * py
    term = np.where(idx[None, :] < cnt[:, None], term, 0.0)
    return 0.5 * np.abs(term.sum(axis=1))



def _moments(px, py, cnt):
    """Signed integrals of ``1, x, y, x y`` over many polygons (padded vertex arrays; the sign
    is the vertex order's, as the shoelace formula's)."""
    P, V = px.shape
    idx = np.arange(V)
    nxt = np.where(idx[None, :] + 1 < cnt[:, None], idx[None, :] + 1, 0)
    rows = np.arange(P)[:, None]
    x1, y1 = px[rows, nxt], py[rows, nxt]
    cr = np.where(idx[None, :] < cnt[:, None], px * y1 - x1 * py, 0.0)
    m0 = cr.sum(axis=1) / 2.0
    mx = ((px + x1) * cr).sum(axis=1) / 6.0
    my = ((py + y1) * cr).sum(axis=1) / 6.0
    mxy = ((px * y1 + 2.0 * px * py + 2.0 * x1 * y1 + x1 * py) * cr).sum(axis=1) / 24.0
    return m0, mx, my, mxy


def _splat_cells(k, h, px, py, cnt, i, j, density):
    """Add polygon ``p`` (density ``density[p]``), clipped to the unit cell ``[i, i + 1] x
    [j, j + 1]``, to the four lattice points of that cell with bilinear weights:
    ``k[d] += int density tent(u - d) du``, exactly (the tent is bilinear in the cell)."""
    for (u, v, c) in ((1.0, 0.0, i + 1.0), (-1.0, 0.0, -i), (0.0, 1.0, j + 1.0), (0.0, -1.0, -j)):
        px, py, cnt = _clip_halfplane(px, py, cnt, u, v, c)
    # (a cell beyond the kernel's 2 h + 1 lattice points holds only a rounding sliver)
    hit = (cnt >= 3) & (i >= -h) & (i < h) & (j >= -h) & (j < h)
    if not hit.any():
        return
    px, py, cnt, i, j, density = px[hit], py[hit], cnt[hit], i[hit], j[hit], density[hit]
    m0, mx, my, mxy = _moments(px - i[:, None], py - j[:, None], cnt)   # in the cell's own frame
    for (ox, oy, m) in ((0, 0, m0 - mx - my + mxy), (1, 0, mx - mxy), (0, 1, my - mxy), (1, 1, mxy)):
        np.add.at(k, (j + oy + h, i + ox + h), density * m)

