"""Layers and scenes (docs/design.md §2): premultiplied linear RGBA planes at known depths.

A :class:`Layer` is the in-focus image of one flat plane, ``(H, W, 4)``
premultiplied linear RGBA, placed by a ``depth`` in metres (needs the
scene's camera) or by a signed circle of confusion ``coc`` in pixels.

A :class:`Scene` validates its layers once, sorts them front (``k = 0``) to
back by signed ``coc`` (which sorts by depth), and merges layers of equal
``coc`` in focus with premultiplied *over* in the order given (the first
given is in front) before any blur.

Input policy (documented in the README):

* float64 input is kept in float64, float32 and float16 input in float32 (each exactly, in
  one copying pass: no float64 temporary of float32 data); integer and bool
  arrays raise ``TypeError`` (their encoding is ambiguous: read files with
  :mod:`defocus_cl.io`, which linearises 8/16-bit data);
* non-finite colour where alpha is 0 is set to 0 (it carries no light);
  non-finite values where alpha > 0, and non-finite alpha, raise
  ``ValueError`` naming the layer and the pixel count, unless
  ``nonfinite="zero"`` (replace with 0 and warn);
* alpha within ``ALPHA_TOLERANCE`` outside ``[0, 1]`` is clamped with a
  warning; further outside raises ``ValueError``.
"""
from __future__ import annotations

import copy
import math
import operator
import os
import warnings

import numpy as np

from ._arrays import host_empty, is_device_array
from .camera import ThinLens
from .lens import refuse_without_depth, with_tilt
from .geometry import Box
from .options import NONFINITE
from .rgbd import DEFAULT_COC_TOLERANCE
from ._policy import (ALPHA_TOLERANCE, as_float_image, check_alpha, check_colour, content_box, ingest, nonzero,
                      placement, storage_dtype)
from ._validate import choice

__all__ = ["Layer", "LazyLayer", "FileLayer", "Scene", "ALPHA_TOLERANCE", "as_scene"]

#: a lazy layer's content box before a scan or its constructor gave it
_UNKNOWN = object()

