"""Pixels as OpenImageIO read them, to linear premultiplied RGBA float32: the one conversion
every reader of :mod:`defocus_cl.io` applies.

The one path: pick the colour and alpha channels, un-premultiply if the file was
premultiplied and sRGB-encoded, decode sRGB on straight colour, then premultiply exactly
once.  8/16-bit codes are decoded through tables of OIIO's own conversion of every code, so
a file read as codes gives, bit for bit, what it gives read as float.
"""
from __future__ import annotations

import numpy as np

from .. import _threads
from . import _oiio
from .colour import srgb_to_linear


def pick_channels(spec, data, path):
    """``(colour (H, W, 3), alpha (H, W) or None)`` from a file's channels."""
    names = [str(n) for n in spec.channelnames]
    n = spec.nchannels
    alpha_ch = spec.alpha_channel
    if n > 4 or (n == 4 and alpha_ch != 3) or (n == 2 and alpha_ch != 1):
        idx = {nm.upper(): i for i, nm in enumerate(names)}
        if all(c in idx for c in "RGB"):
            col = data[..., [idx["R"], idx["G"], idx["B"]]]
            a = data[..., idx["A"]] if "A" in idx else None
            return col, a
        if "Y" in idx:
            col = np.repeat(data[..., idx["Y"]][..., None], 3, axis=2)
            return col, (data[..., idx["A"]] if "A" in idx else None)
        raise _oiio.ImageIOError(f"{path}: cannot find R, G, B (or Y) channels among {names}")
    if n == 1:
        return np.repeat(data, 3, axis=2), None
    if n == 2:
        return np.repeat(data[..., :1], 3, axis=2), data[..., 1]
    if n == 3:
        return data, None
    return data[..., :3], data[..., 3]


def is_linear_name(cs: str) -> bool:
    """Whether an ``oiio:ColorSpace`` name is a linear space."""
    cs = cs.lower()
    return cs in ("linear", "scene_linear") or cs.startswith("lin_") or cs.startswith("linear")


def file_convention(spec):
    """``(integer_encoded, straight)`` of what OIIO handed back."""
    base = _oiio.oiio().BASETYPE
    integer = spec.format.basetype not in (base.FLOAT, base.HALF, base.DOUBLE)
    straight = spec.get_int_attribute("oiio:UnassociatedAlpha", 0) == 1
    return integer, straight


def to_linear_premultiplied(spec, data, path, alpha, colorspace):
    """Pixels ``data`` (``(H, W, nchannels)``, codes or float32) of a file with header
    ``spec`` as linear premultiplied RGBA float32; ``alpha`` and ``colorspace`` as for
    :func:`defocus_cl.io.read_image`."""
    col, a = pick_channels(spec, data, path)
    integer, straight = file_convention(spec)
    if alpha != "auto":
        straight = alpha == "straight"
    if colorspace == "auto":
        srgb = integer and not is_linear_name(spec.get_string_attribute("oiio:ColorSpace", ""))
    else:
        srgb = colorspace == "srgb"
    lin = None
    if data.dtype.kind == "u":  # 8/16-bit codes as read: their floats and sRGB decodes from tables
        values, decoded = code_tables(np.iinfo(data.dtype).max)
        if srgb and (a is None or straight):
            lin = decoded[col]
        col = None if lin is not None else values[col]
        a = None if a is None else values[a]
    if lin is not None:
        a64 = None if a is None else a.astype(np.float64)
        col = lin
    elif not srgb and (a is None or not straight):  # linear and premultiplied already
        if spec.nchannels == 4 and spec.alpha_channel == 3 and data.ndim == 3 and data.dtype == np.float32:
            return np.ascontiguousarray(data)  # RGBA in order: the pixels as read
        out = np.empty(col.shape[:2] + (4,), dtype=np.float32)
        out[..., :3] = col
        out[..., 3] = 1.0 if a is None else a
        return out
    else:
        col = col.astype(np.float64)
        a64 = None if a is None else a.astype(np.float64)
    if srgb and lin is None:
        if a64 is not None and not straight:
            # premultiplied in the encoded space: undo it before decoding
            with np.errstate(divide="ignore", invalid="ignore"):
                col = np.where(a64[..., None] > 0, col / np.where(a64 > 0, a64, 1.0)[..., None], 0.0)
            straight = True
        col = srgb_decoded(spec, col)
    out = np.empty(col.shape[:2] + (4,), dtype=np.float32)
    if a64 is None:
        out[..., :3] = col
        out[..., 3] = 1.0
    else:
        out[..., :3] = col * a64[..., None] if straight else col
        out[..., 3] = a64
    return out


def converted(spec, data, path, alpha, colorspace):
    """:func:`to_linear_premultiplied` of a large region in bands of rows, on a few threads
    (smaller temporaries; NumPy releases the GIL)."""
    h = data.shape[0]
    if data.size < (1 << 20) or h < 2:
        return to_linear_premultiplied(spec, data, path, alpha, colorspace)
    out = np.empty(data.shape[:2] + (4,), np.float32)
    step = max(1, (1 << 18) // max(data.shape[1], 1))

    def band(a, b):
        for y in range(a, b, step):
            out[y:min(y + step, b)] = to_linear_premultiplied(spec, data[y:min(y + step, b)], path, alpha,
                                                              colorspace)
    _threads.map_bands(band, h, data.size)
    return out


_CODE_TABLES = {}


def code_tables(top):
    """``(float32 value of each 8/16-bit code, as OIIO converts it; its sRGB decode, float64)``:
    OIIO's own conversion of every code, so a file read as codes gives the floats it gives
    read as float, and the decode is :func:`srgb_to_linear` of exactly those."""
    tables = _CODE_TABLES.get(top)
    if tables is None:
        lib = _oiio.oiio()
        kind = "uint8" if top == 255 else "uint16"
        buf = lib.ImageBuf(lib.ImageSpec(top + 1, 1, 1, kind))
        buf.set_pixels(lib.ROI(0, top + 1, 0, 1), np.arange(top + 1, dtype=kind).reshape(1, top + 1, 1))
        values = np.asarray(buf.get_pixels("float"), dtype=np.float32).reshape(-1)
        tables = _CODE_TABLES[top] = (values, srgb_to_linear(values.astype(np.float64)))
    return tables


def srgb_decoded(spec, col):
    """``srgb_to_linear(col)`` (float64); for floats of 8/16-bit codes through the table of
    their decodes where every float is its code's (so the same bit for bit), else computed."""
    top = {"uint8": 255, "uint16": 65535}.get(_oiio.pixel_format(spec))
    if top is None or col.size < 4096:
        return srgb_to_linear(col)
    values, decoded = code_tables(top)
    with np.errstate(invalid="ignore"):  # a NaN gets some code, and fails the check below
        code = np.rint(np.asarray(col, np.float32) * np.float32(top)).astype(np.int32)
    np.clip(code, 0, top, out=code)
    if not np.array_equal(values[code], col):
        return srgb_to_linear(col)
    return decoded[code]
