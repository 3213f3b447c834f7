"""Image files through OpenImageIO: the only module that imports it (lazily).

Everything that leaves :func:`read_image` is **linear, premultiplied RGBA**,
``(H, W, 4)`` float32, whatever the file held:

* float files (EXR half/float, float TIFF) are taken as linear; EXR is
  premultiplied by definition, other files as their header says;
* 8/16-bit files (PNG, TIFF, JPEG) are sRGB-encoded (unless the header names
  a linear colour space) with straight alpha (PNG always; TIFF as marked).

OIIO's own alpha handling is switched off on both sides
(``oiio:UnassociatedAlpha = 1``): by default it premultiplies 8-bit data on
read *in the encoded space* and un-premultiplies on write, which would be a
second, gamma-wrong conversion.  Here the one path is: decode to float,
un-premultiply if the file was premultiplied-and-encoded, sRGB to linear on
straight colour, then premultiply exactly once.  Writing PNG/TIFF is the
reverse: un-premultiply, clip to ``[0, 1]``, linear to sRGB, quantise, and
write with straight alpha.

OIIO reports errors by return value, not exceptions (``ImageInput.open``
returns ``None``; a truncated EXR opens fine and fails only in
``read_image``): every call is checked and a failure raises
:class:`ImageIOError` naming the file.  Every write goes to a temporary name
in the output's directory and is renamed into place, so a failed or
interrupted write never leaves a broken or half-overwritten file.
"""
from __future__ import annotations

import contextlib
import os
import secrets

import numpy as np

from . import _threads
from ._interrupt import check
from .errors import DefocusError

__all__ = ["ImageIOError", "read_image", "read_depth", "read_rows", "read_spec", "read_header", "read_parts",
           "write_image", "ImageRegions", "scan_image", "cache_dir", "write_parts", "read_part_headers", "StreamWriter",
           "atomic_path", "srgb_to_linear", "linear_to_srgb", "HALF_MAX", "OUTPUT_FORMATS",
           "ATTR_PREFIX", "is_deep", "read_deep", "write_deep"]

#: largest finite float16
HALF_MAX = 65504.0
#: prefix of the header attributes this package writes
ATTR_PREFIX = "defocus_cl:"
#: output extensions and the OIIO format name that writes them
OUTPUT_FORMATS = {".exr": "openexr", ".png": "png", ".tif": "tiff", ".tiff": "tiff"}
_DEFAULT_BITS = {"png": 8, "tiff": 16}
_VALID_BITS = {"png": (8, 16), "tiff": (8, 16, 32)}


class ImageIOError(DefocusError, OSError):
    """A file could not be read or written; the message names the file."""


def _oiio():
    try:
        import OpenImageIO as oiio
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImageIOError("reading and writing images needs OpenImageIO: pip install OpenImageIO") from exc
    return oiio


