"""The convolution models under a lens field (docs/design.md §8): a kernel that varies over the
frame.  A disk under a tilt or vignetting (squeezed or not) takes its own kernel at every pixel
(:class:`PixelKernel`, :mod:`defocus_cl.lens_kernel`); every other aperture's is approximated by
tiles of constant kernel blended across their edges (:class:`Tiling`).

Knots sit on a grid over the whole frame, the first and last on its edge pixels, ``T`` pixels
apart (per axis, ``T`` chosen per layer).  Knot ``(i, j)`` holds the exact kernel at its
position; pixel ``x`` takes the bilinear blend of the four knots around it,
``sum_ij tent_i(X) tent_j(Y) (K_ij * P)(x)``: no seam, and each pixel's kernel is the
bilinear interpolation of the exact kernels.  The grid is the frame's, not a pass's, so a
render in passes equals the one-pass render.

``T`` is the largest spacing whose interpolation error, measured as the L1 distance between
the blend of a cell's four corner kernels and the exact kernel at its centre (where it is
largest), stays within :data:`FIELD_TOLERANCE` at the layer's worst corner: each output
pixel then errs by at most that share of the largest value the kernel covers.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from .. import lens_kernel
from ..aperture import Aperture, Footprint
from ..aperture.disk import Disk
from ..lens import LensField, vignette_footprint, window_terms
from .classify import footprint_for

__all__ = ["FIELD_TOLERANCE", "PIXEL_K", "PIXEL_K_RAY", "PixelKernel", "Tiling", "tiling", "kernel_at"]

#: the kernel's L1 interpolation error a tiling may leave (see the module docs): a pixel then errs
#: by at most this share of the largest value its kernel covers, which for images in [0, 1] is
#: 45 dB (10^(-45/20)) at every pixel, the issue's bound on what the tiles may add
FIELD_TOLERANCE = 10 ** (-45 / 20)
#: no finer grid than this (pixels between knots; the plan prints the bound it reached)
MIN_SPACING = 8
#: a tilt's levels are blended in blocks of this many pixels (each block needs the few radii
#: its pixels span, not all of the layer's)
LEVEL_BLOCK = 64
#: no two levels closer than this (pixels of radius)
MIN_LEVEL_STEP = 1e-3


#: the sub-row rule of a :class:`PixelKernel`, the area-coverage kernel's and the ray kernel's
#: (``auto``'s; calibrated: :data:`defocus_cl.lens_kernel.RULE_K`, ``RULE_K_RAY``)
PIXEL_K = lens_kernel.RULE_K
PIXEL_K_RAY = lens_kernel.RULE_K_RAY
PIXEL_M_MAX = lens_kernel.RULE_M_MAX


def _per_pixel(field, ap) -> bool:
    """Whether a layer's kernel is the per-pixel disk kernel: a disk (any squeeze) under a tilt
    or vignetting."""
    return (field.vignetting > 0.0 or field.tilted) and type(ap) is Disk


def kernel_at(field: LensField, ap: Aperture, model: str, c: float, X: float, Y: float) -> Footprint:
    """The exact kernel a model convolves layer ``c`` with at frame pixel ``(X, Y)``: the
    aperture at ``c(x)``, seen through the vignetting disk there.  A disk's is the area (or, for
    ``auto``, the tent-smoothed) integral over the two regions' intersection, converged
    (:func:`defocus_cl.lens_kernel.exact_weights`); other apertures' taps are weighted by the
    share of each tap inside the vignetting disk."""
    cx, shift = field.at(c, X, Y)
    fp = footprint_for(ap, model, cx)
    if field.vignetting and fp.kind != "identity":
        if _per_pixel(field, ap):
            w = lens_kernel.exact_weights(cx, shift, ap.support, ap.squeeze, ray=model == "auto")
            return Footprint(w, "spans", None, cx, fp.aperture + "+vignetting")
        fp = vignette_footprint(fp, cx, shift, ap.support, ray=model == "auto")
    return fp


@dataclasses.dataclass(frozen=True)
class PixelKernel:
    """A layer whose kernel is computed at every pixel (:mod:`defocus_cl.lens_kernel`): the
    field, the aperture (a disk), the model, the layer's base ``c``, the sub-row rule's ``K``,
    and the ``probes`` ``(c, shift)`` where :attr:`bound` measures the kernel's L1 error
    against the converged kernel (on first use: a render does not need it, its plan's text
    does)."""

    field: LensField
    ap: Aperture
    model: str
    coc: float
    K: float
    probes: tuple = ()
    #: every pixel of the layer's work within its own pixel's kernel (nothing to convolve)
    identity: bool = False
    m_max: int = PIXEL_M_MAX
    #: the level blend (a tilt about both axes, no vignetting; :func:`radius_levels`): the
    #: levels of ``|c|``, each interval's flag, and the blend's largest measured L1 error
    radius_levels: tuple = ()
    level_flags: tuple = ()
    level_error: float = 0.0

    constant = False
    levels = None

    @functools.cached_property
    def bound(self) -> float:
        """The rule's largest L1 kernel error at the probes (0 for an identity layer)."""
        if self.identity or not self.probes:
            return 0.0
        vig = self.field.vignetting > 0.0
        return max(lens_kernel.kernel_error(cc, o, self.ap.support, float(self.ap.squeeze), self.model == "auto",
                                            self.K, self.m_max, vignetting=vig) for cc, o in self.probes)

    def describe(self) -> str:
        spec = self.spec((0, 0, 0, 0), "zero")
        shared = (", one kernel per row (computed once a row)" if spec.row_shared else
                  ", one kernel per column (computed once a column)" if spec.column_shared else "")
        if self.radius_levels:
            L = self.radius_levels
            shared = (f", blended in |c| between {len(L)} levels from {L[0]:.3g} to {L[-1]:.3g} px "
                      f"(L1 error <= {self.level_error:.2g} at their quarter points, plus the levels' own rule's "
                      f"calibrated {lens_kernel.LEVEL_RULE_ERROR[self.model == 'auto']:.2g})")
            if not all(self.level_flags):
                shared += f", {sum(1 for f in self.level_flags if not f)} intervals by each pixel's own kernel"
        return (f"lens field: per-pixel disk kernel{shared}, sub-rows m with m^1.5 r >= {self.K:g} "
                f"(m <= {self.m_max}), kernel L1 error <= {self.bound:.2g} at its probes")

    def identity_mask(self, region):
        return None

    def spec(self, window, boundary) -> lens_kernel.FieldDisk:
        """The device kernel's terms over ``window`` (frame coordinates ``(y0, y1, x0, x1)``)."""
        ramp0, gx, gy, o0x, o0y, kv = window_terms(self.field, (0, 0))
        return lens_kernel.FieldDisk(self.coc + ramp0, gx, gy, o0x, o0y, kv, float(self.ap.support),
                                     float(self.ap.squeeze), self.field.vignetting > 0.0, self.K, self.m_max,
                                     self.model == "auto", boundary == "epc", int(window[2]), int(window[0]),
                                     self.radius_levels, self.level_flags,
                                     lens_kernel.LEVEL_K if self.radius_levels else 0.0)


