"""The backend interface: the few primitives every model is written against.

An *image* is a backend-owned handle to an ``(H, W, 4)`` premultiplied RGBA
array (NumPy float64 array, or an OpenCL float4 buffer).  The renderer
(:mod:`defocus_cl.renderer`) and the planner use only the methods declared here, so each
model exists once and nothing asks a backend what it is.

:class:`Backend` is an abstract base class.  Its primitives (:meth:`~Backend.upload`,
:meth:`~Backend.download`, :meth:`~Backend.zeros`, :meth:`~Backend.convolve`,
:meth:`~Backend.beta`, :meth:`~Backend.composite`, :meth:`~Backend.epc_divide`,
:meth:`~Backend.under`, :meth:`~Backend.add`, :meth:`~Backend.rpb`,
:meth:`~Backend.describe`) are abstract: a backend that lacks one cannot be made (a
``TypeError`` names what is missing).  Every method added later has a default here, what a
backend without asynchronous transfers, device memory or scratch buffers (the NumPy
reference) does, so a backend written against an earlier release keeps working.

Positions are points ``(x, y)`` (:class:`~defocus_cl.geometry.Point`); sizes and shapes are
array shapes ``(h, w)``.  ``composite``, ``add`` and ``rpb`` once took their positions as
``(y, x)`` (``dst=``, ``src=``, ``origin=``) and ``rpb`` its frame-edge choice as
``edges="zero"|"clamp"``: callers passing those keywords get a ``DeprecationWarning`` and the
same result, and a backend class that still implements them is called with them (converted;
one ``DeprecationWarning`` when the class is made).

:meth:`~Backend.convolve_composite` and :meth:`~Backend.upload_window` are capabilities with
defaults made of the primitives: a backend may fuse the convolution's last stage with the
coombs step, and read a window of a host layer in place.  :meth:`~Backend.composite_channel`
and :meth:`~Backend.convolve_composite_channel` are the coombs step (and MCB's sum) of one
colour channel, for colour apertures; the first has a host-memory default.

The registry of backends by name is :mod:`defocus_cl.backends.registry`.
"""
from __future__ import annotations

import abc
import functools
import inspect
import warnings
import weakref
from typing import Sequence

import numpy as np

from ..aperture import Footprint
from ..geometry import Point
from ..options import BOUNDARIES

__all__ = ["Backend", "MIN_RATIO_COVERAGE", "check_front", "check_boundary", "check_weights", "composite_channel",
           "implements", "members"]

#: ``rpb(front=...)``: below this convolved front coverage its colour is taken as it is,
#: not rescaled (both backends, and the ``rpb_gather`` kernel's ``-DMIN_RATIO_COVERAGE``)
MIN_RATIO_COVERAGE = 1e-3

#: ``rpb(edges=)``'s values, deprecated, as ``boundary=`` names them
EDGES_TO_BOUNDARY = {"zero": "zero", "clamp": "epc"}


