"""Fit the blur to a photograph (docs/design.md §7): which radii, or which camera, make a
render of the layers match a photograph of the same scene.

:func:`fit` renders the scene once per evaluation on the chosen backend and compares the
render with the photograph over a region, with an exposure gain and offset fitted alongside
in closed form (photographs and layers rarely share exposure):

* ``fit="radii"``: each layer's circle of confusion ``coc`` (signed; its radius is ``|coc|``),
  by coordinate descent -- per layer a coarse scan of its interval, then Brent's search in
  the best bracket, repeated until no ``coc`` moves by more than ``tol``.  Every layer keeps
  its side of the focus plane and the front-to-back order (a layer's interval ends at its
  neighbours' ``coc``).
* ``fit="camera"``: the one thin-lens focus distance (and, with ``f_number=True``, the
  f-number) whose radii do, for scenes whose layers give depths.  The focus distance is
  scanned in dioptres and every local minimum refined; where two fit equally well (a focus
  in front of and one behind a layer give the same radius), the one nearer the start is
  returned and the other is reported.

The default model is ``auto``, whose kernel is the one the ray-traced thin lens converges to
(the aperture smoothed by the bilinear tent of the ray taps): the kernel a photograph's
pixels integrate.  The area-coverage kernel of ``coombs`` (and ``mcb``, ``convolve``) is a
sharper pixel average; fitted to a photograph its disk radius comes out larger, towards
``sqrt(r**2 + 1/3)`` for a true radius ``r`` on smooth content (equal second moments:
``r**2/4 + 1/12`` against ``r**2/4 + 1/6`` per axis) and less on fine texture
(benchmarks/results/bench_fit.md), which the result reports.

Several apertures (``aperture=("disk", "gaussian")``) are each fitted; the result is the
best, with every candidate in ``result.candidates`` (the thesis' §4.1 comparison).
"""
from __future__ import annotations

import dataclasses
import math
import os
import time
import warnings

import numpy as np

from .aperture import Aperture, Disk, get_aperture
from .backends import fft_engine
from .backends.registry import get_backend
from .camera import ThinLens
from .geometry import Box
from .options import BOUNDARIES, MODELS, RAY_MODELS
from .renderer import render
from .scene import Layer, Scene, as_scene
from ._interrupt import check
from ._validate import choice, finite_real, positive_int

__all__ = ["fit", "FitResult", "psnr", "write_fitted_scene", "RAY_KERNEL_MODELS"]

#: models whose convolution kernel is the ray kernel (no radius bias against a photograph):
#: the ray models, which trace it
RAY_KERNEL_MODELS = RAY_MODELS
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
#: points of the coarse scan of a radius interval (or of the focus distance, in dioptres)
SCAN = 9
FOCUS_SCAN = 17
#: relative MSE within which two focus distances explain the photograph equally well
EQUAL_FIT = 0.1
#: ... or within this absolute MSE (a photograph 8-bit quantised alone has MSE ~1.3e-6)
EQUAL_FLOOR = 1e-9


def psnr(mse: float, peak: float = 1.0) -> float:
    """Peak signal-to-noise ratio in dB of a mean squared error, for data of range ``peak``."""
    return math.inf if mse <= 0 else 10.0 * math.log10(peak * peak / mse)


