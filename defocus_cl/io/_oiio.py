"""The OpenImageIO binding: the one module of the package that imports it (lazily, on the
first call that needs it, so ``import defocus_cl.io`` does not).

What every reader and writer of :mod:`defocus_cl.io` shares: opening a file with OIIO's own
alpha handling switched off, reading a region of it, the ``defocus_cl:*`` header
attributes, and one write of every part of a file.  OIIO reports errors by return value,
not exceptions (``ImageInput.open`` returns ``None``; a truncated EXR opens fine and fails
only when its pixels are read): every call is checked here and a failure raises
:class:`ImageIOError` naming the file.
"""
from __future__ import annotations

import contextlib
import os
import sys
import tempfile

import numpy as np

from ..errors import DefocusError

#: prefix of the header attributes this package writes
ATTR_PREFIX = "defocus_cl:"
#: the channel names of colour in a file, in order (a grey image has ``Y``; alpha is ``A``)
COLOUR_CHANNELS = ("R", "G", "B")
#: output extensions and the OIIO format name that writes them
OUTPUT_FORMATS = {".exr": "openexr", ".png": "png", ".tif": "tiff", ".tiff": "tiff"}


class ImageIOError(DefocusError, OSError):
    """A file could not be read or written; the message names the file."""


# named where it is imported from, so tracebacks and pickles say defocus_cl.io.ImageIOError
ImageIOError.__module__ = "defocus_cl.io"


def oiio():
    """The ``OpenImageIO`` module, imported on first use."""
    try:
        import OpenImageIO
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImageIOError("reading and writing images needs OpenImageIO: pip install OpenImageIO") from exc
    return OpenImageIO


def format_of(path: str) -> str:
    """The OIIO format name that writes ``path``, from its extension (:data:`OUTPUT_FORMATS`)."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in OUTPUT_FORMATS:
        what = f"{ext!r} files" if ext else "a file without an extension"
        raise ValueError(f"{path}: cannot write {what}; name the output with one of {sorted(OUTPUT_FORMATS)}")
    return OUTPUT_FORMATS[ext]


# ---------------------------------------------------------------------------
# header attributes
# ---------------------------------------------------------------------------
def decode_value(v):
    """An attribute's value as read.  OIIO's Python binding stores float attributes as
    float32 (no double): a float comes back as the shortest decimal that names that float32,
    so 1.2 reads 1.2."""
    if isinstance(v, float):
        return float(str(np.float32(v)))
    return v


def set_attributes(spec, attributes):
    """Put ``attributes`` (str, int, bool or float values; ``None`` skipped) into ``spec``."""
    for key, value in (attributes or {}).items():
        if isinstance(value, (bool, np.bool_)):
            spec.attribute(key, int(value))
        elif isinstance(value, (int, np.integer)):
            spec.attribute(key, int(value))
        elif isinstance(value, (float, np.floating)):
            spec.attribute(key, float(value))
        elif isinstance(value, str):
            spec.attribute(key, value)
        elif value is None:
            continue
        else:
            raise TypeError(f"header attribute {key!r}: value {value!r} is not a str, int or float")


def our_attributes(spec) -> dict:
    """The ``defocus_cl:*`` attributes of ``spec``."""
    return {p.name: decode_value(p.value) for p in spec.extra_attribs if p.name.startswith(ATTR_PREFIX)}


# ---------------------------------------------------------------------------
# opening and reading
# ---------------------------------------------------------------------------
def check_readable(path) -> str:
    """``path`` as a string, or ImageIOError when it is missing, a folder or empty."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ImageIOError(f"{path}: no such file")
    if os.path.isdir(path):
        raise ImageIOError(f"{path}: is a directory, not an image file")
    if os.path.getsize(path) == 0:
        raise ImageIOError(f"{path}: file is empty")
    return path


def message(getter) -> str:
    """An OIIO error message; a corrupt file can put bytes that are not UTF-8
    into it (an attribute name), which the binding fails to decode."""
    try:
        return getter()
    except UnicodeDecodeError:
        return "(error message not decodable: corrupt header?)"


@contextlib.contextmanager
def quiet_native_stderr():
    """Hold back what native code (libpng: "libpng error: ...") writes to file descriptor 2
    while OIIO reads: yields a list that the caller sets to ``[True]`` when the read failed,
    whose message the raised ImageIOError carries; otherwise the text is written out after."""
    failed = []
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):  # no usable descriptor 2: nothing to hold back
        yield failed
        return
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            yield failed
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            held.seek(0)
            text = held.read()
            if text and not failed:
                os.write(2, text)


@contextlib.contextmanager
def open_input(path):
    """An open ``ImageInput`` of ``path``, closed on leaving; errors name the file."""
    lib = oiio()
    config = lib.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)  # we premultiply, once, after linearising
    try:
        inp = lib.ImageInput.open(path, config)
    except UnicodeDecodeError as exc:
        raise ImageIOError(f"{path}: cannot open as an image: undecodable text in its header ({exc})") from None
    if inp is None:
        msg = message(lib.geterror) or "unknown format or unreadable file"
        raise ImageIOError(f"{path}: cannot open as an image: {msg}")
    try:
        yield inp
    except UnicodeDecodeError as exc:  # channel/attribute names of a corrupt header
        raise ImageIOError(f"{path}: corrupt file: undecodable text in its header ({exc})") from None
    finally:
        inp.close()