class Layer:
    """One in-focus plane of a layered depth scene.

    Parameters
    ----------
    rgba : array_like, shape (H, W, 4), (H, W, 3) or (H, W, 1)
        Linear colour, premultiplied by alpha unless ``alpha_mode="straight"``.
        ``(H, W, 3)`` takes its alpha from ``alpha`` (else opaque);
        ``(H, W, 1)`` is grey.
    depth : float, optional
        Distance of the plane in metres (the scene needs a camera).
    coc : float, optional
        Signed circle-of-confusion radius in pixels (``< 0`` in front of the
        focus plane).  Give exactly one of ``depth`` and ``coc``.
    alpha : array_like, shape (H, W) or (H, W, 1), optional
        Separate alpha for a 1- or 3-channel ``rgba``.
    alpha_mode : {"premultiplied", "straight"}
        How colour relates to alpha in the input; straight colour is
        multiplied by alpha once, here.
    nonfinite : {"raise", "zero"}
        Policy for NaN/Inf where alpha > 0 (see module docs).
    name : str, optional
        Used in error messages.

    Examples
    --------
    >>> import numpy as np
    >>> lay = Layer(np.ones((2, 3, 3)), alpha=np.full((2, 3), 0.5), alpha_mode="straight", coc=-4.0)
    >>> lay.rgba[0, 0].tolist()
    [0.5, 0.5, 0.5, 0.5]
    """

    def __init__(self, rgba, *, depth=None, coc=None, alpha=None, alpha_mode="premultiplied",
                 nonfinite="raise", name=None):
        self.name = str(name) if name is not None else None
        label = self.label
        choice(f"{label}: alpha_mode", alpha_mode, {"premultiplied", "straight"})
        choice(f"{label}: nonfinite", nonfinite, set(NONFINITE))
        self.depth, self._coc = placement(label, depth, coc)

        device = rgba if (is_device_array(rgba) and alpha is None
                          and alpha_mode == "premultiplied" and getattr(rgba, "dtype", None) == np.float32
                          and getattr(rgba, "ndim", 0) == 3 and rgba.shape[2] == 4) else None
        a = as_float_image(label, rgba, "rgba")
        if a.ndim != 3:
            raise ValueError(f"{label}: rgba must have shape (H, W, C) with C in {{1, 3, 4}}, got shape {a.shape}")
        h, w, ch = a.shape
        if h == 0 or w == 0:
            raise ValueError(f"{label}: rgba is empty, shape {a.shape}")
        if ch not in (1, 3, 4):
            raise ValueError(f"{label}: rgba must have 1, 3 or 4 channels, got shape {a.shape}")
        if alpha is not None:
            if ch == 4:
                raise ValueError(f"{label}: alpha= given for a 4-channel rgba of shape {a.shape}; pass one or the other")
            al = as_float_image(label, alpha, "alpha")
            if al.ndim == 3 and al.shape[2] == 1:
                al = al[..., 0]
            if al.shape != (h, w):
                raise ValueError(f"{label}: alpha shape {al.shape} does not match rgba shape {a.shape}")
        dt = storage_dtype(a.dtype, *(() if alpha is None else (al.dtype,)))
        out = host_empty((h, w, 4), dtype=dt)  # on huge pages: a fresh frame's first touch costs less
        seen = ingest(a, out) if ch == 4 else None  # one pass: the conversion, the policy's sums, the mask
        if ch != 4:
            out[..., :3] = a if ch == 3 else a[..., :1]
            out[..., 3] = al if alpha is not None else 1.0
        if seen is not None and seen.clean:  # nothing to raise, clamp or zero: no second look
            if alpha_mode == "straight":
                out[..., :3] *= out[..., 3:4]  # finite times [0, 1]: finite
            else:
                self._content_mask, self._bbox = seen.content, seen.bbox
        else:
            check_alpha(label, out)
            if alpha_mode == "straight":
                out[..., :3] *= out[..., 3:4]
            check_colour(label, out, nonfinite)
        self.rgba = out
        #: a pyopencl (H, W, 4) float32 array this layer came from, when validation left it as
        #: it was: an OpenCL render on its context copies it on the device instead of uploading
        self.device_rgba = device if (device is not None and np.array_equal(out, a)) else None

    @property
    def label(self) -> str:
        return f"layer {self.name!r}" if self.name else "layer"

    @property
    def shape(self):
        return self.rgba.shape[:2]

    def region(self, box) -> np.ndarray:
        """Premultiplied RGBA of ``box = (y0, y1, x0, x1)`` (a :class:`~defocus_cl.geometry.Box`
        or a tuple) in the layer's precision (float32 or float64, see the module docs; a view:
        do not modify)."""
        y0, y1, x0, x1 = box
        return self.rgba[y0:y1, x0:x1]

    def content(self, box=None, pixels=None) -> np.ndarray:
        """Pixels of ``box`` (default the frame) holding anything: any channel non-zero.
        ``pixels``: ``region(box)`` when the caller has it already.  The whole frame's mask is
        kept (an in-memory layer's pixels do not change)."""
        H, W = self.shape
        whole = box is None or tuple(box) == (0, H, 0, W)
        if whole and getattr(self, "_content_mask", None) is not None:
            return self._content_mask
        m = nonzero(self.region(box if box is not None else (0, H, 0, W)) if pixels is None else pixels)
        if whole:
            self._content_mask = m
        return m

    def content_bbox(self):
        """The :class:`~defocus_cl.geometry.Box` around every pixel with any non-zero channel
        (None: empty)."""
        if not hasattr(self, "_bbox"):
            nz = self.content()
            self._bbox = content_box(nz.any(axis=1), nz.any(axis=0))
        return self._bbox

    placed_by_depth = False  #: an RGB-D/deep slice placed by coc stands for depth: a tilt applies (design §8)
    tilt_in_coc = False  #: its coc holds a tilted camera's ramp already (an RGB-D slice): none added

    def coc_with(self, camera: ThinLens | None) -> float:
        if self._coc is not None:
            return self._coc
        if camera is None:
            raise ValueError(f"{self.label}: has depth={self.depth!r} m but the scene has no camera; "
                             "pass camera=ThinLens(...) or give coc=")
        return float(camera.coc(self.depth))

    @property
    def coc(self):
        return self._coc

    def at_coc(self, coc) -> "Layer":
        """The same layer placed at ``coc`` instead: its pixels shared, not copied or checked
        again (a fit renders one layer at many radii)."""
        lay = copy.copy(self)
        lay.depth, lay._coc = placement(self.label, None, coc)
        return lay

    def __repr__(self):
        where = f"depth={self.depth!r}" if self.depth is not None else f"coc={self._coc!r}"
        return f"{type(self).__name__}({self.label!r}, shape={tuple(self.shape) + (4,)}, {where})"