def _pixel_kernel(field, ap, model, c, box):
    """The per-pixel kernel of a layer of base ``c`` over ``box``, its rule's L1 error measured
    at probes: the box's corners and centre (their own ``c`` and shift), and each radius of the
    box's range where the rule steps to fewer sub-rows (``m^1.5 r = K``, where its error is
    largest) with the box's largest shift.  The probes sample the error, which varies from pixel
    to pixel; the calibration (:data:`PIXEL_K`, :data:`PIXEL_K_RAY`) bounds it over the whole range."""
    y0, y1, x0, x1 = box
    pts = [(float(x), float(y)) for x in (x0, x1 - 1) for y in (y0, y1 - 1)] + [((x0 + x1 - 1) / 2, (y0 + y1 - 1) / 2)]
    lo, hi = field.coc_range(c, box)
    shifts = [field.shift(X, Y) for X, Y in pts]
    far = max(shifts, key=lambda o: math.hypot(*o))
    rlo = 0.0 if lo <= 0.0 <= hi else min(abs(lo), abs(hi))
    rhi = max(abs(lo), abs(hi))
    ray = model == "auto"
    s = float(ap.squeeze)
    if (rhi < lens_kernel.RAY_IDENTITY) if ray else rhi * max(1.0, s) <= 0.5:
        return PixelKernel(field, ap, model, c, PIXEL_K, (), True)
    K = PIXEL_K_RAY if ray else PIXEL_K
    probes = [(c + float(field.ramp(X, Y)), o) for (X, Y), o in zip(pts, shifts)]
    m = 1
    while m <= PIXEL_M_MAX:
        r = K / m ** 1.5 / min(1.0, s)
        if rlo <= r <= rhi and r > 0.5 / max(1.0, s):
            probes.append((math.copysign(r * (1 + 1e-6), hi if abs(hi) >= abs(lo) else lo), far))
        m *= 2
    levels, flags, err = (), (), 0.0
    _, gx, gy, _, _, _ = window_terms(field, (0, 0))
    if not field.vignetting and gx != 0.0 and gy != 0.0 and rhi * max(1.0, s, 1.0 / s) <= LEVEL_MAX_RADIUS[ray]:
        found = radius_levels(rlo, rhi, abs(gx) * lens_kernel.SEGMENT, float(ap.support), s, ray,
                              FIELD_TOLERANCE - lens_kernel.LEVEL_RULE_ERROR[ray])
        if found is not None:
            levels, flags, err = found
    return PixelKernel(field, ap, model, c, K, tuple((float(cc), (float(o[0]), float(o[1])))
                                                    for cc, o in probes if abs(cc) > 0.0),
                       radius_levels=levels, level_flags=flags, level_error=err)