@dataclasses.dataclass
class FitResult:
    """The fit of one aperture (and the comparison, when several were fitted).

    ``cocs`` are the fitted signed radii front to back (``radii`` their magnitudes) with the
    layers' ``names``; ``camera`` the fitted camera (``fit="camera"``); ``gain``/``offset`` the
    exposure (``photo ~ gain * render + offset``); ``mse``/``psnr`` over the region (PSNR for
    data in ``[0, 1]``); ``residual`` the region's ``photo - (gain * render + offset)``;
    ``scene`` the fitted scene; ``at_bound`` the parameters that sit at a bound of their search;
    ``alternatives`` other focus distances that fit as well; ``notes`` what the caller should
    know (bounds, ambiguity, the area-coverage bias); ``ray_radii`` the area-coverage bias
    removed by its smooth-content rule (``sqrt(r**2 - 1/3)``, only for a disk fitted with an
    area-coverage model: an upper estimate of the correction on textured content; a disk
    squeezed by ``s`` has ``2/3 / (1 + s**2)`` for ``1/3``); ``squeeze`` the aperture's
    anamorphic squeeze (1: none)."""

    aperture: str
    model: str
    mode: str
    names: list
    cocs: list
    gain: float
    offset: float
    mse: float
    psnr: float
    residual: np.ndarray
    scene: Scene
    region: tuple          # (x0, y0, x1, y1), as :attr:`box` names it
    camera: ThinLens | None = None
    at_bound: list = dataclasses.field(default_factory=list)
    alternatives: list = dataclasses.field(default_factory=list)
    notes: list = dataclasses.field(default_factory=list)
    ray_radii: list | None = None
    squeeze: float = 1.0
    evaluations: int = 0
    seconds: float = 0.0
    candidates: dict = dataclasses.field(default_factory=dict)

    @property
    def radii(self):
        return [abs(c) for c in self.cocs]

    @property
    def box(self) -> Box:
        """The pixels compared, with named fields."""
        return Box.from_xyxy(*self.region)

    def summary(self) -> str:
        """The fit as text: one line per layer, the exposure, the error, the notes."""
        ap = self.aperture + (f" (squeeze {self.squeeze:g})" if self.squeeze != 1.0 else "")
        lines = [f"fit      {self.mode} with model {self.model}, aperture {ap}, region "
                 f"x {self.region[0]}..{self.region[2]}, y {self.region[1]}..{self.region[3]}"]
        if self.camera is not None:
            lines.append(f"camera   focus distance {self.camera.focus_distance:.6g} m, f/{self.camera.f_number:.4g}")
        for i, (n, c) in enumerate(zip(self.names, self.cocs)):
            extra = f" (sigma {abs(c) / 2:.4g} px)" if self.aperture == "gaussian" else ""
            if self.ray_radii is not None:
                extra += f" (ray radius {self.ray_radii[i]:.4g} px)"
            lines.append(f"layer    {n}: radius {abs(c):.4g} px (coc {c:+.4g}){extra}")
        lines.append(f"exposure gain {self.gain:.6g}, offset {self.offset:+.6g}")
        lines.append(f"error    MSE {self.mse:.6g}, PSNR {self.psnr:.3f} dB ({self.evaluations} renders, "
                     f"{self.seconds:.2f} s)")
        if len(self.candidates) > 1:
            best = self.aperture
            for name, r in self.candidates.items():
                mark = "  <- best" if name == best else ""
                lines.append(f"compare  {name}: radii {', '.join(f'{v:.4g}' for v in r.radii)} px, "
                             f"PSNR {r.psnr:.3f} dB{mark}")
        lines += [f"note     {n}" for n in self.notes]
        return "\n".join(lines)


# ---------------------------------------------------------------------------
# inputs
# ---------------------------------------------------------------------------
def _photo_array(photo, shape):
    if isinstance(photo, (str, os.PathLike)):
        from . import io as dio  # a file only; OpenImageIO is imported there, lazily
        photo = dio.read_image(os.fspath(photo))
    a = np.asarray(photo)
    if a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.floating):
        raise TypeError(f"photo has dtype {a.dtype}; pass linear float data, or a file path "
                        "(8/16-bit files are linearised when read)")
    if a.ndim == 3 and a.shape[2] in (1, 2):
        a = a[..., 0]
    elif a.ndim == 3 and a.shape[2] in (3, 4):
        a = a[..., :3]
    elif a.ndim != 2:
        raise ValueError(f"photo must have shape (H, W) or (H, W, C) with C <= 4, got {a.shape}")
    if a.shape[:2] != tuple(shape):
        raise ValueError(f"photo is {a.shape[1]}x{a.shape[0]} px but the scene is {shape[1]}x{shape[0]} px")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"photo has {int(np.count_nonzero(~np.isfinite(a)))} non-finite value(s)")
    return a.astype(np.float64)


def _region(region, shape):
    """``region`` as ``(x0, y0, x1, y1)``: a :class:`~defocus_cl.geometry.Box`, or (deprecated)
    a plain sequence in that corner order."""
    H, W = shape
    if region is None:
        return (0, 0, W, H)
    if isinstance(region, Box):
        region = region.xyxy
    else:
        warnings.warn("fit(region=(x0, y0, x1, y1)) as a plain sequence is deprecated and will be removed "
                      "in the next release; pass defocus_cl.geometry.Box.from_xyxy(x0, y0, x1, y1), whose "
                      "fields are named", DeprecationWarning, stacklevel=3)
    try:
        x0, y0, x1, y1 = (int(v) for v in region)
    except (TypeError, ValueError):
        raise ValueError(f"region must be (x0, y0, x1, y1) pixels, got {region!r}") from None
    if not (0 <= x0 < x1 <= W and 0 <= y0 < y1 <= H):
        raise ValueError(f"region {region!r} must satisfy 0 <= x0 < x1 <= {W} and 0 <= y0 < y1 <= {H}")
    return (x0, y0, x1, y1)


