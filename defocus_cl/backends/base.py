"""The backend protocol: the few primitives every model is written against.

An *image* is a backend-owned handle to an ``(H, W, 4)`` premultiplied RGBA
array (NumPy float64 array, or an OpenCL float4 buffer).  The renderer
(:mod:`defocus_cl.renderer`) and the planner use only the methods declared here, so each
model exists once and nothing asks a backend what it is.  Methods with a body are
defaults that a backend without asynchronous transfers, device memory or scratch
buffers (the NumPy reference) simply inherits; a backend subclasses :class:`Backend`
to get them.

The registry of backends by name is :mod:`defocus_cl.backends.registry`.
"""
from __future__ import annotations

from typing import Protocol, Sequence, runtime_checkable

import numpy as np

from ..aperture import Footprint

#: ``rpb(front=...)``: below this convolved front coverage its colour is taken as it is,
#: not rescaled (both backends, and the ``rpb_gather`` kernel's ``-DMIN_RATIO_COVERAGE``)
MIN_RATIO_COVERAGE = 1e-3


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
            *, out=None, tiles=None, tile_size: int = 16, origin=(0, 0), mask=None, edges="zero",
            front=None, back=None):
        """Ray gather (docs/design.md, "rpb") over ``layers`` front to back for aperture points ``samples``
        (``(m, 2)``, x then y) with ``weights`` (sum 1); bilinear taps, zero outside the layers.
        With ``tiles`` (a list of ``(x, y)`` origins of ``tile_size`` squares in ``out``) only
        those pixels are computed, written into ``out`` (which keeps the rest).  Output pixel
        ``(y, x)`` looks at layer pixel ``(y, x) + origin`` (layers may carry a halo).  A boolean
        ``mask`` shaped like ``out`` limits the written pixels further.  ``edges="clamp"``: rays
        leaving the layers see their edge pixel instead of nothing.

        ``front``: ``layers[0]`` (defocused) already convolved with the kernel the ray taps
        converge to (:meth:`~defocus_cl.aperture.Aperture.ray_footprint`), same shape as the
        layers.  The front's colour term is then taken from it and only its alpha is sampled
        (for the layers behind): the same expectation without that term's sampling error, and
        cheaper rays.  Needs ``edges="zero"``.

        ``back`` (with ``front``, two layers, both defocused): ``layers[1]`` convolved likewise.
        ``mask`` then holds an estimator per pixel: 1 = ``front + E[(1 - A_0) P_1]``, 2 =
        ``front + back - E[A_0 P_1]`` (same expectation; rays whose front taps are all
        transparent cost nothing there).  The OpenCL kernel takes the choice per 4-pixel run
        (output columns ``4m .. 4m+3``): the caller gives all wanted pixels of a run one value.
        In both forms the alpha channel's front coverage comes from the rays, so a ray bundle
        that ends on opaque layers has coverage 1."""

    def describe(self) -> str:
        """One line naming the backend and its device."""

    # -- with defaults: what a host-memory, synchronous backend does --------------------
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
        ``footprint`` keeps cached, by part (``{"part": bytes}``; one buffer set per part is
        reused for every size, so the planner takes the largest per part)."""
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

    def count_nonfinite(self, img) -> int:
        """Pixels of ``img`` with any NaN/Inf channel."""
        return int(np.count_nonzero(~np.isfinite(self.download(img)).all(axis=2)))


def check_front(front, back, layers, cocs, edges, mask):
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
    if edges != "zero":
        raise ValueError(f"rpb front= needs edges='zero' (the convolution is zero-padded), got edges={edges!r}")
    if tuple(front.shape[:2]) != tuple(layers[0].shape[:2]):
        raise ValueError(f"rpb front shape {tuple(front.shape[:2])} differs from the layers' "
                         f"{tuple(layers[0].shape[:2])}")
