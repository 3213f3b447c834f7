"""Aperture functions and their two discretisations (docs/design.md §2).

One aperture function ``a(s)`` on the normalised lens disk serves every model:

* :meth:`Aperture.footprint` rasterises it at a signed blur radius ``c`` with
  exact per-pixel area coverage, normalised to sum 1 in float64.  The
  footprint is in *gather* form: ``out(x) = sum_d F[d] P(x + d)``, the same
  direction as a ray ``x + c s`` (docs/design.md §2, "Rays"); for a point-symmetric
  aperture this is ordinary convolution ``h * P``, and for an asymmetric one
  the sign of ``c`` mirrors it, as the thin lens does.
* :meth:`Aperture.samples` gives weighted points ``s`` for the ray model.

Apertures: :class:`Disk` (uniform pillbox, the default), :class:`Gaussian`
(``sigma = |c| / 2``, the standard deviation per axis of a uniform disk of
radius ``|c|``, truncated at ``3 sigma = 1.5 |c|``) and :class:`Polygon`
(``n`` straight blades inscribed in the unit circle, rotated by
``rotation`` radians; y points down) and :class:`ImageAperture` (any
non-negative image: a photographed out-of-focus point light, an oval, a
custom shape; ``get_aperture("bokeh.png")`` reads one).
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import warnings
from functools import cached_property

import numpy as np

from ._cache import LRU
from ._validate import finite_real, positive_int

__all__ = ["Aperture", "Disk", "Gaussian", "Polygon", "ImageAperture", "Footprint", "get_aperture", "APERTURES",
           "IMAGE_EXTENSIONS", "is_image_path"]

GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))
_FOOTPRINTS = LRU(64)  # the most recent footprints, by aperture and radius


def _check_radius(radius) -> float:
    r = finite_real("radius", radius)
    return r


# ---------------------------------------------------------------------------
# Footprint: the discretised kernel plus the structure the backends exploit
# ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class Footprint:
    """A normalised gather kernel ``weights[dy + half, dx + half]`` (float64).

    ``kind`` tells a backend which fast path is exact for it: ``"identity"``
    (radius 0), ``"separable"`` (``weights == outer(w1d, w1d)``) or
    ``"spans"`` (every row is one run of equal full-coverage weight plus a
    few fractional taps; any kernel qualifies, a disk or a convex polygon
    has O(r) fractional taps).
    """

    weights: np.ndarray
    kind: str
    w1d: np.ndarray | None = None
    coc: float = 0.0
    aperture: str = ""

    @property
    def half(self) -> int:
        return self.weights.shape[0] // 2

    @cached_property
    def rows(self):
        """Per kernel row: ``(dy, span_lo, span_hi, span_weight, tap_dx, tap_w)``.

        ``span_lo..span_hi`` (inclusive, offsets in x) is the longest run of
        the row's largest weight; ``span_hi < span_lo`` when the row has no
        run worth it.  ``tap_dx``/``tap_w`` are the remaining non-zero taps.
        """
        h = self.half
        out = []
        for j in range(self.weights.shape[0]):
            row = self.weights[j]
            nz = np.nonzero(row)[0]
            if nz.size == 0:
                continue
            wmax = row.max()
            full = np.nonzero(row == wmax)[0]
            # the longest contiguous run of the maximum weight
            lo = hi = None
            if full.size >= 3:
                breaks = np.nonzero(np.diff(full) != 1)[0]
                starts = np.concatenate(([0], breaks + 1))
                ends = np.concatenate((breaks, [full.size - 1]))
                k = int(np.argmax(ends - starts))
                lo, hi = int(full[starts[k]]), int(full[ends[k]])
            if lo is None:
                taps = nz
                out.append((j - h, 0, -1, 0.0, taps - h, row[taps].copy()))
            else:
                taps = nz[(nz < lo) | (nz > hi)]
                out.append((j - h, lo - h, hi - h, float(wmax), taps - h, row[taps].copy()))
        return out

    @property
    def n_fractional_taps(self) -> int:
        return int(sum(len(r[4]) for r in self.rows))


def _identity() -> Footprint:
    return Footprint(np.ones((1, 1)), "identity", np.ones(1), 0.0, "")


class Aperture:
    """Base class of the apertures.

    A subclass defines ``_footprint(c)`` (the gather kernel at radius ``|c|``, a
    :class:`Footprint`), ``samples(n)`` (aperture points ``s`` and weights for the ray model)
    and ``support``: every kernel weight and every sample lies within ``support * |c|``
    pixels (resp. ``|s| <= support``), which is how far the planner crops and culls around a
    layer.  A footprint or a sample beyond it is refused with an error naming it.
    """

    name = "aperture"
    #: support radius of ``a(s)`` in units of ``|c|``
    support = 1.0
    #: whether :meth:`ray_footprint` is exactly the kernel the ray model converges to (then
    #: ``auto`` takes a ray pixel's front-layer colour term from the convolution)
    ray_footprint_exact = False

    def footprint(self, coc) -> Footprint:
        """Normalised float64 gather kernel at signed radius ``coc`` (pixels).

        Footprints are cached (the most recent few, by aperture and radius) and read-only:
        a render asks for each layer's more than once, and a polygon's clipping is not free."""
        c = _check_radius(coc)
        if c == 0.0:
            return _identity()
        if type(self) not in (Disk, Gaussian, Polygon, ImageAperture):  # a user's aperture: its key may not say it all
            return self._make_footprint(c)
        key = (type(self), self.key(), c)
        fp = _FOOTPRINTS.get(key)
        if fp is None:
            fp = self._make_footprint(c)
            fp.weights.flags.writeable = False
            _FOOTPRINTS.put(key, fp)
        return fp

    def _make_footprint(self, c) -> Footprint:
        fp = self._footprint(c)
        wts = np.asarray(fp.weights, dtype=np.float64)
        if not np.all(np.isfinite(wts)):
            raise ValueError(f"aperture {self.name!r}: kernel at radius {c!r} has "
                             f"{int(np.count_nonzero(~np.isfinite(wts)))} non-finite weight(s)")
        if wts.size and wts.min() < 0:
            raise ValueError(f"aperture {self.name!r}: kernel at radius {c!r} has negative weight "
                             f"{float(wts.min())!r}; apertures must be non-negative")
        s = wts.sum()
        if not (s > 0 and math.isfinite(s)):
            return _identity()
        w = fp.weights
        t = 0  # trim all-zero outer rings (a symmetric trim keeps the kernel centred)
        while w.shape[0] - 2 * t > 1:
            ring = np.concatenate([w[t, t:w.shape[1] - t], w[-1 - t, t:w.shape[1] - t],
                                   w[t:w.shape[0] - t, t], w[t:w.shape[0] - t, -1 - t]])
            if np.any(ring != 0):
                break
            t += 1
        if t:
            w = w[t:w.shape[0] - t, t:w.shape[1] - t]
            w1 = fp.w1d[t:fp.w1d.size - t] if fp.w1d is not None else None
            kind = fp.kind if w.shape[0] > 1 else "identity"
            fp = Footprint(np.ascontiguousarray(w), kind, w1, fp.coc, fp.aperture)
        limit = self.reach(c)
        if fp.half > limit:
            raise ValueError(
                f"aperture {self.name!r}: kernel at radius {c!r} reaches {fp.half} px, beyond its declared "
                f"support ({self.support!r} x |c| -> {limit} px); set support >= {fp.half / abs(c):.4g}")
        return fp

    def _exact_ray_footprint(self, coc, kernel) -> Footprint:
        """The cached, normalised ray kernel ``kernel(c)`` of an aperture whose ray kernel is
        known exactly (the identity at c = 0, or where the kernel has no finite positive sum:
        a shape far below a pixel is the tent alone, at d = 0)."""
        c = _check_radius(coc)
        if c == 0.0:
            return _identity()
        key = ("ray", type(self), self.key(), c)
        fp = _FOOTPRINTS.get(key)
        if fp is None:
            k = kernel(c)
            s = k.sum()
            if not (s > 0 and math.isfinite(s)):
                return _identity()
            w = k / s
            w.flags.writeable = False
            fp = Footprint(w, "spans" if w.shape[0] > 1 else "identity", None, c, self.name)
            _FOOTPRINTS.put(key, fp)
        return fp

    def reach(self, coc) -> int:
        """Pixels a kernel weight or a ray tap of this aperture may lie from its centre at
        radius ``coc``: ``ceil(support * |c|) + 1`` (0 in focus)."""
        c = abs(float(coc))
        return 0 if c == 0 else int(math.ceil(c * self.support)) + 1

    def ray_samples(self, n: int):
        """:meth:`samples`, checked: an ``(m, 2)`` array of finite points within ``support`` and
        ``m`` finite non-negative weights summing to 1."""
        s, w = self.samples(n)
        s = np.asarray(s, dtype=np.float64)
        w = np.asarray(w, dtype=np.float64)
        if s.ndim != 2 or s.shape[1] != 2 or w.shape != (s.shape[0],) or s.shape[0] == 0:
            raise ValueError(f"aperture {self.name!r}: samples({n}) must return (m, 2) points and m weights, "
                             f"got shapes {s.shape} and {w.shape}")
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(w)) and w.min() >= 0):
            raise ValueError(f"aperture {self.name!r}: samples({n}) returned non-finite points or negative weights")
        far = float(np.sqrt((s * s).sum(axis=1)).max())
        if far > self.support * (1 + 1e-9):
            raise ValueError(f"aperture {self.name!r}: a sample lies at |s| = {far:.6g}, beyond its declared "
                             f"support {self.support!r}; set support >= {far:.6g}")
        if abs(w.sum() - 1.0) > 1e-9:
            raise ValueError(f"aperture {self.name!r}: samples({n}) weights sum to {w.sum()!r}, not 1")
        return s, w

    def ray_footprint(self, coc) -> Footprint:
        """The kernel the ray model (bilinear taps) converges to for one plane.

        It is the aperture smoothed by a bilinear tent; ``auto`` convolves with it outside its
        ray tiles so the two regions meet without a seam.  Apertures without an exact form
        return :meth:`footprint`."""
        return self.footprint(coc)

    def kernel(self, radius) -> np.ndarray:
        """The normalised float64 kernel at radius ``|radius|`` (sums to 1)."""
        return self.footprint(radius).weights

    def samples(self, n: int):
        """``n``-ish aperture points ``s`` (shape ``(m, 2)``, x then y) and weights summing to 1."""
        raise NotImplementedError

    def key(self):
        return (self.name,)

    def __repr__(self):
        return f"{type(self).__name__}()"


def _vogel(n: int, radius: float = 1.0, rotation: float = 0.0):
    i = np.arange(n, dtype=np.float64)
    rho = radius * np.sqrt((i + 0.5) / n)
    th = i * GOLDEN_ANGLE + rotation
    return np.stack([rho * np.cos(th), rho * np.sin(th)], axis=1)


# --- disk --------------------------------------------------------------------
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


class Disk(Aperture):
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

    def __init__(self, *, sample_rotation: float = 0.0):
        #: turns the ray model's sample spiral (not the aperture): two renders with different
        #: rotations have independent sampling errors (a reference should not share the spiral)
        self.sample_rotation = finite_real("sample_rotation", sample_rotation)

    def key(self):
        return (self.name, self.sample_rotation)

    def _footprint(self, c):
        cov = disk_coverage(c)
        if not cov.sum() > 0:  # r**2 underflows (|c| < ~1e-160): the r -> 0 limit, without 0/0
            return _identity()
        w = cov / cov.sum()
        return Footprint(w, "spans" if w.shape[0] > 1 else "identity", None, c, self.name)

    def samples(self, n):
        n = positive_int("samples", n)
        return _vogel(n, rotation=self.sample_rotation), np.full(n, 1.0 / n)

    def ray_footprint(self, coc) -> Footprint:
        return self._exact_ray_footprint(coc, disk_ray_coverage)


# --- Gaussian ------------------------------------------------------------------
def _gauss1d(sigma: float) -> np.ndarray:
    h = int(math.ceil(3.0 * sigma))
    if h == 0:
        return np.ones(1)
    i = np.arange(-h, h + 1, dtype=np.float64)
    z = 1.0 / (sigma * math.sqrt(2.0))
    erf = np.vectorize(math.erf)
    g = 0.5 * (erf((i + 0.5) * z) - erf((i - 0.5) * z))
    return g / g.sum()


class Gaussian(Aperture):
    """Gaussian aperture: ``sigma = |c| / 2`` (per-axis standard deviation of the
    uniform disk of radius ``|c|``), truncated at ``3 sigma``.

    The kernel is the exact pixel integral of the Gaussian, separable, each
    1-D factor normalised in float64.

    Examples
    --------
    >>> k = Gaussian().kernel(2.0)
    >>> k.shape, round(float(k.sum()), 15)
    ((7, 7), 1.0)
    """

    name = "gaussian"
    support = 1.5

    def __init__(self, *, sample_rotation: float = 0.0):
        self.sample_rotation = finite_real("sample_rotation", sample_rotation)

    def key(self):
        return (self.name, self.sample_rotation)

    def _footprint(self, c):
        g = _gauss1d(abs(c) / 2.0)
        w = np.outer(g, g)
        return Footprint(w, "separable" if g.size > 1 else "identity", g, c, self.name)

    def samples(self, n):
        n = positive_int("samples", n)
        s = _vogel(n, radius=self.support, rotation=self.sample_rotation)
        w = np.exp(-np.sum(s * s, axis=1) / (2 * 0.25))
        return s, w / w.sum()


# --- polygon ---------------------------------------------------------------------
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


class Polygon(Aperture):
    """Regular ``blades``-sided aperture inscribed in the unit circle.

    ``rotation`` (radians) turns the first vertex from the +x axis towards +y
    (image y points down).  Coverage is the exact area of each pixel inside
    the polygon (polygon clipping), normalised in float64.

    Examples
    --------
    >>> k = Polygon(6).kernel(4.0)
    >>> k.shape, round(float(k.sum()), 15)
    ((9, 9), 1.0)
    """

    name = "polygon"

    def __init__(self, blades: int = 6, rotation: float = 0.0, *, sample_rotation: float = 0.0):
        if isinstance(blades, bool) or not isinstance(blades, (int, np.integer)) or blades < 3:
            raise ValueError(f"blades must be an integer >= 3, got {blades!r}")
        self.blades = int(blades)
        self.rotation = finite_real("rotation", rotation)
        self.sample_rotation = finite_real("sample_rotation", sample_rotation)

    def key(self):
        return (self.name, self.blades, self.rotation, self.sample_rotation)

    def __repr__(self):
        return f"Polygon(blades={self.blades}, rotation={self.rotation!r})"

    def vertices(self, scale=1.0):
        t = self.rotation + 2 * math.pi * np.arange(self.blades) / self.blades
        return scale * np.stack([np.cos(t), np.sin(t)], axis=1)

    def _footprint(self, c):
        verts = self.vertices(c)  # a ray x + c s: gather footprint scaled by signed c
        half = int(math.floor(abs(c) + 0.5))
        d = np.arange(-half, half + 1, dtype=np.float64)
        X, Y = np.meshgrid(d, d)
        X, Y = X.ravel(), Y.ravel()
        P = X.size
        # start from the polygon itself for every pixel and clip it by the pixel box
        px = np.tile(verts[:, 0], (P, 1))
        py = np.tile(verts[:, 1], (P, 1))
        cnt = np.full(P, self.blades, dtype=np.int64)
        for (a, b, cc) in ((1.0, 0.0, X + 0.5), (-1.0, 0.0, -(X - 0.5)),
                           (0.0, 1.0, Y + 0.5), (0.0, -1.0, -(Y - 0.5))):
            px, py, cnt = _clip_halfplane(px, py, cnt, a, b, cc)
        area = _shoelace(px, py, cnt).reshape(2 * half + 1, 2 * half + 1)
        # exact 0 / 1 for pixels wholly outside / inside (keeps the span structure exact)
        n = np.stack([np.cos(self.rotation + math.pi * (2 * np.arange(self.blades) + 1) / self.blades),
                      np.sin(self.rotation + math.pi * (2 * np.arange(self.blades) + 1) / self.blades)], 1)
        if c < 0:
            n = -n
        apo = abs(c) * math.cos(math.pi / self.blades)
        Xg, Yg = np.meshgrid(d, d)
        corners = [(-0.5, -0.5), (-0.5, 0.5), (0.5, -0.5), (0.5, 0.5)]
        inside = np.ones_like(area, dtype=bool)
        for (ox, oy) in corners:
            proj = (Xg + ox)[..., None] * n[:, 0] + (Yg + oy)[..., None] * n[:, 1]
            inside &= np.all(proj <= apo, axis=-1)
        area = np.where(inside, 1.0, np.clip(area, 0.0, 1.0))
        area[area < 1e-15] = 0.0
        if not area.sum() > 0:  # a polygon far inside one pixel: the r -> 0 limit, without 0/0
            return _identity()
        w = area / area.sum()
        return Footprint(w, "spans" if w.shape[0] > 1 else "identity", None, c, self.name)

    def samples(self, n):
        n = positive_int("samples", n)
        frac = self.blades * math.sin(2 * math.pi / self.blades) / (2 * math.pi)
        m = int(math.ceil(n / frac)) + 8
        s = _vogel(m, rotation=self.sample_rotation)
        verts = self.vertices()
        inside = np.ones(m, dtype=bool)
        for i in range(self.blades):
            a, b = verts[i], verts[(i + 1) % self.blades]
            cross = (b[0] - a[0]) * (s[:, 1] - a[1]) - (b[1] - a[1]) * (s[:, 0] - a[0])
            inside &= cross >= 0
        s = s[inside]
        return s, np.full(len(s), 1.0 / len(s))


# --- image ---------------------------------------------------------------------
#: file extensions :func:`get_aperture` reads as an :class:`ImageAperture`
IMAGE_EXTENSIONS = (".png", ".exr", ".tif", ".tiff", ".jpg", ".jpeg")
#: Rec. 709 luminance of linear RGB
_LUMA = (0.2126, 0.7152, 0.0722)
_IMAGE_FILES = LRU(8)  # ImageApertures read from files, by (path, mtime, size)


def _tent_integral(t):
    """``int_{-inf}^t max(0, 1 - |u|) du``."""
    t = np.clip(t, -1.0, 1.0)
    return np.where(t < 0, 0.5 * (t + 1.0) ** 2, 1.0 - 0.5 * (1.0 - t) ** 2)


def _axis_weights(edges, ray):
    """Share of each image pixel's mass (columns, between ``edges``) that kernel pixel ``d``
    receives: area coverage of ``[d - 1/2, d + 1/2]`` (``ray=False``) or the bilinear tent
    around ``d`` (``ray=True``).  Returns ``(A (2h+1, n), h, lo, hi, full)``: per kernel pixel the
    image pixels it touches (``lo..hi``) and whether its window lies inside the edges."""
    reach = 1.0 if ray else 0.5
    far = float(max(abs(edges[0]), abs(edges[-1])))
    h = max(int(math.ceil(far + reach)) - 1, 0)
    d = np.arange(-h, h + 1, dtype=np.float64)[:, None]
    e0, e1 = edges[None, :-1], edges[None, 1:]
    if ray:
        a = (_tent_integral(e1 - d) - _tent_integral(e0 - d)) / (e1 - e0)
    else:
        a = np.maximum(np.minimum(d + 0.5, e1) - np.maximum(d - 0.5, e0), 0.0) / (e1 - e0)
    touch = a > 0
    lo = np.where(touch.any(axis=1), touch.argmax(axis=1), 0)
    hi = np.where(touch.any(axis=1), touch.shape[1] - 1 - touch[:, ::-1].argmax(axis=1), -1)
    dd = d[:, 0]
    full = (dd - reach >= edges[0]) & (dd + reach <= edges[-1])
    return a, h, lo, hi, full


def _range_extrema(w, lo_x, hi_x, lo_y, hi_y):
    """Min and max of ``w`` over the box ``lo_y..hi_y x lo_x..hi_x`` of every kernel pixel."""
    H = w.shape[0]
    cmin = np.empty((H, lo_x.size))
    cmax = np.empty((H, lo_x.size))
    for k, (a, b) in enumerate(zip(lo_x.tolist(), hi_x.tolist())):
        if b < a:
            cmin[:, k], cmax[:, k] = 1.0, 0.0  # touches nothing: never uniform
        else:
            cmin[:, k] = w[:, a:b + 1].min(axis=1)
            cmax[:, k] = w[:, a:b + 1].max(axis=1)
    kmin = np.empty((lo_y.size, lo_x.size))
    kmax = np.empty((lo_y.size, lo_x.size))
    for k, (a, b) in enumerate(zip(lo_y.tolist(), hi_y.tolist())):
        if b < a:
            kmin[k], kmax[k] = 1.0, 0.0
        else:
            kmin[k] = cmin[a:b + 1].min(axis=0)
            kmax[k] = cmax[a:b + 1].max(axis=0)
    return kmin, kmax


def _as_grey(image, label):
    """A 2-D float64 array of an aperture image: greyscale as it is, colour as luminance (with a
    warning), a 4-channel image's colour (its alpha where the colour is all zero)."""
    a = np.asarray(image)
    if a.dtype == np.bool_ or np.issubdtype(a.dtype, np.integer):
        raise TypeError(f"{label}: image has dtype {a.dtype}; pass linear float data, or a file path "
                        "(8/16-bit files are linearised when read)")
    if not np.issubdtype(a.dtype, np.floating):
        raise TypeError(f"{label}: image has unsupported dtype {a.dtype}; use float16, float32 or float64")
    a = a.astype(np.float64)
    if a.ndim == 3 and a.shape[2] in (1, 2):
        a = a[..., 0]
    elif a.ndim == 3 and a.shape[2] in (3, 4):
        rgb = a[..., :3]
        if not np.any(rgb) and a.shape[2] == 4:
            a = a[..., 3]
        elif np.array_equal(rgb[..., 0], rgb[..., 1]) and np.array_equal(rgb[..., 0], rgb[..., 2]):
            a = rgb[..., 0]
        else:
            warnings.warn(f"{label}: a colour image; its luminance (Rec. 709) is the aperture", RuntimeWarning,
                          stacklevel=4)
            a = rgb @ np.asarray(_LUMA)
    if a.ndim != 2 or a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"{label}: image must have shape (H, W) or (H, W, C) with C <= 4, got {np.shape(image)}")
    bad = ~np.isfinite(a)
    if bad.any():
        raise ValueError(f"{label}: image has {int(bad.sum())} non-finite (NaN/Inf) pixel(s)")
    if a.min() < 0:
        raise ValueError(f"{label}: image has {int((a < 0).sum())} negative pixel(s) (min {float(a.min())!r}); "
                         "an aperture is non-negative")
    if not a.max() > 0:
        raise ValueError(f"{label}: image is all zero: no aperture to take")
    return a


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


