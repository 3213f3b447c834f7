"""The convolution models under a lens field (docs/design.md §8): a kernel that varies over the
frame, approximated by tiles of constant kernel blended across their edges.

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
import math

import numpy as np

from ..aperture import Aperture, Footprint
from ..lens import LensField, vignette_footprint
from .classify import footprint_for

__all__ = ["FIELD_TOLERANCE", "Tiling", "tiling", "kernel_at"]

#: the kernel's L1 interpolation error a tiling may leave (see the module docs)
FIELD_TOLERANCE = 2e-3
#: no finer grid than this (pixels between knots)
MIN_SPACING = 4


def kernel_at(field: LensField, ap: Aperture, model: str, c: float, X: float, Y: float) -> Footprint:
    """The exact kernel a model convolves layer ``c`` with at frame pixel ``(X, Y)``: the
    aperture at ``c(x)``, seen through the vignetting disk there."""
    cx, shift = field.at(c, X, Y)
    fp = footprint_for(ap, model, cx)
    if field.vignetting and fp.kind != "identity":
        fp = vignette_footprint(fp, cx, shift, ap.support, ray=model == "auto")
    return fp


def _l1(a: np.ndarray, b: np.ndarray) -> float:
    h = max(a.shape[0], b.shape[0]) // 2
    A = np.zeros((2 * h + 1,) * 2)
    B = np.zeros_like(A)
    ha, hb = a.shape[0] // 2, b.shape[0] // 2
    A[h - ha:h + ha + 1, h - ha:h + ha + 1] = a
    B[h - hb:h + hb + 1, h - hb:h + hb + 1] = b
    return float(np.abs(A - B).sum())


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
    _kernels: dict = dataclasses.field(default_factory=dict, compare=False, repr=False)

    @property
    def spacing(self):
        return (float(self.xs[1] - self.xs[0]) if self.xs.size > 1 else 0.0,
                float(self.ys[1] - self.ys[0]) if self.ys.size > 1 else 0.0)

    @property
    def constant(self) -> bool:
        return self.xs.size == 1 and self.ys.size == 1

    def describe(self) -> str:
        sx, sy = self.spacing
        return (f"lens field: {self.xs.size}x{self.ys.size} knots ({sx:.1f} x {sy:.1f} px apart), "
                f"kernel L1 error <= {self.bound:.2g}")

    def kernel(self, i: int, j: int) -> Footprint:
        """Knot ``(i, j)``'s exact kernel (made once)."""
        fp = self._kernels.get((i, j))
        if fp is None:
            fp = kernel_at(self.field, self.ap, self.model, self.coc, float(self.xs[i]), float(self.ys[j]))
            self._kernels[(i, j)] = fp
        return fp

    def cells(self, region):
        """Per knot whose blend weight reaches ``region = (y0, y1, x0, x1)``: ``(i, j, box, wx,
        wy)``, the pixels it reaches and its separable tent weights over them."""
        y0, y1, x0, x1 = region
        for j, wy, ya, yb in _axis(self.ys, y0, y1):
            for i, wx, xa, xb in _axis(self.xs, x0, x1):
                yield i, j, (ya, yb, xa, xb), wx, wy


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
