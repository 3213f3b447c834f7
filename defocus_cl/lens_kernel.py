"""The lens field's per-pixel disk kernel (docs/design.md §8): the disk (or squeezed ellipse) at
each pixel's own ``c(x)``, cut by its vignetting disk, integrated along each chord exactly and
across chords by a midpoint rule; ``kernels/convolve_field.cl`` on the device, this module's
:func:`convolve_field` its float64 twin.

Output pixel ``x`` (window coordinates) integrates the image over the region

* ``E = {u : (u_x / rx)^2 + (u_y / ry)^2 <= 1}``, ``rx = |c|``, ``ry = s |c|`` (``s`` the squeeze),
* and, with vignetting, ``|u - c o R| <= |c| R`` (``o`` the field's shift, ``R`` the support),

divided by its area.  The image is the pixels as unit boxes (``ray=False``: the exact area
coverage kernel) or their bilinear interpolant (``ray=True``: the kernel rays converge to, the
region smoothed by the tent).  Each chord of the region along a sub-row is integrated exactly
from row prefix sums; the sub-rows are ``m`` per pixel row (:func:`subrows`), so the kernel is
the exact one up to the midpoint rule in ``y``, whose L1 error the planner measures against
:data:`M_REF` sub-rows (:func:`kernel_error`) and keeps within its tolerance.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

__all__ = ["FieldDisk", "M_REF", "RULE_K", "RULE_K_RAY", "RULE_M_MAX", "rule_k", "subrows", "reference_subrows", "weights", "exact_weights", "kernel_error", "convolve_field", "identity", "centred", "l1_distance"]

#: the most sub-rows per pixel row of the converged kernel the planner measures against: it takes
#: the least power of two ``m >= 64`` with ``m^1.5 min(r, s r) >= 2048`` (:func:`reference_subrows`),
#: at most this.  Against the disk's closed forms (no vignetting) its L1 error is at most 2.5e-4
#: (radii 0.51 to 40, area and ray kernels, measured by tests/test_lens_kernel.py), 4.5 % of the
#: planner's tolerance
M_REF = 512

_F = np.float32
#: the sub-row rule's ``K`` for the area-coverage kernel, the ray kernel's (``auto``'s), and the
#: cap on sub-rows per interval: for each kernel the least ``K`` of the calibration
#: (benchmarks/calibrate_field_kernel.py, results in benchmarks/results/field_kernel.md) whose
#: largest L1 error over random geometries of that kernel (radii 0.05 to 60, shifts up to 1.95,
#: squeeze 0.5 to 2) stays within the planner's tolerance.  The ray kernel is the region smoothed
#: by the tent, so its midpoint rule errs less at the same ``m``
RULE_K = 64.0
RULE_K_RAY = 32.0
RULE_M_MAX = 128


def rule_k(ray: bool) -> float:
    """The sub-row rule's ``K`` of the ray kernel (``ray``) or the area-coverage kernel."""
    return RULE_K_RAY if ray else RULE_K
#: the ray kernel's radius below which it is the identity (``DC_RAY_IDENT``): its L1 distance from
#: the identity is about ``1.7 |c|`` (1.7e-3 here, within the ray rule's own calibrated 4.3e-3),
#: while the float32 device kernel's own error grows as ``1.2e-7 / |c|`` (its chords' ends round
#: away their length: 0.19 at ``|c| = 1e-6``, a pixel within a hair of focus under a tilt came out
#: as garbage), 1.2e-4 at this radius
RAY_IDENTITY = 1e-3
#: the level blend's own sub-row ``K`` (its levels are computed once a layer, not per pixel) and that
#: rule's largest L1 error over the calibration's geometries, area and ray kernels
#: (benchmarks/results/field_kernel.md, ``K = 96``): what the planner's blend budget leaves for it
LEVEL_K = 96.0
LEVEL_RULE_ERROR = {False: 1.57e-3, True: 9.51e-4}
#: the most levels of ``|c|`` one device work-item blends (``DC_LEVELS``); the planner's least
#: level step keeps a 16-pixel segment within three
LEVELS_AT_ONCE = 3
#: the frame columns that share one sub-row count (``DC_SEG`` in the kernel): ``X0 .. X0 + 15``,
#: ``X0`` a multiple of 16
SEGMENT = 16