class _Objective:
    """The render-and-compare of one fit: renders only a window around the region (as far as
    the largest radius can reach), caches evaluations, counts them, reports progress."""

    def __init__(self, scene, photo, region, model, aperture, boundary, backend, samples, reach, progress, total,
                 keep=None):
        self.layers = scene.layers
        H, W = scene.shape
        x0, y0, x1, y1 = region
        m = int(reach)
        self.win = (max(y0 - m, 0), min(y1 + m, H), max(x0 - m, 0), min(x1 + m, W))
        wy0, wy1, wx0, wx1 = self.win
        self.crop = (y0 - wy0, y1 - wy0, x0 - wx0, x1 - wx0)
        self.names = [lay.name for lay in self.layers]
        # the window's layers, made (converted, checked) once and placed at each evaluation's
        # radii: their pixels are shared, so the FFT engine keeps their spectra (see render)
        self.window_layers = [Layer(np.ascontiguousarray(lay.region(self.win)), coc=0.0, name=n)
                              for lay, n in zip(self.layers, self.names)]
        for lay in self.window_layers:
            lay.content_bbox()  # its content mask and box, found once: every placement shares them
        y = photo[y0:y1, x0:x1]
        self.grey = y.ndim == 2
        self.y = y
        self.keep = keep  # (h, w) bool: the region's pixels compared (None: all)
        ys = np.ascontiguousarray(y if keep is None else y[keep], np.float64).ravel()
        # the photograph's sums, once: each evaluation's fit of gain and offset is then five sums
        self._ys, self._sy, self._syy = ys, float(ys.sum()), float(ys @ ys)
        self.model, self.aperture, self.boundary, self.samples = model, aperture, boundary, samples
        self.backend = backend
        self.cache = {}
        self.count = 0
        self.progress, self.total = progress, total
        self.frame = (H, W)

    def scene_for(self, cocs, window=True):
        if window:
            lays = [lay.at_coc(float(c)) for lay, c in zip(self.window_layers, cocs)]
        else:
            lays = [Layer(lay.region((0, self.frame[0], 0, self.frame[1])), coc=float(c), name=n)
                    for lay, c, n in zip(self.layers, cocs, self.names)]
        return Scene(lays)

    def render(self, cocs):
        out = render(self.scene_for(cocs), model=self.model, aperture=self.aperture, boundary=self.boundary,
                     backend=self.backend, samples=self.samples)
        cy0, cy1, cx0, cx1 = self.crop
        x = np.asarray(out[cy0:cy1, cx0:cx1, :3], dtype=np.float64)
        if self.grey:
            x = x @ np.array([0.2126, 0.7152, 0.0722])
        return x

    def compare(self, x):
        """``(mse, gain, offset, residual)`` of the render ``x`` against the photograph (the
        residual over the whole region; the rest over the pixels compared)."""
        y, keep = self.y, self.keep
        xs, ys = (x, y) if keep is None else (x[keep], y[keep])
        xm, ym = xs.mean(), ys.mean()
        dx = xs - xm
        var = float((dx * dx).sum())
        gain = float((dx * (ys - ym)).sum()) / var if var > 0 else 1.0
        offset = float(ym - gain * xm)
        res = y - (gain * x + offset)
        r = res if keep is None else res[keep]
        return float((r * r).mean()), gain, offset, res

    def mse(self, x):
        """The MSE of :meth:`compare` from sums (no residual image): the least-squares gain and
        offset in closed form, in float64."""
        xs = np.ascontiguousarray(x if self.keep is None else x[self.keep], np.float64).ravel()
        n = xs.size
        sx, sxx, sxy = float(xs.sum()), float(xs @ xs), float(xs @ self._ys)
        var = sxx - sx * sx / n
        cov = sxy - sx * self._sy / n
        vy = self._syy - self._sy * self._sy / n
        if var <= 0:  # a flat render: the offset alone
            return max(vy, 0.0) / n
        return max(vy - cov * cov / var, 0.0) / n

    def __call__(self, cocs):
        key = tuple(round(float(c), 12) for c in cocs)
        hit = self.cache.get(key)
        if hit is not None:
            return hit
        check()
        mse = self.mse(self.render(key))
        self.cache[key] = mse
        self.count += 1
        if self.progress is not None:
            self.total = max(self.total, self.count + 1)
            self.progress(self.count, self.total, f"render {self.count}")
        return mse