#: the level blend's largest radius (times the squeeze's larger axis ratio): within the radii the
#: kernel table serves (|c| to 50 for the area kernels, 30 for the ray kernel,
#: tests/test_lens_kernel.py), so that every level is on the table
LEVEL_MAX_RADIUS = {False: 40.0, True: 25.0}
#: the most levels a layer takes (more: each pixel's own kernel)
MAX_LEVELS = 256


@functools.lru_cache(maxsize=4096)
def _level_kernel(r, R, s, ray):
    """The normalised kernel of one level (the levels' own rule, ``LEVEL_K``), the identity within
    its own pixel (ray: below ``RAY_IDENTITY``) as the device has it."""
    if lens_kernel.identity(r, s, ray):
        return np.ones((1, 1))
    w = lens_kernel.weights(r, (0.0, 0.0), R, s, ray=ray, K=lens_kernel.LEVEL_K, vignetting=False)
    return w / w.sum()


@functools.lru_cache(maxsize=256)
def radius_levels(rlo, rhi, step, R, s, ray, budget):
    """Levels of ``|c|`` over ``[rlo, rhi]`` for the level blend, ``(levels, flags, error)``, or
    None past :data:`MAX_LEVELS`.  An interval is halved while the tent blend of its ends' kernels
    errs by more than ``budget`` (L1, at its quarter points) from the kernel there, down to
    ``step`` (a 16-pixel segment's span of ``|c|``, so that a segment's pixels blend at most three
    levels); an interval still over it is flagged 0 (its pixels take their own kernel), and where
    none is within it, None.  The identity's radius is the lowest level where the range reaches it.
    Cached (numbers in, an immutable result out): a layer rendered again plans its levels once."""
    ident = 0.0 if ray else 0.5 / max(1.0, s)
    lo = max(float(rlo), 0.0)
    if lo <= ident:
        lo = ident
    hi = max(float(rhi), lo + step)

    def error(a, b):
        ka, kb = _level_kernel(float(np.float32(a)), R, s, ray), _level_kernel(float(np.float32(b)), R, s, ray)
        e = 0.0
        for t in (0.25, 0.5, 0.75):
            n = max(ka.shape[0], kb.shape[0])
            blend = (1 - t) * lens_kernel.centred(ka, n) + t * lens_kernel.centred(kb, n)
            mid = _level_kernel(float(np.float32(a + t * (b - a))), R, s, ray)
            e = max(e, lens_kernel.l1_distance(blend, mid))
        return e

    found = _halved([lo, hi], error, budget, max(step * 1.001, MIN_LEVEL_STEP), MAX_LEVELS)
    if found is None:
        return None
    out, errs = found
    flags = tuple(1 if e <= budget else 0 for e in errs)
    if not any(flags):
        return None   # no interval within the bound: every pixel's own kernel, without the tables
    levels = tuple(float(np.float32(v)) for v in out)
    return levels, flags, max(e for e in errs if e <= budget)


