"""The uniform disk (or, squeezed, the ellipse): its exact area coverage and its exact ray kernel
(the disk smoothed by the bilinear tent), both in closed form."""
from __future__ import annotations

import math

import numpy as np

from .._validate import positive_int
from ._spiral import SpiralSampled, _vogel
from ._squeeze import Squeezable, check_squeeze
from .base import Aperture


def _corner_area(x, y, r):
    """Signed area of ``[0, x] x [0, y]`` inside the disk of radius ``r`` (odd in x and y)."""
    sx, sy = np.sign(x), np.sign(y)
    x = np.minimum(np.abs(x), r)
    y = np.minimum(np.abs(y), r)
    inside = x * x + y * y <= r * r
    u = np.sqrt(np.maximum(r * r - y * y, 0.0))
    u = np.minimum(u, x)

    def prim(t):  # integral of sqrt(r^2 - t^2) from 0 to t
        return 0.5 * (t * np.sqrt(np.maximum(r * r - t * t, 0.0)) + r * r * np.arcsin(np.clip(t / r, -1.0, 1.0)))

    area = np.where(inside, x * y, u * y + prim(x) - prim(u))
    return sx * sy * area


def disk_coverage(r: float, half: int | None = None, squeeze: float = 1.0) -> np.ndarray:
    """Exact area of each unit pixel ``[d - 1/2, d + 1/2]^2`` inside the disk of radius ``r``
    (with ``squeeze`` ``s``: inside the ellipse of horizontal radius ``r`` and vertical radius
    ``s r``, exactly: ``y -> y / s`` maps it to the disk, so a pixel's area is ``s`` times that
    of its image rectangle in the disk).

    Pixels wholly inside get exactly 1.0 and wholly outside exactly 0.0, so
    the span structure is exact.
    """
    r = abs(float(r))
    s = float(squeeze)
    if half is None:
        half = int(math.floor(max(1.0, s) * r + 0.5))
    d = np.arange(-half, half + 1, dtype=np.float64)
    x0, x1 = d - 0.5, d + 0.5
    X0, Y0 = np.meshgrid(x0, x0)
    X1, Y1 = np.meshgrid(x1, x1)
    Y0, Y1 = Y0 / s, Y1 / s   # the disk's coordinates (exact for s = 1)
    a = s * (_corner_area(X1, Y1, r) - _corner_area(X0, Y1, r)
             - _corner_area(X1, Y0, r) + _corner_area(X0, Y0, r))
    ax, ay = np.abs(np.meshgrid(d, d)[0]), np.abs(np.meshgrid(d, d)[1])
    far = (ax + 0.5) ** 2 + ((ay + 0.5) / s) ** 2 <= r * r
    near = np.maximum(ax - 0.5, 0.0) ** 2 + (np.maximum(ay - 0.5, 0.0) / s) ** 2 >= r * r
    a = np.where(far, 1.0, np.where(near, 0.0, np.clip(a, 0.0, 1.0)))
    return a


def _corner_moment(x, y, r):
    """``G(x, y) = int_0^x int_0^y F(s, t) dt ds`` for ``x, y >= 0``, ``F`` the corner area of
    the disk of radius ``r`` (closed form: the disk's ``(x - u)(y - v)`` moment over
    ``[0, x] x [0, y]``); even in ``x`` and in ``y``."""
    xp = np.minimum(x, r)
    us = np.sqrt(np.maximum(r * r - y * y, 0.0))   # where the disk's edge crosses v = y
    u1 = np.minimum(xp, us)
    part1 = 0.5 * y * y * (x * u1 - 0.5 * u1 * u1)
    a, b = np.minimum(us, xp), xp

    def h(u):
        return np.sqrt(np.maximum(r * r - u * u, 0.0))

    def h1(u):  # integral of h
        return 0.5 * (u * h(u) + r * r * np.arcsin(np.clip(u / r, -1.0, 1.0)))

    def h2(u):  # integral of u h
        return -h(u) ** 3 / 3.0

    def poly(u):  # integral of (x - u)(r^2 - u^2)
        return x * (r * r * u - u ** 3 / 3.0) - (r * r * u * u / 2.0 - u ** 4 / 4.0)

    part2 = y * (x * (h1(b) - h1(a)) - (h2(b) - h2(a))) - 0.5 * (poly(b) - poly(a))
    return part1 + np.where(b > a, part2, 0.0)