# ---------------------------------------------------------------------------
# 1-D search
# ---------------------------------------------------------------------------
def _golden(f, a, b, tol):
    """Minimise ``f`` on ``[a, b]`` to about ``tol``: Brent's method (parabolic steps through
    the three best points, a golden-section step whenever a parabola is not trusted)."""
    if b - a <= tol:
        x = 0.5 * (a + b)
        return x, f(x)
    g = 1.0 - _GOLDEN
    x = w = v = a + g * (b - a)
    fx = fw = fv = f(x)
    d = e = 0.0
    for _ in range(100):
        m = 0.5 * (a + b)
        t1 = 0.25 * tol + 1e-12 * abs(x)
        if abs(x - m) <= 2 * t1 - 0.5 * (b - a):
            break
        golden = True
        if abs(e) > t1:  # try a parabola through x, w, v
            r = (x - w) * (fx - fv)
            q = (x - v) * (fx - fw)
            pp = (x - v) * q - (x - w) * r
            q = 2.0 * (q - r)
            if q > 0:
                pp = -pp
            q = abs(q)
            if abs(pp) < abs(0.5 * q * e) and q * (a - x) < pp < q * (b - x):
                e, d = d, pp / q
                u = x + d
                if u - a < 2 * t1 or b - u < 2 * t1:
                    d = t1 if x < m else -t1
                golden = False
        if golden:
            e = (b - x) if x < m else (a - x)
            d = g * e
        u = x + (d if abs(d) >= t1 else (t1 if d > 0 else -t1))
        fu = f(u)
        if fu <= fx:
            if u < x:
                b = x
            else:
                a = x
            v, fv, w, fw, x, fx = w, fw, x, fx, u, fu
        else:
            if u < x:
                a = u
            else:
                b = u
            if fu <= fw or w == x:
                v, fv, w, fw = w, fw, u, fu
            elif fu <= fv or v == x or v == w:
                v, fv = u, fu
    return x, fx


def _scan_then_golden(f, lo, hi, tol, n=SCAN):
    """The best of ``n`` points on ``[lo, hi]``, refined by :func:`_golden` between its
    neighbours; ``(x, f(x))``."""
    if hi - lo <= tol:
        x = 0.5 * (lo + hi)
        return x, f(x)
    xs = np.linspace(lo, hi, n)
    fs = [f(x) for x in xs]
    i = int(np.argmin(fs))
    a, b = xs[max(i - 1, 0)], xs[min(i + 1, n - 1)]
    x, fx = _golden(f, a, b, tol)
    return (x, fx) if fx <= fs[i] else (float(xs[i]), fs[i])


def _local_minima(f, lo, hi, n, tol):
    """Every local minimum of ``f`` on ``[lo, hi]`` seen on an ``n``-point scan, each refined:
    a list of ``(x, f(x))``, best first."""
    xs = np.linspace(lo, hi, n)
    fs = [f(x) for x in xs]
    out = []
    for i in range(n):
        left = fs[i - 1] if i > 0 else math.inf
        right = fs[i + 1] if i < n - 1 else math.inf
        if fs[i] <= left and fs[i] <= right and fs[i] < math.inf:
            a, b = xs[max(i - 1, 0)], xs[min(i + 1, n - 1)]
            x, fx = _golden(f, a, b, tol)
            out.append((x, fx) if fx <= fs[i] else (float(xs[i]), fs[i]))
    out.sort(key=lambda t: t[1])
    return out


# ---------------------------------------------------------------------------
# the fits
# ---------------------------------------------------------------------------
def _fit_cocs(obj, start, max_radius, tol, sweeps):
    n = len(start)
    c = [float(v) for v in start]
    side = []
    for k, v in enumerate(c):  # each layer keeps its side of the focus plane
        if v != 0:
            side.append(1.0 if v > 0 else -1.0)
        else:
            side.append(1.0 if (k == n - 1 or c[k + 1] > 0 or all(x == 0 for x in c[k + 1:])) else -1.0)
    bounds = {}
    for sweep in range(sweeps):
        moved = 0.0
        for k in range(n):
            lo = c[k - 1] if k > 0 else -max_radius
            hi = c[k + 1] if k < n - 1 else max_radius
            if side[k] > 0:
                lo = max(lo, 0.0)
            else:
                hi = min(hi, 0.0)
            if sweep > 0:  # later sweeps search near the current value
                span = max(0.25, 4 * tol)
                lo, hi = max(lo, c[k] - span), min(hi, c[k] + span)

            def f(v, k=k):
                trial = list(c)
                trial[k] = v
                return obj(trial)

            v, _ = _scan_then_golden(f, lo, hi, tol, SCAN if sweep == 0 else 3)
            moved = max(moved, abs(v - c[k]))
            c[k] = v
            glo = c[k - 1] if k > 0 else -max_radius
            ghi = c[k + 1] if k < n - 1 else max_radius
            bounds[k] = (glo, ghi)
        if moved <= tol:
            break
    at = []
    for k in range(n):
        glo, ghi = bounds[k]
        if abs(abs(c[k]) - max_radius) <= tol:
            at.append((obj.names[k], f"radius at max_radius = {max_radius:g} px"))
        elif (k > 0 and abs(c[k] - glo) <= tol and c[k] != 0) or (k < n - 1 and abs(c[k] - ghi) <= tol and c[k] != 0):
            at.append((obj.names[k], "radius at its neighbour's (the layer order bounds it)"))
    return c, at