def seek(inp, path, subimage):
    """Move ``inp`` to ``subimage`` (an EXR part), or raise naming the file."""
    if subimage and not inp.seek_subimage(subimage, 0):
        raise ImageIOError(f"{path}: has no subimage/part {subimage}")


def read_checked(inp, path, what, read):
    """``read()``, an OIIO read call on ``inp``, with what native code prints held back; a
    failure raises ImageIOError ``"{path}: cannot read {what} (truncated or corrupt file?)"``."""
    with quiet_native_stderr() as failed:
        data = read()
        err = message(inp.geterror) if inp.has_error else ""
        if data is None or err:
            failed.append(True)
    if data is None or err:
        raise ImageIOError(f"{path}: cannot read {what} (truncated or corrupt file?): "
                           f"{err or message(oiio().geterror) or 'read failed'}")
    return data


def pixel_format(spec) -> str:
    """The type pixels are read as: 8/16-bit codes as they are (one type for every channel),
    anything else as float32."""
    kinds = {str(spec.format)} | {str(f) for f in spec.channelformats}
    kind = kinds.pop() if len(kinds) == 1 else "float"
    return kind if kind in ("uint8", "uint16") else "float"


def raw_region(inp, spec, subimage, path, y0, y1, x0, x1):
    """Raw pixels ``(y1-y0, x1-x0, nchannels)`` of an open input (8/16-bit codes as they are,
    else float32): the tiles the region overlaps (a tiled image; OpenEXR refuses scanline
    access to one) or its whole rows (a scanline image), cut after."""
    kind = pixel_format(spec)
    what = f"rows {y0}:{y1}"
    if spec.tile_width > 0:
        tw, th = spec.tile_width, max(spec.tile_height, 1)
        ty0, ty1 = (y0 // th) * th, min(-(-y1 // th) * th, spec.height)
        tx0, tx1 = (x0 // tw) * tw, min(-(-x1 // tw) * tw, spec.width)
        data = read_checked(inp, path, what, lambda: inp.read_tiles(
            subimage, 0, spec.x + tx0, spec.x + tx1, spec.y + ty0, spec.y + ty1,
            spec.z, spec.z + max(spec.depth, 1), 0, spec.nchannels, kind))
        data = np.asarray(data).reshape(ty1 - ty0, tx1 - tx0, spec.nchannels)[y0 - ty0:y1 - ty0,
                                                                               x0 - tx0:x1 - tx0]
    else:
        data = read_checked(inp, path, what, lambda: inp.read_scanlines(
            subimage, 0, spec.y + y0, spec.y + y1, spec.z, 0, spec.nchannels, kind))
        data = np.asarray(data)
        data = (data if data.ndim == 3 else data[..., None])
        if x0 != 0 or x1 != spec.width:
            data = data[:, x0:x1]
    data = np.asarray(data, dtype=np.float32 if kind == "float" else kind)
    if data.ndim == 2:
        data = data[..., None]
    if data.shape != (y1 - y0, x1 - x0, spec.nchannels):
        raise ImageIOError(f"{path}: read {data.shape} pixels for rows {y0}:{y1}, columns {x0}:{x1}, "
                           f"header says {(y1 - y0, x1 - x0, spec.nchannels)}")
    return data


# ---------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------
def write_oiio(path, tmp, items):
    """Write ``[(spec, pixels), ...]`` (one per part; a deep spec's pixels are its
    ``DeepData``) to ``tmp``; errors name ``path``."""
    lib = oiio()
    out = lib.ImageOutput.create(tmp)
    if out is None:
        raise ImageIOError(f"{path}: no writer for this format: {lib.geterror()}")
    try:
        if len(items) > 1 and not out.supports("multiimage"):
            raise ImageIOError(f"{path}: the {out.format_name()} format cannot hold {len(items)} parts")
        specs = [s for s, _ in items]
        for k, (spec, data) in enumerate(items):
            if k == 0:
                ok = out.open(tmp, specs) if len(items) > 1 else out.open(tmp, spec)
            else:
                ok = out.open(tmp, spec, "AppendSubimage")
            if not ok:
                raise ImageIOError(f"{path}: cannot open for writing: {out.geterror() or lib.geterror()}")
            if not (out.write_deep_image(data) if spec.deep else out.write_image(data)):
                what = "deep write" if spec.deep else "write"
                raise ImageIOError(f"{path}: {what} failed: {out.geterror() or lib.geterror()}")
    finally:
        closed = out.close()
    if not closed:
        raise ImageIOError(f"{path}: write failed on close: {out.geterror() or lib.geterror()}")
