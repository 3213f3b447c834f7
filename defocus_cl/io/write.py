"""Writing linear premultiplied images: whole (:func:`write_image`), as the parts of a
multi-part EXR (:func:`write_parts`) or band by band (:class:`StreamWriter`), every one
through a temporary file renamed into place (:func:`atomic_path`).

PNG/TIFF get the reverse of reading: un-premultiply, clip to ``[0, 1]``, linear to sRGB,
quantise, and write with straight alpha (OIIO's own alpha handling switched off).
"""
from __future__ import annotations

import contextlib
import os
import secrets

import numpy as np

from .._interrupt import check
from . import _oiio
from .colour import linear_to_srgb

__all__ = ["HALF_MAX", "atomic_path", "write_image", "write_parts", "StreamWriter"]

#: largest finite float16
HALF_MAX = 65504.0
_DEFAULT_BITS = {"png": 8, "tiff": 16}
_VALID_BITS = {"png": (8, 16), "tiff": (8, 16, 32)}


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
        raise _oiio.ImageIOError(f"{path}: directory {directory} does not exist")
    if os.path.isdir(path):
        raise _oiio.ImageIOError(f"{path}: is a directory")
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
    """``(channel names, alpha channel or -1)`` of an image of ``nch`` channels."""
    rgb = _oiio.COLOUR_CHANNELS
    return {1: (("Y",), -1), 2: (("Y", "A"), 1), 3: (rgb, -1), 4: ((*rgb, "A"), 3)}[nch]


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
    fmt = _oiio.format_of(path)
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
    """``(spec, pixels)`` for one image or EXR part."""
    lib = _oiio.oiio()
    fmt = _oiio.format_of(path)
    a = _as_output_array(image, path)
    h, w, nch = a.shape
    data, typename, straight = _encode(path, a, half, bits)
    spec = lib.ImageSpec(w, h, nch, typename)
    names, alpha_ch = _channel_layout(nch)
    spec.channelnames = names
    spec.alpha_channel = alpha_ch
    if fmt != "openexr":
        spec.attribute("oiio:UnassociatedAlpha", 1 if straight else 0)  # OIIO must not touch alpha
        spec.attribute("oiio:ColorSpace", "sRGB" if straight else "lin_rec709")
    if name is not None:
        spec.attribute("name", str(name))
        spec.attribute("oiio:subimagename", str(name))
    _oiio.set_attributes(spec, attributes)
    return spec, data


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
        _oiio.write_oiio(path, tmp, [item])
    return path


def write_parts(path, parts, *, half=False, attributes=None):
    """Write a multi-part EXR atomically: ``parts`` is ``[(name, image, part_attributes), ...]``.

    ``attributes`` go into every part's header, ``part_attributes`` into one.
    """
    path = os.fspath(path)
    if _oiio.format_of(path) != "openexr":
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
        _oiio.write_oiio(path, tmp, items)
    return path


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
            if _oiio.format_of(self.path) != "openexr":
                raise ValueError(f"{self.path}: tiled streaming writes EXR only")
            spec.tile_width = spec.tile_height = self.tile
        self._ctx = atomic_path(self.path)
        self._tmp = self._ctx.__enter__()
        lib = _oiio.oiio()
        self._out = lib.ImageOutput.create(self._tmp)
        if self._out is None or not self._out.open(self._tmp, spec):
            err = (self._out.geterror() if self._out is not None else "") or lib.geterror()
            self.abort()
            raise _oiio.ImageIOError(f"{self.path}: cannot open for writing: {err}")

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
            raise _oiio.ImageIOError(f"{self.path}: write failed: {self._out.geterror() or _oiio.oiio().geterror()}")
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
            raise _oiio.ImageIOError(f"{self.path}: write failed: {self._out.geterror() or _oiio.oiio().geterror()}")
        self._done[y0 // T:-(-y1 // T), x0 // T:-(-x1 // T)] = True

    def close(self):
        """Finish the file and rename it onto ``path``; raises (and removes it) when rows or
        tiles were never written."""
        n, what = ((self.height - self.next_row, "rows") if self._done is None
                   else (int((~self._done).sum()), "tiles"))
        if n:
            self.abort()
            raise _oiio.ImageIOError(f"{self.path}: {n} {what} were never written")
        ok = self._out.close()
        if not ok:
            err = self._out.geterror() or _oiio.oiio().geterror()
            self.abort()
            raise _oiio.ImageIOError(f"{self.path}: write failed on close: {err}")
        self._out = None
        self._ctx.__exit__(None, None, None)
        return self.path

    def abort(self):
        """Remove the temporary file; ``path`` stays as it was."""
        if getattr(self, "_out", None) is not None:
            self._out.close()
            self._out = None
        ctx, self._ctx = getattr(self, "_ctx", None), None
        if ctx is not None:
            err = _oiio.ImageIOError(f"{self.path}: write aborted")
            ctx.__exit__(type(err), err, None)  # removes the temporary file; `path` stays as it was

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False