def _camera_cocs(scene, cam):
    return [cam.coc(lay.depth) if lay.depth is not None else float(lay.coc) for lay in scene.layers]


def _fit_camera(obj, scene, focus_range, fit_fnum, fnum_range, tol_d, sweeps, max_radius):
    cam0 = scene.camera
    near, far = focus_range
    qlo, qhi = 1.0 / far, 1.0 / near

    def cam_at(q, N):
        return ThinLens(cam0.focal_length, N, 1.0 / q, cam0.pixel_pitch)

    def cost(q, N):
        cocs = _camera_cocs(scene, cam_at(q, N))
        if max(abs(v) for v in cocs) > max_radius:
            return math.inf
        return obj(cocs)

    q0, N = 1.0 / cam0.focus_distance, cam0.f_number
    tol_q = tol_d * q0  # a relative tolerance on the distance is one on the dioptres
    minima = _local_minima(lambda q: cost(q, N), qlo, qhi, FOCUS_SCAN, tol_q)
    if not minima or not math.isfinite(minima[0][1]):
        raise ValueError(f"every focus distance in {near:g}..{far:g} m blurs a layer beyond max_radius = "
                         f"{max_radius:g} px; raise max_radius or narrow focus_range")
    q = minima[0][0]
    if fit_fnum:
        llo, lhi = math.log(fnum_range[0]), math.log(fnum_range[1])
        for _ in range(sweeps):
            lN, _ = _scan_then_golden(lambda l: cost(q, math.exp(l)), llo, lhi, tol_d, SCAN)
            N = math.exp(lN)
            minima = _local_minima(lambda x: cost(x, N), max(qlo, q - 0.25 * q), min(qhi, q + 0.25 * q), 5, tol_q)
            q_new = minima[0][0]
            if abs(q_new - q) <= tol_q:
                q = q_new
                break
            q = q_new
        minima = [(q, cost(q, N))] + [m for m in minima if abs(m[0] - q) > 2 * tol_q]
    best = minima[0][1]
    equal = [m for m in minima if m[1] <= best * (1 + EQUAL_FIT) + EQUAL_FLOOR]
    chosen = min(equal, key=lambda m: abs(m[0] - q0))
    alts = [(float(1.0 / m[0]), float(m[1])) for m in equal if m is not chosen]
    at = []
    if abs(chosen[0] - qlo) <= tol_q or abs(chosen[0] - qhi) <= tol_q:
        at.append(("focus_distance", f"focus distance at its bound ({near:g}..{far:g} m)"))
    if fit_fnum and (abs(math.log(N) - math.log(fnum_range[0])) <= tol_d
                     or abs(math.log(N) - math.log(fnum_range[1])) <= tol_d):
        at.append(("f_number", f"f-number at its bound ({fnum_range[0]:g}..{fnum_range[1]:g})"))
    return cam_at(chosen[0], N), alts, at


