"""Reading image files whole, by rows, or their headers alone; depth maps as stored; every
part of a multi-part EXR.

Every image leaves as linear premultiplied RGBA ``(H, W, 4)`` float32 (the conversion in
:mod:`defocus_cl.io`'s overview); a depth map leaves as the values it stores.
"""
from __future__ import annotations

import numpy as np

from . import _oiio, _pixels
from .colour import check_conventions

__all__ = ["DEPTH_CHANNELS", "read_image", "read_depth", "read_spec", "read_rows", "read_header", "read_parts",
           "read_part_headers"]

#: channel names a depth map may use, in the order they are looked for
DEPTH_CHANNELS = ("Z", "depth", "Depth", "DEPTH", "disparity", "Y", "R")


def _read_pixels(inp, path, subimage):
    """``(spec, pixels)`` of ``subimage`` of an open input: 8/16-bit codes as they are, else
    float32, ``(H, W, nchannels)``."""
    _oiio.seek(inp, path, subimage)
    spec = inp.spec()
    kind = _oiio.pixel_format(spec)
    data = _oiio.read_checked(inp, path, "pixels", lambda: inp.read_image(format=kind))
    data = np.asarray(data, dtype=np.float32 if kind == "float" else kind)
    if data.ndim == 2:
        data = data[..., None]
    if data.shape != (spec.height, spec.width, spec.nchannels):
        raise _oiio.ImageIOError(f"{path}: read {data.shape} pixels, header says "
                                 f"{(spec.height, spec.width, spec.nchannels)}")
    return spec, data


def read_image(path, *, alpha="auto", colorspace="auto", subimage=0):
    """Read an image file as linear premultiplied RGBA.

    Parameters
    ----------
    path : str or os.PathLike
        EXR (half/float), TIFF, PNG or JPEG (anything OIIO reads).
    alpha : {"auto", "straight", "premultiplied"}
        How the file's colour relates to its alpha (:data:`~defocus_cl.io.ALPHA_MODES`).
        ``"auto"`` trusts the format and header (EXR premultiplied, PNG straight, TIFF as
        marked); the others override it for files that break their format's rules.
    colorspace : {"auto", "srgb", "linear"}
        (:data:`~defocus_cl.io.COLORSPACES`) ``"auto"``: 8/16-bit data is sRGB unless the
        header names a linear space; float data is linear.
    subimage : int
        Part (multi-part EXR) or subimage to read.

    Returns
    -------
    ndarray, shape (H, W, 4), float32
        Premultiplied linear RGBA; alpha is 1 where the file has none.

    Raises
    ------
    ImageIOError
        Missing, truncated, corrupt or unreadable file (names the file).
    """
    check_conventions(alpha, colorspace)
    path = _oiio.check_readable(path)
    with _oiio.open_input(path) as inp:
        spec, data = _read_pixels(inp, path, subimage)
    return _pixels.to_linear_premultiplied(spec, data, path, alpha, colorspace)


def read_depth(path, *, channel=None, subimage=0):
    """A depth (or disparity) map file as ``(H, W)`` float64 of the values it stores.

    Float files (EXR, float TIFF) are read as they are; integer files (8/16-bit PNG or
    TIFF) as their integers (a 16-bit PNG of millimetres reads 0..65535), never sRGB-decoded
    or scaled to [0, 1].  The channel is ``channel`` if given, else the first of
    :data:`DEPTH_CHANNELS` the file has, else its only channel; a file whose R, G and B
    differ is a colour image, not a depth map, and is refused.

    Raises
    ------
    ImageIOError
        Missing, unreadable or corrupt file, no such channel, or a colour image.
    """
    path = _oiio.check_readable(path)
    with _oiio.open_input(path) as inp:
        _oiio.seek(inp, path, subimage)
        spec = inp.spec()
        # the file's own type: integers stay integers
        data = np.asarray(_oiio.read_checked(inp, path, "the depth map", lambda: inp.read_image(spec.format)))
        if data.ndim == 2:
            data = data[..., None]
        names = [str(n) for n in spec.channelnames]
    if channel is not None:
        if channel not in names:
            raise _oiio.ImageIOError(f"{path}: has no channel {channel!r} (channels: {', '.join(names)})")
        k = names.index(channel)
    else:
        k = next((names.index(n) for n in DEPTH_CHANNELS if n in names), None)
        if k is None:
            if len(names) != 1:
                raise _oiio.ImageIOError(f"{path}: cannot tell the depth channel among {names}; name it (channel=)")
            k = 0
        if names[k] == "R" and all(n in names for n in "GB"):
            r, g, b = (data[..., names.index(n)] for n in "RGB")
            if not (np.array_equal(r, g) and np.array_equal(r, b)):
                raise _oiio.ImageIOError(f"{path}: R, G and B differ: a colour image, not a depth map (a depth "
                                         "map has one channel, Z, or equal grey channels)")
    return data[..., k].astype(np.float64)