#: Gauss-Legendre nodes and weights on ``[-1, 1]`` per smooth piece of a squeezed ray tap
_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(24)


def _tent_cdf(t):
    """``int_{-inf}^t max(0, 1 - |u|) du`` (piecewise quadratic, C^1: kinks at -1, 0, 1)."""
    t = np.clip(t, -1.0, 1.0)
    return np.where(t < 0, 0.5 * (t + 1.0) ** 2, 1.0 - 0.5 * (1.0 - t) ** 2)


def _ellipse_taps(dx, dy, r, s):
    """``K(d) = int 1_E(u) tent(u_x - d_x) tent(u_y - d_y) du`` at the taps ``(dx, dy)`` (1-D
    arrays) for the ellipse ``E`` of horizontal radius ``r`` and vertical radius ``s r``.

    The integral over ``u_y`` is closed form (the tent's cdf at the column's ends ``+-h(u_x)``,
    ``h = s sqrt(r^2 - u_x^2)``); the one over ``u_x`` is taken in ``u_x = r sin(theta)``, where
    the column is ``s r cos(theta)``, split where the integrand is not smooth (the tent's kink at
    ``d_x``; where a column end crosses ``d_y - 1``, ``d_y``, ``d_y + 1``), so that every piece is
    analytic and Gauss-Legendre integrates it to rounding (about 1e-15 per tap)."""
    dx, dy = np.asarray(dx, np.float64)[:, None], np.asarray(dy, np.float64)[:, None]
    lo = np.arcsin(np.clip(np.maximum(dx - 1.0, -r) / r, -1.0, 1.0))
    hi = np.arcsin(np.clip(np.minimum(dx + 1.0, r) / r, -1.0, 1.0))
    cuts = [np.arcsin(np.clip(dx / r, -1.0, 1.0))]
    for e in (-1.0, 0.0, 1.0):
        c = np.abs(dy + e) / (s * r)
        th = np.arccos(np.clip(c, 0.0, 1.0))
        th = np.where(c < 1.0, th, lo)   # no crossing: a piece of length 0
        cuts += [th, -th]
    edges = np.sort(np.concatenate([lo, hi] + [np.clip(c, lo, hi) for c in cuts], axis=1), axis=1)
    a, b = edges[:, :-1, None], edges[:, 1:, None]          # (taps, pieces, 1)
    half = 0.5 * (b - a)
    th = a + half * (_GL_NODES + 1.0)                      # (taps, pieces, nodes)
    ux = r * np.sin(th)
    col = s * r * np.cos(th)
    ddx, ddy = dx[:, :, None], dy[:, :, None]
    f = (np.maximum(0.0, 1.0 - np.abs(ux - ddx)) * (_tent_cdf(col - ddy) - _tent_cdf(-col - ddy))
         * r * np.cos(th))
    return (half[..., 0] * (f @ _GL_WEIGHTS)).sum(axis=1)


def disk_ray_coverage(r: float, squeeze: float = 1.0) -> np.ndarray:
    """The disk of radius ``r`` convolved with a bilinear tent, sampled at pixel centres:
    what rays with bilinear taps converge to (``K(d) = int 1_disk(u) tent(u - d) du``),
    exactly, as second differences of :func:`_corner_moment`.  Taps whose tent support lies
    wholly inside (outside) the disk are exactly 1 (0), so the span structure is exact.

    With ``squeeze`` ``s`` the disk is the ellipse of horizontal radius ``r`` and vertical
    radius ``s r``; its taps between 0 and 1 are integrated numerically to rounding (about
    1e-15, :func:`_ellipse_taps`: the closed form's second differences with step ``1 / s``
    would lose ``s^2`` times more to cancellation)."""
    r = abs(float(r))
    s = float(squeeze)
    half = int(math.floor(max(1.0, s) * r + 1.5))
    d = np.arange(-half, half + 1, dtype=np.float64)
    X, Y = np.meshgrid(d, d)
    ax, ay = np.abs(X), np.abs(Y)
    if s == 1.0:
        k = np.zeros_like(X)
        coef = {-1: 1.0, 0: -2.0, 1: 1.0}
        for p in (-1, 0, 1):
            for q in (-1, 0, 1):
                k += coef[p] * coef[q] * _corner_moment(np.abs(X + p), np.abs(Y + q), r)
        inside = (ax + 1) ** 2 + (ay + 1) ** 2 <= r * r
        outside = np.maximum(ax - 1, 0.0) ** 2 + np.maximum(ay - 1, 0.0) ** 2 >= max(r * r, 1e-300)
        return np.where(inside, 1.0, np.where(outside, 0.0, np.clip(k, 0.0, 1.0)))
    inside = (ax + 1) ** 2 + ((ay + 1) / s) ** 2 <= r * r
    outside = np.maximum(ax - 1, 0.0) ** 2 + (np.maximum(ay - 1, 0.0) / s) ** 2 >= max(r * r, 1e-300)
    k = np.where(inside, 1.0, 0.0)
    part = ~inside & ~outside
    if r > 0 and part.any():
        k[part] = np.clip(_ellipse_taps(X[part], Y[part], r, s), 0.0, 1.0)
    return k