def _one(scene, photo_a, region, model, ap_name, ap, mode, boundary, be, samples, max_radius, focus_range,
         fit_fnum, fnum_range, tol, sweeps, progress, start, saturation):
    t0 = time.perf_counter()
    reach = int(math.ceil(max_radius * ap.support)) + 2
    n = len(scene.layers)
    est = n * (SCAN + 14) + (sweeps - 1) * n * 12 if mode == "radii" else FOCUS_SCAN + 30
    x0, y0, x1, y1 = region
    y = photo_a[y0:y1, x0:x1]
    keep, notes, alts = None, [], []
    if saturation is not None:
        hot = (y >= saturation) if y.ndim == 2 else (y >= saturation).any(axis=2)
        if hot.any():
            if hot.all():
                raise ValueError(f"every pixel of the region reaches the saturation level {saturation!r}: "
                                 "nothing left to compare (pass saturation=None)")
            keep = ~hot
            notes.append(f"left out {int(hot.sum())} saturated photo pixel(s) (a channel >= {saturation:g})")
    obj = _Objective(scene, photo_a, region, model, ap, boundary, be, samples, reach, progress, est, keep)
    cam = None
    if mode == "radii":
        cocs, at = _fit_cocs(obj, start, max_radius, tol, sweeps)
    else:
        cam, alts, at = _fit_camera(obj, scene, focus_range, fit_fnum, fnum_range, tol, sweeps, max_radius)
        cocs = _camera_cocs(scene, cam)
        for d, m in alts:
            notes.append(f"focus distance {d:.6g} m fits as well (MSE {m:.6g}): the radii admit a focus in front of "
                         f"and one behind a layer; returned the one nearer the start "
                         f"({scene.camera.focus_distance:g} m)")
    mse, gain, offset, res = obj.compare(obj.render(cocs))
    for name, why in at:
        notes.append(f"{name}: the optimum sits at a bound: {why}")
    ray_radii = None
    squeeze = float(ap.squeeze)
    if model not in RAY_KERNEL_MODELS and isinstance(ap, Disk):
        # equal second moments, the two axes summed: (1 + s^2) r^2 / 4 + 2/12 against ... + 2/6
        bias, rule = (1.0 / 3.0, "1/3") if squeeze == 1.0 else (2.0 / 3.0 / (1.0 + squeeze * squeeze), None)
        ray_radii = [math.sqrt(max(c * c - bias, 0.0)) for c in cocs]
        notes.append(f"model {model!r} blurs with the area-coverage disk, sharper than a photograph's (ray) kernel: "
                     f"a true radius r fits larger, towards sqrt(r^2 + {rule or f'{bias:.4g}'}) on smooth content "
                     "(ray radii by that rule: " + ", ".join(f"{v:.4g}" for v in ray_radii)
                     + " px); model 'auto' fits r itself")
    if any(0 < abs(c) < 0.5 for c in cocs):
        notes.append("a radius below 0.5 px: an area-coverage disk under half a pixel is the identity, so no "
                     "photograph tells such radii apart (the layer is in focus)")
    if mode == "camera":
        fitted = scene.with_camera(cam)
    else:
        fitted = Scene([Layer(lay.region((0, scene.height, 0, scene.width)), coc=float(c), name=lay.name)
                        for lay, c in zip(scene.layers, cocs)])
    if progress is not None:
        progress(obj.total, obj.total, "done")
    return FitResult(aperture=ap_name, model=model, mode=mode, names=list(obj.names), cocs=[float(c) for c in cocs],
                     gain=gain, offset=offset, mse=mse, psnr=psnr(mse), residual=res, scene=fitted, region=region,
                     camera=cam, at_bound=[a for a, _ in at], alternatives=alts, notes=notes, ray_radii=ray_radii,
                     squeeze=squeeze, evaluations=obj.count, seconds=time.perf_counter() - t0)