class Backend(abc.ABC):
    """What a backend implements: the primitives below (abstract) and, optionally, the
    capabilities after them (defaults for a host-memory, synchronous backend).

    A backend sets the class attributes :attr:`name` and :attr:`dtype` and is made available
    by name through :func:`~defocus_cl.backends.registry.register_backend`.
    """

    name: str
    #: dtype of what :meth:`download` returns
    dtype: np.dtype

    # -- primitives: every backend implements these ------------------------------------
    @abc.abstractmethod
    def upload(self, rgba: np.ndarray):
        """Host ``(H, W, 4)`` float64 array -> image."""

    @abc.abstractmethod
    def download(self, img) -> np.ndarray:
        """Image -> host ``(H, W, 4)`` array of :attr:`dtype`."""

    @abc.abstractmethod
    def zeros(self, shape):
        """A zero image of shape ``(H, W)``."""

    @abc.abstractmethod
    def convolve(self, img, footprint: Footprint):
        """Same-size, zero-padded gather convolution ``h * img`` (all four channels)."""

    @abc.abstractmethod
    def beta(self, shape, footprint: Footprint):
        """The EPC normaliser ``h * 1_image`` for an image of ``shape`` (an opaque handle)."""

    @abc.abstractmethod
    def composite(self, acc, hp, beta=None, *, at=Point(0, 0), src_at=Point(0, 0), size=None):
        """Back-to-front coombs step on a region: ``acc <- hp' + (1 - hp'.a) acc`` with
        ``hp' = hp / beta`` when ``beta`` is given (exactly 0 where ``beta == 0``) and
        ``hp'.a`` clamped to ``[0, 1]``.  The region, of shape ``size = (h, w)`` (default: all
        of ``hp``), starts at the point ``at = (x, y)`` in ``acc`` and at ``src_at = (x, y)``
        in ``hp`` and ``beta``.  Returns ``acc``, updated in place."""

    @abc.abstractmethod
    def epc_divide(self, hp, beta):
        """``hp / beta`` (exactly 0 where ``beta == 0``), alpha clamped to ``[0, 1]``."""

    @abc.abstractmethod
    def under(self, acc, layer):
        """Front-to-back in-focus step for MCB: returns ``q = (1 - acc.a) layer`` and
        updates ``acc <- acc + q`` in place (``acc`` starts as zeros)."""

    @abc.abstractmethod
    def add(self, a, b, *, at=Point(0, 0), src_at=Point(0, 0), size=None, weights=None):
        """``a += b`` on a region (``at``, ``src_at`` and ``size`` as in :meth:`composite`),
        alpha clamped to ``[0, 1]`` (MCB's sum of components passes 1 at edges).  ``weights``:
        ``(wx, wy)``, host arrays of the region's width and height: ``a += wx[i] wy[j] b``, or
        a host ``(h, w)`` plane of weights (the lens field's blend of tile kernels,
        docs/design.md §8).  Returns ``a``."""

    def convolve_field(self, img, region, spec, need=None):
        """The lens field's per-pixel disk kernel (:mod:`defocus_cl.lens_kernel`, docs/design.md
        §8): ``img`` (the window) convolved over ``region = (y0, y1, x0, x1)`` of it with the
        kernel ``spec`` (a :class:`~defocus_cl.lens_kernel.FieldDisk`) gives at each pixel, as an
        image of the region's size.  ``need``: a host bool array of the region's shape; pixels
        where it is False may come out as 0 (``auto``'s rays overwrite them).  A backend without
        it leaves the planner's tiles to do it."""
        raise NotImplementedError(f"{type(self).__name__} has no per-pixel field kernel")

    @abc.abstractmethod
    def rpb(self, layers: Sequence, cocs: Sequence[float], samples: np.ndarray, weights: np.ndarray,
            *, out=None, tiles=None, tile_size: int = 16, offset=Point(0, 0), mask=None, boundary="zero",
            front=None, back=None, field=None, support=1.0, ramps=None):
        """Ray gather (docs/design.md, "rpb") over ``layers`` front to back for aperture points ``samples``
        (``(m, 2)``, x then y) with ``weights`` (sum 1); bilinear taps.  A colour aperture's
        ``weights`` are ``(m, 3)``, a column per colour channel (each summing to 1): the same rays
        and transmittance, each channel weighted and normalised by its own column, the alpha by
        the green's (docs/design.md §7); not with ``front``/``back``.
        With ``tiles`` (a list of ``(x, y)`` origins of ``tile_size`` squares in ``out``) only
        those pixels are computed, written into ``out`` (which keeps the rest).  Output pixel
        ``(x, y)`` looks at layer pixel ``(x, y) + offset`` (``offset`` a point ``(x, y)``: the
        layers may carry a halo).  A boolean ``mask`` shaped like ``out`` limits the written
        pixels further.

        ``boundary`` is the render's frame-edge choice (:data:`defocus_cl.BOUNDARIES`), carried
        out the rays' way: ``"zero"``, rays leaving the layers see nothing; ``"epc"``, they
        see the layers' nearest edge pixel (the scene is taken to continue past the frame).
        The convolutions carry out ``"epc"`` differently, dividing by :meth:`beta`
        (docs/design.md, "auto").

        ``front``: ``layers[0]`` (defocused) already convolved with the kernel the ray taps
        converge to (:meth:`~defocus_cl.aperture.Aperture.ray_footprint`), same shape as the
        layers.  The front's colour term is then taken from it and only its alpha is sampled
        (for the layers behind): the same expectation without that term's sampling error, and
        cheaper rays.  Needs ``boundary="zero"``.

        ``back`` (with ``front``, two layers, both defocused): ``layers[1]`` convolved likewise.
        ``mask`` then holds an estimator per pixel: 1 = ``front + E[(1 - A_0) P_1]``, 2 =
        ``front + back - E[A_0 P_1]`` (same expectation; rays whose front taps are all
        transparent cost nothing there).  The OpenCL kernel takes the choice per 4-pixel run
        (output columns ``4m .. 4m+3``): the caller gives all wanted pixels of a run one value.
        In both forms the alpha channel's front coverage comes from the rays, so a ray bundle
        that ends on opaque layers has coverage 1.

        ``field``: the lens field's terms in the layers' window coordinates, ``(ramp0, gx, gy,
        o0x, o0y, kv)`` (:func:`defocus_cl.lens.window_terms`; docs/design.md §8): layer pixel
        ``(x, y)``'s rays cross layer ``k`` at ``c_k + ramp0 + gx x + gy y`` and take only the
        samples within ``support`` of ``support * (o0x + kv x, o0y + kv y)``, renormalised per
        pixel.  ``ramps``: per layer, the factor on the ramp (1 by default; 0 for a layer whose
        ``c`` holds the tilt already).  Not with ``front``/``back``."""

    @abc.abstractmethod
    def describe(self) -> str:
        """One line naming the backend and its device."""

    # -- capabilities, with defaults: what a host-memory, synchronous backend does ---------
    #: images can stay on a device and be handed out as device arrays (``device_output``)
    device_resident: bool = False

    @property
    def pixel_bytes(self) -> int:
        """Bytes of one RGBA pixel of an image on this backend (the planner's memory unit)."""
        return 4 * np.dtype(self.dtype).itemsize

    def device_limits(self):
        """``(global memory bytes, largest single buffer bytes)`` of the device, or None when
        images live in host memory (no device budget applies)."""
        return None

    def scratch_estimate(self, shape, footprint: Footprint) -> dict:
        """Upper bound of the scratch a convolution of a ``shape = (h, w)`` image with
        ``footprint`` keeps cached, by buffer (``{"buffer": bytes}``; one buffer set per name is
        reused for every size, so the planner takes the largest per name)."""
        return {}

    @property
    def scratch_bytes(self) -> int:
        """Bytes of scratch cached now."""
        return 0

    def release_scratch(self):
        """Free cached scratch and buffers held for reuse."""

    def hold_within(self, limit):
        """Keep buffers held for reuse only while the total stays within ``limit`` bytes."""

    def from_device(self, array):
        """An image copied on the device from ``array`` (a device array a layer came from), or
        None when ``array`` is not this backend's (it is then uploaded from the host)."""
        return None

    def download_async(self, img):
        """Start copying ``img`` to the host; returns ``wait()`` giving the host array."""
        out = self.download(img)
        return lambda: out

    def finish(self):
        """Wait until every enqueued operation has run."""

    def convolve_composite(self, acc, img, footprint: Footprint, beta=None, *, at=Point(0, 0),
                           src_at=Point(0, 0), size=None):
        """:meth:`composite` of ``convolve(img, footprint)`` into ``acc`` (``beta``, ``at``,
        ``src_at`` and ``size`` as there; an identity footprint composites ``img`` itself).
        Returns ``acc``.  Default: the two primitives, one after the other; a backend may fuse
        them so that the convolved layer is never stored."""
        hp = img if footprint.kind == "identity" else self.convolve(img, footprint)
        return self.composite(acc, hp, beta, at=at, src_at=src_at, size=size)

    def composite_channel(self, acc, hp, channel, beta=None, *, at=Point(0, 0), src_at=Point(0, 0), size=None,
                          alpha=False, add=False):
        """One colour channel of the :meth:`composite` step, for a colour aperture whose
        channels each have their own kernel (docs/design.md §7): with ``hp' = hp / beta``
        (exactly 0 where ``beta == 0``) and ``a = clamp(hp'.a, 0, 1)``, channel ``c = channel``
        (0, 1, 2: red, green, blue) of ``acc`` becomes ``hp'.c + (1 - a) acc.c`` -- the colour
        composited with its own blurred alpha -- and with ``alpha`` the alpha ``a + (1 - a)
        acc.a``.  ``add=True`` is MCB's sum instead (:meth:`add`): ``acc.c += hp'.c``, with
        ``alpha`` ``acc.a = clamp(acc.a + hp'.a, 0, 1)``.  ``at``, ``src_at`` and ``size`` as in
        :meth:`composite`; the other channels of ``acc`` are left as they are.  Returns ``acc``.

        Default: on the host, for a backend whose :meth:`download` of ``acc`` is ``acc`` itself
        (host memory); a device backend implements it."""
        host = self.download(acc)
        if host is not acc:
            raise NotImplementedError(f"backend {self.name!r} does not implement composite_channel, which a colour "
                                      "aperture (channels='rgb') needs")
        return composite_channel(host, self.download(hp), channel, None if beta is None else self.download(beta),
                                 at, src_at, size, alpha, add)

    def convolve_composite_channel(self, acc, img, footprint: Footprint, channel, beta=None, *, at=Point(0, 0),
                                   src_at=Point(0, 0), size=None, alpha=False, add=False):
        """:meth:`composite_channel` of ``convolve(img, footprint)`` into ``acc`` (the arguments
        as there): only channel ``channel`` and the alpha of the convolution are read, so a
        backend may convolve just those two.  Default: :meth:`convolve`, then
        :meth:`composite_channel`."""
        hp = img if footprint.kind == "identity" else self.convolve(img, footprint)
        return self.composite_channel(acc, hp, channel, beta, at=at, src_at=src_at, size=size, alpha=alpha, add=add)

    def upload_window(self, rgba: np.ndarray, box):
        """The pixels of ``box = (y0, y1, x0, x1)`` of the host ``(H, W, 4)`` array ``rgba`` as
        an image of the box's shape, for :meth:`convolve_composite` and :meth:`composite` (``hp``)
        only.  Default: :meth:`upload` of the window (a copy); a backend may read the window
        where it lies instead."""
        y0, y1, x0, x1 = box
        return self.upload(rgba[y0:y1, x0:x1])

    def upload_channels(self, image: np.ndarray):
        """Host ``(H, W, C)`` float array, ``1 <= C <= 4``, as an image whose missing channels
        are 0.  Default: padded on the host in one pass, in :attr:`dtype`."""
        if image.shape[2] == 4:
            return self.upload(image)
        x = np.zeros(image.shape[:2] + (4,), dtype=self.dtype)
        x[..., :image.shape[2]] = image
        return self.upload(x)

    def download_channels(self, img, channels: int) -> np.ndarray:
        """The first ``channels`` channels of ``img`` as a host ``(H, W, channels)`` array."""
        out = self.download(img)
        return out if channels == 4 else np.ascontiguousarray(out[..., :channels])

    def convolution_seconds(self, shape, footprint: Footprint):
        """Predicted seconds of :meth:`convolve` of a ``shape = (h, w)`` image with ``footprint``
        on this backend, or None when it cannot say (the planner then never prefers the host FFT
        engine for it: :mod:`defocus_cl.planner.engine`)."""
        return None

    def convolve_fft(self, pixels, footprint: Footprint, *, rel_tol, boundary="zero", spatial=None, report=None,
                     source=None):
        """``footprint * pixels`` (host ``(h, w, 4)``; with ``boundary="epc"`` divided by
        :meth:`beta`) by the host FFT engine (:func:`defocus_cl.backends.fft_engine.convolve`), as
        an image of this backend; pixels at risk of missing ``rel_tol`` come from ``spatial()``
        (default: this backend's :meth:`convolve` and :meth:`epc_divide`).  A backend with a
        device FFT of its own overrides this.  ``source``: where the pixels came from
        (:func:`~defocus_cl.backends.fft_engine.keep_spectra`)."""
        from . import fft_engine
        if spatial is None:
            def spatial():
                img = self.convolve(self.upload(pixels), footprint)
                if check_boundary(boundary) == "epc":
                    img = self.epc_divide(img, self.beta(pixels.shape[:2], footprint))
                return self.download(img)
        return self.upload(fft_engine.convolve(pixels, footprint, rel_tol=rel_tol, dtype=self.dtype, boundary=boundary,
                                               spatial=spatial, report=report, source=source))

    def count_nonfinite(self, img) -> int:
        """Pixels of ``img`` with any NaN/Inf channel."""
        return int(np.count_nonzero(~np.isfinite(self.download(img)).all(axis=2)))

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        for method, renamed in RENAMED_KEYWORDS.items():
            impl = cls.__dict__.get(method)
            if impl is not None and impl not in _adapters:
                setattr(cls, method, _adapter(cls, method, impl, renamed))


