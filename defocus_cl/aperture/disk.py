"""The uniform disk: its exact area coverage and its exact ray kernel (the disk smoothed by the
bilinear tent), both in closed form."""
from __future__ import annotations

import math

import numpy as np

from .._validate import positive_int
from ._spiral import SpiralSampled, _vogel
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


def disk_coverage(r: float, half: int | None = None) -> np.ndarray:
    """Exact area of each unit pixel ``[d - 1/2, d + 1/2]^2`` inside the disk of radius ``r``.

    Pixels wholly inside get exactly 1.0 and wholly outside exactly 0.0, so
    the span structure is exact.
    """
    r = abs(float(r))
    if half is None:
        half = int(math.floor(r + 0.5))
    d = np.arange(-half, half + 1, dtype=np.float64)
    x0, x1 = d - 0.5, d + 0.5
    X0, Y0 = np.meshgrid(x0, x0)
    X1, Y1 = np.meshgrid(x1, x1)
    a = (_corner_area(X1, Y1, r) - _corner_area(X0, Y1, r)
         - _corner_area(X1, Y0, r) + _corner_area(X0, Y0, r))
    ax, ay = np.abs(np.meshgrid(d, d)[0]), np.abs(np.meshgrid(d, d)[1])
    far = (ax + 0.5) ** 2 + (ay + 0.5) ** 2 <= r * r
    near = np.maximum(ax - 0.5, 0.0) ** 2 + np.maximum(ay - 0.5, 0.0) ** 2 >= r * r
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


def disk_ray_coverage(r: float) -> np.ndarray:
    """The disk of radius ``r`` convolved with a bilinear tent, sampled at pixel centres:
    what rays with bilinear taps converge to (``K(d) = int 1_disk(u) tent(u - d) du``),
    exactly, as second differences of :func:`_corner_moment`.  Taps whose tent support lies
    wholly inside (outside) the disk are exactly 1 (0), so the span structure is exact."""
    r = abs(float(r))
    half = int(math.floor(r + 1.5))
    d = np.arange(-half, half + 1, dtype=np.float64)
    X, Y = np.meshgrid(d, d)
    k = np.zeros_like(X)
    coef = {-1: 1.0, 0: -2.0, 1: 1.0}
    for p in (-1, 0, 1):
        for q in (-1, 0, 1):
            k += coef[p] * coef[q] * _corner_moment(np.abs(X + p), np.abs(Y + q), r)
    ax, ay = np.abs(X), np.abs(Y)
    inside = (ax + 1) ** 2 + (ay + 1) ** 2 <= r * r
    outside = np.maximum(ax - 1, 0.0) ** 2 + np.maximum(ay - 1, 0.0) ** 2 >= max(r * r, 1e-300)
    return np.where(inside, 1.0, np.where(outside, 0.0, np.clip(k, 0.0, 1.0)))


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


class Disk(SpiralSampled, Aperture):
    """Uniform circular aperture (pillbox PSF, thesis eq. 2.3).

    Examples
    --------
    >>> k = Disk().kernel(1.5)       # pixels at offset 2 would only touch the disk's rim
    >>> k.shape, round(float(k.sum()), 15)
    ((3, 3), 1.0)
    >>> Disk().kernel(0.3).tolist()     # a disk inside one pixel is the identity
    [[1.0]]
    """

    name = "disk"
    ray_footprint_exact = True
    cacheable = True

    def coverage(self, coc):
        """:func:`disk_coverage` at radius ``|coc|`` (the disk is point-symmetric)."""
        return disk_coverage(coc)

    def ray_coverage(self, coc):
        """:func:`disk_ray_coverage` at radius ``|coc|``."""
        return disk_ray_coverage(coc)

    def samples(self, n):
        n = positive_int("samples", n)
        return _vogel(n, rotation=self.sample_rotation), np.full(n, 1.0 / n)