def fit(scene, photo, *, model="auto", aperture="disk", region=None, fit="radii", f_number=False,
        boundary="zero", backend="auto", samples=None, max_radius=None, focus_range=None,
        f_number_range=(0.7, 64.0), saturation="auto", tol=None, sweeps=4, progress=None,
        squeeze=None) -> FitResult:
    """Fit the blur of ``scene``'s layers to a photograph of it.

    Parameters
    ----------
    scene : Scene
        The layers; their present radii (or camera) are the start.
    photo : array_like (H, W) or (H, W, C), or a path
        The photograph, linear light, the scene's size (its RGB is compared with the render's
        premultiplied colour; a grey photograph with the render's luminance).
    model : str
        Default ``"auto"``: its kernel is the ray model's, which photographs follow.
    aperture : str, Aperture, or a sequence of them
        Several are each fitted; the best (lowest MSE) is returned and ``candidates`` holds all.
    squeeze : float, optional
        The anamorphic squeeze given to each aperture (``get_aperture(a, squeeze=squeeze)``:
        the disk, polygon and image take one); None, each aperture's own.
    region : defocus_cl.geometry.Box, optional
        The pixels compared (half-open; default the frame), e.g.
        ``Box.from_xyxy(x0, y0, x1, y1)``.  A plain ``(x0, y0, x1, y1)`` sequence still works
        and is deprecated.
    fit : {"radii", "camera"}
        Each layer's radius, or the camera's focus distance (and f-number, ``f_number=True``)
        for layers that give depths.
    max_radius : float, optional
        The largest radius searched (default ``max(2 * max|c| + 8, 32)`` px, at most half the
        frame's smaller side).
    focus_range : (near, far), optional
        Metres searched for the focus distance (default a quarter of the nearest layer's depth to four
        times the farthest's, beyond the focal length).
    saturation : float, "auto" or None
        Photo pixels with a channel at or above this level are left out of the comparison
        (clipped highlights carry no blur).  ``"auto"``: 1.0 when the photograph's largest
        value is exactly 1.0 (a clipped 8/16-bit file), else nothing is left out.
    tol : float, optional
        Radii to ``tol`` px (default 0.01); camera: focus distance to ``tol`` relative
        (default 1e-4).
    progress : callable, optional
        ``progress(done, total, what)`` after every render (the total is an estimate that grows
        if the search needs more).

    Returns
    -------
    FitResult

    Examples
    --------
    >>> import numpy as np, defocus_cl as dc
    >>> rng = np.random.default_rng(1)
    >>> bg = np.ones((48, 48, 4)); bg[..., :3] = rng.random((48, 48, 3))
    >>> truth = dc.Scene([dc.Layer(bg, coc=3.0)])
    >>> photo = dc.render(truth, model="auto", backend="numpy")
    >>> r = dc.fit(dc.Scene([dc.Layer(bg, coc=1.0)]), photo, backend="numpy")
    >>> round(r.radii[0], 2)
    3.0
    """
    sc = as_scene(scene)
    if sc.camera is not None and sc.camera.field(sc.shape) is not None:
        raise ValueError(f"fit() does not model a tilted plane of focus or vignetting yet: the scene's camera has "
                         f"focus_tilt={sc.camera.focus_tilt!r}, vignetting={sc.camera.vignetting!r}; fit with an "
                         "untilted, unvignetted camera")
    choice("model", model, set(MODELS))
    choice("fit", fit, {"radii", "camera"})
    choice("boundary", boundary, set(BOUNDARIES))
    sweeps = positive_int("sweeps", sweeps)
    photo_a = _photo_array(photo, sc.shape)
    reg = _region(region, sc.shape)
    if isinstance(saturation, str):
        choice("saturation", saturation, {"auto"})
        saturation = 1.0 if float(photo_a.max()) == 1.0 else None
    elif saturation is not None:
        saturation = finite_real("saturation", saturation)
    if isinstance(aperture, (list, tuple)):
        if not aperture:
            raise ValueError("aperture: an empty list; give one aperture or several")
        aps = list(aperture)
    else:
        aps = [aperture]
    resolved = []
    for a in aps:
        ap = get_aperture(a, squeeze=squeeze)
        resolved.append((a if isinstance(a, str) else (ap.name if isinstance(ap, Aperture) else str(a)), ap))
    H, W = sc.shape
    start = list(sc.cocs)
    if fit == "camera":
        if sc.camera is None or all(lay.depth is None for lay in sc.layers):
            raise ValueError("fit='camera' needs a scene with a camera and layers that give depths "
                             "(fit='radii' fits layers placed by coc)")
        depths = [lay.depth for lay in sc.layers if lay.depth is not None]
        f = sc.camera.focal_length
        if focus_range is None:
            focus_range = (max(min(depths) / 4.0, 1.05 * f), 4.0 * max(depths))
        near, far = (finite_real("focus_range", v) for v in focus_range)
        if not (f < near < far):
            raise ValueError(f"focus_range must satisfy focal_length ({f:g} m) < near < far, got {focus_range!r}")
        focus_range = (near, far)
        lo_n, hi_n = (finite_real("f_number_range", v) for v in f_number_range)
        if not (0 < lo_n < hi_n):
            raise ValueError(f"f_number_range must satisfy 0 < low < high, got {f_number_range!r}")
        f_number_range = (lo_n, hi_n)
    cap = min(H, W) / 2.0
    if max_radius is None:
        max_radius = min(max(2.0 * max(abs(c) for c in start) + 8.0, 32.0), cap)
    else:
        max_radius = finite_real("max_radius", max_radius)
        if max_radius <= 0:
            raise ValueError(f"max_radius must be > 0 px, got {max_radius!r}")
    if tol is None:
        tol = 0.01 if fit == "radii" else 1e-4
    tol = finite_real("tol", tol)
    if tol <= 0:
        raise ValueError(f"tol must be > 0, got {tol!r}")
    be = get_backend(backend)
    results = {}
    for i, (name, ap) in enumerate(resolved):
        def report(done, total, what, i=i, name=name):
            progress(i * 1000 + int(1000 * done / max(total, 1)), 1000 * len(resolved), f"{name}: {what}")
        part = report if progress is not None else None
        with fft_engine.keep_spectra():  # the window layers' forward transforms, reused at every radius
            results[name] = _one(sc, photo_a, reg, model, name, ap, fit, boundary, be, samples, max_radius,
                                 focus_range, f_number, f_number_range, tol, sweeps, part, start, saturation)
    best = min(results.values(), key=lambda r: r.mse)
    if len(results) > 1:
        best.candidates = results
        others = [r for r in results.values() if r is not best]
        best.notes.append(f"aperture {best.aperture!r} explains the photograph better than "
                          + ", ".join(f"{r.aperture!r} ({r.psnr:.2f} dB)" for r in others)
                          + f" at {best.psnr:.2f} dB")
    for n in best.notes:
        if "sits at a bound" in n:
            warnings.warn(f"fit: {n}", RuntimeWarning, stacklevel=2)
    return best