def polygon_ray_coverage(vertices) -> np.ndarray:
    """A uniform polygon (``vertices`` ``(n, 2)`` in pixels, x then y, about the centre)
    convolved with the bilinear tent, sampled at pixel centres: what rays with bilinear taps
    converge to, exactly (the polygon's :func:`disk_ray_coverage`).  Returns ``(2 h + 1)^2``
    weights, ``h = floor(max |v| + 1)``, summing to the polygon's area."""
    v = np.asarray(vertices, dtype=np.float64)
    h = int(math.floor(float(np.abs(v).max()) + 1.0))
    cells = np.arange(-h, h, dtype=np.int64)
    I, J = (a.ravel() for a in np.meshgrid(cells, cells))
    k = np.zeros((2 * h + 1, 2 * h + 1))
    _splat_cells(k, h, np.tile(v[:, 0], (I.size, 1)), np.tile(v[:, 1], (I.size, 1)),
                 np.full(I.size, len(v), dtype=np.int64), I, J, np.ones(I.size))
    # the shoelace sign follows the vertex order: a clockwise polygon integrates negative
    return np.maximum(k if k.sum() >= 0 else -k, 0.0)


class ImageAperture(Aperture):
    """An aperture from an image: a photographed out-of-focus point light, an oval, any shape.

    ``image`` is a path (read through :mod:`defocus_cl.io`: linear light) or an array
    ``(H, W)`` / ``(H, W, C)``; a colour image is taken as its luminance, with a warning.  The
    shape is centred on its centroid and normalised; ``radius`` image pixels map to the layer's
    blur radius ``|c|`` (default: half the image's larger side, so a shape drawn to touch the
    frame has radius ``|c|``; ``"moment"``: the radius of the disk with the same second moment).
    The kernel at ``c`` is the area coverage of the scaled image (each image pixel a uniform
    square; in a two-level image -- a uniform, antialiased shape -- each rim pixel the part of its
    square behind a straight edge across the local gradient, which covers the pixel's value),
    point-reflected (rotated 180 degrees) for ``c < 0`` as the thin lens does;
    pixels that see only one image value get exactly that weight, so a shape whose kernel rows
    are single spans convolves in O(r) per pixel.  The ray model draws its samples from the
    image (low-discrepancy points weighted by the image; in a two-level image a rim pixel's
    covered part at the top value), and :meth:`ray_footprint` is exactly what they converge to
    (the same squares and cut rim pixels integrated against the bilinear tent).

    Examples
    --------
    >>> import numpy as np
    >>> img = np.zeros((9, 9)); img[2:7, 2:7] = 1.0          # a square aperture
    >>> k = ImageAperture(img, radius=2.5).kernel(2.5)
    >>> k.shape, round(float(k.sum()), 15), bool(np.all(k == k[2, 2]))
    ((5, 5), 1.0, True)
    """

    name = "image"
    ray_footprint_exact = True

    def __init__(self, image, *, radius=None, name=None, sample_rotation: float = 0.0):
        self.path = None
        if isinstance(image, (str, os.PathLike)):
            self.path = os.fspath(image)
            from . import io as dio  # only an image file needs it (OpenImageIO is imported there, lazily)
            image = dio.read_image(self.path)
        label = f"aperture image {self.path!r}" if self.path else "aperture image"
        if name is not None:
            self.name = str(name)
        elif self.path:
            self.name = os.path.basename(self.path)
        grey = _as_grey(image, label)
        self.sample_rotation = finite_real("sample_rotation", sample_rotation)
        Hf, Wf = grey.shape
        total = grey.sum()
        ys, xs = np.arange(Hf) + 0.5, np.arange(Wf) + 0.5
        cy = float((grey.sum(axis=1) * ys).sum() / total)
        cx = float((grey.sum(axis=0) * xs).sum() / total)
        rows, cols = np.nonzero(grey.any(axis=1))[0], np.nonzero(grey.any(axis=0))[0]
        y0, y1, x0, x1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
        w = grey[y0:y1, x0:x1] / total
        if radius is None:
            R = max(Hf, Wf) / 2.0
        elif isinstance(radius, str) and radius == "moment":
            X, Y = np.meshgrid(xs[x0:x1] - cx, ys[y0:y1] - cy)
            R = math.sqrt(2.0 * float((w * (X * X + Y * Y)).sum()))
            if not R > 0:
                raise ValueError(f"{label}: radius='moment' of a one-pixel shape is 0; give radius= in pixels")
        else:
            R = finite_real("radius", radius)
            if R <= 0:
                raise ValueError(f"{label}: radius must be > 0 image pixels (or 'moment'), got {radius!r}")
        self.radius = float(R)
        #: image pixel edges in units of the radius, from the centroid
        self._ex = (np.arange(x0, x1 + 1, dtype=np.float64) - cx) / R
        self._ey = (np.arange(y0, y1 + 1, dtype=np.float64) - cy) / R
        w = np.ascontiguousarray(w)
        w.flags.writeable = False
        self._w = w
        #: rim pixels of a two-level shape, each cut by its straight edge (area coverage only)
        self._rim = _rim_polygons(w)
        if self._rim is not None:
            inner = w.copy()
            inner[self._rim[0], self._rim[1]] = 0.0
            self._rim_mass = w[self._rim[0], self._rim[1]]
            self._w_inner = inner
        ny, nx = np.nonzero(w)
        fx = np.maximum(np.abs(self._ex[nx]), np.abs(self._ex[nx + 1]))
        fy = np.maximum(np.abs(self._ey[ny]), np.abs(self._ey[ny + 1]))
        self.support = float(np.sqrt(fx * fx + fy * fy).max()) * (1 + 1e-12)
        self._digest = hashlib.blake2b(w.tobytes() + np.asarray([cx, cy, R]).tobytes() + str(w.shape).encode(),
                                       digest_size=16).hexdigest()

    def key(self):
        return (self.name, self._digest, self.sample_rotation)

    def __repr__(self):
        what = repr(self.path) if self.path else f"<{self._w.shape[1]}x{self._w.shape[0]} array>"
        return f"ImageAperture({what}, radius={self.radius!r})"

    @property
    def weights(self) -> np.ndarray:
        """The image's normalised weights over its non-zero bounding box (read-only)."""
        return self._w

    def _kernel(self, c, ray):
        sgn = 1.0 if c > 0 else -1.0
        s = abs(c)
        rim = self._rim
        w, ex, ey = self._w, self._ex * s, self._ey * s
        spread = w if rim is None else self._w_inner
        if sgn < 0:  # point reflection: the image rotated by 180 degrees
            w, ex, ey, spread = w[::-1, ::-1], -ex[::-1], -ey[::-1], spread[::-1, ::-1]
        ax, hx, lox, hix, fullx = _axis_weights(ex, ray)
        ay, hy, loy, hiy, fully = _axis_weights(ey, ray)
        h = max(hx, hy)
        k = np.zeros((2 * h + 1, 2 * h + 1))
        k[h - hy:h + hy + 1, h - hx:h + hx + 1] = ay @ spread @ ax.T
        if rim is not None:  # rim pixels: their covered part, not their whole square
            R = self.radius
            x0, y0 = self._ex[0], self._ey[0]
            (_splat_rim if ray else _scatter_rim)(k, h, rim, self._rim_mass, lambda u: sgn * s * (x0 + u / R),
                                                  lambda v: sgn * s * (y0 + v / R))
        # a kernel pixel that sees one image value v (and no rim pixel's edge) gets exactly
        # v / (pixel area), so that equal weights stay equal (the span structure of a uniform
        # shape is exact)
        kmin, kmax = _range_extrema(w, lox, hix, loy, hiy)
        area = (ex[1] - ex[0]) * (ey[1] - ey[0])
        uniform = (kmin == kmax) & fully[:, None] & fullx[None, :]
        if rim is not None:
            edge = np.zeros(w.shape)
            edge[rim[0], rim[1]] = 1.0
            if sgn < 0:
                edge = edge[::-1, ::-1]
            uniform &= _range_extrema(edge, lox, hix, loy, hiy)[1] == 0
        sub = k[h - hy:h + hy + 1, h - hx:h + hx + 1]
        sub[uniform] = kmax[uniform] / area
        # a pixel covered to rounding (the sum of its parts) is full: it joins its row's span
        full = self._w.max() / area
        k[k >= full * (1.0 - 1e-9)] = full
        k[k < 1e-300] = 0.0
        return k

    def _footprint(self, c):
        k = self._kernel(c, ray=False)
        if not k.sum() > 0:
            return _identity()
        w = k / k.sum()
        return Footprint(w, "spans" if w.shape[0] > 1 else "identity", None, c, self.name)

    def ray_footprint(self, coc) -> Footprint:
        return self._exact_ray_footprint(coc, lambda c: self._kernel(c, ray=True))

    def samples(self, n):
        """Points of a low-discrepancy (R2) sequence over the shape's bounding box, each
        weighted by the image value under it (in a two-level image, a rim pixel's covered part
        weighs the top value and the rest 0, as in the kernels); points of weight 0 are dropped."""
        n = positive_int("samples", n)
        w = self._w
        fill = np.count_nonzero(w) / w.size
        m = int(math.ceil(n / fill)) + 8
        g = 1.32471795724474602596  # the plastic number
        i = np.arange(1, m + 1, dtype=np.float64)
        off = (self.sample_rotation / (2 * math.pi)) % 1.0
        u = (0.5 + off + i / g) % 1.0
        v = (0.5 + off + i / (g * g)) % 1.0
        H, W = w.shape
        px = np.minimum((u * W).astype(np.int64), W - 1)
        py = np.minimum((v * H).astype(np.int64), H - 1)
        x = self._ex[0] + u * (self._ex[-1] - self._ex[0])
        y = self._ey[0] + v * (self._ey[-1] - self._ey[0])
        wt = w[py, px]
        if self._rim is not None:  # a rim pixel of a two-level shape: its covered part, at the top value
            iy, ix, _, _, _, (nx, ny, off) = self._rim
            at = np.full(w.shape, -1, dtype=np.int64)
            at[iy, ix] = np.arange(iy.size)
            q = at[py, px]
            on = q >= 0
            qq = q[on]
            inside = nx[qq] * (u[on] * W) + ny[qq] * (v[on] * H) <= off[qq]
            wt[on] = np.where(inside, w.max(), 0.0)
        keep = wt > 0
        s = np.stack([x[keep], y[keep]], axis=1)
        wt = wt[keep]
        return s, wt / wt.sum()


