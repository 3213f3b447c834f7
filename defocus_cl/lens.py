"""The lens field: what a tilted plane of focus and optical vignetting make of the blur at each
pixel of the frame (docs/design.md §8).

A ray from output pixel ``x`` through aperture point ``s`` crosses layer ``k`` at
``x + c_k(x) s``.  Without these effects ``c_k(x) = c_k``; here

* **tilt**: ``c_k(x) = c_k + gx (X - cx) + gy (Y - cy)``, one ramp every layer shares, with
  ``gx = (R_A / D) tan(ty)`` and ``gy = (R_A / D) tan(tx)`` (pixels per pixel);
* **vignetting** ``v``: only the aperture points with ``|s - v rho R u| <= R`` pass, ``rho``
  the pixel's normalised distance from the frame centre (1 at the corner pixels), ``u`` its
  outward direction, ``R`` the aperture's ``support``; the kernel is renormalised per pixel.
  Since ``rho u = (X - cx, Y - cy) / r_corner``, the shift ``o(x) = v R rho u`` is linear in
  the position.

``(X, Y)`` are frame coordinates of pixel centres, ``(cx, cy) = ((W - 1) / 2, (H - 1) / 2)``,
always of the full frame (also inside passes and tiles).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .aperture.base import Footprint
from .aperture.disk import shifted_disk_coverage

__all__ = ["LensField", "vignette_footprint", "window_terms", "refuse_without_depth", "with_tilt", "focus_through"]


@dataclasses.dataclass(frozen=True)
class LensField:
    """The per-pixel part of a lens over one ``(H, W)`` frame (see the module docs)."""

    shape: tuple
    gx: float = 0.0
    gy: float = 0.0
    vignetting: float = 0.0

    @classmethod
    def of(cls, camera, shape):
        """The field of ``camera`` over a frame of ``shape``, or None when it has no tilt and no
        vignetting.  A tilt that puts ``1/d_f`` outside ``[0, 1/f)`` anywhere in the frame is
        refused with the values."""
        H, W = (int(shape[0]), int(shape[1]))
        tx, ty = camera.focus_tilt
        if not camera.tilted and camera.vignetting == 0.0:
            return None
        D, di, p, f = camera.focus_distance, camera.sensor_distance, camera.pixel_pitch, camera.focal_length
        tan_x, tan_y = math.tan(math.radians(tx)), math.tan(math.radians(ty))
        if camera.tilted:
            cx, cy = (W - 1) / 2.0, (H - 1) / 2.0
            for X, Y in ((0, 0), (W - 1, 0), (0, H - 1), (W - 1, H - 1)):
                inv = (1.0 + ((X - cx) * tan_y + (Y - cy) * tan_x) * p / di) / D
                if not 0.0 <= inv < 1.0 / f:
                    where = (f"at {1 / inv:.6g} m" if inv > 0 else "at infinity" if inv == 0
                             else "behind the camera")
                    raise ValueError(
                        f"focus_tilt {camera.focus_tilt!r} puts the plane of focus {where} at pixel ({X}, {Y}) of "
                        f"the {W}x{H} frame: 1/d_f = {inv:.6g} 1/m, which must lie in [0, 1/f = {1 / f:.6g}); "
                        "use a smaller tilt")
        g = camera.aperture_radius / D
        return cls((H, W), g * tan_y, g * tan_x, camera.vignetting)

    # -- geometry ----------------------------------------------------------------------
    @property
    def centre(self):
        H, W = self.shape
        return (W - 1) / 2.0, (H - 1) / 2.0

    @property
    def corner_radius(self) -> float:
        cx, cy = self.centre
        return math.hypot(cx, cy) or 1.0

    @property
    def tilted(self) -> bool:
        return self.gx != 0.0 or self.gy != 0.0

    def ramp(self, X, Y):
        """What every layer's ``c`` gains at frame pixel ``(X, Y)`` (arrays broadcast)."""
        cx, cy = self.centre
        return self.gx * (np.asarray(X, np.float64) - cx) + self.gy * (np.asarray(Y, np.float64) - cy)

    def shift(self, X, Y):
        """``v rho u`` at ``(X, Y)``: the vignetting disk's centre in units of the aperture's
        support ``R``, as ``(ox, oy)``."""
        cx, cy = self.centre
        k = self.vignetting / self.corner_radius
        return k * (np.asarray(X, np.float64) - cx), k * (np.asarray(Y, np.float64) - cy)

    def coc_range(self, c, box):
        """``(min, max)`` of ``c + ramp`` over the pixels of ``box = (y0, y1, x0, x1)``."""
        y0, y1, x0, x1 = box
        r = self.ramp(np.array([x0, x1 - 1, x0, x1 - 1]), np.array([y0, y0, y1 - 1, y1 - 1]))
        return float(c + r.min()), float(c + r.max())

    def envelope(self, c, box) -> float:
        """The signed ``c(x)`` of largest magnitude over ``box`` (what reaches farthest)."""
        lo, hi = self.coc_range(c, box)
        return hi if abs(hi) >= abs(lo) else lo

    def at(self, c, X, Y):
        """``(c(x), (ox, oy))`` of a layer of base ``c`` at frame pixel ``(X, Y)``."""
        return float(c + self.ramp(X, Y)), tuple(float(t) for t in self.shift(X, Y))

    def for_layer(self, layer):
        """The field a layer sees: this one, or without the tilt for a layer whose ``c``
        already holds it (``layer.tilt_in_coc``: an RGB-D slice of a tilted camera); None when
        nothing is left."""
        if not getattr(layer, "tilt_in_coc", False) or not self.tilted:
            return self
        return dataclasses.replace(self, gx=0.0, gy=0.0) if self.vignetting else None

    def describe(self) -> str:
        parts = []
        if self.tilted:
            parts.append(f"tilt ramp {self.gx:+.4g} px/px in x, {self.gy:+.4g} in y")
        if self.vignetting:
            parts.append(f"vignetting {self.vignetting:g}")
        return ", ".join(parts)