# ---------------------------------------------------------------------------
# sRGB transfer functions (IEC 61966-2-1), float64
# ---------------------------------------------------------------------------
def srgb_to_linear(v):
    """sRGB-encoded values in ``[0, 1]`` to linear light (IEC 61966-2-1), float64.

    The decoding every 8/16-bit file gets on reading; for an integer array in memory,
    ``srgb_to_linear(arr / 255)`` (or ``/ 65535``) gives what ``Layer`` and
    ``Scene.from_depth`` take.

    >>> srgb_to_linear([0.0, 0.5, 1.0]).round(4).tolist()
    [0.0, 0.214, 1.0]
    """
    v = np.asarray(v, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((np.maximum(v, 0.04045) + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(v):
    """Linear values in ``[0, 1]`` to sRGB encoding."""
    v = np.asarray(v, dtype=np.float64)
    return np.where(v <= 0.0031308, v * 12.92, 1.055 * np.maximum(v, 0.0031308) ** (1.0 / 2.4) - 0.055)


# ---------------------------------------------------------------------------
# header attributes
# ---------------------------------------------------------------------------
def _decode_value(v):
    # OIIO's Python binding stores float attributes as float32 (no double):
    # return the shortest decimal that names that float32, so 1.2 reads 1.2.
    if isinstance(v, float):
        return float(str(np.float32(v)))
    return v


def _set_attributes(spec, attributes):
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


def _our_attributes(spec) -> dict:
    return {p.name: _decode_value(p.value) for p in spec.extra_attribs if p.name.startswith(ATTR_PREFIX)}


# ---------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------
def _check_readable(path) -> str:
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ImageIOError(f"{path}: no such file")
    if os.path.isdir(path):
        raise ImageIOError(f"{path}: is a directory, not an image file")
    if os.path.getsize(path) == 0:
        raise ImageIOError(f"{path}: file is empty")
    return path


def _message(getter) -> str:
    """An OIIO error message; a corrupt file can put bytes that are not UTF-8
    into it (an attribute name), which the binding fails to decode."""
    try:
        return getter()
    except UnicodeDecodeError:
        return "(error message not decodable: corrupt header?)"


@contextlib.contextmanager
def _quiet_native_stderr():
    """Hold back what native code (libpng: "libpng error: ...") writes to file descriptor 2
    while OIIO reads: yields a list that the caller sets to ``[True]`` when the read failed,
    whose message the raised ImageIOError carries; otherwise the text is written out after."""
    import sys
    import tempfile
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
def _open_input(path):
    oiio = _oiio()
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)  # we premultiply, once, after linearising
    try:
        inp = oiio.ImageInput.open(path, config)
    except UnicodeDecodeError as exc:
        raise ImageIOError(f"{path}: cannot open as an image: undecodable text in its header ({exc})") from None
    if inp is None:
        msg = _message(oiio.geterror) or "unknown format or unreadable file"
        raise ImageIOError(f"{path}: cannot open as an image: {msg}")
    try:
        yield inp
    except UnicodeDecodeError as exc:  # channel/attribute names of a corrupt header
        raise ImageIOError(f"{path}: corrupt file: undecodable text in its header ({exc})") from None
    finally:
        inp.close()


def _seek(inp, path, subimage):
    """Move ``inp`` to ``subimage`` (an EXR part), or raise naming the file."""
    if subimage and not inp.seek_subimage(subimage, 0):
        raise ImageIOError(f"{path}: has no subimage/part {subimage}")


def _read_pixels(inp, path, subimage):
    oiio = _oiio()
    _seek(inp, path, subimage)
    spec = inp.spec()
    with _quiet_native_stderr() as failed:
        kind = _pixel_format(spec)
        data = inp.read_image(format=kind)
        err = _message(inp.geterror) if inp.has_error else ""
        if data is None or err:
            failed.append(True)
    if data is None or err:
        err = err or _message(oiio.geterror) or "read failed"
        raise ImageIOError(f"{path}: cannot read pixels (truncated or corrupt file?): {err}")
    data = np.asarray(data, dtype=np.float32 if kind == "float" else kind)
    if data.ndim == 2:
        data = data[..., None]
    if data.shape != (spec.height, spec.width, spec.nchannels):
        raise ImageIOError(f"{path}: read {data.shape} pixels, header says "
                           f"{(spec.height, spec.width, spec.nchannels)}")
    return spec, data


def _pick_channels(spec, data, path):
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
        raise ImageIOError(f"{path}: cannot find R, G, B (or Y) channels among {names}")
    if n == 1:
        return np.repeat(data, 3, axis=2), None
    if n == 2:
        return np.repeat(data[..., :1], 3, axis=2), data[..., 1]
    if n == 3:
        return data, None
    return data[..., :3], data[..., 3]


def _is_linear_name(cs: str) -> bool:
    cs = cs.lower()
    return cs in ("linear", "scene_linear") or cs.startswith("lin_") or cs.startswith("linear")


def _file_convention(spec):
    """``(integer_encoded, straight)`` of what OIIO handed back."""
    integer = spec.format.basetype not in (_oiio().BASETYPE.FLOAT, _oiio().BASETYPE.HALF,
                                           _oiio().BASETYPE.DOUBLE)
    straight = spec.get_int_attribute("oiio:UnassociatedAlpha", 0) == 1
    return integer, straight


def read_image(path, *, alpha="auto", colorspace="auto", subimage=0):
    """Read an image file as linear premultiplied RGBA.

    Parameters
    ----------
    path : str or os.PathLike
        EXR (half/float), TIFF, PNG or JPEG (anything OIIO reads).
    alpha : {"auto", "straight", "premultiplied"}
        How the file's colour relates to its alpha.  ``"auto"`` trusts the
        format and header (EXR premultiplied, PNG straight, TIFF as marked);
        the others override it for files that break their format's rules.
    colorspace : {"auto", "srgb", "linear"}
        ``"auto"``: 8/16-bit data is sRGB unless the header names a linear
        space; float data is linear.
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
    if alpha not in ("auto", "straight", "premultiplied"):
        raise ValueError(f"alpha must be one of ['auto', 'premultiplied', 'straight'], got {alpha!r}")
    if colorspace not in ("auto", "srgb", "linear"):
        raise ValueError(f"colorspace must be one of ['auto', 'linear', 'srgb'], got {colorspace!r}")
    path = _check_readable(path)
    with _open_input(path) as inp:
        spec, data = _read_pixels(inp, path, subimage)
    return _to_linear_premultiplied(spec, data, path, alpha, colorspace)


#: channel names a depth map may use, in the order they are looked for
DEPTH_CHANNELS = ("Z", "depth", "Depth", "DEPTH", "disparity", "Y", "R")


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
    path = _check_readable(path)
    with _open_input(path) as inp:
        _seek(inp, path, subimage)
        spec = inp.spec()
        with _quiet_native_stderr() as failed:
            data = inp.read_image(spec.format)   # the file's own type: integers stay integers
            err = _message(inp.geterror) if inp.has_error else ""
            if data is None or err:
                failed.append(True)
        if data is None or err:
            raise ImageIOError(f"{path}: cannot read the depth map (truncated or corrupt file?): "
                               f"{err or _message(_oiio().geterror) or 'read failed'}")
        data = np.asarray(data)
        if data.ndim == 2:
            data = data[..., None]
        names = [str(n) for n in spec.channelnames]
    if channel is not None:
        if channel not in names:
            raise ImageIOError(f"{path}: has no channel {channel!r} (channels: {', '.join(names)})")
        k = names.index(channel)
    else:
        k = next((names.index(n) for n in DEPTH_CHANNELS if n in names), None)
        if k is None:
            if len(names) != 1:
                raise ImageIOError(f"{path}: cannot tell the depth channel among {names}; name it (channel=)")
            k = 0
        if names[k] == "R" and all(n in names for n in "GB"):
            r, g, b = (data[..., names.index(n)] for n in "RGB")
            if not (np.array_equal(r, g) and np.array_equal(r, b)):
                raise ImageIOError(f"{path}: R, G and B differ: a colour image, not a depth map (a depth map has "
                                   "one channel, Z, or equal grey channels)")
    return data[..., k].astype(np.float64)


def read_spec(path, *, subimage=0):
    """``(height, width, channel names, tile width)`` of a file's image, from its header alone
    (tile width 0: a scanline file)."""
    path = _check_readable(path)
    with _open_input(path) as inp:
        _seek(inp, path, subimage)
        spec = inp.spec()
        return spec.height, spec.width, [str(n) for n in spec.channelnames], int(spec.tile_width)


def read_rows(path, y0, y1, x0=0, x1=None, *, alpha="auto", colorspace="auto", subimage=0):
    """Rows ``y0:y1`` (columns ``x0:x1``, default all) of an image file as linear
    premultiplied RGBA float32: the same conversion as :func:`read_image`, on that region
    only, so a large file streams through.  A tiled file is read by the tiles the region
    overlaps; a scanline file by whole rows, the columns cut out after."""
    path = _check_readable(path)
    with _open_input(path) as inp:
        _seek(inp, path, subimage)
        spec = inp.spec()
        x1 = spec.width if x1 is None else x1
        if not (0 <= y0 < y1 <= spec.height and 0 <= x0 < x1 <= spec.width):
            raise ValueError(f"{path}: region rows {y0}:{y1}, columns {x0}:{x1} outside the image's "
                             f"{spec.height} x {spec.width}")
        if spec.tile_width > 0:  # tiled (OpenEXR refuses scanline access): whole tiles, cut after
            tw, th = spec.tile_width, max(spec.tile_height, 1)
            ty0, ty1 = (y0 // th) * th, min(-(-y1 // th) * th, spec.height)
            tx0, tx1 = (x0 // tw) * tw, min(-(-x1 // tw) * tw, spec.width)
            with _quiet_native_stderr() as failed:
                data = inp.read_tiles(subimage, 0, spec.x + tx0, spec.x + tx1, spec.y + ty0, spec.y + ty1,
                                      spec.z, spec.z + max(spec.depth, 1), 0, spec.nchannels, "float")
                if data is None or inp.has_error:
                    failed.append(True)
            if data is not None:
                data = np.asarray(data).reshape(ty1 - ty0, tx1 - tx0, spec.nchannels)
                data = data[y0 - ty0:y1 - ty0, x0 - tx0:x1 - tx0]
        else:
            with _quiet_native_stderr() as failed:
                data = inp.read_scanlines(subimage, 0, spec.y + y0, spec.y + y1, spec.z, 0, spec.nchannels, "float")
                if data is None or inp.has_error:
                    failed.append(True)
            if data is not None:
                data = np.asarray(data)
                data = (data if data.ndim == 3 else data[..., None])[:, x0:x1]
        err = _message(inp.geterror) if inp.has_error else ""
        if data is None or err:
            err = err or _message(_oiio().geterror) or "read failed"
            raise ImageIOError(f"{path}: cannot read rows {y0}:{y1} (truncated or corrupt file?): {err}")
        data = np.asarray(data, dtype=np.float32)
        if data.ndim == 2:
            data = data[..., None]
        if data.shape != (y1 - y0, x1 - x0, spec.nchannels):
            raise ImageIOError(f"{path}: read {data.shape} pixels for rows {y0}:{y1}, columns {x0}:{x1}, "
                               f"header says {(y1 - y0, x1 - x0, spec.nchannels)}")
        return _to_linear_premultiplied(spec, data, path, alpha, colorspace)


# ---------------------------------------------------------------------------
# reading one image region by region, or once from the top
# ---------------------------------------------------------------------------
#: tile edge of the tiled cache a scanline image is copied to (see :class:`ImageRegions`)
CACHE_TILE = 64
#: folder of the tiled caches when none is given: ``$DEFOCUS_CL_CACHE_DIR``, else the system's
#: temporary folder (``$TMPDIR``, else ``/tmp``)
CACHE_ENV = "DEFOCUS_CL_CACHE_DIR"
_CACHE_PREFIX = "defocus_cl-cache-"


def cache_dir(directory=None) -> str:
    """The folder a tiled cache goes to: ``directory``, ``$DEFOCUS_CL_CACHE_DIR``, else
    :func:`tempfile.gettempdir` (``$TMPDIR``, else ``/tmp``)."""
    import tempfile
    return os.fspath(directory or os.environ.get(CACHE_ENV) or tempfile.gettempdir())


def _raw_region(inp, spec, subimage, path, y0, y1, x0, x1):
    """Raw pixels ``(y1-y0, x1-x0, nchannels)`` of an open input (8/16-bit codes as they are,
    else float32): the tiles the region overlaps (a tiled image) or its whole rows (a
    scanline image), cut after."""
    kind = _pixel_format(spec)
    if spec.tile_width > 0:
        tw, th = spec.tile_width, max(spec.tile_height, 1)
        ty0, ty1 = (y0 // th) * th, min(-(-y1 // th) * th, spec.height)
        tx0, tx1 = (x0 // tw) * tw, min(-(-x1 // tw) * tw, spec.width)
        with _quiet_native_stderr() as failed:
            data = inp.read_tiles(subimage, 0, spec.x + tx0, spec.x + tx1, spec.y + ty0, spec.y + ty1,
                                  spec.z, spec.z + max(spec.depth, 1), 0, spec.nchannels, kind)
            if data is None or inp.has_error:
                failed.append(True)
        if data is not None:
            data = np.asarray(data).reshape(ty1 - ty0, tx1 - tx0, spec.nchannels)[y0 - ty0:y1 - ty0,
                                                                                   x0 - tx0:x1 - tx0]
    else:
        with _quiet_native_stderr() as failed:
            data = inp.read_scanlines(subimage, 0, spec.y + y0, spec.y + y1, spec.z, 0, spec.nchannels, kind)
            if data is None or inp.has_error:
                failed.append(True)
        if data is not None:
            data = np.asarray(data)
            data = (data if data.ndim == 3 else data[..., None])
            if x0 != 0 or x1 != spec.width:
                data = data[:, x0:x1]
    err = _message(inp.geterror) if inp.has_error else ""
    if data is None or err:
        err = err or _message(_oiio().geterror) or "read failed"
        raise ImageIOError(f"{path}: cannot read rows {y0}:{y1} (truncated or corrupt file?): {err}")
    data = np.asarray(data, dtype=np.float32 if kind == "float" else kind)
    if data.ndim == 2:
        data = data[..., None]
    if data.shape != (y1 - y0, x1 - x0, spec.nchannels):
        raise ImageIOError(f"{path}: read {data.shape} pixels for rows {y0}:{y1}, columns {x0}:{x1}, "
                           f"header says {(y1 - y0, x1 - x0, spec.nchannels)}")
    return data


def _converted(spec, data, path, alpha, colorspace):
    """:func:`_to_linear_premultiplied` of a large region in bands of rows, on a few threads
    (smaller temporaries; NumPy releases the GIL)."""
    h = data.shape[0]
    if data.size < (1 << 20) or h < 2:
        return _to_linear_premultiplied(spec, data, path, alpha, colorspace)
    out = np.empty(data.shape[:2] + (4,), np.float32)
    step = max(1, (1 << 18) // max(data.shape[1], 1))

    def band(a, b):
        for y in range(a, b, step):
            out[y:min(y + step, b)] = _to_linear_premultiplied(spec, data[y:min(y + step, b)], path, alpha,
                                                               colorspace)
    _threads.map_bands(band, h, data.size)
    return out


def _remove_quietly(path):
    with contextlib.suppress(OSError):
        os.remove(path)


class ImageRegions:
    """One image of a file (a subimage) kept open and read region by region as linear
    premultiplied RGBA float32 (the conversion of :func:`read_image`).

    A tiled file is read by the tiles a region overlaps.  A scanline file cannot be read by
    columns, and a sequential format (PNG, JPEG) not even by rows without decoding from its
    top: :meth:`scan` decodes it once, top to bottom, and (with ``cache=True``) copies its
    pixels, exactly as stored (the file's own pixel type), into a tiled file in
    :func:`cache_dir` (a tiled TIFF, ``defocus_cl-cache-*.tif``), which later regions read by
    tiles.  The cache is removed by :meth:`close`, when the object is collected, or at the
    latest when the interpreter exits (Ctrl-C and errors included); a failed or interrupted
    scan removes it at once.  A pickled copy (a worker's) reads the same cache and never
    removes it; where that cache cannot be seen (a worker on another machine: point
    ``$DEFOCUS_CL_CACHE_DIR`` at storage every worker sees), the copy reads the file itself.

    ``largest_read``: the most pixels one read decoded (a region's tiles, or whole rows).
    """

    def __init__(self, path, *, alpha="auto", colorspace="auto", subimage=0):
        if alpha not in ("auto", "straight", "premultiplied"):
            raise ValueError(f"alpha must be one of ['auto', 'premultiplied', 'straight'], got {alpha!r}")
        if colorspace not in ("auto", "srgb", "linear"):
            raise ValueError(f"colorspace must be one of ['auto', 'linear', 'srgb'], got {colorspace!r}")
        self.path = _check_readable(path)
        self.alpha, self.colorspace, self.subimage = alpha, colorspace, int(subimage)
        self.cache_path = None
        self.largest_read = 0
        self._inp = self._spec = self._cache = self._cache_spec = None
        self._finalizer = None
        spec = self._source()[1]
        self.shape = (int(spec.height), int(spec.width))
        self.tiled = spec.tile_width > 0

    # -- open inputs (dropped on pickling, reopened on use) ------------------------------
    def _source(self):
        if self._inp is None:
            ctx = _open_input(self.path)
            inp = ctx.__enter__()
            try:
                _seek(inp, self.path, self.subimage)
            except BaseException:
                ctx.__exit__(None, None, None)
                raise
            self._inp, self._inp_ctx, self._spec = inp, ctx, inp.spec()
        return self._inp, self._spec

    def _cached(self):
        if self._cache is None:
            ctx = _open_input(self.cache_path)
            self._cache = ctx.__enter__()
            self._cache_ctx, self._cache_spec = ctx, self._cache.spec()
        return self._cache, self._cache_spec

    def _close_inputs(self):
        for name in ("_inp", "_cache"):
            if getattr(self, name) is not None:
                getattr(self, name + "_ctx").__exit__(None, None, None)
                setattr(self, name, None)

    def __getstate__(self):
        state = dict(self.__dict__)
        for key in ("_inp", "_inp_ctx", "_spec", "_cache", "_cache_ctx", "_cache_spec"):
            state.pop(key, None)
        state["_finalizer"] = None  # the copy never removes the cache
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._inp = self._spec = self._cache = self._cache_spec = None

    # -- reading ----------------------------------------------------------------------
    def region(self, y0, y1, x0, x1) -> np.ndarray:
        """Rows ``y0:y1``, columns ``x0:x1`` as linear premultiplied RGBA float32."""
        H, W = self.shape
        if not (0 <= y0 < y1 <= H and 0 <= x0 < x1 <= W):
            raise ValueError(f"{self.path}: region rows {y0}:{y1}, columns {x0}:{x1} outside the image's "
                             f"{H} x {W}")
        _, spec = self._source()
        if self.cache_path is not None and self._finalizer is None and not os.path.exists(self.cache_path):
            # a pickled copy on a machine that cannot see the cache (a worker on another node,
            # or the owner closed it): the file itself is read, by rows
            self.cache_path = None
        if self.cache_path is not None:
            inp, cspec = self._cached()
            data = _raw_region(inp, cspec, 0, self.path, y0, y1, x0, x1)
            decoded = self._decoded(cspec, y0, y1, x0, x1)
        else:
            inp = self._inp
            data = _raw_region(inp, spec, self.subimage, self.path, y0, y1, x0, x1)
            decoded = self._decoded(spec, y0, y1, x0, x1)
        self.largest_read = max(self.largest_read, decoded)
        return _converted(spec, data, self.path, self.alpha, self.colorspace)

    @staticmethod
    def _decoded(spec, y0, y1, x0, x1):
        if spec.tile_width > 0:
            tw, th = spec.tile_width, max(spec.tile_height, 1)
            return ((-(-y1 // th) - y0 // th) * th) * ((-(-x1 // tw) - x0 // tw) * tw)
        return (y1 - y0) * spec.width

    def scan(self, rows, *, cache=False, directory=None, progress=None):
        """Yield ``(y0, rgba)`` bands of ``rows`` rows, top to bottom, the file decoded once
        through one open input; ``cache=True`` (a scanline image) also writes the tiled cache
        that later :meth:`region` calls read.  ``progress(done_rows, height, what)`` after
        each band."""
        H, W = self.shape
        inp, spec = self._source()
        rows = max(CACHE_TILE, (int(rows) // CACHE_TILE) * CACHE_TILE)
        out = None
        if cache and not self.tiled:
            out, tmp = self._open_cache(spec, directory)
        try:
            for y0 in range(0, H, rows):
                y1 = min(y0 + rows, H)
                check()
                data = _raw_region(inp, spec, self.subimage, self.path, y0, y1, 0, W)
                self.largest_read = max(self.largest_read, (y1 - y0) * W)
                if out is not None and not out.write_tiles(0, W, y0, y1, 0, 1, data):
                    raise ImageIOError(f"{self.path}: cannot write its tiled cache {tmp}: "
                                       f"{out.geterror() or _oiio().geterror()}")
                yield y0, _converted(spec, data, self.path, self.alpha, self.colorspace)
                if progress is not None:
                    progress(y1, H, f"reading {os.path.basename(self.path)}")
            if out is not None:
                closed, out = out.close(), None
                if not closed:
                    raise ImageIOError(f"{self.path}: cannot write its tiled cache {tmp}: {_oiio().geterror()}")
                self.cache_path = tmp
        except BaseException:  # an error, Ctrl-C, or the generator left before its end
            if out is not None:
                out.close()
            self._drop_cache()  # no half-written cache stays behind
            raise

    def _open_cache(self, spec, directory):
        """An ImageOutput writing the tiled cache, and its path (removed by :meth:`close`)."""
        import tempfile
        import weakref
        oiio = _oiio()
        # 8/16-bit integers as they are (float to them and back is exact), anything else as the
        # float32 it was read as; PackBits: fast, and empty rows cost nearly nothing
        basetype = _pixel_format(spec)
        folder = cache_dir(directory)
        try:
            fd, tmp = tempfile.mkstemp(prefix=_CACHE_PREFIX, suffix=".tif", dir=folder)
        except OSError as exc:
            raise ImageIOError(f"{self.path}: cannot create its tiled cache in {folder} (set {CACHE_ENV} to "
                               f"another folder): {exc}") from None
        os.close(fd)
        self._drop_cache()
        self._finalizer = weakref.finalize(self, _remove_quietly, tmp)
        cspec = oiio.ImageSpec(spec.width, spec.height, spec.nchannels, basetype)
        cspec.channelnames = tuple(f"c{k}" for k in range(spec.nchannels))
        cspec.alpha_channel = -1  # plain numbers: no writer or reader may touch alpha
        cspec.tile_width = cspec.tile_height = CACHE_TILE
        cspec.attribute("compression", "packbits")
        cspec.attribute("oiio:UnassociatedAlpha", 1)
        out = oiio.ImageOutput.create(tmp)
        if out is None or not out.open(tmp, cspec):
            err = (out.geterror() if out is not None else "") or oiio.geterror()
            self._drop_cache()
            raise ImageIOError(f"{self.path}: cannot create its tiled cache {tmp}: {err}")
        return out, tmp

    def _drop_cache(self):
        if self._cache is not None:
            self._cache_ctx.__exit__(None, None, None)
            self._cache = None
        if self._finalizer is not None:
            self._finalizer()  # removes the file (once)
            self._finalizer = None
        self.cache_path = None

    def close(self):
        """Close the file and remove the tiled cache (a pickled copy leaves it in place)."""
        self._close_inputs()
        self._drop_cache()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def scan_image(path, rows=256, *, alpha="auto", colorspace="auto", subimage=0, progress=None):
    """Yield ``(y0, rgba)``: the image in bands of ``rows`` rows (a multiple of 64), top to
    bottom, decoded once (one open input; a PNG is not decoded again per band), as linear
    premultiplied RGBA float32 -- the conversion of :func:`read_image`."""
    with ImageRegions(path, alpha=alpha, colorspace=colorspace, subimage=subimage) as src:
        yield from src.scan(rows, progress=progress)


class StreamWriter:
    """Writes an image band by band (rows in order, :meth:`write_rows`) or, with ``tile=T``
    (EXR), region by region (:meth:`write_region`, regions aligned to ``T``) to a temporary
    file that replaces ``path`` only when :meth:`close` succeeds, every pixel written;
    :meth:`abort` (or an exception inside a ``with`` block) removes it and leaves ``path``
    untouched.  Same encodings as :func:`write_image`."""

    def __init__(self, path, height, width, channels=4, *, half=False, bits=None, attributes=None, tile=None):
        self.path = os.fspath(path)
        self.height, self.width, self.next_row = int(height), int(width), 0
        self._half, self._bits = half, bits
        self.tile = int(tile) if tile else None
        T = self.tile or 1
        self._done = np.zeros((-(-self.height // T), -(-self.width // T)), bool) if self.tile else None
        probe = np.zeros((1, 1, channels), np.float32)
        spec, _ = _prepare(self.path, probe, half=half, bits=bits, attributes=attributes)
        spec.width, spec.height = self.width, self.height
        spec.full_width, spec.full_height = self.width, self.height
        if self.tile:
            if _format_of(self.path) != "openexr":
                raise ValueError(f"{self.path}: tiled streaming writes EXR only")
            spec.tile_width = spec.tile_height = self.tile
        self._ctx = atomic_path(self.path)
        self._tmp = self._ctx.__enter__()
        oiio = _oiio()
        self._out = oiio.ImageOutput.create(self._tmp)
        if self._out is None or not self._out.open(self._tmp, spec):
            err = (self._out.geterror() if self._out is not None else "") or oiio.geterror()
            self.abort()
            raise ImageIOError(f"{self.path}: cannot open for writing: {err}")

    def _encode(self, a):
        return _encode(self.path, a, self._half, self._bits)[0]

    def write_rows(self, rows):
        """Append the next ``len(rows)`` rows (linear premultiplied, ``(h, width, C)``)."""
        a = _as_output_array(rows, self.path)
        h = a.shape[0]
        if self.tile or a.shape[1] != self.width or self.next_row + h > self.height:
            raise ValueError(f"{self.path}: rows of shape {a.shape} do not continue a {self.width}x{self.height} "
                             f"scanline image at row {self.next_row}")
        if not self._out.write_scanlines(self.next_row, self.next_row + h, 0, self._encode(a)):
            raise ImageIOError(f"{self.path}: write failed: {self._out.geterror() or _oiio().geterror()}")
        self.next_row += h

    def write_region(self, y0, y1, x0, x1, pixels):
        """Write ``pixels`` (``(y1-y0, x1-x0, C)``) at a region aligned to the tile size (its
        end may be the image's edge instead)."""
        T = self.tile
        ok = (T and y0 % T == 0 and x0 % T == 0 and (y1 % T == 0 or y1 == self.height)
              and (x1 % T == 0 or x1 == self.width) and 0 <= y0 < y1 <= self.height and 0 <= x0 < x1 <= self.width)
        if not ok:
            raise ValueError(f"{self.path}: region rows {y0}:{y1}, columns {x0}:{x1} is not aligned to "
                             f"{T}-px tiles of a {self.width}x{self.height} image")
        a = _as_output_array(pixels, self.path)
        if a.shape[:2] != (y1 - y0, x1 - x0):
            raise ValueError(f"{self.path}: pixels of shape {a.shape} for a {y1 - y0}x{x1 - x0} region")
        if not self._out.write_tiles(x0, x1, y0, y1, 0, 1, self._encode(a)):
            raise ImageIOError(f"{self.path}: write failed: {self._out.geterror() or _oiio().geterror()}")
        self._done[y0 // T:-(-y1 // T), x0 // T:-(-x1 // T)] = True

    def close(self):
        n, what = ((self.height - self.next_row, "rows") if self._done is None
                   else (int((~self._done).sum()), "tiles"))
        if n:
            self.abort()
            raise ImageIOError(f"{self.path}: {n} {what} were never written")
        ok = self._out.close()
        if not ok:
            err = self._out.geterror() or _oiio().geterror()
            self.abort()
            raise ImageIOError(f"{self.path}: write failed on close: {err}")
        self._out = None
        self._ctx.__exit__(None, None, None)
        return self.path

    def abort(self):
        if getattr(self, "_out", None) is not None:
            self._out.close()
            self._out = None
        ctx, self._ctx = getattr(self, "_ctx", None), None
        if ctx is not None:
            err = ImageIOError(f"{self.path}: write aborted")
            ctx.__exit__(type(err), err, None)  # removes the temporary file; `path` stays as it was

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False


def _to_linear_premultiplied(spec, data, path, alpha, colorspace):
    col, a = _pick_channels(spec, data, path)
    integer, straight = _file_convention(spec)
    if alpha != "auto":
        straight = alpha == "straight"
    if colorspace == "auto":
        srgb = integer and not _is_linear_name(spec.get_string_attribute("oiio:ColorSpace", ""))
    else:
        srgb = colorspace == "srgb"
    lin = None
    if data.dtype.kind == "u":  # 8/16-bit codes as read: their floats and sRGB decodes from tables
        values, decoded = _code_tables(np.iinfo(data.dtype).max)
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
        col = _srgb_decoded(spec, col)
    out = np.empty(col.shape[:2] + (4,), dtype=np.float32)
    if a64 is None:
        out[..., :3] = col
        out[..., 3] = 1.0
    else:
        out[..., :3] = col * a64[..., None] if straight else col
        out[..., 3] = a64
    return out


_CODE_TABLES = {}


def _code_tables(top):
    """``(float32 value of each 8/16-bit code, as OIIO converts it; its sRGB decode, float64)``:
    OIIO's own conversion of every code, so a file read as codes gives the floats it gives
    read as float, and the decode is :func:`srgb_to_linear` of exactly those."""
    tables = _CODE_TABLES.get(top)
    if tables is None:
        oiio = _oiio()
        kind = "uint8" if top == 255 else "uint16"
        buf = oiio.ImageBuf(oiio.ImageSpec(top + 1, 1, 1, kind))
        buf.set_pixels(oiio.ROI(0, top + 1, 0, 1), np.arange(top + 1, dtype=kind).reshape(1, top + 1, 1))
        values = np.asarray(buf.get_pixels("float"), dtype=np.float32).reshape(-1)
        tables = _CODE_TABLES[top] = (values, srgb_to_linear(values.astype(np.float64)))
    return tables


def _pixel_format(spec) -> str:
    """The type pixels are read as: 8/16-bit codes as they are (one type for every channel),
    anything else as float32."""
    kinds = {str(spec.format)} | {str(f) for f in spec.channelformats}
    kind = kinds.pop() if len(kinds) == 1 else "float"
    return kind if kind in ("uint8", "uint16") else "float"


def _srgb_decoded(spec, col):
    """``srgb_to_linear(col)`` (float64); for floats of 8/16-bit codes through the table of
    their decodes where every float is its code's (so the same bit for bit), else computed."""
    top = {"uint8": 255, "uint16": 65535}.get(_pixel_format(spec))
    if top is None or col.size < 4096:
        return srgb_to_linear(col)
    values, decoded = _code_tables(top)
    with np.errstate(invalid="ignore"):  # a NaN gets some code, and fails the check below
        code = np.rint(np.asarray(col, np.float32) * np.float32(top)).astype(np.int32)
    np.clip(code, 0, top, out=code)
    if not np.array_equal(values[code], col):
        return srgb_to_linear(col)
    return decoded[code]


def read_header(path, *, subimage=0) -> dict:
    """The ``defocus_cl:*`` attributes of a file's header (floats as their shortest decimal)."""
    path = _check_readable(path)
    with _open_input(path) as inp:
        _seek(inp, path, subimage)
        return _our_attributes(inp.spec())


def read_parts(path, *, alpha="auto", colorspace="auto"):
    """Every part/subimage of a file: a list of ``(name, attributes, rgba)``.

    ``name`` is the part's ``name`` (EXR) or ``oiio:subimagename``, else
    ``None``; ``attributes`` its ``defocus_cl:*`` header attributes; ``rgba``
    as from :func:`read_image`.
    """
    path = _check_readable(path)
    parts = []
    with _open_input(path) as inp:
        for name, spec in _each_part(inp):
            spec, data = _read_pixels(inp, path, 0)
            parts.append((name, _our_attributes(spec), _to_linear_premultiplied(spec, data, path, alpha, colorspace)))
    return parts


def _each_part(inp):
    """``(name or None, spec)`` of each subimage of an open input, seeking to it in turn."""
    k = 0
    while k == 0 or inp.seek_subimage(k, 0):
        spec = inp.spec()
        name = spec.get_string_attribute("name", "") or spec.get_string_attribute("oiio:subimagename", "")
        yield name or None, spec
        k += 1


def read_part_headers(path):
    """Every part/subimage of a file without its pixels: a list of ``(name, attributes)``
    as in :func:`read_parts`."""
    path = _check_readable(path)
    with _open_input(path) as inp:
        return [(name, _our_attributes(spec)) for name, spec in _each_part(inp)]


# ---------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------
def _format_of(path: str) -> str:
    ext = os.path.splitext(path)[1].lower()
    if ext not in OUTPUT_FORMATS:
        what = f"{ext!r} files" if ext else "a file without an extension"
        raise ValueError(f"{path}: cannot write {what}; name the output with one of {sorted(OUTPUT_FORMATS)}")
    return OUTPUT_FORMATS[ext]


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path next to ``path``; rename it onto ``path`` on success.

    On any exception (including ``KeyboardInterrupt``) the temporary file is
    removed and an existing ``path`` is left untouched.  The temporary name
    keeps the extension, so writers that pick a format by name still work.
    """
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise ImageIOError(f"{path}: directory {directory} does not exist")
    if os.path.isdir(path):
        raise ImageIOError(f"{path}: is a directory")
    base = os.path.basename(path)
    stem, ext = os.path.splitext(base)
    tmp = os.path.join(directory, f".{stem}.tmp-{os.getpid()}-{secrets.token_hex(4)}{ext}")
    try:
        yield tmp
        check()  # an interrupt swallowed during the write must not let the file replace `path`
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise


def _as_output_array(image, path) -> np.ndarray:
    if hasattr(image, "get") and not isinstance(image, np.ndarray):  # pyopencl.array.Array
        image = image.get()
    a = np.asarray(image)
    if a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.floating):
        raise TypeError(f"{path}: image must be a float array (linear premultiplied), got dtype {a.dtype}")
    if a.ndim == 2:  # OIIO writes a 2-D array transposed: make it (H, W, 1)
        a = a[..., None]
    if a.ndim != 3 or a.shape[2] not in (1, 2, 3, 4) or a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"{path}: image must have shape (H, W) or (H, W, C) with C in 1..4, got {a.shape}")
    return a


def _channel_layout(nch):
    return {1: (("Y",), -1), 2: (("Y", "A"), 1), 3: (("R", "G", "B"), -1), 4: (("R", "G", "B", "A"), 3)}[nch]


def _exr_data(a, path, half):
    if half not in (False, True, "clip"):
        raise ValueError(f"half must be False, True or 'clip', got {half!r}")
    data = np.ascontiguousarray(a, dtype=np.float32)
    if half:
        finite = np.isfinite(data)
        over = finite & (np.abs(data) > HALF_MAX)
        if over.any():
            if half != "clip":
                big = float(np.abs(data[over]).max())
                raise ValueError(f"{path}: {int(over.sum())} value(s) (up to {big:.6g}) do not fit a half EXR "
                                 f"(|v| <= {HALF_MAX:g}); write float (half=False) or clip (half='clip')")
            data = np.where(over, np.sign(data) * HALF_MAX, data).astype(np.float32)
    return data, ("half" if half else "float")


def _encoded_data(a, path, bits):
    """Premultiplied linear float -> straight sRGB (integers) or float for TIFF 32."""
    a = a.astype(np.float64)
    nch = a.shape[2]
    bad = ~np.isfinite(a)
    if bad.any() and bits != 32:
        raise ValueError(f"{path}: {int(bad.sum())} NaN/Inf value(s) cannot be written to a {bits}-bit file; "
                         "write EXR to keep them")
    if bits == 32:
        return np.ascontiguousarray(a, dtype=np.float32), "float", False
    if nch in (2, 4):
        al = np.clip(a[..., -1:], 0.0, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            col = np.where(al > 0, a[..., :-1] / np.where(al > 0, al, 1.0), 0.0)
        col = linear_to_srgb(np.clip(col, 0.0, 1.0))
        enc = np.concatenate([col, al], axis=2)
    else:
        enc = linear_to_srgb(np.clip(a, 0.0, 1.0))
    top = (1 << bits) - 1
    q = np.rint(enc * top)
    dtype = np.uint8 if bits == 8 else np.uint16
    return np.ascontiguousarray(q.astype(dtype)), ("uint8" if bits == 8 else "uint16"), True


def _encode(path, a, half, bits):
    """``(pixels, typename, straight)``: ``a`` encoded for the file format of ``path``."""
    fmt = _format_of(path)
    if fmt == "openexr":
        if bits is not None:
            raise ValueError(f"{path}: bits= applies to PNG/TIFF; EXR takes half=False/True/'clip'")
        return (*_exr_data(a, path, half), False)
    if half:
        raise ValueError(f"{path}: half= applies to EXR only")
    bits = _DEFAULT_BITS[fmt] if bits is None else bits
    if bits not in _VALID_BITS[fmt]:
        raise ValueError(f"{path}: bits must be one of {list(_VALID_BITS[fmt])} for {fmt}, got {bits!r}")
    return _encoded_data(a, path, bits)


def _prepare(path, image, *, half, bits, attributes, name=None):
    """``(spec, pixels)`` for one image/part."""
    oiio = _oiio()
    fmt = _format_of(path)
    a = _as_output_array(image, path)
    h, w, nch = a.shape
    data, typename, straight = _encode(path, a, half, bits)
    spec = oiio.ImageSpec(w, h, nch, typename)
    names, alpha_ch = _channel_layout(nch)
    spec.channelnames = names
    spec.alpha_channel = alpha_ch
    if fmt != "openexr":
        spec.attribute("oiio:UnassociatedAlpha", 1 if straight else 0)  # OIIO must not touch alpha
        spec.attribute("oiio:ColorSpace", "sRGB" if straight else "lin_rec709")
    if name is not None:
        spec.attribute("name", str(name))
        spec.attribute("oiio:subimagename", str(name))
    _set_attributes(spec, attributes)
    return spec, data


def _write_oiio(path, tmp, items):
    """Write ``[(spec, pixels), ...]`` (one per part; a deep spec's pixels are its
    ``DeepData``) to ``tmp``; errors name ``path``."""
    oiio = _oiio()
    out = oiio.ImageOutput.create(tmp)
    if out is None:
        raise ImageIOError(f"{path}: no writer for this format: {oiio.geterror()}")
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
                raise ImageIOError(f"{path}: cannot open for writing: {out.geterror() or oiio.geterror()}")
            if not (out.write_deep_image(data) if spec.deep else out.write_image(data)):
                what = "deep write" if spec.deep else "write"
                raise ImageIOError(f"{path}: {what} failed: {out.geterror() or oiio.geterror()}")
    finally:
        closed = out.close()
    if not closed:
        raise ImageIOError(f"{path}: write failed on close: {out.geterror() or oiio.geterror()}")


def write_image(path, image, *, half=False, bits=None, attributes=None):
    """Write a linear premultiplied image, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        ``.exr``, ``.png``, ``.tif``/``.tiff``.
    image : array_like, shape (H, W), (H, W, C) with C in 1..4
        Linear colour, premultiplied by alpha (the last channel of 2/4).
        A 2-D array is written as one channel.
    half : {False, True, "clip"}
        EXR only: float (default) or half.  ``True`` raises ``ValueError`` if
        any finite value exceeds 65504; ``"clip"`` clips such values.  NaN
        and Inf are kept either way.
    bits : {8, 16} (PNG), {8, 16, 32} (TIFF)
        Integer outputs are un-premultiplied, clipped to ``[0, 1]``,
        sRGB-encoded and quantised, with straight alpha; they refuse NaN/Inf.
        TIFF 32 is float, linear, premultiplied.  Defaults: PNG 8, TIFF 16.
    attributes : dict, optional
        Header attributes (str/int/float), e.g. ``{"defocus_cl:model": "rpb"}``.
    """
    path = os.fspath(path)
    item = _prepare(path, image, half=half, bits=bits, attributes=attributes)
    with atomic_path(path) as tmp:
        _write_oiio(path, tmp, [item])
    return path


def write_parts(path, parts, *, half=False, attributes=None):
    """Write a multi-part EXR atomically: ``parts`` is ``[(name, image, part_attributes), ...]``.

    ``attributes`` go into every part's header, ``part_attributes`` into one.
    """
    path = os.fspath(path)
    if _format_of(path) != "openexr":
        raise ValueError(f"{path}: layered output must be an .exr file")
    parts = list(parts)
    if not parts:
        raise ValueError(f"{path}: no parts to write")
    names = [str(n) for n, _, _ in parts]
    if len(set(names)) != len(names):
        raise ValueError(f"{path}: part names must be unique, got {names}")
    items = []
    for name, image, attrs in parts:
        merged = dict(attributes or {})
        merged.update(attrs or {})
        items.append(_prepare(path, image, half=half, bits=None, attributes=merged, name=name))
    with atomic_path(path) as tmp:
        _write_oiio(path, tmp, items)
    return path


# ---------------------------------------------------------------------------
# deep images (OpenEXR deep scanline/tiled files): samples, not pixels
# ---------------------------------------------------------------------------
def is_deep(path, *, subimage=0) -> bool:
    """Whether ``path``'s image (``subimage``) holds deep samples, from its header alone."""
    path = _check_readable(path)
    with _open_input(path) as inp:
        _seek(inp, path, subimage)
        return bool(inp.spec().deep)


def read_deep(path, channels, *, subimage=0, progress=None):
    """The samples of a deep image: ``(height, width, names, attributes, counts, values)``.

    ``names`` are the file's channel names, ``attributes`` its ``defocus_cl:*`` header
    attributes, ``counts`` the samples of each pixel (``(H * W,)`` int64, row-major) and
    ``values`` a dict from each name in ``channels`` that the file has to a float32 array
    of every sample of that channel, pixel by pixel (a pixel's samples in the file's order).
    ``progress(done, total, what)`` is called after each channel.  Raises
    :class:`ImageIOError` when the file is not deep or cannot be read.
    """
    path = _check_readable(path)
    with _open_input(path) as inp:
        _seek(inp, path, subimage)
        spec = inp.spec()
        if not spec.deep:
            raise ImageIOError(f"{path}: is not a deep image (its header has no deep samples)")
        names = [str(n) for n in spec.channelnames]
        attrs = _our_attributes(spec)
        with _quiet_native_stderr() as failed:
            dd = inp.read_native_deep_image(subimage, 0)
            err = _message(inp.geterror) if inp.has_error else ""
            if dd is None or err:
                failed.append(True)
        if dd is None or err:
            raise ImageIOError(f"{path}: cannot read deep samples (truncated or corrupt file?): "
                               f"{err or _message(_oiio().geterror) or 'read failed'}")
    h, w = spec.height, spec.width
    npix = dd.pixels
    if npix != h * w:
        raise ImageIOError(f"{path}: read {npix} deep pixels, header says {w} x {h}")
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
    if _format_of(path) != "openexr":
        raise ValueError(f"{path}: a deep image must be written to an .exr file")
    oiio = _oiio()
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
    spec = oiio.ImageSpec(int(width), int(height), len(names), "float")
    spec.channelnames = tuple(names)
    spec.alpha_channel = names.index("A") if "A" in names else -1
    spec.z_channel = names.index("Z") if "Z" in names else -1
    spec.deep = True
    _set_attributes(spec, attributes)
    dd = oiio.DeepData()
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
        _write_oiio(path, tmp, [(spec, dd)])
    return path