def _image_aperture(path: str) -> ImageAperture:
    """An :class:`ImageAperture` of ``path``, read once per file version."""
    st = os.stat(path)
    key = (os.path.abspath(path), st.st_mtime_ns, st.st_size)
    ap = _IMAGE_FILES.get(key)
    if ap is None:
        ap = ImageAperture(path)
        _IMAGE_FILES.put(key, ap)
    return ap


def is_image_path(name) -> bool:
    """Whether an aperture name is an image file (``image:PATH``, or a name ending in one of
    :data:`IMAGE_EXTENSIONS`) rather than a built-in aperture."""
    return isinstance(name, str) and (name.startswith("image:")
                                      or os.path.splitext(name)[1].lower() in IMAGE_EXTENSIONS)


APERTURES = {"disk": Disk, "gaussian": Gaussian, "polygon": Polygon}


def get_aperture(aperture) -> Aperture:
    """Resolve ``"disk"``, ``"gaussian"``, ``"polygon"`` / ``"polygon:N"``, an image file
    (``"bokeh.png"`` or ``"image:PATH"``: an :class:`ImageAperture`) or an :class:`Aperture`."""
    if isinstance(aperture, Aperture):
        return aperture
    if is_image_path(aperture) and aperture.partition(":")[0] not in APERTURES:
        path = aperture[len("image:"):] if aperture.startswith("image:") else aperture
        if not os.path.isfile(path):
            raise ValueError(f"aperture image {path!r}: no such file")
        return _image_aperture(path)
    if isinstance(aperture, str):
        name, _, arg = aperture.partition(":")
        if name in APERTURES:
            if arg:
                if name != "polygon":
                    raise ValueError(f"aperture {aperture!r}: only 'polygon:N' takes a parameter")
                try:
                    return Polygon(int(arg))
                except ValueError:
                    raise ValueError(f"aperture {aperture!r}: 'polygon:N' needs an integer N >= 3") from None
            return APERTURES[name]()
    raise ValueError(f"aperture must be one of {sorted(APERTURES)} (or 'polygon:N', an image file, or an Aperture), "
                     f"got {aperture!r}")
