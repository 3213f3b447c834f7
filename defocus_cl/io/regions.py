"""One image of a file read region by region, or once from the top (:class:`ImageRegions`,
:func:`scan_image`), with the tiled cache that lets a scanline or sequential file be read by
regions after one decode."""
from __future__ import annotations

import contextlib
import os
import tempfile
import weakref

from .._interrupt import check
from . import _oiio, _pixels
from .colour import check_conventions

__all__ = ["CACHE_TILE", "CACHE_ENV", "cache_dir", "ImageRegions", "scan_image"]

#: tile edge of the tiled cache a scanline image is copied to (see :class:`ImageRegions`)
CACHE_TILE = 64
#: folder of the tiled caches when none is given: ``$DEFOCUS_CL_CACHE_DIR``, else the system's
#: temporary folder (``$TMPDIR``, else ``/tmp``)
CACHE_ENV = "DEFOCUS_CL_CACHE_DIR"
_CACHE_PREFIX = "defocus_cl-cache-"


def cache_dir(directory=None) -> str:
    """The folder a tiled cache goes to: ``directory``, ``$DEFOCUS_CL_CACHE_DIR``, else
    :func:`tempfile.gettempdir` (``$TMPDIR``, else ``/tmp``)."""
    return os.fspath(directory or os.environ.get(CACHE_ENV) or tempfile.gettempdir())


def _remove_quietly(path):
    with contextlib.suppress(OSError):
        os.remove(path)


class ImageRegions:
    """One image of a file (a subimage) kept open and read region by region as linear
    premultiplied RGBA float32 (the conversion of :func:`~defocus_cl.io.read_image`).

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
        check_conventions(alpha, colorspace)
        self.path = _oiio.check_readable(path)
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
            ctx = _oiio.open_input(self.path)
            inp = ctx.__enter__()
            try:
                _oiio.seek(inp, self.path, self.subimage)
            except BaseException:
                ctx.__exit__(None, None, None)
                raise
            self._inp, self._inp_ctx, self._spec = inp, ctx, inp.spec()
        return self._inp, self._spec

    def _cached(self):
        if self._cache is None:
            ctx = _oiio.open_input(self.cache_path)
            self._cache = ctx.__enter__()
            self._cache_ctx, self._cache_spec = ctx, self._cache.spec()
        return self._cache, self._cache_spec

    def _close_inputs(self):
        if self._inp is not None:
            self._inp_ctx.__exit__(None, None, None)
            self._inp = None
        if self._cache is not None:
            self._cache_ctx.__exit__(None, None, None)
            self._cache = None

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
    def region(self, y0, y1, x0, x1):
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
            data = _oiio.raw_region(inp, cspec, 0, self.path, y0, y1, x0, x1)
            decoded = self._decoded(cspec, y0, y1, x0, x1)
        else:
            inp = self._inp
            data = _oiio.raw_region(inp, spec, self.subimage, self.path, y0, y1, x0, x1)
            decoded = self._decoded(spec, y0, y1, x0, x1)
        self.largest_read = max(self.largest_read, decoded)
        return _pixels.converted(spec, data, self.path, self.alpha, self.colorspace)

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
                data = _oiio.raw_region(inp, spec, self.subimage, self.path, y0, y1, 0, W)
                self.largest_read = max(self.largest_read, (y1 - y0) * W)
                if out is not None and not out.write_tiles(0, W, y0, y1, 0, 1, data):
                    raise _oiio.ImageIOError(f"{self.path}: cannot write its tiled cache {tmp}: "
                                             f"{out.geterror() or _oiio.oiio().geterror()}")
                yield y0, _pixels.converted(spec, data, self.path, self.alpha, self.colorspace)
                if progress is not None:
                    progress(y1, H, f"reading {os.path.basename(self.path)}")
            if out is not None:
                closed, out = out.close(), None
                if not closed:
                    raise _oiio.ImageIOError(f"{self.path}: cannot write its tiled cache {tmp}: "
                                             f"{_oiio.oiio().geterror()}")
                self.cache_path = tmp
        except BaseException:  # an error, Ctrl-C, or the generator left before its end
            if out is not None:
                out.close()
            self._drop_cache()  # no half-written cache stays behind
            raise

    def _open_cache(self, spec, directory):
        """An ImageOutput writing the tiled cache, and its path (removed by :meth:`close`)."""
        lib = _oiio.oiio()
        # 8/16-bit integers as they are (float to them and back is exact), anything else as the
        # float32 it was read as; PackBits: fast, and empty rows cost nearly nothing
        basetype = _oiio.pixel_format(spec)
        folder = cache_dir(directory)
        try:
            fd, tmp = tempfile.mkstemp(prefix=_CACHE_PREFIX, suffix=".tif", dir=folder)
        except OSError as exc:
            raise _oiio.ImageIOError(f"{self.path}: cannot create its tiled cache in {folder} (set {CACHE_ENV} "
                                     f"to another folder): {exc}") from None
        os.close(fd)
        self._drop_cache()
        self._finalizer = weakref.finalize(self, _remove_quietly, tmp)
        cspec = lib.ImageSpec(spec.width, spec.height, spec.nchannels, basetype)
        cspec.channelnames = tuple(f"c{k}" for k in range(spec.nchannels))
        cspec.alpha_channel = -1  # plain numbers: no writer or reader may touch alpha
        cspec.tile_width = cspec.tile_height = CACHE_TILE
        cspec.attribute("compression", "packbits")
        cspec.attribute("oiio:UnassociatedAlpha", 1)
        out = lib.ImageOutput.create(tmp)
        if out is None or not out.open(tmp, cspec):
            err = (out.geterror() if out is not None else "") or lib.geterror()
            self._drop_cache()
            raise _oiio.ImageIOError(f"{self.path}: cannot create its tiled cache {tmp}: {err}")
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
    premultiplied RGBA float32 -- the conversion of :func:`~defocus_cl.io.read_image`."""
    with ImageRegions(path, alpha=alpha, colorspace=colorspace, subimage=subimage) as src:
        yield from src.scan(rows, progress=progress)