#: the device's kernel table (``convolve_field.cl``'s DC_THEAD and DC_TENTRY): floats per key and
#: per image row, ``a + b nv`` with ``nv`` the floats of one value (1 for a row key, the lanes for a
#: column key); an entry holds ``1 + 2 DC_SLOTS`` values, DC_SLOTS 8 (area kernels) or 12 (ray)
TABLE_HEAD = (3, 1)
SLOTS = {False: 8, True: 12}


@dataclasses.dataclass(frozen=True)
class FieldDisk:
    """The per-pixel kernel's terms: ``c = c0 + gx X + gy Y`` and shift ``(o0x + kv X, o0y + kv Y)``
    at frame pixel ``(X, Y)`` (:func:`defocus_cl.lens.window_terms` at the frame's origin, with
    the layer's base ``c`` added to ``ramp0``), the window's origin ``(fx0, fy0)`` in the frame
    (window pixel ``(x, y)`` is frame pixel ``(x + fx0, y + fy0)``), the support ``R``, the squeeze, whether the
    vignetting disk cuts it, the sub-row rule's ``K`` and ``m_max``, ``ray`` (the tent-smoothed
    kernel of ``auto``) and ``epc`` (divide by the area inside the window)."""

    c0: float
    gx: float
    gy: float
    o0x: float
    o0y: float
    kv: float
    R: float
    squeeze: float
    vignetting: bool
    K: float
    m_max: int
    ray: bool
    epc: bool
    fx0: int = 0
    fy0: int = 0
    #: the level blend (no vignetting, a tilt about both axes): the levels of ``|c|`` (ascending),
    #: per interval whether it is blended (the planner's bound holds there), and the levels' own
    #: sub-row ``K``; empty: every pixel's own kernel
    levels: tuple = ()
    level_flags: tuple = ()
    level_K: float = 0.0

    def _largest_radius(self, shape) -> float:
        """The largest ``|c|`` over a window of ``shape`` (``c`` is linear: at a corner)."""
        wh, ww = shape
        X = np.array([self.fx0, self.fx0 + ww - 1] * 2, np.float64)
        Y = np.array([self.fy0] * 2 + [self.fy0 + wh - 1] * 2, np.float64)
        return float(np.abs(self.c0 + self.gx * X + self.gy * Y).max())

    def pad(self, shape) -> int:
        """Columns of zeros each side of a window of ``shape`` the device's prefix planes need:
        the largest chord reach over the window, plus two 16-pixel segments and a margin."""
        return int(math.ceil(self._largest_radius(shape))) + 2 * SEGMENT + 8

    def row_reach(self, shape) -> int:
        """Image rows above and below an output row that its kernel reads, at most, over a window
        of ``shape``: the largest vertical radius (``max(1, s) |c|``), the ray kernel's one row
        beyond, and a margin (the device's prefix planes are made only for these rows)."""
        return int(math.ceil(self._largest_radius(shape) * max(1.0, self.squeeze))) + 2

    @property
    def row_shared(self) -> bool:
        """Whether every pixel of a row has the same kernel (no vignetting, ``c`` constant along
        rows: a tilt about the horizontal axis alone), so that the device computes each row's
        kernel once."""
        return not self.vignetting and self.gx == 0.0

    @property
    def column_shared(self) -> bool:
        """Whether every pixel of a column has the same kernel (no vignetting, ``c`` constant
        along columns: a tilt about the vertical axis alone), so that the device computes each
        column's kernel once."""
        return not self.vignetting and self.gy == 0.0 and self.gx != 0.0

    def table_rows(self, shape) -> int:
        """Image rows a shared kernel (by rows or by columns) spans at most over a window of
        ``shape``: its vertical radius ``squeeze |c|`` both sides, and a margin."""
        wh, ww = shape
        X = np.array([self.fx0, self.fx0 + ww - 1] * 2, np.float64)
        Y = np.array([self.fy0] * 2 + [self.fy0 + wh - 1] * 2, np.float64)
        r = float(np.abs(self.c0 + self.gx * X + self.gy * Y).max()) * max(1.0, float(self.squeeze))
        return 2 * int(math.ceil(r)) + 4

    def table_floats(self, shape, nv=1) -> int:
        """Floats per key of the kernel table over a window of ``shape``, ``nv`` floats a value."""
        entry = 5 + (1 + 2 * SLOTS[bool(self.ray)]) * nv
        return TABLE_HEAD[0] + TABLE_HEAD[1] * nv + self.table_rows(shape) * entry

    def group_floats(self, shape) -> int:
        """Floats per group of two or three levels (``DC_GENTRY``): their rows, then per row a
        flag, the bases and counts, and ``om`` and both ends' slots as one level's value and two
        differences."""
        return 2 + self.table_rows(shape) * (8 + 6 * SLOTS[bool(self.ray)])

    def args(self, K=None):
        """The float32 scalars the device kernel takes, in its order (``c0`` .. ``m_max``, ``epc``);
        ``K`` in place of the rule's (the levels' writer)."""
        return (_F(self.c0), _F(self.gx), _F(self.gy), _F(self.o0x), _F(self.o0y), _F(self.kv), _F(self.R),
                _F(self.squeeze), int(self.vignetting), _F(self.K if K is None else K), int(self.m_max),
                int(self.epc))

    def level_array(self) -> np.ndarray:
        """The device's ``levels`` buffer: the levels, then each interval's flag (float32)."""
        return np.array(list(self.levels) + [float(f) for f in self.level_flags], np.float32)