def read_spec(path, *, subimage=0):
    """``(height, width, channel names, tile width)`` of a file's image, from its header alone
    (tile width 0: a scanline file)."""
    path = _oiio.check_readable(path)
    with _oiio.open_input(path) as inp:
        _oiio.seek(inp, path, subimage)
        spec = inp.spec()
        return spec.height, spec.width, [str(n) for n in spec.channelnames], int(spec.tile_width)


def read_rows(path, y0, y1, x0=0, x1=None, *, alpha="auto", colorspace="auto", subimage=0):
    """Rows ``y0:y1`` (columns ``x0:x1``, default all) of an image file as linear
    premultiplied RGBA float32: the same conversion as :func:`read_image`, on that region
    only, so a large file streams through.  A tiled file is read by the tiles the region
    overlaps; a scanline file by whole rows, the columns cut out after."""
    check_conventions(alpha, colorspace)
    path = _oiio.check_readable(path)
    with _oiio.open_input(path) as inp:
        _oiio.seek(inp, path, subimage)
        spec = inp.spec()
        x1 = spec.width if x1 is None else x1
        if not (0 <= y0 < y1 <= spec.height and 0 <= x0 < x1 <= spec.width):
            raise ValueError(f"{path}: region rows {y0}:{y1}, columns {x0}:{x1} outside the image's "
                             f"{spec.height} x {spec.width}")
        data = _oiio.raw_region(inp, spec, subimage, path, y0, y1, x0, x1)
        return _pixels.to_linear_premultiplied(spec, data, path, alpha, colorspace)


def read_header(path, *, subimage=0) -> dict:
    """The ``defocus_cl:*`` attributes of a file's header (floats as their shortest decimal)."""
    path = _oiio.check_readable(path)
    with _oiio.open_input(path) as inp:
        _oiio.seek(inp, path, subimage)
        return _oiio.our_attributes(inp.spec())


def _each_part(inp):
    """``(name or None, spec)`` of each part (subimage) of an open input, seeking to it in turn."""
    k = 0
    while k == 0 or inp.seek_subimage(k, 0):
        spec = inp.spec()
        name = spec.get_string_attribute("name", "") or spec.get_string_attribute("oiio:subimagename", "")
        yield name or None, spec
        k += 1


def read_parts(path, *, alpha="auto", colorspace="auto"):
    """Every part (subimage) of a multi-part EXR or other file: a list of
    ``(name, attributes, rgba)``.

    ``name`` is the part's ``name`` (EXR) or ``oiio:subimagename``, else
    ``None``; ``attributes`` its ``defocus_cl:*`` header attributes; ``rgba``
    as from :func:`read_image`.
    """
    check_conventions(alpha, colorspace)
    path = _oiio.check_readable(path)
    parts = []
    with _oiio.open_input(path) as inp:
        for name, _ in _each_part(inp):
            spec, data = _read_pixels(inp, path, 0)
            parts.append((name, _oiio.our_attributes(spec),
                          _pixels.to_linear_premultiplied(spec, data, path, alpha, colorspace)))
    return parts


def read_part_headers(path):
    """Every part (subimage) of a file without its pixels: a list of ``(name, attributes)``
    as in :func:`read_parts`."""
    path = _oiio.check_readable(path)
    with _oiio.open_input(path) as inp:
        return [(name, _oiio.our_attributes(spec)) for name, spec in _each_part(inp)]