def _halved(points, error, tolerance, min_step, most=None):
    """``(points, errors)``: the sorted ``points`` with each interval between them halved while
    ``error(a, b)`` exceeds ``tolerance`` and its halves stay at least ``min_step`` wide, and each
    final interval's error; None past ``most`` points (the levels of :func:`radius_levels` and
    of :func:`_levels`)."""
    out, errs = [points[0]], []
    stack = [(a, b) for a, b in zip(points[:-1], points[1:])][::-1]
    while stack:
        a, b = stack.pop()
        e = error(a, b)
        if e > tolerance and (b - a) / 2 >= min_step:
            m = 0.5 * (a + b)
            stack += [(m, b), (a, m)]   # the lower half first
            continue
        out.append(b)
        errs.append(e)
        if most is not None and len(out) > most:
            return None
    return out, errs


def _l1(a: np.ndarray, b: np.ndarray) -> float:
    return lens_kernel.l1_distance(a, b)


def _knots(n_pixels: int, spacing: float) -> np.ndarray:
    if n_pixels <= 1:
        return np.zeros(1)
    n = max(2, int(math.ceil((n_pixels - 1) / spacing)) + 1)
    return np.linspace(0.0, n_pixels - 1.0, n)


@dataclasses.dataclass(frozen=True)
class Tiling:
    """One layer's knot grid: ``xs``/``ys`` frame coordinates, the ``bound`` on the kernel's L1
    interpolation error (measured), and the model and aperture to make the kernels with."""

    field: LensField
    ap: Aperture
    model: str
    coc: float
    xs: np.ndarray
    ys: np.ndarray
    bound: float
    #: a tilt alone: the radii the kernel is interpolated between (in ``c``, not in position);
    #: None: the knot grid ``xs`` x ``ys``
    levels: np.ndarray | None = None
    _kernels: dict = dataclasses.field(default_factory=dict, compare=False, repr=False)

    @property
    def spacing(self):
        return (float(self.xs[1] - self.xs[0]) if self.xs.size > 1 else 0.0,
                float(self.ys[1] - self.ys[0]) if self.ys.size > 1 else 0.0)

    @property
    def constant(self) -> bool:
        if self.levels is not None:
            return self.levels.size == 1
        return self.xs.size == 1 and self.ys.size == 1

    def describe(self) -> str:
        if self.levels is not None:
            return (f"lens field: {self.levels.size} radii from {self.levels[0]:+.3f} to {self.levels[-1]:+.3f} px "
                    f"in {LEVEL_BLOCK} px blocks, kernel L1 error <= {self.bound:.2g}")
        sx, sy = self.spacing
        return (f"lens field: {self.xs.size}x{self.ys.size} knots ({sx:.1f} x {sy:.1f} px apart), "
                f"kernel L1 error <= {self.bound:.2g}")

    def kernel(self, key) -> Footprint:
        """The exact kernel of a cell's ``key`` (made once): knot ``(i, j)``'s, or level ``j``'s."""
        fp = self._kernels.get(key)
        if fp is None:
            if self.levels is not None:
                fp = footprint_for(self.ap, self.model, float(self.levels[key]))
            else:
                i, j = key
                fp = kernel_at(self.field, self.ap, self.model, self.coc, float(self.xs[i]), float(self.ys[j]))
            self._kernels[key] = fp
        return fp

    @property
    def identity_radius(self) -> float:
        """The largest ``|c|`` whose kernel is the identity (the disk's 1/2; 0 for a ray
        kernel), to 1e-6: pixels whose ``c(x)`` lies within it take the layer as it is."""
        r = self._kernels.get("identity")
        if r is None:
            lo, hi = 0.0, 1.0
            if footprint_for(self.ap, self.model, 1e-9).kind != "identity":
                hi = 0.0
            elif footprint_for(self.ap, self.model, hi).kind == "identity":
                lo = hi
            while hi - lo > 1e-6:
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if footprint_for(self.ap, self.model, mid).kind == "identity" else (lo, mid)
            r = self._kernels["identity"] = lo
        return r

    def identity_mask(self, region):
        """Bool over ``region``: the pixels whose exact kernel is the identity (in focus to
        within the aperture's half pixel), or None when there are none.  The blend would mix
        them with their knots' kernels; they take the layer as it is instead, so a surface in
        the tilted plane of focus stays sharp."""
        r = self.identity_radius
        if r <= 0.0 or not self.field.tilted or self.levels is not None:  # levels hold it exactly
            return None
        y0, y1, x0, x1 = region
        lo, hi = self.field.coc_range(self.coc, region)
        if lo > r or hi < -r:
            return None
        X, Y = np.meshgrid(np.arange(x0, x1, dtype=np.float64), np.arange(y0, y1, dtype=np.float64))
        m = np.abs(self.coc + self.field.ramp(X, Y)) <= r
        return m if m.any() else None

    def cells(self, region):
        """Per kernel whose blend weight reaches ``region = (y0, y1, x0, x1)``: ``(key, box,
        weights)``, the pixels it reaches and its weights there: a knot's separable tents
        ``(wx, wy)``, or a level's hat in ``c(x)`` over one block, an ``(h, w)`` plane."""
        y0, y1, x0, x1 = region
        if self.levels is not None:
            yield from self._level_cells(region)
            return
        for j, wy, ya, yb in _axis(self.ys, y0, y1):
            for i, wx, xa, xb in _axis(self.xs, x0, x1):
                yield (i, j), (ya, yb, xa, xb), (wx, wy)

    def _level_cells(self, region):
        y0, y1, x0, x1 = region
        L = self.levels
        B = LEVEL_BLOCK
        for by in range((y0 // B) * B, y1, B):
            for bx in range((x0 // B) * B, x1, B):
                box = (max(by, y0), min(by + B, y1), max(bx, x0), min(bx + B, x1))
                if box[0] >= box[1] or box[2] >= box[3]:
                    continue
                X, Y = np.meshgrid(np.arange(box[2], box[3], dtype=np.float64),
                                   np.arange(box[0], box[1], dtype=np.float64))
                c = np.clip(self.coc + self.field.ramp(X, Y), L[0], L[-1])
                if L.size == 1:
                    yield 0, box, np.ones(c.shape)
                    continue
                k = np.clip(np.searchsorted(L, c, side="right") - 1, 0, L.size - 2)
                t = (c - L[k]) / (L[k + 1] - L[k])
                for j in range(int(k.min()), int(k.max()) + 2):
                    w = np.where(k == j, 1.0 - t, 0.0) + np.where(k == j - 1, t, 0.0)
                    ys, xs = np.nonzero(w > 0)
                    if ys.size == 0:
                        continue
                    sub = (box[0] + int(ys.min()), box[0] + int(ys.max()) + 1,
                           box[2] + int(xs.min()), box[2] + int(xs.max()) + 1)
                    yield j, sub, w[sub[0] - box[0]:sub[1] - box[0], sub[2] - box[2]:sub[3] - box[2]]


def _axis(knots, lo, hi):
    """Per knot: ``(index, weights, start, stop)`` of its tent over the pixels ``lo .. hi - 1``."""
    if knots.size == 1:
        yield 0, np.ones(hi - lo), lo, hi
        return
    T = float(knots[1] - knots[0])
    first = max(0, int(math.floor(lo / T)) - 1)
    last = min(knots.size - 1, int(math.ceil((hi - 1) / T)) + 1)
    for i in range(first, last + 1):
        a = max(lo, int(math.floor(knots[i] - T)) + 1)
        b = min(hi, int(math.ceil(knots[i] + T)))
        if b <= a:
            continue
        w = np.maximum(0.0, 1.0 - np.abs(np.arange(a, b) - knots[i]) / T)
        nz = np.nonzero(w > 0)[0]
        if nz.size == 0:
            continue
        yield i, w[nz[0]:nz[-1] + 1], a + int(nz[0]), a + int(nz[-1]) + 1


def _error(field, ap, model, c, X, Y, T):
    """L1 distance between the exact kernel at a cell's centre and its four corners' blend."""
    H, W = field.shape
    x0, y0 = min(max(X - T / 2, 0.0), max(W - 1 - T, 0.0)), min(max(Y - T / 2, 0.0), max(H - 1 - T, 0.0))
    xs, ys = (x0, min(x0 + T, W - 1.0)), (y0, min(y0 + T, H - 1.0))
    mid = kernel_at(field, ap, model, c, (xs[0] + xs[1]) / 2, (ys[0] + ys[1]) / 2).weights
    corners = [kernel_at(field, ap, model, c, x, y).weights for x in xs for y in ys]
    h = max(k.shape[0] for k in corners + [mid]) // 2
    blend = np.zeros((2 * h + 1,) * 2)
    for k in corners:
        hk = k.shape[0] // 2
        blend[h - hk:h + hk + 1, h - hk:h + hk + 1] += 0.25 * k
    return _l1(blend, mid)


def tiling(field: LensField, ap: Aperture, model: str, c: float, box, tolerance=FIELD_TOLERANCE) -> Tiling:
    """The knot grid of a layer of base ``c`` whose work covers ``box`` (frame coordinates):
    the coarsest spacing (halving from the frame's size) whose measured interpolation error at
    the box's corners stays within ``tolerance``."""
    H, W = field.shape
    y0, y1, x0, x1 = box
    if _per_pixel(field, ap):
        return _pixel_kernel(field, ap, model, c, box)
    if field.tilted and not field.vignetting:
        return _levels(field, ap, model, c, box, tolerance)
    probes = [(float(x), float(y)) for x in (x0, x1 - 1) for y in (y0, y1 - 1)] + [((x0 + x1 - 1) / 2, (y0 + y1 - 1) / 2)]

    def worst(T):
        return max(_error(field, ap, model, c, X, Y, T) for X, Y in probes)

    # one kernel everywhere when the four corners' kernels agree exactly
    ks = [kernel_at(field, ap, model, c, X, Y) for X, Y in probes]
    if all(k.weights.shape == ks[0].weights.shape and np.array_equal(k.weights, ks[0].weights) for k in ks):
        return Tiling(field, ap, model, c, np.zeros(1) + (x0 + x1 - 1) / 2, np.zeros(1) + (y0 + y1 - 1) / 2, 0.0)
    T = float(2 ** int(math.ceil(math.log2(max(H, W, 2)))))
    err = worst(T)
    while err > tolerance and T > MIN_SPACING:
        T /= 2.0
        err = worst(T)
    return Tiling(field, ap, model, c, _knots(W, T), _knots(H, T), err)


def _levels(field, ap, model, c, box, tolerance):
    """A tilt alone: the kernel depends on ``c(x)`` only, so it is interpolated in ``c`` between
    levels over the range the box spans, each interval halved until the blend of its ends is
    within ``tolerance`` of the exact kernel at its middle; the identity's radius is a level on
    each side, so every pixel within half a pixel of focus is exact."""
    lo, hi = field.coc_range(c, box)
    probe = Tiling(field, ap, model, c, np.zeros(1), np.zeros(1), 0.0)
    r = probe.identity_radius
    pts = {lo, hi}
    for e in (-r, r):
        if lo < e < hi:
            pts.add(e)

    def fp(v):
        return footprint_for(ap, model, v).weights

    def error(a, b):
        return _l1(0.5 * _pad_to(fp(a), fp(b)) + 0.5 * _pad_to(fp(b), fp(a)), fp(0.5 * (a + b)))
    out, errs = _halved(sorted(pts), error, tolerance, MIN_LEVEL_STEP)
    worst = max(errs)
    levels = np.unique(np.asarray(out))
    return Tiling(field, ap, model, c, np.zeros(1), np.zeros(1), worst, levels)


def _pad_to(a, b):
    """``a`` padded with zeros to the larger of the two sides."""
    return lens_kernel.centred(a, max(a.shape[0], b.shape[0]))