def subrows(rr, K, m_max):
    """Sub-rows per interval for the rule radius ``rr`` (arrays; :func:`segment_radius`,
    :func:`pixel_radius`): the least power of two ``m`` with ``m^1.5 max(rr, 1) >= K``, at most
    ``m_max``, decided in float32 as the device does.  The sub-rows are clipped to the region's
    own rows, so the rule's L1 error falls about as ``m^-1.5`` at every radius, largest near
    ``r = 1`` and falling as ``r^-1/2`` beyond."""
    rmin = np.maximum(np.asarray(rr, _F), _F(1.0))   # below a pixel the error no longer grows
    if rmin.ndim == 0:  # one radius: the same float32 steps, without the array machinery
        m, m15, K32 = 1, _F(1.0), _F(K)
        while m < m_max and m15 * rmin < K32:
            m, m15 = 2 * m, m15 * _F(2.8284271)
        return m
    m = np.ones(rmin.shape, np.int64)
    m15 = np.ones(rmin.shape, _F)
    K = _F(K)
    while True:
        grow = (m < m_max) & (m15 * rmin < K)
        if not grow.any():
            return m
        m = np.where(grow, 2 * m, m)
        m15 = np.where(grow, m15 * _F(2.8284271), m15)


def _lens_half(r, ox, oy, R, squeeze):
    """Half the vignetted region's width along its shift, from below (float32, the device's
    order of operations): ``((e + |c| R) - |c| R (|ox| + |oy|)) / 2``, ``e = min(1, s) |c|`` the
    aperture's least half-extent, ``|c| R`` the vignetting disk's radius and ``|c| R (|ox| +
    |oy|)`` the centres' distance in the 1-norm (at least the Euclidean one); 0 where negative."""
    r = np.asarray(r, _F)
    t = (r * _F(R)).astype(_F)
    e = np.minimum(r, (_F(squeeze) * r).astype(_F))
    b = (t * (np.abs(ox) + np.abs(oy)).astype(_F)).astype(_F)
    return np.maximum((_F(0.5) * (((e + t).astype(_F) - b).astype(_F))).astype(_F), _F(0))


def pixel_radius(c, shift, R, squeeze, vignetting=True):
    """The rule radius of one pixel: ``min(|c|, s |c|)``, and with vignetting also
    :func:`_lens_half` (a thin lens needs as many sub-rows as a small disk)."""
    r = np.abs(np.asarray(c, _F))
    rr = np.minimum(r, _F(squeeze) * r)
    if vignetting:
        rr = np.minimum(rr, _lens_half(r, np.asarray(shift[0], _F), np.asarray(shift[1], _F), R, squeeze))
    return rr