class LazyLayer(Layer):
    """A layer whose pixels are made per region on demand, never held whole.

    Renders read only the windows their passes need (:func:`defocus_cl.render_to_file`
    streams the frame through), so host memory stays bounded by the pass size.  Another file
    format, a procedural plane or a composition of layers subclasses it:

    * its constructor calls ``super().__init__(shape=(H, W), coc=... or depth=..., ...)``,
      with ``bbox=`` when it knows the box of its non-zero pixels (regions outside it are
      then zero without a read; without one, :meth:`content_bbox` scans the layer once, in
      bands of :attr:`BAND_ROWS` rows, when a plan needs it);
    * it implements :meth:`read`.

    :meth:`region` is what renders call: :meth:`read` of the part of the box inside the
    bounding box, with :class:`Layer`'s input policy applied (module docs), each kind of
    warning once per layer.

    Parameters
    ----------
    shape : (int, int)
        ``(H, W)``, the frame in pixels.
    depth, coc : float, optional
        The placement, exactly one, as for :class:`Layer`.
    name : str, optional
        Used in error messages.
    bbox : Box or (y0, y1, x0, x1), optional
        Bounds every non-zero pixel (an empty box: the layer holds nothing).
    nonfinite : {"raise", "zero"}
        Policy for NaN/Inf where alpha > 0, as for :class:`Layer`.
    validate : bool
        Apply the input policy to what :meth:`read` returns (``False``: the pixels are made
        from validated ones).
    source : str, optional
        Where the pixels come from (a file), named in the policy's messages.

    Examples
    --------
    >>> import numpy as np, defocus_cl as dc
    >>> class Checker(dc.LazyLayer):
    ...     def __init__(self, shape, cell, *, coc):
    ...         super().__init__(shape=shape, coc=coc, name="checker")
    ...         self.cell = cell
    ...     def read(self, box):
    ...         y, x = np.mgrid[box[0]:box[1], box[2]:box[3]] // self.cell
    ...         return np.repeat(((x + y) % 2).astype(np.float32)[..., None], 4, axis=2)
    >>> lay = Checker((32, 32), 4, coc=2.0)
    >>> lay.region((2, 6, 0, 1))[:, 0, 3].tolist(), lay.content_bbox()
    ([0.0, 0.0, 1.0, 1.0], Box(y0=0, y1=32, x0=0, x1=32))
    >>> dc.render(dc.Scene([lay]), model="convolve").shape
    (32, 32, 4)
    """

    #: rows read at a time when a whole-frame property is computed
    BAND_ROWS = 64

    def __init__(self, *, shape, depth=None, coc=None, name=None, bbox=None, nonfinite="raise",
                 validate=True, source=None):
        self.name = str(name) if name is not None else None
        label = self.label
        choice(f"{label}: nonfinite", nonfinite, set(NONFINITE))
        self.depth, self._coc = placement(label, depth, coc)
        try:
            h, w = (operator.index(v) for v in shape)
        except (TypeError, ValueError):
            raise ValueError(f"{label}: shape must be (H, W), two integers, got {shape!r}") from None
        if h <= 0 or w <= 0:
            raise ValueError(f"{label}: shape must be positive, got {shape!r}")
        self._shape = (h, w)
        self._bbox = _UNKNOWN
        if bbox is not None:
            y0, y1, x0, x1 = (int(v) for v in bbox)
            y0, y1, x0, x1 = max(y0, 0), min(y1, h), max(x0, 0), min(x1, w)
            self._bbox = Box(y0, y1, x0, x1) if y0 < y1 and x0 < x1 else None
        self._nonfinite, self.validate = nonfinite, bool(validate)
        self.source = None if source is None else str(source)
        self.device_rgba = None
        self._warned = False

    @property
    def shape(self):
        return self._shape

    def read(self, box) -> np.ndarray:
        """The subclass hook: premultiplied linear RGBA of ``box = Box(y0, y1, x0, x1)``,
        shape ``(y1 - y0, x1 - x0, 4)``, float32 or float64, in a new array (the input
        policy may change it in place).  Called by :meth:`region` for boxes inside the frame
        and the bounding box (when known), never for an empty one."""
        raise NotImplementedError(f"{type(self).__name__} must implement read(box)")

    def region(self, box) -> np.ndarray:
        """Premultiplied RGBA of ``box = (y0, y1, x0, x1)`` (a :class:`~defocus_cl.geometry.Box`
        or a tuple): :meth:`read` of its part inside the content's bounding box, the input
        policy applied; zero outside that box (float32 zeros where nothing is read)."""
        y0, y1, x0, x1 = (int(v) for v in box)
        b = self._bbox
        if b is None:
            r0 = r1 = c0 = c1 = 0
        elif b is _UNKNOWN:
            r0, r1, c0, c1 = y0, y1, x0, x1
        else:
            r0, r1, c0, c1 = max(y0, b.y0), min(y1, b.y1), max(x0, b.x0), min(x1, b.x1)
        if r0 >= r1 or c0 >= c1:
            return np.zeros((max(y1 - y0, 0), max(x1 - x0, 0), 4), np.float32)
        px = self._checked(self.read(Box(r0, r1, c0, c1)), r0, r1, c0, c1)
        if (r0, r1, c0, c1) == (y0, y1, x0, x1):
            return px
        out = np.zeros((y1 - y0, x1 - x0, 4), px.dtype)
        out[r0 - y0:r1 - y0, c0 - x0:c1 - x0] = px
        return out

    def _checked(self, px, r0, r1, c0, c1):
        px = as_float_image(self.label, px, "read(box)")
        if px.shape != (r1 - r0, c1 - c0, 4):
            raise ValueError(f"{self.label}: read({Box(r0, r1, c0, c1)}) returned shape {px.shape}, expected "
                             f"{(r1 - r0, c1 - c0, 4)}")
        if px.dtype == np.float16:
            px = px.astype(np.float32)
        if self.validate:
            if not px.flags.writeable:
                px = px.copy()
            where = f" in rows {r0}:{r1}" + (f" of {self.source}" if self.source else "")
            fixed = check_alpha(self.label, px, warn=not self._warned, where=where)
            fixed |= check_colour(self.label, px, self._nonfinite, warn=not self._warned, where=where)
            self._warned |= fixed
        return px

    @property
    def rgba(self):
        """The whole layer (reads it all: use :meth:`region` for parts)."""
        H, W = self._shape
        return self.region((0, H, 0, W))

    def content(self, box=None, pixels=None) -> np.ndarray:
        """As :meth:`Layer.content`, never kept: the frame's mask is what laziness avoids."""
        if box is None:
            box = (0, self._shape[0], 0, self._shape[1])
        return nonzero(self.region(box) if pixels is None else pixels)

    def content_bbox(self):
        """The bounding box given to the constructor, else one scan of the layer in bands of
        :attr:`BAND_ROWS` rows (kept)."""
        if self._bbox is _UNKNOWN:
            H, W = self._shape
            rows, cols = np.zeros(H, bool), np.zeros(W, bool)
            for y in range(0, H, self.BAND_ROWS):
                nz = self.content((y, min(y + self.BAND_ROWS, H), 0, W))
                rows[y:y + nz.shape[0]] = nz.any(axis=1)
                cols |= nz.any(axis=0)
            self._bbox = content_box(rows, cols)
        return self._bbox