def members() -> tuple:
    """Every public name of :class:`Backend`: the primitives, the capabilities, ``name`` and
    ``dtype``."""
    names = set(Backend.__annotations__) | {n for n in vars(Backend) if not n.startswith("_")}
    return tuple(sorted(names))


def implements(obj) -> bool:
    """Whether ``obj`` is a :class:`Backend` or has every one of its :func:`members` (a
    duck-typed backend, such as a proxy forwarding to a real one, as the interface accepted
    when it was a ``typing.Protocol``)."""
    return isinstance(obj, Backend) or all(hasattr(obj, n) for n in members())


# -- deprecated keywords ------------------------------------------------------------------
def _yx_to_point(v):
    y, x = v
    return Point(x, y)


def _point_to_yx(v):
    x, y = v
    return (y, x)


def _edges_to_boundary(v):
    if v not in EDGES_TO_BOUNDARY:
        raise ValueError(f"edges must be one of {sorted(EDGES_TO_BOUNDARY)}, got {v!r}")
    return EDGES_TO_BOUNDARY[v]


def _boundary_to_edges(v):
    return {b: e for e, b in EDGES_TO_BOUNDARY.items()}[check_boundary(v)]


#: per method, ``(old keyword, new keyword, old -> new, new -> old, what the new one is)``
RENAMED_KEYWORDS = {
    "composite": (("dst", "at", _yx_to_point, _point_to_yx, "a point (x, y)"),
                  ("src", "src_at", _yx_to_point, _point_to_yx, "a point (x, y)")),
    "add": (("dst", "at", _yx_to_point, _point_to_yx, "a point (x, y)"),
            ("src", "src_at", _yx_to_point, _point_to_yx, "a point (x, y)")),
    "rpb": (("origin", "offset", _yx_to_point, _point_to_yx, "a point (x, y)"),
            ("edges", "boundary", _edges_to_boundary, _boundary_to_edges, "'zero' or 'epc'; 'clamp' is 'epc'")),
}
_adapters = weakref.WeakSet()