def shifted_disk_coverage(centre, radius, half, ray):
    """Per tap ``d`` of a ``(2 half + 1)^2`` kernel: the share of its pixel (``ray=False``: the
    unit box) or of its bilinear tent (``ray=True``) inside the disk of ``radius`` around
    ``centre = (x, y)`` (pixels), exactly: the disk's closed forms (:func:`_corner_area`, :func:`_corner_moment`)
    at the tap's offset from the centre."""
    d = np.arange(-half, half + 1, dtype=np.float64)
    X, Y = np.meshgrid(d - centre[0], d - centre[1])
    if ray:
        k = np.zeros_like(X)
        for p, a in ((-1, 1.0), (0, -2.0), (1, 1.0)):
            for q, b in ((-1, 1.0), (0, -2.0), (1, 1.0)):
                k += a * b * _corner_moment(np.abs(X + p), np.abs(Y + q), radius)
    else:
        k = (_corner_area(X + 0.5, Y + 0.5, radius) - _corner_area(X - 0.5, Y + 0.5, radius)
             - _corner_area(X + 0.5, Y - 0.5, radius) + _corner_area(X - 0.5, Y - 0.5, radius))
    return np.clip(k, 0.0, 1.0)


class Disk(Squeezable, SpiralSampled, Aperture):
    """Uniform circular aperture (pillbox PSF, thesis eq. 2.3).

    ``squeeze`` (``0.25 <= s <= 4``, default 1) makes it anamorphic: an ellipse of horizontal
    radius ``|c|`` and vertical radius ``s |c|``, its area coverage and its ray kernel still
    exact (:func:`disk_coverage`, :func:`disk_ray_coverage`), its samples the spiral's with
    ``y`` times ``s`` and its ``support`` ``max(1, s)``.

    Examples
    --------
    >>> k = Disk().kernel(1.5)       # pixels at offset 2 would only touch the disk's rim
    >>> k.shape, round(float(k.sum()), 15)
    ((3, 3), 1.0)
    >>> Disk().kernel(0.3).tolist()     # a disk inside one pixel is the identity
    [[1.0]]
    >>> Disk(squeeze=2).kernel(1.5).shape   # twice as tall as wide
    (7, 7)
    """

    name = "disk"
    ray_footprint_exact = True
    cacheable = True

    def __init__(self, *, squeeze: float = 1.0, sample_rotation: float = 0.0):
        super().__init__(sample_rotation=sample_rotation)
        self.squeeze = check_squeeze(squeeze)

    def key(self):
        return (self.name, self.sample_rotation, self.squeeze)

    def __repr__(self):
        return f"Disk(squeeze={self.squeeze!r})"

    def coverage(self, coc):
        """:func:`disk_coverage` at radius ``|coc|`` (the disk, and the ellipse, are point-symmetric)."""
        return disk_coverage(coc, squeeze=self.squeeze)

    def ray_coverage(self, coc):
        """:func:`disk_ray_coverage` at radius ``|coc|``."""
        return disk_ray_coverage(coc, squeeze=self.squeeze)

    def samples(self, n):
        n = positive_int("samples", n)
        s = _vogel(n, rotation=self.sample_rotation)
        if self.squeeze != 1.0:
            s[:, 1] *= self.squeeze
        return s, np.full(n, 1.0 / n)