class FileLayer(LazyLayer):
    """A layer read from an image file region by region (OpenImageIO), never whole.

    Same placement (``depth``/``coc``) and input policy as :class:`Layer`; the file is
    read through :class:`defocus_cl.io.ImageRegions` (``alpha``, ``colorspace``, ``subimage``
    as for :func:`~defocus_cl.io.read_image`).  Construction decodes the file once, top to
    bottom, in bands of at most :attr:`SCAN_ROWS` rows: a bad pixel raises there, naming the
    file and the rows, before any render starts, and the content's bounding box is kept
    (regions outside it are zero without a read).  A tiled file is then read by the tiles a
    region overlaps; a scanline or sequential one (PNG, JPEG, scanline EXR/TIFF) is copied
    during that scan, exactly, into a tiled cache file in ``cache_dir`` (default
    :func:`defocus_cl.io.cache_dir`: ``$DEFOCUS_CL_CACHE_DIR``, else ``$TMPDIR``, else
    ``/tmp``), which regions read by tiles; :meth:`close` removes it (so does garbage
    collection, and the interpreter's exit, Ctrl-C included).  ``progress(done, total,
    what)``: called as the scan advances (rows).

    Examples
    --------
    >>> import numpy as np, os, tempfile, defocus_cl as dc
    >>> path = os.path.join(tempfile.mkdtemp(), "plane.exr")
    >>> _ = dc.io.write_image(path, np.full((4, 6, 4), 0.5))
    >>> lay = dc.FileLayer(path, coc=2.0)
    >>> lay.shape, lay.region((1, 2, 0, 3)).shape
    ((4, 6), (1, 3, 4))
    >>> lay.close()
    """

    #: rows decoded at a time by the construction's scan (fewer for wide files: about
    #: :attr:`SCAN_PIXELS` pixels a band, at least 64 rows)
    SCAN_ROWS = 256
    SCAN_PIXELS = 1 << 22

    def __init__(self, path, *, depth=None, coc=None, name=None, alpha="auto", colorspace="auto",
                 subimage=0, nonfinite="raise", progress=None, cache_dir=None):
        from . import io
        self.path = os.fspath(path)
        name = str(name) if name is not None else os.path.splitext(os.path.basename(self.path))[0]
        self._src = io.ImageRegions(self.path, alpha=alpha, colorspace=colorspace, subimage=subimage)
        try:
            super().__init__(shape=self._src.shape, depth=depth, coc=coc, name=name, nonfinite=nonfinite,
                             source=self.path)
            self._tiled = self._src.tiled
            with warnings.catch_warnings(record=True) as fixed:
                warnings.simplefilter("always")
                self._scan(progress, cache_dir)  # one pass over the file: validates, finds the content
        except BaseException:
            self._src.close()
            raise
        self._warned = True         # the scan warned, once for the file
        self._src.largest_read = 0  # from here on: the reads of regions
        if fixed:  # one warning for the file, not one per band
            more = f" (and {len(fixed) - 1} more band(s))" if len(fixed) > 1 else ""
            warnings.warn(f"{fixed[0].message}{more}", RuntimeWarning, stacklevel=2)

    def _scan(self, progress, cache_dir):
        H, W = self._shape
        rows = max(64, min(self.SCAN_ROWS, self.SCAN_PIXELS // max(W, 1)))
        rows_any, cols_any = np.zeros(H, bool), np.zeros(W, bool)
        for y0, px in self._src.scan(rows, cache=not self._tiled, directory=cache_dir, progress=progress):
            y1 = y0 + px.shape[0]
            where = f" in rows {y0}:{y1} of {self.path}"
            check_alpha(self.label, px, where=where)
            check_colour(self.label, px, self._nonfinite, where=where)
            nz = nonzero(px)
            rows_any[y0:y1] = nz.any(axis=1)
            cols_any |= nz.any(axis=0)
        self._bbox = content_box(rows_any, cols_any)

    @property
    def cache_path(self):
        """The tiled cache this layer reads (None: the file itself is read)."""
        return self._src.cache_path

    @property
    def largest_read(self) -> int:
        """The most pixels one read of a region (from the file or its cache) decoded since the
        construction's scan (a tiled read decodes whole tiles)."""
        return self._src.largest_read

    def read(self, box) -> np.ndarray:
        """Float32 premultiplied RGBA of ``box`` from the file (or its tiled cache)."""
        return self._src.region(*box)

    def close(self):
        """Close the file and remove its tiled cache (the layer cannot be read after)."""
        self._src.close()


class _OverLayer(LazyLayer):
    """Lazy premultiplied *over* of ``layers`` (front first), e.g. file layers at equal depth."""

    def __init__(self, layers, name, depth, coc):
        super().__init__(shape=layers[0].shape, depth=depth, coc=coc, name=name, validate=False)
        self.layers = list(layers)

    def read(self, box) -> np.ndarray:
        out = np.array(self.layers[-1].region(box), dtype=np.float64)
        for lay in reversed(self.layers[:-1]):
            out = _over(lay.region(box), out)
        return out

    def content_bbox(self):
        """The box around the layers' boxes (no scan of its own)."""
        if self._bbox is _UNKNOWN:
            boxes = [b for b in (lay.content_bbox() for lay in self.layers) if b is not None]
            self._bbox = Box(min(b[0] for b in boxes), max(b[1] for b in boxes), min(b[2] for b in boxes),
                             max(b[3] for b in boxes)) if boxes else None
        return self._bbox


class _SliceLayer(LazyLayer):
    """A slice of an RGB-D photograph (:meth:`Scene.from_depth`), made per region from the
    photo and the slicing's maps (:class:`defocus_cl.rgbd.Slice`; validated pixels), with the
    near share of the split depth-edge pixels at its level laid over it (``edges = (ys, xs,
    rgba)``, :mod:`defocus_cl._matte`); a level of edges alone has ``rgbd_slice=None``."""

    placed_by_depth = True

    def __init__(self, rgbd_slice, name, *, level=None, shape=None, edges=None):
        boxes = [] if rgbd_slice is None or rgbd_slice.bbox is None else [rgbd_slice.bbox]
        if edges is not None:
            order = np.lexsort((edges[1], edges[0]))
            edges = tuple(e[order] for e in edges)
            boxes.append(Box(int(edges[0][0]), int(edges[0][-1]) + 1, int(edges[1].min()), int(edges[1].max()) + 1))
        bbox = Box(min(b[0] for b in boxes), max(b[1] for b in boxes), min(b[2] for b in boxes),
                   max(b[3] for b in boxes)) if boxes else Box(0, 0, 0, 0)
        level = float(rgbd_slice.level if rgbd_slice is not None else level)
        super().__init__(shape=rgbd_slice.shape if rgbd_slice is not None else shape, coc=level, name=name,
                         bbox=bbox, validate=False)
        self.slice, self.edges = rgbd_slice, edges

    def read(self, box) -> np.ndarray:
        y0, y1, x0, x1 = box
        out = self.slice.region(box) if self.slice is not None else np.zeros((y1 - y0, x1 - x0, 4), np.float32)
        if self.edges is not None:
            ys, xs, share = self.edges
            a, b = np.searchsorted(ys, [y0, y1])
            ys, xs, share = ys[a:b], xs[a:b], share[a:b]
            m = (xs >= x0) & (xs < x1)
            ry, rx, px = ys[m] - y0, xs[m] - x0, share[m]
            out[ry, rx] = px + (np.float32(1.0) - px[:, 3:4]) * out[ry, rx]
        return out


def _over(front: np.ndarray, back: np.ndarray) -> np.ndarray:
    """Premultiplied *over*, in float64 whatever the layers' precision (a merge of equal-depth
    layers, or the flattened image, is then the same for every input layout and dtype)."""
    front = np.asarray(front, dtype=np.float64)
    return front + (1.0 - front[..., 3:4]) * back


class Scene:
    """A stack of :class:`Layer` objects and an optional camera.

    ``scene.layers`` and ``scene.cocs`` are front to back, equal-``coc``
    layers already merged.

    Examples
    --------
    >>> import numpy as np
    >>> fg = Layer(np.zeros((4, 4, 4)), coc=-2.0, name="fg")
    >>> bg = Layer(np.ones((4, 4, 4)), coc=3.0, name="bg")
    >>> s = Scene([bg, fg])
    >>> [l.name for l in s.layers], s.cocs
    (['fg', 'bg'], [-2.0, 3.0])
    """

    def __init__(self, layers, *, camera: ThinLens | None = None):
        if isinstance(layers, Layer):
            layers = [layers]
        layers = list(layers)
        if not layers:
            raise ValueError("a Scene needs at least one layer, got none")
        for i, lay in enumerate(layers):
            if not isinstance(lay, Layer):
                raise TypeError(f"layer {i} is {type(lay).__name__}, expected defocus_cl.Layer")
            if lay.name is None:  # named by its index, on a copy: the caller's layer stays as it was
                lay = copy.copy(lay)
                lay.name = str(i)
                layers[i] = lay
        if camera is not None and not isinstance(camera, ThinLens):
            raise TypeError(f"camera must be a ThinLens, got {type(camera).__name__}")
        shape = layers[0].shape
        for lay in layers[1:]:
            if tuple(lay.shape) != tuple(shape):
                raise ValueError(f"{lay.label}: shape {tuple(lay.shape) + (4,)} differs from {layers[0].label} "
                                 f"(shape {tuple(shape) + (4,)})")
        refuse_without_depth(camera, layers)
        self.camera = camera
        self.input_layers = layers
        cocs = [lay.coc_with(camera) for lay in layers]
        order = sorted(range(len(layers)), key=lambda i: (cocs[i], i))  # stable: given order breaks ties
        merged, mcocs = [], []
        for i in order:
            if mcocs and cocs[i] == mcocs[-1]:
                prev = merged[-1]
                name = f"{prev.name}+{layers[i].name}"
                if isinstance(prev, LazyLayer) or isinstance(layers[i], LazyLayer):
                    over = (prev.layers if isinstance(prev, _OverLayer) else [prev]) + [layers[i]]
                    m = _OverLayer(over, name, prev.depth, prev._coc)
                else:
                    m = Layer.__new__(Layer)
                    m.name, m.depth, m._coc = name, prev.depth, prev._coc
                    m.device_rgba = None
                    m.rgba = _over(prev.rgba, layers[i].rgba)
                merged[-1] = m
            else:
                merged.append(layers[i])
                mcocs.append(cocs[i])
        self.layers = merged
        self.cocs = [float(c) for c in mcocs]

    @property
    def shape(self):
        return self.layers[0].shape

    @property
    def height(self):
        return self.shape[0]

    @property
    def width(self):
        return self.shape[1]

    #: the photograph and depth a scene was sliced from (:meth:`from_depth`), else None
    rgbd = None
    #: the slice levels of a scene made by :meth:`from_depth` (:class:`defocus_cl.rgbd.Slicing`), else None
    slicing = None

    def with_camera(self, camera: ThinLens) -> "Scene":
        """The same layers seen through another camera (e.g. refocused).  A scene made by
        :meth:`from_depth` is sliced again for the new camera, so the focus plane is a slice
        (``c = 0`` exactly) and the fill reaches as far as the new blur."""
        if self.rgbd is not None:
            return _sliced(self.rgbd, camera)
        return Scene(self.input_layers, camera=camera)

    @classmethod
    def from_depth(cls, image, depth, *, camera: ThinLens, kind="metric", scale=None, baseline=None,
                   focal_px=None, disparity_offset=0.0, near=None, far=None, references=None,
                   coc_tolerance=DEFAULT_COC_TOLERANCE, fill=True, encoding=None, alpha_mode="premultiplied",
                   highlights=False, nonfinite="raise", name="rgbd", focus_at=None, progress=None,
                   split_edges=True, backend=None) -> "Scene":
        """A layered scene from a photograph and its per-pixel depth (docs/rgbd.md).

        Parameters
        ----------
        image : array_like (H, W, 1|3|4) or path
            An array, decoded by :func:`defocus_cl.io.decode_array`: linear floats, or
            sRGB-encoded values with ``encoding="srgb"`` (uint8 / uint16 codes, or floats in
            ``[0, 1]``); or an image file, read with :func:`defocus_cl.io.read_image`.
        encoding : {None, "linear", "srgb"}
            How an array's values encode light (``None``: linear).  An integer array needs
            ``"srgb"``.
        alpha_mode : {"premultiplied", "straight", "auto"}
            How a linear array's colour relates to its alpha (``"auto"``: premultiplied).
            sRGB-encoded values have straight alpha, as 8/16-bit files do; a file's
            convention is its format's (:func:`defocus_cl.io.read_image`).
        depth : array_like (H, W) or path
            The depth map in the encoding ``kind`` names (a file is read with
            :func:`defocus_cl.io.read_depth`: integer files as their integers, never
            sRGB-decoded).  See :func:`defocus_cl.rgbd.inverse_depth` for ``kind``,
            ``scale``, ``baseline``, ``focal_px``, ``disparity_offset``, ``near``, ``far`` and
            ``references``.  Unknown depth takes the farthest known depth around it, with a
            ``RuntimeWarning`` naming the count; ``inf`` is valid (infinitely far).
        camera : ThinLens
            The camera that renders it (its focus and pixel pitch place the slices).
        coc_tolerance : float
            The largest error, in pixels of blur radius, slicing may add to any pixel
            (default :data:`defocus_cl.rgbd.DEFAULT_COC_TOLERANCE`, 0.5): the slices are the fewest that keep it
            (:func:`defocus_cl.rgbd.coc_slices`).
        fill : bool
            Extend each slice under nearer ones across depth edges with its own colour
            (push-pull), as far as their blur can reveal.  ``False`` leaves it empty there.
        split_edges : bool
            Split the photograph's pixels on a depth edge, which hold light of both surfaces,
            into the near surface's colour with a coverage alpha over the far surface's colour
            (``defocus_cl._matte``; docs/rgbd.md §4).  ``False`` leaves each whole in the slice
            its depth puts it in.
        highlights : bool or dict
            Opt-in highlight recovery for 8-bit photographs
            (:func:`defocus_cl.rgbd.recover_highlights`; a dict gives ``threshold``/``gain``).
        focus_at : (x, y), optional
            Focus the camera on the surface seen at that pixel (its depth replaces the
            camera's focus distance) before slicing, so that surface is at ``c = 0`` exactly.
            ``scene.with_camera(cam.with_focus(scene.depth_at(x, y)))`` does the same later.
            Three pixels ``((x0, y0), (x1, y1), (x2, y2))``: the plane of focus is tilted
            through the three surfaces (``ThinLens.focused_through``; docs/design.md §8).
        progress : callable, optional
            ``progress(done, total, what)`` after each slice (as :func:`defocus_cl.render`'s).
        backend : None, "numpy", "opencl" or a backend instance
            Where the per-pixel slicing runs (docs/rgbd.md §6): None or ``"numpy"``, the host
            (the reference); OpenCL, its device (the same levels per pixel).  Kept for :meth:`with_camera`.

        Examples
        --------
        >>> import numpy as np, defocus_cl as dc
        >>> cam = dc.ThinLens(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=2e-5)
        >>> z = np.where(np.arange(8)[None, :] < 4, 1.0, 4.0) * np.ones((6, 1))
        >>> s = dc.Scene.from_depth(np.full((6, 8, 3), 0.5), z, camera=cam)
        >>> [round(c, 3) for c in s.cocs], s.depth_at(6, 2)
        ([-16.026, 8.013], 4.0)
        """
        from . import io, rgbd, rgbd_device
        if not isinstance(camera, ThinLens):
            raise TypeError(f"from_depth: camera must be a ThinLens, got {type(camera).__name__}")
        rgba, src_name = rgbd.read_photo(image, encoding=encoding, alpha_mode=alpha_mode, highlights=highlights,
                                         name=name)
        base = Layer(rgba, coc=0.0, nonfinite=nonfinite, name=src_name)
        if isinstance(depth, (str, os.PathLike)):
            dname = str(depth)
            depth = io.read_depth(depth)
        else:
            dname = "depth"
            depth = depth.get() if is_device_array(depth) else depth
        d = np.asarray(depth)
        if d.ndim == 3 and d.shape[2] == 1:
            d = d[..., 0]
        if d.shape[:2] != tuple(base.shape) or d.ndim != 2:
            raise ValueError(f"from_depth: depth {dname!r} of shape {d.shape} does not match the image "
                             f"{src_name!r} of {base.shape[1]} x {base.shape[0]} px (need shape {tuple(base.shape)})")
        w = rgbd.inverse_depth(d, kind=kind, scale=scale, baseline=baseline, focal_px=focal_px,
                               disparity_offset=disparity_offset, near=near, far=far, references=references,
                               name=dname)
        w = rgbd.fill_unknown(w, name=dname)
        from ._validate import finite_positive
        if focus_at is not None and np.ndim(focus_at) == 2:  # three pixels: the tilted plane through them
            camera = camera.focused_through([(x, y, 1.0 / rgbd.focus_inverse_depth(w, (x, y))) for x, y in focus_at],
                                            w.shape)
        elif focus_at is not None:
            camera = camera.with_focus(1.0 / rgbd.focus_inverse_depth(w, focus_at))
        source = rgbd.RGBDSource(rgba=base.rgba, inverse_depth=w, name=str(name),
                                 coc_tolerance=finite_positive("coc_tolerance", coc_tolerance), fill=bool(fill),
                                 split_edges=bool(split_edges), backend=rgbd_device.slicing_backend(backend))
        return _sliced(source, camera, progress)

    def depth_at(self, x, y) -> float:
        """The depth in metres of the visible surface at pixel ``(x, y)``: the depth map's value
        for a scene made by :meth:`from_depth` (``inf`` for infinitely far), else the depth of
        the front-most layer with alpha > 0 there (a ``coc`` layer's through the camera)."""
        H, W = self.shape
        for v, n, lim in ((x, "x", W), (y, "y", H)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= v < lim:
                raise ValueError(f"depth_at: {n} must be an integer pixel in 0..{lim - 1}, got {v!r}")
        if self.rgbd is not None:
            w = float(self.rgbd.inverse_depth[y, x])
            return math.inf if w == 0 else 1.0 / w
        for lay, c in zip(self.layers, self.cocs):
            if lay.region((y, y + 1, x, x + 1))[0, 0, 3] > 0:
                return self._depth_of(lay, c)
        raise ValueError(f"depth_at: no layer covers pixel ({x}, {y}) (alpha 0 in every layer)")

    def _depth_of(self, lay, c):
        if lay.depth is not None:
            return float(lay.depth)
        if self.camera is None:
            raise ValueError(f"{lay.label} gives a coc ({c:g} px) and the scene has no camera, so it has no depth")
        return float(self.camera.depth_at_coc(c))

    def layer_depth(self, name) -> float:
        """The depth in metres of the layer called ``name`` (``--focus-layer``)."""
        for lay, c in zip(self.layers, self.cocs):
            if lay.name == name or name in str(lay.name).split("+"):
                return self._depth_of(lay, c)
        names = [l.name for l in self.input_layers]
        raise ValueError(f"no layer named {name!r} (layers: {', '.join(map(str, names))})")

    def composite(self) -> np.ndarray:
        """The all-in-focus image: the layers composited front over back."""
        out = np.zeros_like(self.layers[-1].rgba)
        for lay in reversed(self.layers):
            out = _over(lay.rgba, out)
        return out

    def flattened(self) -> "Scene":
        """The all-in-focus image as one plane at the coc of the layer that covers most of the
        visible image (the ``convolve`` model's input).  Made once per scene (its layers do not
        change); file layers are composed a region at a time."""
        flat = getattr(self, "_flat", None)
        if flat is None:
            coc = self.dominant_coc()
            if any(isinstance(l, LazyLayer) for l in self.layers):
                flat = Scene([_OverLayer(self.layers, "flattened", None, coc)])
            else:
                flat = Scene([Layer(self.composite(), coc=coc, name="flattened")])
            self._flat = flat
        return flat

    def dominant_coc(self, band: int = 256) -> float:
        """The coc of the layer with the largest visible (in-focus) coverage; read in bands of
        rows, so file layers stream through.  Ties go to the front-most layer."""
        H, W = self.shape
        cov = np.zeros(len(self.layers))
        for y in range(0, H, band):
            box = (y, min(y + band, H), 0, W)
            T = np.ones((box[1] - y, W))
            for k, lay in enumerate(self.layers):
                a = lay.region(box)[..., 3]
                cov[k] += float((T * a).sum())
                T = T * (1.0 - a)
        best, best_cov = self.cocs[-1], -1.0
        for c, v in zip(self.cocs, cov.tolist()):
            if v > best_cov:
                best, best_cov = c, v
        return best

    def __len__(self):
        return len(self.layers)

    def __repr__(self):
        how = "" if self.rgbd is None else (f", sliced from depth with coc_tolerance "
                                            f"{self.rgbd.coc_tolerance:g} px")
        return (f"Scene({len(self.layers)} layers, {self.height}x{self.width}, "
                f"cocs={[round(c, 3) for c in self.cocs]}{how})")


def _sliced(source, camera, progress=None) -> Scene:
    """The scene of an RGB-D ``source`` (:class:`defocus_cl.rgbd.RGBDSource`) seen by ``camera``."""
    from . import rgbd_device
    c = camera.coc_of_inverse_depth(source.inverse_depth)
    c, tilted = with_tilt(c, camera)
    c[np.abs(c) <= 1e-9] = 0.0   # focused through depth_at: 1/(1/w) may differ from w in its last bit
    slicing = rgbd_device.coc_slices(c, source.coc_tolerance, backend=source.backend)   # None: on the host
    # the edge split (c is this call's own: the device's changes it in place), then the slices
    slices, edges = rgbd_device.slice_photo(source.rgba, c, slicing, split_edges=source.split_edges,
                                            fill=source.fill, progress=progress, backend=source.backend)
    slices = dict(slices)
    at_level = {}
    if edges is not None:
        # each split edge pixel's near share, laid at the level nearest its surface's radius
        ys, xs, share, near = edges
        levels = np.asarray(slicing.levels, np.float64)
        which = np.abs(near[:, None] - levels[None, :]).argmin(axis=1)
        at_level = {float(levels[k]): (ys[which == k], xs[which == k], share[which == k]) for k in np.unique(which)}
    layers = [_SliceLayer(slices.get(level), f"{source.name}@{level:+.4g}px", level=level, shape=c.shape,
                          edges=at_level.get(level))
              for level in sorted(set(slices) | set(at_level))]
    for lay in layers:
        lay.tilt_in_coc = tilted
    scene = Scene(layers, camera=camera)
    scene.rgbd = source
    scene.slicing = slicing
    return scene


def as_scene(scene) -> Scene:
    """``scene`` as a :class:`Scene`: a Scene, one :class:`Layer`, or a list of layers."""
    if isinstance(scene, Scene):
        return scene
    if isinstance(scene, Layer):
        return Scene([scene])
    if isinstance(scene, (list, tuple)) and scene and all(isinstance(l, Layer) for l in scene):
        return Scene(list(scene))
    raise TypeError(f"scene must be a defocus_cl.Scene (or a list of Layer), got {type(scene).__name__}")