# ---------------------------------------------------------------------------
# the fitted scene file
# ---------------------------------------------------------------------------
def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    s = str(v).replace("\\", "\\\\").replace('"', '\\"')
    return f'"{s}"'


def write_fitted_scene(result: FitResult, source, path):
    """Write the fitted scene as a scene file ``path`` (``.toml``: the source file's layers with
    the fitted radii or camera, its images referenced from ``path``'s folder; ``.exr``: a layered
    EXR with the pixels), atomically."""
    from . import io as dio
    from .scenefile import load_scene, save_layered_exr
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    src = os.fspath(source)
    if ext == ".exr":
        defaults = load_scene(src).defaults if os.path.splitext(src)[1].lower() in (".toml", ".exr") else {}
        defaults = dict(defaults, model=result.model,
                        aperture=result.aperture if isinstance(result.aperture, str) else None,
                        squeeze=result.squeeze if result.squeeze != 1.0 else None)
        return save_layered_exr(path, result.scene, defaults=defaults)
    if ext != ".toml":
        raise ValueError(f"{path}: a fitted scene is written as .toml or .exr, got {ext or '(none)'!r}")
    if os.path.splitext(src)[1].lower() != ".toml":
        raise ValueError(f"{path}: a .toml fitted scene needs a .toml source scene, got {src!r} (write .exr)")
    try:
        import tomllib as toml
    except ImportError:  # pragma: no cover - Python 3.10
        import tomli as toml
    with open(src, "rb") as fh:
        doc = toml.load(fh)
    sdir = os.path.dirname(os.path.abspath(src))
    odir = os.path.dirname(os.path.abspath(path))
    cocs = dict(zip(result.names, result.cocs))
    lines = [f"# defocus_cl scene file: fitted ({result.mode}, model {result.model}, aperture {result.aperture}, "
             f"PSNR {result.psnr:.3f} dB) from {os.path.basename(src)}", ""]
    cam = dict(doc.get("camera", {}))
    if result.camera is not None:
        cam["focus_distance"] = result.camera.focus_distance
        cam["f_number"] = result.camera.f_number
    if cam:
        lines.append("[camera]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in cam.items()]
        lines.append("")
    defaults = dict(doc.get("defaults", {}))
    defaults["model"] = result.model
    if isinstance(result.aperture, str):
        ap = result.aperture
        full = ap if os.path.isabs(ap) or not os.path.isfile(os.path.join(sdir, ap)) else os.path.join(sdir, ap)
        defaults["aperture"] = os.path.relpath(full, odir) if os.path.isfile(full) else ap
    defaults.pop("squeeze", None)
    if result.squeeze != 1.0:
        defaults["squeeze"] = result.squeeze
    lines.append("[defaults]")
    lines += [f"{k} = {_toml_value(v)}" for k, v in defaults.items()]
    for t in doc.get("layers", []):
        t = dict(t)
        img = t["image"]
        full = img if os.path.isabs(img) else os.path.join(sdir, img)
        t["image"] = os.path.relpath(full, odir)
        name = t.get("name") or os.path.splitext(os.path.basename(img))[0]
        if result.mode == "radii":
            c = next((v for n, v in cocs.items() if name in n.split("+")), None)
            if c is not None:
                t.pop("depth", None)
                t["coc"] = c
        lines += ["", "[[layers]]"] + [f"{k} = {_toml_value(v)}" for k, v in t.items()]
    text = "\n".join(lines) + "\n"
    with dio.atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
    return path
