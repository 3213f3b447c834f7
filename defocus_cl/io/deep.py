"""Deep images (OpenEXR deep scanline and tiled files): samples, not pixels, as arrays.

:mod:`defocus_cl.deep` slices them by circle of confusion into a scene; this module only
reads and writes them.
"""
from __future__ import annotations

import os

import numpy as np

from .._interrupt import check
from . import _oiio
from .write import atomic_path

__all__ = ["is_deep", "read_deep", "write_deep"]


def is_deep(path, *, subimage=0) -> bool:
    """Whether ``path``'s image (``subimage``) holds deep samples, from its header alone."""
    path = _oiio.check_readable(path)
    with _oiio.open_input(path) as inp:
        _oiio.seek(inp, path, subimage)
        return bool(inp.spec().deep)


def read_deep(path, channels, *, subimage=0, progress=None):
    """The samples of a deep image: ``(height, width, names, attributes, counts, values)``.

    ``names`` are the file's channel names, ``attributes`` its ``defocus_cl:*`` header
    attributes, ``counts`` the samples of each pixel (``(H * W,)`` int64, row-major) and
    ``values`` a dict from each name in ``channels`` that the file has to a float32 array
    of every sample of that channel, pixel by pixel (a pixel's samples in the file's order).
    ``progress(done, total, what)`` is called after each channel.  Raises
    :class:`~defocus_cl.io.ImageIOError` when the file is not deep or cannot be read.
    """
    path = _oiio.check_readable(path)
    with _oiio.open_input(path) as inp:
        _oiio.seek(inp, path, subimage)
        spec = inp.spec()
        if not spec.deep:
            raise _oiio.ImageIOError(f"{path}: is not a deep image (its header has no deep samples)")
        names = [str(n) for n in spec.channelnames]
        attrs = _oiio.our_attributes(spec)
        dd = _oiio.read_checked(inp, path, "deep samples", lambda: inp.read_native_deep_image(subimage, 0))
    h, w = spec.height, spec.width
    npix = dd.pixels
    if npix != h * w:
        raise _oiio.ImageIOError(f"{path}: read {npix} deep pixels, header says {w} x {h}")
    samples = dd.samples
    counts = np.fromiter((samples(p) for p in range(npix)), dtype=np.int64, count=npix)
    total = int(counts.sum())
    filled = np.nonzero(counts)[0].tolist()
    per = counts[filled].tolist()
    value = dd.deep_value
    values = {}
    wanted = [name for name in channels if name in names]
    for k, name in enumerate(wanted):
        c = names.index(name)
        values[name] = np.fromiter((value(p, c, s) for p, n in zip(filled, per) for s in range(n)),
                                   dtype=np.float32, count=total)
        check()
        if progress is not None:
            progress(k + 1, len(wanted), f"read {name} of {path}")
    return h, w, names, attrs, counts, values


def write_deep(path, height, width, counts, values, *, attributes=None):
    """Write a deep OpenEXR file atomically (float channels).

    ``counts``: samples per pixel, ``(height * width,)`` row-major; ``values``: a dict from
    channel name (``R``, ``G``, ``B``, ``A``, ``Z``, ``ZBack``, ...) to the samples of that
    channel, pixel by pixel, ``(counts.sum(),)``.  ``attributes`` go into the header.
    """
    path = os.fspath(path)
    if _oiio.format_of(path) != "openexr":
        raise ValueError(f"{path}: a deep image must be written to an .exr file")
    lib = _oiio.oiio()
    counts = np.asarray(counts, dtype=np.int64).reshape(-1)
    if counts.size != height * width or (counts < 0).any():
        raise ValueError(f"{path}: counts must hold {height * width} non-negative sample counts, "
                         f"got shape {counts.shape}")
    total = int(counts.sum())
    names = list(values)
    cols = []
    for name in names:
        v = np.asarray(values[name], dtype=np.float32).reshape(-1)
        if v.size != total:
            raise ValueError(f"{path}: channel {name!r} has {v.size} samples, counts say {total}")
        cols.append(v.tolist())
    spec = lib.ImageSpec(int(width), int(height), len(names), "float")
    spec.channelnames = tuple(names)
    spec.alpha_channel = names.index("A") if "A" in names else -1
    spec.z_channel = names.index("Z") if "Z" in names else -1
    spec.deep = True
    _oiio.set_attributes(spec, attributes)
    dd = lib.DeepData()
    dd.init(spec)
    set_samples, set_value = dd.set_samples, dd.set_deep_value
    filled = np.nonzero(counts)[0].tolist()
    per = counts[filled].tolist()
    for p, n in zip(filled, per):  # every count before any value: the storage is laid out once
        set_samples(p, n)
    for c, col in enumerate(cols):
        i = 0
        for p, n in zip(filled, per):
            for s in range(n):
                set_value(p, c, s, col[i + s])
            i += n
        check()
    with atomic_path(path) as tmp:
        _oiio.write_oiio(path, tmp, [(spec, dd)])
    return path