def _adapter(cls, method, impl, renamed):
    """``impl`` taking both the current keywords and the deprecated ones of ``renamed``
    (a caller's deprecated keyword warns and is converted); an ``impl`` written with the
    deprecated keywords is called with them (one warning, now, for the class)."""
    try:
        params = inspect.signature(impl).parameters
    except (TypeError, ValueError):  # not a plain function: left as it is
        return impl
    any_kw = any(p.kind is p.VAR_KEYWORD for p in params.values())
    speaks_old = {old for old, new, *_ in renamed if old in params and new not in params and not any_kw}
    if speaks_old:
        news = [f"{new}= ({what})" for old, new, _, _, what in renamed if old in speaks_old]
        warnings.warn(f"{cls.__qualname__}.{method} implements the deprecated keyword(s) "
                      f"{', '.join(o + '=' for o in sorted(speaks_old))}; implement {', '.join(news)} "
                      f"instead (the renderer passes those; see defocus_cl.backends.base)",
                      DeprecationWarning, stacklevel=4)  # the class statement

    @functools.wraps(impl)
    def call(self, *args, **kw):
        for old, new, to_new, to_old, what in renamed:
            if old in kw:
                if new in kw:
                    raise TypeError(f"{method}() got both {old}= (deprecated) and {new}=")
                warnings.warn(f"{method}({old}=) is deprecated: pass {new}= ({what})", DeprecationWarning,
                              stacklevel=2)
                kw[new] = to_new(kw.pop(old))
            if old in speaks_old and new in kw:
                kw[old] = to_old(kw.pop(new))
        return impl(self, *args, **kw)
    _adapters.add(call)
    return call