def segment_radius(spec, XF, YF):
    """The rule radius of each pixel's segment (float32 frame coordinates ``XF``, ``YF``), as the
    device computes it: the least of ``min(1, s) |c|`` over the segment (``c`` is linear: the
    smaller of its two ends, 0 where it changes sign between them) and, with vignetting, of
    :func:`_lens_half` at the two ends."""
    S0 = (XF.astype(np.int64) // SEGMENT * SEGMENT).astype(_F)
    S1 = (S0 + _F(SEGMENT - 1)).astype(_F)
    ca = (_F(spec.c0) + _F(spec.gx) * S0 + _F(spec.gy) * YF).astype(_F)
    cb = (_F(spec.c0) + _F(spec.gx) * S1 + _F(spec.gy) * YF).astype(_F)
    rs = np.where(ca * cb <= 0, _F(0), np.minimum(np.abs(ca), np.abs(cb))).astype(_F)
    rr = np.minimum(rs, (_F(spec.squeeze) * rs).astype(_F))
    if spec.vignetting:
        oy = (_F(spec.o0y) + (_F(spec.kv) * YF).astype(_F)).astype(_F)
        for X, c in ((S0, ca), (S1, cb)):
            ox = (_F(spec.o0x) + (_F(spec.kv) * X).astype(_F)).astype(_F)
            rr = np.minimum(rr, _lens_half(np.abs(c), ox, oy, spec.R, spec.squeeze))
    return rr


def reference_subrows(c, shift=(0.0, 0.0), R=1.0, squeeze=1.0, vignetting=False) -> int:
    """Sub-rows per row of the converged kernel at ``c`` (see :data:`M_REF`; a thin lens takes
    its half-width as the radius, as the rule does)."""
    return max(64, int(subrows(pixel_radius(c, shift, R, squeeze, vignetting), 2048.0, M_REF)))


def _chords(y, rx, ry, vig, cx2, cy2, R2):
    """The region's chord ``(a, b, ok)`` at sub-row offset ``y`` (arrays broadcast)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(ry > 0, y / np.where(ry > 0, ry, 1.0), np.inf)
    q = 1.0 - t * t
    ok = q > 0
    h = rx * np.sqrt(np.maximum(q, 0.0))
    a, b = -h, h
    if vig:
        d = y - cy2
        q2 = R2 * R2 - d * d
        ok &= q2 > 0
        h2 = np.sqrt(np.maximum(q2, 0.0))
        a, b = np.maximum(a, cx2 - h2), np.minimum(b, cx2 + h2)
    return a, b, ok & (b > a)


def _tent_cdf(t):
    t = np.clip(t, -1.0, 1.0)
    return np.where(t < 0, 0.5 * (t + 1.0) ** 2, 1.0 - 0.5 * (1.0 - t) ** 2)


def weights(c, shift, R, squeeze=1.0, *, ray=False, m=None, K=None, m_max=RULE_M_MAX, vignetting=True):
    """The kernel at one pixel as taps ``[dy + half, dx + half]``, not normalised (its sum is the
    region's area under the rule): signed radius ``c``, the field's ``shift`` ``(ox, oy)``
    (units of ``R``), the support ``R``; ``m`` sub-rows per row (default: :func:`subrows` with
    ``K``, by default the kernel's :func:`rule_k`)."""
    if K is None:
        K = rule_k(ray)
    r = abs(float(c))
    rx, ry = r, float(squeeze) * r
    if m is None:
        m = int(subrows(pixel_radius(c, shift, R, squeeze, bool(vignetting) and (shift[0] != 0.0 or shift[1] != 0.0)),
                        K, m_max))
    cx2, cy2, R2 = c * shift[0] * R, c * shift[1] * R, r * R
    vig = bool(vignetting) and (shift[0] != 0.0 or shift[1] != 0.0)
    half = int(math.ceil(max(rx, ry) + 1.0))
    d = np.arange(-half, half + 1, dtype=np.float64)
    out = np.zeros((d.size, d.size))
    if (not ray and rx <= 0.5 and ry <= 0.5) or r == 0.0:
        out[half, half] = 1.0
        return out
    if vig:
        ylo, yhi = max(-ry, cy2 - R2), min(ry, cy2 + R2)
    else:
        ylo, yhi = -ry, ry
    # the m midpoints of the region's part of each interval (ray: [j, j + 1]) or strip (box)
    starts = np.arange(-half, half, dtype=np.float64) if ray else d - 0.5
    sa = np.maximum(ylo, starts)
    h = np.maximum(np.minimum(yhi, starts + 1.0) - sa, 0.0) / m
    ys = (sa[:, None] + (np.arange(m) + 0.5)[None, :] * h[:, None]).ravel()
    hs = np.repeat(h, m)
    a, b, ok = _chords(ys, rx, ry, vig, cx2, cy2, R2)
    ok &= hs > 0
    a, b = a[ok, None], b[ok, None]
    hk = hs[ok, None]
    if ray:
        w = _tent_cdf(b - d) - _tent_cdf(a - d)
        j = np.repeat(np.arange(starts.size), m)[ok]   # interval j: rows j - half and j + 1 - half
        f = (ys[ok] - np.repeat(starts, m)[ok])[:, None]
        np.add.at(out, j, (1.0 - f) * hk * w)
        np.add.at(out, j + 1, f * hk * w)
    else:
        w = np.clip(np.minimum(b, d + 0.5) - np.maximum(a, d - 0.5), 0.0, None)
        np.add.at(out, np.repeat(np.arange(d.size), m)[ok], hk * w)
    return out


def exact_weights(c, shift, R, squeeze=1.0, *, ray=False, vignetting=True):
    """The kernel converged in ``y`` (:func:`reference_subrows` sub-rows per row), normalised:
    the exact per-pixel kernel the convolution models approximate (a read-only array, kept for
    the planner's next probes of the same pixel)."""
    return _exact(float(c), (float(shift[0]), float(shift[1])), float(R), float(squeeze), bool(ray), bool(vignetting))


def _exact(c, shift, R, squeeze, ray, vignetting):
    w, total = _exact_raw(c, shift, R, squeeze, ray, vignetting)
    if not total > 0:
        raise ValueError(f"the kernel at c={c!r}, shift={shift!r} is empty: the vignetting disk misses the "
                         f"aperture (squeeze {squeeze!r})")
    return w


@functools.lru_cache(maxsize=256)
def _exact_raw(c, shift, R, squeeze, ray, vignetting):
    """``(normalised kernel, its raw sum)`` (read-only; the kernel is the raw one where empty)."""
    vig = vignetting and (shift[0] != 0.0 or shift[1] != 0.0)
    w = weights(c, shift, R, squeeze, ray=ray, m=reference_subrows(c, shift, R, squeeze, vig), vignetting=vignetting)
    total = float(w.sum())
    if total > 0:
        w = w / total
    w.flags.writeable = False
    return w, total


def kernel_error(c, shift, R, squeeze, ray, K, m_max, vignetting=True) -> float:
    """L1 distance between the normalised kernel the rule gives at ``c`` and the converged one
    (0 where both are empty: a squeeze below 1 under strong vignetting can leave no aperture
    point; 2 where only one is)."""
    a = weights(c, shift, R, squeeze, ray=ray, K=K, m_max=m_max, vignetting=vignetting)
    ra = _exact_raw(float(c), (float(shift[0]), float(shift[1])), float(R), float(squeeze), bool(ray),
                    bool(vignetting))
    if not a.sum() > 0 or not ra[1] > 0:
        return 0.0 if not a.sum() > 0 and not ra[1] > 0 else 2.0
    return l1_distance(a / a.sum(), ra[0])


def centred(k: np.ndarray, n: int) -> np.ndarray:
    """The square kernel ``k`` (odd side, centre tap in the middle) in the middle of ``n x n``
    zeros (``n`` odd, at least its side)."""
    if k.shape[0] == n:
        return k
    h, H = k.shape[0] // 2, n // 2
    out = np.zeros((n, n))
    out[H - h:H + h + 1, H - h:H + h + 1] = k
    return out


def l1_distance(a: np.ndarray, b: np.ndarray) -> float:
    """The L1 distance between two square kernels of odd sides, centre on centre."""
    n = max(a.shape[0], b.shape[0])
    return float(np.abs(centred(a, n) - centred(b, n)).sum())


def convolve_field(img: np.ndarray, region, spec: FieldDisk, need=None) -> np.ndarray:
    """The device kernel's float64 twin: ``img`` (``(wh, ww, 4)``, the window) under the
    per-pixel kernel of ``spec`` over ``region = (y0, y1, x0, x1)`` (window coordinates);
    pixels where ``need`` (a bool array of the region's shape) is False come out as 0."""
    img = np.asarray(img, np.float64)
    if spec.levels:
        return _convolve_levels(img, region, spec, need)
    wh, ww = img.shape[:2]
    y0, y1, x0, x1 = region
    Y, X = np.meshgrid(np.arange(y0, y1), np.arange(x0, x1), indexing="ij")
    XF, YF = (X + spec.fx0).astype(_F), (Y + spec.fy0).astype(_F)   # frame coordinates
    c = (_F(spec.c0) + _F(spec.gx) * XF + _F(spec.gy) * YF).astype(_F)
    r32 = np.abs(c)
    ident = identity(r32, spec.squeeze, spec.ray)
    out = np.zeros((y1 - y0, x1 - x0, 4))
    keep = np.ones(ident.shape, bool) if need is None else np.asarray(need, bool)
    out[ident & keep] = img[Y[ident & keep], X[ident & keep]]
    todo = ~ident & keep
    if not todo.any():
        return out
    m_all = subrows(segment_radius(spec, XF, YF), spec.K, spec.m_max)
    cf = c.astype(np.float64)
    R = float(np.float32(spec.R))
    ox = float(_F(spec.o0x)) + float(_F(spec.kv)) * XF.astype(np.float64)
    oy = float(_F(spec.o0y)) + float(_F(spec.kv)) * YF.astype(np.float64)
    rx = np.abs(cf)
    ry = float(_F(spec.squeeze)) * rx
    cx2, cy2, R2 = cf * ox * R, cf * oy * R, rx * R
    if spec.ray:
        pad = np.zeros((wh, ww + 2, 4))
        pad[:, 1:ww + 1] = img
        Q = np.concatenate([np.zeros((wh, 1, 4)), np.cumsum(0.5 * (pad[:, :-1] + pad[:, 1:]), axis=1)], axis=1)
    else:
        P = np.concatenate([np.zeros((wh, 1, 4)), np.cumsum(img, axis=1)], axis=1)
    for m in np.unique(m_all[todo]):
        sel = todo & (m_all == m)
        Xs, Ys = X[sel].astype(np.float64), Y[sel]
        g = dict(rx=rx[sel], ry=ry[sel], cx2=cx2[sel], cy2=cy2[sel], R2=R2[sel])
        ylo, yhi = -g["ry"], g["ry"]
        if spec.vignetting:
            ylo, yhi = np.maximum(ylo, g["cy2"] - g["R2"]), np.minimum(yhi, g["cy2"] + g["R2"])
        tot = np.zeros((Xs.size, 4))
        area = np.zeros(Xs.size)
        if spec.ray:
            rows = range(int(np.floor(ylo.min())), int(np.ceil(yhi.max())))
        else:
            rows = range(int(np.floor(ylo.min() + 0.5)), int(np.floor(yhi.max() + 0.5)) + 1)
        for d in rows:
            lo = float(d) if spec.ray else d - 0.5          # the interval [lo, lo + 1] of rows (ray) or strip
            sa = np.maximum(ylo, lo)
            h = np.maximum(np.minimum(yhi, lo + 1.0) - sa, 0.0) / m
            for k in range(m):
                ys = sa + (k + 0.5) * h
                a, b, ok = _chords(ys, g["rx"], g["ry"], spec.vignetting, g["cx2"], g["cy2"], g["R2"])
                ok &= h > 0
                if not ok.any():
                    continue
                Xa, Xb = Xs + a, Xs + b
                if spec.ray:
                    f = ys - lo
                    for row, wt in ((Ys + d, h * (1.0 - f)), (Ys + d + 1, h * f)):
                        inr = ok & (row >= 0) & (row < wh)
                        rr = np.clip(row, 0, wh - 1)
                        tot += np.where(inr[:, None], wt[:, None] * (_cum_lin(Q, pad, rr, Xb, ww)
                                                                     - _cum_lin(Q, pad, rr, Xa, ww)), 0.0)
                        if spec.epc:
                            area += np.where(inr, wt * (_cum_ones(ww, Xb) - _cum_ones(ww, Xa)), 0.0)
                    if not spec.epc:
                        area += np.where(ok, h * (b - a), 0.0)
                else:
                    row = Ys + d
                    inr = ok & (row >= 0) & (row < wh)
                    rr = np.clip(row, 0, wh - 1)
                    tot += np.where(inr[:, None], h[:, None] * (_cum_box(P, img, rr, Xb, ww)
                                                                - _cum_box(P, img, rr, Xa, ww)), 0.0)
                    if spec.epc:
                        xl, xr = -0.5 - Xs, ww - 0.5 - Xs
                        area += np.where(inr, h * np.maximum(np.minimum(b, xr) - np.maximum(a, xl), 0.0), 0.0)
                    else:
                        area += np.where(ok, h * (b - a), 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[sel] = np.where(area[:, None] > 0, tot / np.where(area > 0, area, 1.0)[:, None], 0.0)
    return out


def _cum_box(P, img, rows, X, ww):
    u = np.clip(X + 0.5, 0.0, ww)
    k = np.minimum(np.floor(u).astype(np.int64), ww - 1)
    return P[rows, k] + img[rows, k] * (u - k)[:, None]


def _cum_lin(Q, pad, rows, X, ww):
    X = np.clip(X, -1.0, ww)
    k = np.minimum(np.floor(X).astype(np.int64), ww - 1)
    t = (X - k)[:, None]
    i0, i1 = pad[rows, k + 1], pad[rows, k + 2]
    return Q[rows, k + 1] + i0 * t + (i1 - i0) * (0.5 * t * t)


def _cum_ones(ww, X):
    X = np.clip(X, -1.0, ww)
    e = ww - 1.0
    t = X - e
    return np.where(X < 0, 0.5 * (X + 1.0) ** 2, np.where(X <= e, 0.5 + X, 0.5 + e + (t - 0.5 * t * t)))


def _level_rows(L, squeeze, ray):
    """The image rows ``(d0, d1)`` a level's kernel spans, as the device's writer finds them."""
    ry = (_F(squeeze) * _F(L)).astype(_F)
    if ray:
        return int(np.floor(-ry)), int(np.ceil(ry))
    return int(np.floor((-ry + _F(0.5)).astype(_F))), int(np.floor((ry + _F(0.5)).astype(_F)))


def _convolve_levels(img, region, spec, need):
    """:func:`convolve_field` under the level blend (``spec.levels``): each pixel's kernel is the
    tent blend in ``|c|`` of the levels' normalised kernels, where the device blends its
    16-pixel segment (within :data:`LEVELS_AT_ONCE` levels, over flagged intervals and, with
    ``epc``, with every chord inside the window); elsewhere its own kernel."""
    wh, ww = img.shape[:2]
    y0, y1, x0, x1 = region
    L = np.asarray(spec.levels, _F)
    n = L.size
    flags = np.asarray(spec.level_flags, bool)
    Y, X = np.meshgrid(np.arange(y0, y1), np.arange(x0, x1), indexing="ij")
    YF = (Y + spec.fy0).astype(_F)
    XF = (X + spec.fx0).astype(_F)
    X0 = (XF.astype(np.int64) // SEGMENT * SEGMENT)
    # every lane of the pixel's segment, as the device's work-item has them
    lanes = (X0[..., None] + np.arange(SEGMENT)).astype(_F)
    cl = ((_F(spec.c0) + (_F(spec.gx) * lanes).astype(_F)).astype(_F) + (_F(spec.gy) * YF[..., None]).astype(_F))
    rl = np.clip(np.abs(cl.astype(_F)), L[0], L[-1])
    rlo, rhi = rl.min(axis=-1), rl.max(axis=-1)
    l0 = np.minimum((L[None, 1:n - 1] <= rlo.reshape(-1, 1)).sum(axis=1), n - 2).reshape(rlo.shape)
    ss = np.searchsorted(L, rhi.ravel(), side="left").reshape(rhi.shape)
    l1 = np.minimum(np.maximum(l0 + 1, ss), n - 1)
    ok = l1 - l0 < LEVELS_AT_ONCE
    cum = np.concatenate([[0], np.cumsum(~flags)])          # unflagged intervals before each level
    ok &= cum[l1] - cum[l0] == 0
    if spec.epc:
        rows = np.array([_level_rows(v, spec.squeeze, spec.ray) for v in L])
        ident = identity(L, spec.squeeze, spec.ray)
        lo = np.where(ident, 1 << 30, rows[:, 0])
        hi = np.where(ident, -(1 << 30), rows[:, 1])
        # a level's rows grow with its radius: the span's widest is its last level's
        d0, d1 = lo[l1], hi[l1]
        reach = (L[l1] + _F(2.0)).astype(_F)
        xw0 = (X0 - spec.fx0).astype(_F)
        ok &= ((xw0 - reach) >= 0) & ((xw0 + _F(SEGMENT - 1) + reach) <= _F(ww - 1)) & (Y + d0 >= 0) & (Y + d1 < wh)
    keep = np.ones(ok.shape, bool) if need is None else np.asarray(need, bool)
    plain = dataclasses.replace(spec, levels=(), level_flags=(), level_K=0.0)
    out = convolve_field(img, region, plain, ~ok & keep) if (~ok & keep).any() else np.zeros((y1 - y0, x1 - x0, 4))
    c32 = ((_F(spec.c0) + _F(spec.gx) * XF).astype(_F) + _F(spec.gy) * YF).astype(_F)
    r = np.clip(np.abs(c32), L[0], L[-1]).astype(np.float64)
    Ld = L.astype(np.float64)
    blend = ok & keep
    for lv in range(n):
        w = np.zeros(r.shape)
        # the interval [L_i, L_i+1] holding r: the last i with L_i <= r (at most n - 2)
        if lv + 1 < n:
            on = (r >= Ld[lv]) & ((lv + 2 == n) | (r < Ld[lv + 1]))
            w = np.where(on, (Ld[lv + 1] - r) / (Ld[lv + 1] - Ld[lv]), w)
        if lv > 0:
            on = (r >= Ld[lv - 1]) & ((lv + 1 == n) | (r < Ld[lv]))
            w = np.where(on, (r - Ld[lv - 1]) / (Ld[lv] - Ld[lv - 1]), w)
        use = blend & (w > 0) & (l0 <= lv) & (lv <= l1)
        if not use.any():
            continue
        one = dataclasses.replace(plain, c0=float(L[lv]), gx=0.0, gy=0.0, vignetting=False, epc=False, K=spec.level_K)
        out += np.where(use[..., None], w[..., None] * convolve_field(img, region, one, use), 0.0)
    # the pixels within their own pixel's kernel are the pixel itself, as everywhere
    own = identity(np.abs(c32), spec.squeeze, spec.ray) & blend
    out[own] = img[Y[own], X[own]]
    return out


def identity(r, squeeze, ray):
    """Where ``|c| = r`` (float32) is the identity kernel, as the device decides (its ``ident``):
    a region within its own pixel, or a ray kernel below :data:`RAY_IDENTITY`."""
    r = np.asarray(r, _F)
    if ray:
        return r < _F(RAY_IDENTITY)
    return (r <= _F(0.5)) & ((_F(squeeze) * r).astype(_F) <= _F(0.5))
