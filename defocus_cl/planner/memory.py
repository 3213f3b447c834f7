"""The planner's memory model: device bytes a pass needs, and the budget it must fit.

Every size comes from the backend: its pixel size (:attr:`Backend.pixel_bytes`), its
convolution scratch (:meth:`Backend.scratch_estimate`) and its device limits
(:meth:`Backend.device_limits`); nothing here knows which backend it is.  The figures are
upper bounds of what :mod:`defocus_cl.renderer` holds at once, which the tests compare with
the OpenCL backend's measured peak.

The host side, for a render held in memory at once: :func:`host_frame_bytes` estimates it
from a frame's size (read from file headers, before any pixel), :func:`host_need` sets it
against :func:`available_host_bytes`, and :func:`require_host_memory` refuses a frame that
cannot fit with :class:`~defocus_cl.errors.HostMemoryError`.
"""
from __future__ import annotations

__all__ = ["device_budget", "layer_step_bytes", "pass_bytes", "ray_table_bytes", "scratch_bytes",
           "available_host_bytes", "host_frame_bytes", "host_need", "require_host_memory", "format_gib"]


def area(box) -> int:
    return 0 if box is None else (box[1] - box[0]) * (box[3] - box[2])


def device_budget(backend, max_device_bytes):
    """``(budget for one pass, largest single buffer)`` in bytes (None: unlimited): the smaller
    of ``max_device_bytes`` and half the device's global memory, and its allocation limit."""
    limits = backend.device_limits()
    if limits is None:
        return max_device_bytes, None
    g = limits[0] // 2
    return (g if max_device_bytes is None else min(max_device_bytes, g)), limits[1]


def layer_step_bytes(window, pixel_bytes, *, identity, epc, rays=False, colour=False) -> int:
    """Transient bytes of one layer's step over ``window``: its upload and, unless its kernel
    is the identity, the blurred copy (plus the float32 beta plane with ``epc``); for the ray
    model, the layer and its copy in the ray stack.  A colour aperture's channel step holds a
    folded copy and its convolution (each about half the window, a kernel wider) or one whole
    convolution: counted as two blurred copies."""
    px = area(window)
    if rays:
        return 2 * px * pixel_bytes
    n = px * pixel_bytes * (1 if identity else (3 if colour else 2))
    return n + (px * 4 if epc and not identity else 0)


def scratch_bytes(backend, convolutions) -> int:
    """The convolution scratch a pass adds: the backend keeps one buffer per part, grown to the
    largest request, so each part counts at its largest over ``convolutions`` (pairs of
    ``(window, footprint)``)."""
    parts: dict = {}
    for window, fp in convolutions:
        shape = (window[1] - window[0], window[3] - window[2])
        for part, n in backend.scratch_estimate(shape, fp).items():
            parts[part] = max(parts.get(part, 0), int(n))
    return sum(parts.values())


def pass_bytes(model, live, region, pass_window, pixel_bytes, *, keep=0, scratch=0) -> int:
    """Device bytes of a pass at its peak.  ``live``: its layer operations with a window
    (``.window``, ``.bytes``); ``keep``: convolutions its rays reuse (0, 1 or 2)."""
    plane = lambda box: area(box) * pixel_bytes  # noqa: E731
    if model == "rpb":
        need = sum(o.bytes for o in live)            # every layer + the ray stack
    elif model == "auto":
        # every layer stays resident for the rays, plus the ray stack (not for the pair kernel,
        # which reads the two layers themselves), plus one blurred copy
        need = (1 if keep == 2 else 2) * sum(plane(o.window) for o in live) + max(
            [o.bytes - plane(o.window) for o in live], default=0)
        if keep:
            # blurred copies the rays use stay resident, with the front's alpha plane
            need += sum(plane(o.window) for o in live[:keep]) + plane(live[0].window) // 4
    else:
        # coombs / convolve / mcb: one layer step at a time
        need = max([o.bytes for o in live], default=0)
    need += plane(region) + scratch                   # the accumulator
    if model == "mcb":                                # in-focus accumulation over the window
        need += plane(pass_window)
    return need


def ray_table_bytes(n_samples, n_layers, region, tile, *, colour=False) -> int:
    """The ray gather's tables for a pass: taps per sample and layer, weights (four per sample
    for a colour aperture), the tile list (every tile listed at most) and the pixel mask."""
    ntiles = -(-(region[1] - region[0]) // tile) * -(-(region[3] - region[2]) // tile)
    return n_samples * (n_layers * 16 + (16 if colour else 4)) + ntiles * 8 + area(region)


def available_host_bytes():
    """Host memory a new allocation can take now, in bytes: ``MemAvailable`` of
    ``/proc/meminfo`` (Linux), else free pages (``os.sysconf``); None where neither is known."""
    import os
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def host_frame_bytes(height, width, n_layers, itemsize, *, layer_itemsize=4, frames=1) -> int:
    """Host bytes an in-memory render of an ``height x width`` frame of ``n_layers`` layers
    holds at its peak: every layer's RGBA (``layer_itemsize`` bytes a channel: float32 as
    :func:`defocus_cl.io.read_image` returns them) plus ``frames`` output frames held at once
    and the copy a file encoder makes (``itemsize``: the backend's, :attr:`Backend.dtype`)."""
    px = int(height) * int(width)
    return px * 4 * (int(n_layers) * int(layer_itemsize) + (int(frames) + 1) * int(itemsize))


def format_gib(n) -> str:
    """``n`` bytes in GiB with one decimal, as messages about memory give them.

    >>> from defocus_cl.planner.memory import format_gib
    >>> format_gib(3 * 2**30), format_gib(5000)
    ('3.0 GiB', '0.0 GiB')
    """
    return f"{n / 2**30:.1f} GiB"


def host_need(height, width, n_layers, backend, *, frames=1):
    """``(bytes, available)``: the host bytes an in-memory render of the frame needs
    (:func:`host_frame_bytes` with ``backend``'s output type, :attr:`Backend.dtype`) and
    :func:`available_host_bytes` now (None where it is not known)."""
    need = host_frame_bytes(height, width, n_layers, backend.dtype.itemsize, frames=frames)
    return need, available_host_bytes()


def require_host_memory(what, height, width, n_layers, backend, *, frames=1, advice=None):
    """Refuse, before anything is allocated, an in-memory render that cannot fit the host.

    Parameters
    ----------
    what : str
        What is refused, the message's first words (a command line, a file name).
    height, width, n_layers : int
        The frame's size and its number of layers.
    backend : Backend
        The backend that renders it (its :attr:`Backend.dtype` sizes the output).
    frames : int
        Output frames held at once (several panels, or frames on local workers).
    advice : str, optional
        What to do instead, appended to the message.

    Raises
    ------
    HostMemoryError
        When the frame needs more than :func:`available_host_bytes`; the message names
        the bytes needed and available.  Nothing is raised where availability is unknown.
    """
    need, avail = host_need(height, width, n_layers, backend, frames=frames)
    if avail is not None and need > avail:
        from ..errors import HostMemoryError
        raise HostMemoryError(f"{what}: {width} x {height} px with {n_layers} layer(s) needs about "
                              f"{format_gib(need)} ({need} bytes) of host memory, {format_gib(avail)} "
                              f"({avail} bytes) is available" + (f"; {advice}" if advice else ""))