def check_boundary(boundary) -> str:
    """``boundary`` when it is one of :data:`defocus_cl.BOUNDARIES`, else a ``ValueError``."""
    if boundary not in BOUNDARIES:
        raise ValueError(f"boundary must be one of {list(BOUNDARIES)}, got {boundary!r}")
    return boundary


def check_field(field, front):
    """Validate ``rpb(field=...)``: six finite numbers, and no ray shortcut beside it."""
    if field is None:
        return
    if len(field) != 6 or not all(np.isfinite(float(t)) for t in field):
        raise ValueError(f"rpb field= must be six finite numbers (ramp0, gx, gy, o0x, o0y, kv), got {field!r}")
    if front is not None:
        raise ValueError("rpb field= does not go with front=: the convolution has no one kernel to give the rays")


def composite_channel(acc, hp, channel, beta=None, at=Point(0, 0), src_at=Point(0, 0), size=None, alpha=False,
                      add=False):
    """One colour channel of the coombs step (``add=False``) or of MCB's sum (``add=True``) on
    host arrays, for a colour aperture (:meth:`Backend.composite_channel`: the NumPy reference's
    and the default's; ``composite.cl``'s ``composite_channel`` is its OpenCL twin): with
    ``v = hp / beta`` (exactly 0 where ``beta == 0``) and ``a = clamp(v.a, 0, 1)``, ``acc.c <- v.c + (1 - a) acc.c``
    (``add``: ``acc.c += v.c``) for ``c = channel``; with ``alpha`` also ``acc.a <- a + (1 - a) acc.a``
    (``add``: ``acc.a <- clamp(acc.a + v.a, 0, 1)``).  ``acc`` is updated in place and returned."""
    h, w = size if size is not None else hp.shape[:2]
    (ax, ay), (sx, sy) = at, src_at
    v = hp[sy:sy + h, sx:sx + w][..., [channel, 3]]
    if beta is not None:
        b = beta[sy:sy + h, sx:sx + w]
        with np.errstate(divide="ignore", invalid="ignore"):
            v = np.where(b > 0, v / np.where(b > 0, b, 1.0), 0.0)
    region = acc[ay:ay + h, ax:ax + w]
    if add:
        region[..., channel] += v[..., 0]
        if alpha:
            region[..., 3] = np.clip(region[..., 3] + v[..., 1], 0.0, 1.0)
        return acc
    a = np.clip(v[..., 1], 0.0, 1.0)
    region[..., channel] = v[..., 0] + (1.0 - a) * region[..., channel]
    if alpha:
        region[..., 3] = a + (1.0 - a) * region[..., 3]
    return acc


