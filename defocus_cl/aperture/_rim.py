"""The rim of a two-level aperture image (a uniform shape, area-antialiased): each rim pixel's
covered part as a polygon, and how its mass lands on a kernel, by area coverage
(:func:`_scatter_rim`) or against the bilinear tent of the ray model (:func:`_splat_rim`).
:class:`~defocus_cl.aperture.ImageAperture` is their only user; the names are shared
internals of the package (this module's name starts with an underscore)."""
from __future__ import annotations

import numpy as np

from ._polygons import _clip_halfplane, _moments, _shoelace, _splat_cells


def _rim_polygons(w):
    """For a two-level image (a uniform shape whose rim pixels are area-antialiased: at least as
    many pixels at the top value as in between), each rim pixel's covered part: the pixel square
    cut by a straight edge across the local gradient, placed so that the part's area is the
    pixel's value over the top value.  Returns ``(iy, ix, px, py, cnt)`` (polygons in the pixel
    units of ``w``, pixel ``(i, j)`` spanning ``[j, j + 1] x [i, i + 1]``) and each cut's half-plane
    ``(nx, ny, off)`` (the covered part is ``nx x + ny y <= off``), or None."""
    top = w.max()
    part = (w > 0) & (w < top)
    if not part.any() or np.count_nonzero(w == top) < np.count_nonzero(part):
        return None
    gy, gx = np.gradient(np.pad(w, 1))
    gy, gx = gy[1:-1, 1:-1], gx[1:-1, 1:-1]
    norm = np.hypot(gx, gy)
    iy, ix = np.nonzero(part & (norm > 0))
    if iy.size == 0:
        return None
    nx, ny = -gx[iy, ix] / norm[iy, ix], -gy[iy, ix] / norm[iy, ix]   # outward: towards lower values
    frac = w[iy, ix] / top
    cx, cy = ix + 0.5, iy + 0.5
    sq_x = np.stack([ix, ix + 1.0, ix + 1.0, ix], axis=1).astype(np.float64)
    sq_y = np.stack([iy, iy, iy + 1.0, iy + 1.0], axis=1).astype(np.float64)
    four = np.full(iy.size, 4, dtype=np.int64)
    lo = -0.5 * (np.abs(nx) + np.abs(ny))
    hi = -lo
    for _ in range(48):  # bisection on the edge's offset: the cut part's area is monotone in it
        t = 0.5 * (lo + hi)
        px, py, cnt = _clip_halfplane(sq_x, sq_y, four, nx, ny, nx * cx + ny * cy + t)
        small = _shoelace(px, py, cnt) < frac
        lo, hi = np.where(small, t, lo), np.where(small, hi, t)
    off = nx * cx + ny * cy + 0.5 * (lo + hi)
    px, py, cnt = _clip_halfplane(sq_x, sq_y, four, nx, ny, off)
    return iy, ix, px, py, cnt, (nx, ny, off)


def _scatter_rim(k, h, rim, mass, to_x, to_y):
    """Add each rim polygon's ``mass`` to the kernel pixels ``[d - 1/2, d + 1/2]^2`` it covers,
    in proportion to the covered areas (polygons mapped to kernel pixels by ``to_x``/``to_y``)."""
    iy, ix, px, py, cnt, _ = rim
    X, Y = to_x(px), to_y(py)
    valid = np.arange(px.shape[1])[None, :] < cnt[:, None]
    big = np.where(valid, X, -np.inf).max(axis=1), np.where(valid, Y, -np.inf).max(axis=1)
    small = np.where(valid, X, np.inf).min(axis=1), np.where(valid, Y, np.inf).min(axis=1)
    dx0, dy0 = np.floor(small[0] + 0.5).astype(np.int64), np.floor(small[1] + 0.5).astype(np.int64)
    mx = int((np.floor(big[0] + 0.5).astype(np.int64) - dx0).max()) + 1
    my = int((np.floor(big[1] + 0.5).astype(np.int64) - dy0).max()) + 1
    total = _shoelace(X, Y, cnt)
    for a in range(my):
        for b in range(mx):
            dx, dy = dx0 + b, dy0 + a
            qx, qy, qc = X, Y, cnt
            for (u, v, c) in ((1.0, 0.0, dx + 0.5), (-1.0, 0.0, -(dx - 0.5)),
                              (0.0, 1.0, dy + 0.5), (0.0, -1.0, -(dy - 0.5))):
                qx, qy, qc = _clip_halfplane(qx, qy, qc, u, v, c)
            area = _shoelace(qx, qy, qc)
            hit = (area > 0) & (total > 0)
            np.add.at(k, (dy[hit] + h, dx[hit] + h), mass[hit] * area[hit] / total[hit])


def _splat_rim(k, h, rim, mass, to_x, to_y):
    """Add each rim polygon's ``mass``, spread uniformly over it, to the kernel ``k`` against the
    bilinear tent around each kernel pixel (polygons mapped to kernel pixels by ``to_x``/``to_y``)."""
    iy, ix, px, py, cnt, _ = rim
    X, Y = to_x(px), to_y(py)
    valid = np.arange(px.shape[1])[None, :] < cnt[:, None]
    x0 = np.floor(np.where(valid, X, np.inf).min(axis=1)).astype(np.int64)
    y0 = np.floor(np.where(valid, Y, np.inf).min(axis=1)).astype(np.int64)
    # cells [i, i + 1] with floor(min) <= i < max: a polygon ending on a lattice line stops there
    mx = max(int((np.ceil(np.where(valid, X, -np.inf).max(axis=1)).astype(np.int64) - x0).max()), 1)
    my = max(int((np.ceil(np.where(valid, Y, -np.inf).max(axis=1)).astype(np.int64) - y0).max()), 1)
    total = _moments(X, Y, cnt)[0]   # signed as the moments are: their ratio is the share
    ok = total != 0
    X, Y, cnt, x0, y0 = X[ok], Y[ok], cnt[ok], x0[ok], y0[ok]
    density = mass[ok] / total[ok]
    for a in range(my):
        for b in range(mx):
            _splat_cells(k, h, X, Y, cnt, x0 + b, y0 + a, density)
