"""The aperture base class, the footprint it hands the backends, and the checks and cache
between an aperture's hooks and the models (docs/design.md §2, "Aperture").

A subclass implements :meth:`Aperture.coverage` (and :meth:`Aperture.samples` for the ray
models); the models call :meth:`Aperture.footprint`, :meth:`Aperture.ray_footprint` and
:meth:`Aperture.ray_samples`, which check what the hooks return and cache it.
"""
from __future__ import annotations

import dataclasses
import math
import warnings
from functools import cached_property

import numpy as np

from .._cache import LRU
from .._validate import finite_real

_FOOTPRINTS = LRU(64)  # the most recent footprints, by aperture and signed coc
_KINDS = ("identity", "separable", "spans")


def _finite_coc(coc) -> float:
    """The signed circle of confusion ``coc`` as a float, refused when it is not finite."""
    return finite_real("coc", coc)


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



def _legacy_coverage(self, coc):
    return self._footprint(coc)


class Aperture:
    """Base class of the apertures; subclass it to write one.

    An aperture is a function ``a(s)`` on the normalised lens disk.  A subclass implements

    * :meth:`coverage` ``(coc)``: its gather kernel at a signed circle of confusion ``coc``
      (pixels), as non-negative weights at any scale (the area of each pixel it covers, say);
    * :meth:`samples` ``(n)``: aperture points ``s`` and their weights, for the ray models
      (``rpb``, and ``auto``'s ray tiles);
    * ``support``: how far ``a`` reaches, in units of ``|c|``: every kernel weight lies within
      ``support * |coc|`` pixels of the centre and every sample within ``|s| <= support``.
      The planner crops and culls by it; a kernel or sample beyond it is refused, naming it.

    and may implement :meth:`ray_coverage` ``(coc)`` (the kernel the ray model converges to;
    set ``ray_footprint_exact = True`` when it is exact) and :meth:`key` with
    ``cacheable = True`` (its kernels are then cached; ``cacheable`` is declared per class and
    not inherited, so a subclass of a built-in aperture is not cached on its parent's key).

    The models call the checked forms: :meth:`footprint`, :meth:`ray_footprint`,
    :meth:`ray_samples`, :meth:`reach` and :meth:`kernel`; a subclass does not override them.

    Examples
    --------
    A square box aperture, ``2 |c| + 1`` pixels wide (its corners lie ``sqrt(2) |c|`` out):

    >>> import math, numpy as np
    >>> class Box(Aperture):
    ...     name = "box"
    ...     support = math.sqrt(2)
    ...     def coverage(self, coc):
    ...         h = int(abs(coc))
    ...         return np.ones((2 * h + 1, 2 * h + 1))
    ...     def samples(self, n):
    ...         m = max(int(math.sqrt(n)), 1)
    ...         u = (np.arange(m) + 0.5) / m * 2 - 1          # cell centres over [-1, 1]
    ...         x, y = np.meshgrid(u, u)
    ...         return np.stack([x.ravel(), y.ravel()], axis=1), np.full(m * m, 1.0 / (m * m))
    >>> Box().kernel(1.0).tolist() == [[1 / 9] * 3] * 3
    True
    """

    name = "aperture"
    #: support radius of ``a(s)`` in units of ``|c|``
    support = 1.0
    #: whether :meth:`ray_footprint` is exactly the kernel the ray model converges to (then
    #: ``auto`` takes a ray pixel's front-layer colour term from the convolution)
    ray_footprint_exact = False
    #: whether :meth:`key` names everything this class's kernels depend on, so that they may be
    #: cached (declared per class: a subclass that does not set it is not cached)
    cacheable = False
    #: ``"luminance"``: one kernel for every colour channel; ``"rgb"``: a colour aperture, whose
    #: red, green and blue each have their own (:attr:`channel_apertures`; docs/design.md §7)
    channels = "luminance"
    #: the anamorphic squeeze (vertical over horizontal radius; ``Disk``, ``Polygon`` and
    #: ``ImageAperture`` take ``squeeze=``): 1 for every other aperture
    squeeze = 1.0

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "cacheable" not in cls.__dict__:
            cls.cacheable = False
        if "_footprint" in cls.__dict__ and "coverage" not in cls.__dict__:
            warnings.warn(f"{cls.__qualname__}._footprint(c) is deprecated and will be removed: implement "
                          "coverage(coc) (weights at any scale, or a Footprint) instead", DeprecationWarning,
                          stacklevel=2)
            cls.coverage = _legacy_coverage

    # -- the hooks a subclass implements -------------------------------------------------
    def coverage(self, coc):
        """The gather kernel at signed circle of confusion ``coc`` (pixels, never 0).

        Returns a square array of odd side, centred on its middle pixel, of non-negative finite
        weights at any scale: ``out(x) = sum_d K[d] P(x + d)``, the direction of a ray
        ``x + c s``, so an asymmetric aperture's kernel at ``c < 0`` is its point reflection.
        :meth:`footprint` normalises it to sum 1 and trims all-zero outer rings.  A
        :class:`Footprint` may be returned instead, to declare a separable kernel; its weights
        are taken as they are when they sum to 1 (within 1e-9), else scaled to.
        """
        raise NotImplementedError(f"{type(self).__name__} must implement coverage(coc), the kernel at a signed coc")

    def ray_coverage(self, coc):
        """The kernel the ray model (bilinear taps) converges to at ``coc``, as :meth:`coverage`
        returns one, or None (the default) when the aperture has no such form: then
        :meth:`ray_footprint` is :meth:`footprint`."""
        return None

    def samples(self, n: int):
        """``n``-ish aperture points ``s`` (shape ``(m, 2)``, x then y, ``|s| <= support``) and
        ``m`` non-negative weights summing to 1, for the ray models."""
        raise NotImplementedError(f"{type(self).__name__} must implement samples(n) for the ray models")

    def key(self):
        """What the kernels and samples depend on, hashable (the cache key of a ``cacheable``
        class)."""
        return (self.name,)

    @property
    def channel_apertures(self):
        """A colour aperture's three monochrome apertures (red, green, blue), or None (the
        default): one kernel serves every channel.  They share the colour aperture's centre and
        ``support``; a colour aperture also implements :meth:`channel_samples`."""
        return None

    def channel_samples(self, n: int):
        """A colour aperture's ray samples: ``(m, 2)`` points and ``(m, 3)`` weights (each
        column one channel's, summing to 1); None (the default) for a monochrome aperture."""
        return None

    # -- the checked forms the models call -----------------------------------------------
    def footprint(self, coc) -> Footprint:
        """Normalised float64 gather kernel at signed circle of confusion ``coc`` (pixels).

        Footprints of a ``cacheable`` class are cached (the most recent few, by aperture and
        coc) and read-only: a render asks for each layer's more than once, and a polygon's
        clipping is not free."""
        c = _finite_coc(coc)
        if c == 0.0:
            return _identity()
        return self._cached("area", c, self._area_footprint)

    def ray_footprint(self, coc) -> Footprint:
        """The kernel the ray model (bilinear taps) converges to for one plane.

        It is the aperture smoothed by a bilinear tent; ``auto`` convolves with it outside its
        ray tiles so the two regions meet without a seam.  Apertures without :meth:`ray_coverage`
        return :meth:`footprint`."""
        c = _finite_coc(coc)
        if c == 0.0:
            return _identity()
        return self._cached("ray", c, self._ray_footprint)

    def kernel(self, coc=None, *, radius=None) -> np.ndarray:
        """The normalised float64 kernel at signed circle of confusion ``coc`` (sums to 1;
        :meth:`footprint`'s weights).  ``radius=`` is a deprecated alias of ``coc``."""
        if radius is not None:
            if coc is not None:
                raise TypeError("kernel() takes coc, not both coc and its deprecated alias radius")
            warnings.warn("kernel(radius=) is deprecated: the argument is the signed coc, kernel(coc=)",
                          DeprecationWarning, stacklevel=2)
            coc = radius
        if coc is None:
            raise TypeError("kernel() missing the signed circle of confusion coc")
        return self.footprint(coc).weights

    def channel_footprints(self, coc) -> tuple:
        """The red, green and blue kernels at ``coc`` (:meth:`footprint` of each of
        :attr:`channel_apertures`); a monochrome aperture's :meth:`footprint` three times."""
        aps = self.channel_apertures
        if aps is None:
            fp = self.footprint(coc)
            return (fp, fp, fp)
        return tuple(a.footprint(coc) for a in aps)

    def channel_ray_footprints(self, coc) -> tuple:
        """:meth:`ray_footprint` per colour channel, as :meth:`channel_footprints`."""
        aps = self.channel_apertures
        if aps is None:
            fp = self.ray_footprint(coc)
            return (fp, fp, fp)
        return tuple(a.ray_footprint(coc) for a in aps)

    def channel_ray_samples(self, n: int):
        """:meth:`channel_samples`, checked as :meth:`ray_samples` (each column of weights sums
        to 1); a monochrome aperture's :meth:`ray_samples` with its weights in three columns."""
        got = self.channel_samples(n) if self.channel_apertures is not None else None
        if got is None:
            s, w = self.ray_samples(n)
            return s, np.repeat(w[:, None], 3, axis=1)
        s, w = got
        s = np.asarray(s, dtype=np.float64)
        w = np.asarray(w, dtype=np.float64)
        if s.ndim != 2 or s.shape[1] != 2 or w.shape != (s.shape[0], 3) or s.shape[0] == 0:
            raise ValueError(f"aperture {self.name!r}: channel_samples({n}) must return (m, 2) points and (m, 3) "
                             f"weights, got shapes {s.shape} and {w.shape}")
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(w)) and w.min() >= 0):
            raise ValueError(f"aperture {self.name!r}: channel_samples({n}) returned non-finite points or negative "
                             "weights")
        self._check_support(s, n)
        if np.abs(w.sum(axis=0) - 1.0).max() > 1e-9:
            raise ValueError(f"aperture {self.name!r}: channel_samples({n}) weights sum to {w.sum(axis=0)!r} per "
                             "channel, not 1")
        return s, w

    def reach(self, coc) -> int:
        """Pixels a kernel weight or a ray tap of this aperture may lie from its centre at
        ``coc``: ``ceil(support * |coc|) + 1`` (0 in focus)."""
        radius = abs(float(coc))
        return 0 if radius == 0 else int(math.ceil(radius * self.support)) + 1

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
        self._check_support(s, n)
        if abs(w.sum() - 1.0) > 1e-9:
            raise ValueError(f"aperture {self.name!r}: samples({n}) weights sum to {w.sum()!r}, not 1")
        return s, w

    def _check_support(self, s, n):
        far = float(np.sqrt((s * s).sum(axis=1)).max())
        if far > self.support * (1 + 1e-9):
            raise ValueError(f"aperture {self.name!r}: a sample lies at |s| = {far:.6g}, beyond its declared "
                             f"support {self.support!r}; set support >= {far:.6g}")

    def __repr__(self):
        return f"{type(self).__name__}()"

    # -- between the two -----------------------------------------------------------------
    def _cached(self, what, c, make) -> Footprint:
        if not type(self).cacheable:  # a user's aperture: its key may not say it all
            return make(c)
        key = (what, type(self), self.key(), c)
        fp = _FOOTPRINTS.get(key)
        if fp is None:
            fp = make(c)
            fp.weights.flags.writeable = False
            _FOOTPRINTS.put(key, fp)
        return fp

    def _area_footprint(self, c) -> Footprint:
        return self._checked(self.coverage(c), c, trim=True)

    def _ray_footprint(self, c) -> Footprint:
        k = self.ray_coverage(c)
        return self.footprint(c) if k is None else self._checked(k, c, trim=False)

    def _checked(self, k, c, *, trim) -> Footprint:
        """The footprint of a hook's kernel ``k`` at ``c``: refused when it is not a finite,
        non-negative, odd square or reaches beyond ``support``; normalised to sum 1 (the
        identity where it has no finite positive sum: a shape far below a pixel); all-zero
        outer rings trimmed when ``trim`` (a symmetric trim keeps the kernel centred)."""
        given = k if isinstance(k, Footprint) else None
        wts = np.asarray(given.weights if given is not None else k, dtype=np.float64)
        if wts.ndim != 2 or wts.shape[0] != wts.shape[1] or wts.shape[0] % 2 != 1:
            raise ValueError(f"aperture {self.name!r}: kernel at coc {c!r} must be a square array of odd side, "
                             f"got shape {wts.shape}")
        if not np.all(np.isfinite(wts)):
            raise ValueError(f"aperture {self.name!r}: kernel at coc {c!r} has "
                             f"{int(np.count_nonzero(~np.isfinite(wts)))} non-finite weight(s)")
        if wts.min() < 0:
            raise ValueError(f"aperture {self.name!r}: kernel at coc {c!r} has negative weight "
                             f"{float(wts.min())!r}; apertures must be non-negative")
        s = wts.sum()
        if not (s > 0 and math.isfinite(s)):
            return _identity()
        if given is None:
            w = wts / s
            fp = Footprint(w, "spans" if w.shape[0] > 1 else "identity", None, c, self.name)
        else:
            fp = self._given(given, wts, s, c)
        if trim:
            fp = _trimmed(fp)
        limit = self.reach(c)
        if fp.half > limit:
            raise ValueError(
                f"aperture {self.name!r}: kernel at coc {c!r} reaches {fp.half} px, beyond its declared "
                f"support ({self.support!r} x |c| -> {limit} px); set support >= {fp.half / abs(c):.4g}")
        return fp

    def _given(self, fp, wts, s, c) -> Footprint:
        """A :class:`Footprint` a hook returned: its kind checked, its weights scaled to sum 1."""
        side = wts.shape[0]
        if fp.kind not in _KINDS:
            raise ValueError(f"aperture {self.name!r}: footprint kind must be one of {list(_KINDS)}, "
                             f"got {fp.kind!r}")
        w1 = None if fp.w1d is None else np.asarray(fp.w1d, dtype=np.float64)
        if fp.kind == "separable" and (w1 is None or w1.shape != (side,)):
            raise ValueError(f"aperture {self.name!r}: a separable footprint needs w1d of length {side}")
        kind = fp.kind if side > 1 else "identity"
        if kind == "identity" and side != 1:
            raise ValueError(f"aperture {self.name!r}: an identity footprint is 1 x 1, got {wts.shape}")
        if abs(s - 1.0) > 1e-9:
            wts = wts / s
            w1 = None if w1 is None else w1 / math.sqrt(s)
        elif wts is fp.weights and w1 is fp.w1d and kind == fp.kind:
            return fp
        return Footprint(wts, kind, w1, fp.coc, fp.aperture)


def _trimmed(fp: Footprint) -> Footprint:
    """``fp`` without its all-zero outer rings."""
    w = fp.weights
    t = 0
    while w.shape[0] - 2 * t > 1:
        ring = np.concatenate([w[t, t:w.shape[1] - t], w[-1 - t, t:w.shape[1] - t],
                               w[t:w.shape[0] - t, t], w[t:w.shape[0] - t, -1 - t]])
        if np.any(ring != 0):
            break
        t += 1
    if not t:
        return fp
    w = w[t:w.shape[0] - t, t:w.shape[1] - t]
    w1 = fp.w1d[t:fp.w1d.size - t] if fp.w1d is not None else None
    kind = fp.kind if w.shape[0] > 1 else "identity"
    return Footprint(np.ascontiguousarray(w), kind, w1, fp.coc, fp.aperture)