def check_weights(samples, weights, front=None):
    """``rpb``'s ``weights`` as float64: ``(m,)``, or ``(m, 3)`` for a colour aperture (a column
    per channel), ``m`` the number of ``samples``; a colour aperture's go without ``front=``."""
    w = np.asarray(weights, np.float64)
    m = np.shape(samples)[0]
    if w.shape not in ((m,), (m, 3)):
        raise ValueError(f"rpb weights must have shape ({m},) or ({m}, 3) (one per sample, or one per sample and "
                         f"colour channel), got {w.shape}")
    if w.ndim == 2 and front is not None:
        raise ValueError("rpb front= does not go with a colour aperture's (m, 3) weights: the front's convolution "
                         "is one kernel's, the channels have three")
    return w


def check_front(front, back, layers, cocs, boundary, mask):
    """Validate ``rpb(front=..., back=...)`` (see :meth:`Backend.rpb`)."""
    if back is not None:
        if front is None or len(layers) != 2:
            raise ValueError(f"rpb back= needs front= and exactly two layers, got {len(layers)} layer(s)"
                             + ("" if front is not None else " and no front"))
        if cocs[1] == 0:
            raise ValueError("rpb back= needs a defocused back layer (cocs[1] != 0)")
        if mask is None:
            raise ValueError("rpb back= needs a mask of estimator choices (1 or 2 per wanted pixel)")
        if tuple(back.shape[:2]) != tuple(layers[1].shape[:2]):
            raise ValueError(f"rpb back shape {tuple(back.shape[:2])} differs from the layers' "
                             f"{tuple(layers[1].shape[:2])}")
    if front is None:
        return
    if cocs[0] == 0:
        raise ValueError("rpb front= needs a defocused front layer (cocs[0] != 0); an in-focus one is exact already")
    if boundary != "zero":
        raise ValueError(f"rpb front= needs boundary='zero' (edges='zero'): the convolution is zero-padded, "
                         f"got boundary={boundary!r}")
    if tuple(front.shape[:2]) != tuple(layers[0].shape[:2]):
        raise ValueError(f"rpb front shape {tuple(front.shape[:2])} differs from the layers' "
                         f"{tuple(layers[0].shape[:2])}")
