"""The backend protocol: the few primitives every model is written against.

An *image* is a backend-owned handle to an ``(H, W, 4)`` premultiplied RGBA
array (NumPy float64 array, or an OpenCL float4 buffer).  Models in
:mod:`defocus_cl.models` use only these methods, so each model exists once.

Registry: :func:`get_backend` builds a backend by name; availability is
checked lazily (importing this module imports neither pyopencl nor OIIO).
"""
from __future__ import annotations

from typing import Protocol, Sequence, runtime_checkable

import numpy as np

from ..aperture import Footprint


@runtime_checkable
class Backend(Protocol):
    name: str
    #: dtype of what :meth:`download` returns
    dtype: np.dtype

    def upload(self, rgba: np.ndarray):
        """Host ``(H, W, 4)`` float64 array -> image."""

    def download(self, img) -> np.ndarray:
        """Image -> host ``(H, W, 4)`` array of :attr:`dtype`."""

    def convolve(self, img, footprint: Footprint):
        """Same-size, zero-padded gather convolution ``h * img`` (all four channels)."""

    def beta(self, shape, footprint: Footprint):
        """The EPC normaliser ``h * 1_image`` for an image of ``shape`` (an opaque handle)."""

    def composite(self, acc, hp, beta=None, *, dst=(0, 0), src=(0, 0), size=None):
        """Back-to-front coombs step on a region: ``acc <- hp' + (1 - hp'.a) acc`` with
        ``hp' = hp / beta`` when ``beta`` is given (exactly 0 where ``beta == 0``) and
        ``hp'.a`` clamped to ``[0, 1]``.  The ``size = (h, w)`` region starts at ``dst``
        ``(y, x)`` in ``acc`` and at ``src`` in ``hp``/``beta`` (default: all of ``hp``).
        Returns ``acc``, updated in place."""

    def epc_divide(self, hp, beta):
        """``hp / beta`` (exactly 0 where ``beta == 0``), alpha clamped to ``[0, 1]``."""

    def under(self, acc, layer):
        """Front-to-back in-focus step for MCB: returns ``q = (1 - acc.a) layer`` and
        updates ``acc <- acc + q`` in place (``acc`` starts as zeros)."""

    def add(self, a, b, *, dst=(0, 0), src=(0, 0), size=None):
        """``a += b`` on a region (as in :meth:`composite`), alpha clamped to ``[0, 1]``
        (MCB's sum of components passes 1 at edges).  Returns ``a``."""

    def zeros(self, shape):
        """A zero image of ``(H, W)``."""

    def rpb(self, layers: Sequence, cocs: Sequence[float], samples: np.ndarray, weights: np.ndarray,
            *, out=None, tiles=None, tile_size: int = 16, origin=(0, 0), mask=None):
        """Ray gather (DESIGN §3) over ``layers`` front to back for aperture points ``samples``
        (``(m, 2)``, x then y) with ``weights`` (sum 1); bilinear taps, zero outside the layers.
        With ``tiles`` (a list of ``(x, y)`` origins of ``tile_size`` squares in ``out``) only
        those pixels are computed, written into ``out`` (which keeps the rest).  Output pixel
        ``(y, x)`` looks at layer pixel ``(y, x) + origin`` (layers may carry a halo).  A boolean
        ``mask`` shaped like ``out`` limits the written pixels further."""

    def describe(self) -> str:
        """One line naming the backend and its device."""


_FACTORIES = {}


def register(name: str, factory, probe):
    """``factory(**options)`` builds the backend; ``probe()`` returns None if usable, else the reason."""
    _FACTORIES[name] = (factory, probe)


def _ensure_registered():
    if "numpy" not in _FACTORIES or "opencl" not in _FACTORIES:
        from . import numpy_backend, opencl_backend  # noqa: F401  (they register themselves)


def unavailable_reason(name: str):
    _ensure_registered()
    return _FACTORIES[name][1]()


def available_backends() -> list[str]:
    """Names of the backends that work here, e.g. ``['numpy', 'opencl']``."""
    _ensure_registered()
    return [n for n, (_, probe) in _FACTORIES.items() if probe() is None]


def backend_names() -> list[str]:
    _ensure_registered()
    return list(_FACTORIES)