def window_terms(field, origin):
    """``(ramp0, gx, gy, o0x, o0y, kv)``: in a window whose pixel ``(x, y)`` is frame pixel
    ``origin + (x, y)``, ``ramp = ramp0 + gx x + gy y`` and ``shift = (o0x + kv x, o0y + kv y)``
    (all zero for ``field=None``)."""
    X0, Y0 = origin
    if field is None:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    ramp0 = float(field.ramp(X0, Y0))
    ox, oy = field.shift(X0, Y0)
    return ramp0, field.gx, field.gy, float(ox), float(oy), field.vignetting / field.corner_radius


def vignette_footprint(fp: Footprint, c: float, shift, support: float, *, ray=False, raw=False):
    """The footprint ``fp`` (an aperture's kernel at signed ``c``) seen through the vignetting
    disk: each weight times the share of its tap inside the disk of radius ``|c| support``
    centred at ``c * shift * support`` pixels (the rays ``x + c s`` with ``|s - shift R| <= R``,
    ``R = support``), renormalised (``raw=True``: the masked weights before renormalisation, the
    share of the kernel that passes)."""
    ox, oy = shift
    if fp.kind == "identity" or (ox == 0.0 and oy == 0.0):
        if raw:
            return fp.weights
        return fp
    h = fp.half
    frac = shifted_disk_coverage((c * ox * support, c * oy * support), abs(c) * support, h, ray)
    w = fp.weights * frac
    if raw:
        return w
    s = w.sum()
    if not s > 0:
        return fp  # cannot happen for v < 2: the two disks overlap
    return Footprint(w / s, "spans", None, fp.coc, fp.aperture + "+vignetting")


def refuse_without_depth(camera, layers):
    """A tilted camera needs every layer's depth: a ``ValueError`` naming the first layer placed
    by ``coc`` alone (RGB-D and deep slices stand for depth: ``Layer.placed_by_depth``)."""
    if camera is None or not camera.tilted:
        return
    for lay in layers:
        if lay.depth is None and not lay.placed_by_depth:
            raise ValueError(f"{lay.label}: is placed by coc={lay.coc_with(None)!r} px and has no depth, but the "
                             f"camera's plane of focus is tilted (focus_tilt={camera.focus_tilt!r}): a tilt needs "
                             "every layer's depth; give depth= or an untilted camera")


def with_tilt(c, camera):
    """``(c + ramp, True)`` for an RGB-D photo's per-pixel ``c`` seen by a tilted camera (it is
    sliced in the tilted ``c``: each slice's ``c`` then holds at its pixels, and at any one pixel
    the order of ``c`` is still the order of depth, the ramp being shared), else ``(c, False)``."""
    field = camera.field(c.shape)
    if field is None or not field.tilted:
        return c, False
    H, W = c.shape
    return c + field.ramp(np.arange(W)[None, :], np.arange(H)[:, None]), True


def focus_through(camera, points, shape):
    """``camera`` focused and tilted so that its plane of focus passes through three points
    ``(x, y, z)``: pixel ``(x, y)`` of an ``(H, W)`` frame seeing depth ``z`` metres.  Solves
    ``1/d_f = a + b (x - cx) + c (y - cy)`` for the three (``a = 1/D``, ``b, c`` the tilt's
    slopes, docs/design.md §8); refuses points in a line or a plane that would not be in front
    of the lens, with the values."""
    pts = [tuple(float(v) for v in p) for p in points]
    if len(pts) != 3 or any(len(p) != 3 for p in pts):
        raise ValueError(f"focus through three points (x, y, z), got {points!r}")
    if not all(math.isfinite(v) for p in pts for v in p) or any(p[2] <= 0 for p in pts):
        raise ValueError(f"focus through points with finite pixels and depths > 0, got {points!r}")
    H, W = shape
    cx, cy = (W - 1) / 2.0, (H - 1) / 2.0
    A = np.array([[1.0, x - cx, y - cy] for x, y, _ in pts])
    if abs(np.linalg.det(A)) < 1e-9 * max(1.0, float(np.abs(A).max())) ** 2:
        raise ValueError(f"focus through three points: pixels {[p[:2] for p in pts]} lie on one line; "
                         "they fix no plane")
    a, b, c = np.linalg.solve(A, np.array([1.0 / z for _, _, z in pts]))
    f, p = camera.focal_length, camera.pixel_pitch
    if not a > 0 or 1.0 / a <= f:
        raise ValueError(f"focus through {points!r}: the plane meets the optical axis at "
                         f"{'infinity or behind the camera' if not a > 0 else f'{1 / a:.6g} m'}, which must "
                         f"exceed the focal length {f!r} m")
    D = 1.0 / a
    di = f * D / (D - f)
    ty, tx = (math.degrees(math.atan(k * di * D / p)) for k in (b, c))
    out = dataclasses.replace(camera, focus_distance=D, focus_tilt=(tx, ty))
    out.field(shape)  # the tilt must keep focus in front of the lens over the whole frame
    return out
