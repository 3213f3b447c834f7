"""RGB-D slicing on an OpenCL device (``Scene.from_depth(..., backend="opencl")``; docs/rgbd.md
§6).  The host (:mod:`defocus_cl.rgbd`, :mod:`defocus_cl._matte`) is the reference.

* :func:`coc_slices`: the levels from per-bin least and greatest radii (two reads, no sort):
  the host's :class:`~defocus_cl.rgbd.Slicing` exactly.
* :func:`device_split`: the edge split of :func:`defocus_cl._matte.split_edges`
  (``kernels/rgbd_edges.cl``): the tiles that may hold a depth edge, their mixed pixels
  (listed in the host's order), each one's search for the clean colours of its two surfaces,
  its coverage and far colour (the host's float64 operations in its order), and the split
  pixels given to their far surface in the radii and in the float32 photo the slices read.
* :func:`frame_maps` (:func:`device_maps`): the per-pixel maps every slice is made of, in one
  pass over the photo and its radii (``kernels/rgbd_slice.cl``): the assignment
  (:meth:`~defocus_cl.rgbd.Slicing.assign`'s float64 operations in its order, contraction
  off, so each pixel's two levels and back share ``t`` are the host's bits); the back level's
  weight ``t / (1 - a (1 - t))`` in float64 rounded once to float32; opaque pixels; depth
  edges (read only in the split's busy tiles); a bit per level per tile of :data:`~defocus_cl.rgbd.TILE` px, and per row and column
  a bit per level whose share is non-zero there (the host scans each slice's share for them).
* :func:`device_slices`: each slice's continuation and fill (``kernels/rgbd_masks.cl``): the
  masks of :func:`defocus_cl.rgbd.slices_from_maps` on the slice's box (dilations by the reach
  and the occluder test's maximum as a row pass and a column pass), their boxes
  (reductions per row and column), the fill's sources and straight colours, and its pyramid
  (:func:`push_pull`, ``kernels/rgbd_fill.cl``: a kernel per level, the host's float32
  operations in its order, the levels' holes counted on the device).

The host keeps what is a few hundred values: the tile map's boxes and runs, the busy tiles'
list and offsets, the boxes reduced from each column's extents, a coarsest fill level that
still has holes (a strip), and the slices' own objects.  A device without float64,
or a slicing of more than 64 levels, slices on the host (:func:`device_reason` says why).
"""
from __future__ import annotations

import math
import threading

import numpy as np

from . import _matte, rgbd
from ._validate import finite_positive
from .backends.cl_launch import BUFFER, F32, I32, Launcher
from .geometry import Box

__all__ = ["coc_slices", "slice_layers", "slice_photo", "split_edges", "device_maps", "push_pull",
           "slicing_backend", "device_reason", "LAUNCHERS", "MAX_LEVELS"]

_LOCK = threading.Lock()
#: the most levels the device pass handles (a bit per level in a 64-bit word)
MAX_LEVELS = 64
#: the most bins of half a tolerance :func:`coc_slices` spreads the radii over on the device
#: (a wider range of radii is sliced on the host)
MAX_BINS = 4096
#: bins times work-items of :func:`coc_slices` (its scratch: 16 bytes each)
BIN_SCRATCH = 1 << 22

_FILE = "rgbd_slice.cl"
MAPS = Launcher(_FILE, "rgbd_maps", (
    ("coc", BUFFER), ("rgba", BUFFER), ("levels", BUFFER), ("snapped", BUFFER), ("first", BUFFER),
    ("last", BUFFER), ("lower", BUFFER), ("upper", BUFFER), ("nc", I32), ("n", I32), ("edge_step", BUFFER),
    ("window", I32), ("W", I32), ("H", I32), ("busy", BUFFER), ("tile", I32), ("tiles_x", I32), ("front", BUFFER),
    ("back", BUFFER), ("t32", BUFFER),
    ("gain32", BUFFER), ("opaque", BUFFER), ("edge", BUFFER), ("nonzero", BUFFER), ("done", BUFFER),
    ("use_done", I32), ("rgba32", BUFFER), ("write32", I32)), local=(16, 8))
TILE_BITS = Launcher(_FILE, "rgbd_tile_bits", (
    ("front", BUFFER), ("back", BUFFER), ("W", I32), ("H", I32), ("tile", I32), ("tiles_x", I32),
    ("tiles_y", I32), ("bits", BUFFER)), local=(8, 8))
SHARE_BITS = Launcher(_FILE, "rgbd_share_bits", (
    ("front", BUFFER), ("back", BUFFER), ("nonzero", BUFFER), ("W", I32), ("H", I32), ("axis", I32),
    ("bits", BUFFER)))
BIN_RANGE = Launcher(_FILE, "rgbd_bin_range", (
    ("coc", BUFFER), ("n", I32), ("origin", BUFFER), ("width", BUFFER), ("nb", I32), ("lo", BUFFER),
    ("hi", BUFFER)))
_PP = "rgbd_fill.cl"
PP_HALVE = Launcher(_PP, "rgbd_pp_halve", (("src", BUFFER), ("h", I32), ("w", I32), ("dst", BUFFER), ("h2", I32),
                                           ("w2", I32)), local=(16, 8))
PP_TOP = Launcher(_PP, "rgbd_pp_top", (("lvl", BUFFER), ("n", I32), ("val", BUFFER)))
PP_ROWS = Launcher(_PP, "rgbd_pp_rows", (("coarse", BUFFER), ("hc", I32), ("wc", I32), ("h", I32), ("rows", BUFFER)),
                   local=(16, 8))
PP_UP = Launcher(_PP, "rgbd_pp_up", (("lvl", BUFFER), ("h", I32), ("w", I32), ("rows", BUFFER), ("wc", I32),
                                     ("val", BUFFER)), local=(16, 8))
PP_HOLES = Launcher(_PP, "rgbd_pp_holes", (("lvl", BUFFER), ("n", I32), ("base", I32), ("Q", I32), ("holes", BUFFER)))
FILL_UP = Launcher(_PP, "rgbd_fill_up", (
    ("lvl", BUFFER), ("h", I32), ("w", I32), ("fill", BUFFER), ("wc", I32), ("up", I32), ("oy", I32), ("ox", I32),
    ("masks", BUFFER), ("pw", I32), ("my0", I32), ("mx0", I32), ("hh", I32), ("hw", I32), ("out", BUFFER)),
    local=(16, 8))
_MASKS = "rgbd_masks.cl"
_BOX = (("W", I32), ("y0", I32), ("x0", I32), ("h", I32), ("w", I32))
NEARER_EXTENTS = Launcher(_MASKS, "rgbd_nearer_extents", (
    ("front", BUFFER), ("back", BUFFER), ("opaque", BUFFER), ("edge", BUFFER), ("m", I32)) + _BOX + (
    ("ext", BUFFER),))
BOX_CLASS = Launcher(_MASKS, "rgbd_box_class", (
    ("front", BUFFER), ("back", BUFFER), ("opaque", BUFFER), ("edge", BUFFER)) + _BOX + (
    ("m", I32), ("R", I32), ("cls", BUFFER)), local=(16, 8))
EDGE_RADII = Launcher(_MASKS, "rgbd_edge_radii", (("edge", BUFFER), ("coc", BUFFER)) + _BOX + (
    ("R", I32), ("edge_c", BUFFER)), local=(16, 8))
_BITS = (("s0", I32), ("r0", I32), ("s1", I32), ("r1", I32), ("dst", BUFFER))
DILATE_ROWS = Launcher(_MASKS, "rgbd_dilate_rows", (("src", BUFFER), ("R", I32), ("h", I32), ("w", I32)) + _BITS,
                       local=(16, 8))
DILATE_COLS = Launcher(_MASKS, "rgbd_dilate_cols", (("src", BUFFER), ("h", I32), ("w", I32)) + _BITS)
MAX_ROWS = Launcher(_MASKS, "rgbd_max_rows", (
    ("src", BUFFER), ("R", I32), ("h", I32), ("w", I32), ("r", I32), ("dst", BUFFER)), local=(16, 8))
MAX_COLS = Launcher(_MASKS, "rgbd_max_cols", (("src", BUFFER), ("h", I32), ("w", I32), ("r", I32), ("dst", BUFFER)))
SEEDS = Launcher(_MASKS, "rgbd_seeds", (
    ("cls", BUFFER), ("own_grown", BUFFER), ("R", I32), ("h", I32), ("w", I32), ("seeds", BUFFER)), local=(16, 8))
SLICE_MASKS = Launcher(_MASKS, "rgbd_slice_masks", (
    ("cls", BUFFER), ("R", I32), ("own_grown", BUFFER), ("seeds_grown", BUFFER), ("h", I32), ("w", I32),
    ("masks", BUFFER)), local=(16, 8))
OCCLUDERS = Launcher(_MASKS, "rgbd_occluders", (
    ("near_edge", BUFFER), ("ry0", I32), ("rx0", I32), ("rh", I32), ("rw", I32), ("coc", BUFFER), ("W", I32),
    ("y0", I32), ("x0", I32), ("w", I32), ("tol2", F32), ("masks", BUFFER)), local=(16, 8))
SLICE_SOURCES = Launcher(_MASKS, "rgbd_slice_sources", (
    ("cls", BUFFER), ("R", I32), ("seeds_grown", BUFFER), ("h", I32), ("w", I32), ("masks", BUFFER)), local=(16, 8))
MASK_EXTENTS = Launcher(_MASKS, "rgbd_mask_extents", (
    ("plane", BUFFER), ("pw", I32), ("y0", I32), ("x0", I32), ("h", I32), ("w", I32), ("ext", BUFFER)))
FILL_SOURCES = Launcher(_MASKS, "rgbd_fill_sources", (
    ("front", BUFFER), ("back", BUFFER), ("t32", BUFFER), ("gain32", BUFFER), ("rgba32", BUFFER), ("W", I32),
    ("fy0", I32), ("fx0", I32), ("masks", BUFFER), ("pw", I32), ("my0", I32), ("mx0", I32), ("h", I32),
    ("w", I32), ("m", I32), ("source", I32), ("lvl", BUFFER)), local=(16, 8))
_EDGES = "rgbd_edges.cl"
_TILES = (("tiles", BUFFER), ("nt", I32), ("tile", I32), ("tiles_x", I32))
EDGE_TILES = Launcher(_EDGES, "rgbd_edge_tiles", (
    ("coc", BUFFER), ("W", I32), ("H", I32), ("tile", I32), ("tiles_x", I32), ("tiles_y", I32), ("tmin", BUFFER),
    ("tmax", BUFFER)), local=(8, 8))
EDGE_BUSY = Launcher(_EDGES, "rgbd_edge_busy", (
    ("tmin", BUFFER), ("tmax", BUFFER), ("tiles_x", I32), ("tiles_y", I32), ("consts", BUFFER), ("busy", BUFFER)),
    local=(8, 8))
EDGE_MIXED = Launcher(_EDGES, "rgbd_edge_mixed", (("coc", BUFFER), ("rgba", BUFFER), ("W", I32), ("H", I32)) + _TILES + (
    ("consts", BUFFER), ("mixed", BUFFER)), local=(64, 1))
EDGE_COUNT = Launcher(_EDGES, "rgbd_edge_count", (("mixed", BUFFER), ("W", I32), ("H", I32)) + _TILES + (
    ("counts", BUFFER),))
EDGE_LIST = Launcher(_EDGES, "rgbd_edge_list", (("mixed", BUFFER), ("W", I32), ("H", I32)) + _TILES + (
    ("offsets", BUFFER), ("ys", BUFFER), ("xs", BUFFER)))
EDGE_SPLIT = Launcher(_EDGES, "rgbd_edge_split", (
    ("coc", BUFFER), ("rgba", BUFFER), ("mixed", BUFFER), ("W", I32), ("H", I32), ("ys", BUFFER), ("xs", BUFFER),
    ("N", I32), ("dy", BUFFER), ("dx", BUFFER), ("n_off", I32), ("consts", BUFFER), ("split", BUFFER),
    ("far_colour", BUFFER), ("c_far", BUFFER), ("c_near", BUFFER), ("share", BUFFER)))
EDGE_APPLY = Launcher(_EDGES, "rgbd_edge_apply", (
    ("ys", BUFFER), ("xs", BUFFER), ("split", BUFFER), ("far_colour", BUFFER), ("c_far", BUFFER), ("N", I32),
    ("W", I32), ("coc", BUFFER), ("rgba32", BUFFER), ("done", BUFFER)))
#: the kernels of this module, as ``backends.cl_launch.LAUNCHERS`` keys them
LAUNCHERS = {(v.file, v.kernel): v for v in (
    MAPS, TILE_BITS, SHARE_BITS, BIN_RANGE, PP_HALVE, PP_TOP, PP_ROWS, PP_UP, PP_HOLES, FILL_UP,
    NEARER_EXTENTS, BOX_CLASS, EDGE_RADII, DILATE_ROWS, DILATE_COLS, MAX_ROWS, MAX_COLS, SEEDS, SLICE_MASKS,
    OCCLUDERS, SLICE_SOURCES, MASK_EXTENTS, FILL_SOURCES,
    EDGE_TILES, EDGE_BUSY, EDGE_MIXED, EDGE_COUNT, EDGE_LIST, EDGE_SPLIT, EDGE_APPLY)}
#: work-items of the holes count of a pyramid level (rgbd_pp_holes)
HOLE_WORKERS = 64
#: bits of rgbd_masks.cl's result plane
BEHIND, CONT, SRC, FALLBACK = 1, 2, 4, 8


def slicing_backend(backend):
    """``Scene.from_depth``'s ``backend``: None for the host (None or ``"numpy"``), else the
    OpenCL backend instance (a name the registry resolves, or an instance)."""
    if backend is None or (isinstance(backend, str) and backend == "numpy"):
        return None
    from .backends.registry import get_backend
    be = get_backend(backend)
    if be.name == "numpy":
        return None
    if getattr(be, "rt", None) is None:
        raise ValueError(f"from_depth: backend {backend!r} has no OpenCL device to slice on; give None, "
                         "'numpy', 'opencl' or an OpenCL backend instance")
    return be


def device_reason(rt, slicing) -> str | None:
    """Why ``slicing`` cannot be made on ``rt``'s device (None: it can)."""
    if len(slicing) > MAX_LEVELS:
        return f"{len(slicing)} levels (the device pass handles up to {MAX_LEVELS})"
    if not rt.device.double_fp_config:
        return f"{rt.device.name.strip()} has no float64 (the assignment is decided in float64)"
    return None


class _Transfers:
    """Buffers of one slicing on ``rt``: host arrays wrapped in place on a device in host
    memory (else copied), outputs mapped back there (else read), and scratch buffers kept
    from one slice to the next (a fresh buffer's first touch costs more than its work)."""

    def __init__(self, rt):
        import pyopencl as cl
        self.cl, self.rt = cl, rt
        self.unified = bool(rt.limits.host_unified_memory)
        self.keep = []
        self._scratch = {}

    def _wrap(self, host, access):
        cl = self.cl
        mf = cl.mem_flags
        if self.unified and host.ctypes.data % 64 == 0 and host.flags.writeable:
            buf = cl.Buffer(self.rt.context, access | mf.USE_HOST_PTR, hostbuf=host)
        else:
            buf = cl.Buffer(self.rt.context, access | mf.COPY_HOST_PTR, hostbuf=host)
        self.keep.append((host, buf))
        return buf

    def input(self, host):
        return self._wrap(np.ascontiguousarray(host), self.cl.mem_flags.READ_ONLY)

    def inout(self, host):
        """``host`` on the device for kernels to change (in place where it is wrapped)."""
        return self._wrap(np.ascontiguousarray(host), self.cl.mem_flags.READ_WRITE)

    def output(self, shape, dtype):
        n = int(np.prod(shape)) * np.dtype(dtype).itemsize
        return self.cl.Buffer(self.rt.context, self.cl.mem_flags.READ_WRITE, size=max(n, 1)), tuple(shape), dtype

    def zeros(self, shape, dtype):
        out = self.output(shape, dtype)
        n = int(np.prod(shape)) * np.dtype(dtype).itemsize
        if n:
            self.cl.enqueue_fill_buffer(self.rt.queue, out[0], np.uint8(0), 0, n)
        return out

    def scratch(self, name, nbytes):
        """A buffer of at least ``nbytes`` for ``name``, the same one while it is large enough."""
        buf = self._scratch.get(name)
        if buf is None or buf.size < nbytes:
            buf = self.cl.Buffer(self.rt.context, self.cl.mem_flags.READ_WRITE, size=max(int(nbytes), 1))
            self._scratch[name] = buf
        return buf

    def read(self, out, *, kernels_read=False):
        """The host array of an output.  ``kernels_read``: later kernels read the buffer, so it is
        mapped for reading only (a buffer mapped for writing may not be used by a kernel)."""
        cl = self.cl
        buf, shape, dtype = out
        if self.unified:
            flags = cl.map_flags.READ if kernels_read else cl.map_flags.READ | cl.map_flags.WRITE
            arr, _ = cl.enqueue_map_buffer(self.rt.queue, buf, flags, 0, shape, dtype, is_blocking=True)
            return arr
        arr = np.empty(shape, dtype)
        cl.enqueue_copy(self.rt.queue, arr, buf, is_blocking=True)
        return arr

    def get(self, buf, shape, dtype):
        """A copy of a device buffer's first values (shape, dtype) on the host."""
        arr = np.empty(shape, dtype)
        if arr.size:
            self.cl.enqueue_copy(self.rt.queue, arr, buf, is_blocking=True)
        return arr

    def crop(self, buf, width, box):
        """The ``(y0, y1, x0, x1)`` box of a uint8 plane ``width`` px wide, on the host."""
        y0, y1, x0, x1 = box
        arr = np.empty((y1 - y0, x1 - x0), np.uint8)
        self.cl.enqueue_copy(self.rt.queue, arr, buf, buffer_origin=(x0, y0), host_origin=(0, 0),
                             region=(x1 - x0, y1 - y0), buffer_pitches=(width,), host_pitches=(x1 - x0,),
                             is_blocking=True)
        return arr


class _Frame:
    """A photo and its radii on the device, and what the slicing adds to them: the edge split's
    marks and the float32 photo the slices read (where the photo is not float32, or is split),
    the per-pixel maps' planes (:func:`frame_maps`)."""

    def __init__(self, rt, rgba, coc, *, split=False):
        self.rt, self.tr = rt, _Transfers(rt)
        self.shape = coc.shape
        self.double = rgba.dtype == np.float64
        self.pix = rgba if self.double else np.asarray(rgba, np.float32)
        self.pix_opts = ("-DRGBD_PIX_DOUBLE=1",) if self.double else ()
        coc = np.asarray(coc, np.float64)
        # the split changes the radii of its pixels in place (slice_photo's coc is its own)
        self.c = self.tr.inout(coc) if split else self.tr.input(coc)
        self.p = self.tr.input(self.pix)
        self.done = None      # the split's plane: 2 where a pixel was given to its far surface
        self.rgba32 = None    # (buffer, shape, dtype) of the float32 photo the slices read, where a copy
        self.planes = None    # front, back, t32, gain32, opaque, edge buffers (frame_maps)
        self.busy = None      # the tiles that can hold a depth edge (_busy_tiles)

    def photo32(self):
        if self.rgba32 is None:
            H, W = self.shape
            self.rgba32 = self.tr.output((H, W, 4), np.float32)
        return self.rgba32


def _busy_tiles(fr: _Frame, tolerance):
    """The busy tiles of the photo's radii (``rgbd_edge_busy``: those whose radii and their
    neighbours' span more than ``2 tolerance``, the only ones that can hold a depth edge), a
    byte per tile of ``_matte.EDGE_TILE`` px, and the tiles across: made once per frame, before
    the split changes any radius (its radii come from the same neighbourhoods, so no tile they
    leave idle can hold an edge after it)."""
    if fr.busy is None:
        rt, tr = fr.rt, fr.tr
        H, W = fr.shape
        tile = _matte.EDGE_TILE
        tx, ty = -(-W // tile), -(-H // tile)
        consts = tr.input(np.array([2.0 * tolerance, _matte.MIN_CONTRAST]))
        tmin, tmax = tr.output((ty, tx), np.float64), tr.output((ty, tx), np.float64)
        EDGE_TILES(rt, (tx, ty), fr.c, W, H, tile, tx, ty, tmin[0], tmax[0], options=fr.pix_opts)
        busy = tr.output((ty, tx), np.uint8)
        EDGE_BUSY(rt, (tx, ty), tmin[0], tmax[0], tx, ty, consts, busy[0], options=fr.pix_opts)
        fr.busy = (busy[0], tx, ty, consts)
    return fr.busy[:2]


def frame_maps(fr: _Frame, slicing) -> "rgbd.PixelMaps":
    """The per-pixel maps of :func:`defocus_cl.rgbd.slice_layers` of the photo on the device
    (after its edge split, where :func:`device_split` ran)."""
    rt, tr = fr.rt, fr.tr
    H, W = fr.shape
    n = len(slicing)
    first = np.nonzero(np.r_[True, slicing.cluster[1:] != slicing.cluster[:-1]])[0]
    last = np.r_[first[1:] - 1, n - 1]
    tables = [tr.input(np.asarray(a, dt)) for a, dt in (
        (slicing.levels, np.float64), (slicing.snapped, np.uint8), (first, np.int32), (last, np.int32),
        (slicing.lower[first], np.float64), (slicing.upper[first], np.float64))]
    outs = [tr.output((H, W), dt) for dt in (np.int8, np.int8, np.float32, np.float32, np.uint8, np.uint8,
                                             np.uint8)]
    r = rgbd.EDGE_WINDOW
    busy, tx_busy = _busy_tiles(fr, slicing.tolerance)
    step = tr.input(np.array([2.0 * slicing.tolerance]))
    write32 = fr.double or fr.done is not None     # the slices need a float32 copy of the photo
    dummy = tr.scratch("dummy", 16)
    rgba32 = fr.photo32()[0] if write32 else dummy
    MAPS(rt, (W, H), fr.c, fr.p, *tables, first.size, n, step, r, W, H, busy, _matte.EDGE_TILE, tx_busy,
         *(o[0] for o in outs),
         dummy if fr.done is None else fr.done, int(fr.done is not None), rgba32, int(write32),
         options=fr.pix_opts)
    tile = rgbd.TILE
    tx, ty = -(-W // tile), -(-H // tile)
    tiles = tr.output((ty, tx), np.uint64)
    TILE_BITS(rt, (tx, ty), outs[0][0], outs[1][0], W, H, tile, tx, ty, tiles[0])
    rows, cols = tr.output((H,), np.uint64), tr.output((W,), np.uint64)
    SHARE_BITS(rt, (H,), outs[0][0], outs[1][0], outs[6][0], W, H, 0, rows[0])
    SHARE_BITS(rt, (W,), outs[0][0], outs[1][0], outs[6][0], W, H, 1, cols[0])
    fr.planes = [o[0] for o in outs[:6]]
    front, back, t32, gain32, opaque, edge = (tr.read(o, kernels_read=True) for o in outs[:6])   # not the share flags
    if write32:
        host32 = tr.read(fr.rgba32, kernels_read=True)
    else:
        host32 = fr.pix
        fr.rgba32 = (fr.p, (H, W, 4), np.float32)
    return rgbd.PixelMaps(host32, front, back, t32, gain32, opaque.view(bool), edge.view(bool), tr.read(tiles),
                          None, tr.read(rows), tr.read(cols))


def device_maps(rt, rgba, coc, slicing) -> "rgbd.PixelMaps":
    """The per-pixel maps of :func:`defocus_cl.rgbd.slice_layers` made on ``rt``'s device."""
    rgba, coc = np.asarray(rgba), np.asarray(coc, np.float64)
    return frame_maps(_Frame(rt, rgba, coc), slicing)


def _bin_ranges(rt, tr, c_buf, n, origin, width, nb):
    """Per bin, the least and the greatest finite value (+inf / -inf where none): the
    :data:`BIN_SCRATCH`-bounded partials of ``rgbd_bin_range``, reduced on the host."""
    Q = max(1, min(256 if rt.is_cpu else 4096, BIN_SCRATCH // nb))
    lo, hi = tr.output((nb, Q), np.float64), tr.output((nb, Q), np.float64)
    BIN_RANGE(rt, (Q,), c_buf, n, tr.input(np.array([float(origin)])), tr.input(np.array([float(width)])), nb,
              lo[0], hi[0])
    return tr.read(lo).min(axis=1), tr.read(hi).max(axis=1)


def coc_slices(coc, coc_tolerance=rgbd.DEFAULT_COC_TOLERANCE, *, anchor=0.0, backend="opencl"):
    """:func:`defocus_cl.rgbd.coc_slices` with the clusters found on the device of ``backend``
    (None: on the host), in two reads of the radii and no sort: the range, then per bin of
    half a tolerance the least and the greatest value.  A gap wider than ``2 tolerance``
    falls between two bins, so the clusters and their ends are the host's exactly.  More
    than :data:`MAX_BINS` bins, or a device without float64: on the host."""
    be = slicing_backend(backend)
    c = np.ascontiguousarray(coc, np.float64)
    if be is None or c.size >= 2 ** 31 or not be.rt.device.double_fp_config:
        return rgbd.coc_slices(c, coc_tolerance, anchor=anchor)
    tol = finite_positive("coc_tolerance", coc_tolerance)
    rt, tr = be.rt, _Transfers(be.rt)
    c_buf = tr.input(c)
    lo, hi = _bin_ranges(rt, tr, c_buf, c.size, 0.0, 1.0, 1)     # one bin: the range
    if not lo[0] <= hi[0]:
        raise ValueError("coc_slices: no finite circle-of-confusion values to slice")
    nb = int(min(np.floor((hi[0] - lo[0]) / tol), MAX_BINS)) + 1
    if nb > MAX_BINS:
        return rgbd.coc_slices(c, coc_tolerance, anchor=anchor)
    lo, hi = _bin_ranges(rt, tr, c_buf, c.size, lo[0], tol, nb)
    full = np.nonzero(lo <= hi)[0]
    lo, hi = lo[full], hi[full]
    cut = np.nonzero(lo[1:] - hi[:-1] > 2 * tol)[0]
    starts, ends = np.r_[0, cut + 1], np.r_[cut, full.size - 1]
    return rgbd.slicing_of_clusters([(float(lo[a]), float(hi[b])) for a, b in zip(starts, ends)], tol, anchor=anchor)


def _pp_options(rt):
    """Build options of the push-pull: correctly rounded float32 division where the device offers it."""
    cl = rt.cl
    ok = rt.device.single_fp_config & cl.device_fp_config.CORRECTLY_ROUNDED_DIVIDE_SQRT
    return ("-cl-fp32-correctly-rounded-divide-sqrt",) if ok else ()


def push_pull(rt, colour, weight):
    """:func:`defocus_cl._rgbd_masks._push_pull` on ``rt``'s device: ``colour`` (3, h, w) and
    ``weight`` (h, w, float32, >= 0) in, the three filled planes out (:func:`_pyramid`; its level
    0 weighted here, as the slices' is by ``rgbd_fill_sources``)."""
    cl = rt.cl
    h, w = weight.shape
    opts = _pp_options(rt)
    lvl0 = np.empty((4, h, w), np.float32)
    np.multiply(np.asarray(colour, np.float32), weight, out=lvl0[:3])   # the host's float32 products
    lvl0[3] = weight
    buf = cl.Buffer(rt.context, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR, hostbuf=lvl0)
    return _Transfers(rt).read((_pyramid(rt, buf, h, w, opts)[0], (3, h, w), np.float32))


def _pyramid(rt, lvl0, h, w, opts, scratch=None, last=0):
    """The fill of a push-pull pyramid whose level 0 (four planes: weighted colours, weight) is
    the buffer ``lvl0``: a buffer of the three filled planes.  Every level down to a strip is
    enqueued without a wait, with a count of its holes (``rgbd_pp_holes``); one read of the
    counts then finds the host's coarsest level (the first without holes, or the strip), and
    only the levels above it are filled back up.  A strip that still has holes is finished on
    the host with its NumPy mean, as there.  ``scratch(name, nbytes)``: where the levels' buffers
    come from (default: new ones).  Returns ``(fill, k)``: the fill of level ``k``, ``last``
    (the levels below it are not filled) or the coarsest level where that is finer."""
    cl = rt.cl
    mf = cl.mem_flags
    if scratch is None:
        def scratch(name, nbytes):
            return cl.Buffer(rt.context, mf.READ_WRITE, size=nbytes)
    levels = [(lvl0, h, w)]
    while min(levels[-1][1:]) > 1:
        src, hh, ww = levels[-1]
        h2, w2 = -(-hh // 2), -(-ww // 2)
        dst = scratch(f"pp{len(levels)}", 16 * h2 * w2)
        PP_HALVE(rt, (w2, h2), src, hh, ww, dst, h2, w2, options=opts)
        levels.append((dst, h2, w2))
    Q = HOLE_WORKERS
    counts = scratch("pp_holes", len(levels) * Q)
    for k, (buf, hh, ww) in enumerate(levels):
        PP_HOLES(rt, (Q,), buf, hh * ww, k * Q, Q, counts, options=opts)
    holes = np.empty((len(levels), Q), np.uint8)
    cl.enqueue_copy(rt.queue, holes, counts, is_blocking=True)
    holes = holes.any(axis=1)
    top = next(k for k, (_, hh, ww) in enumerate(levels) if not holes[k] or min(hh, ww) <= 1)
    levels = levels[:top + 1]
    top_buf, ht, wt = levels[-1]
    if holes[top]:   # a strip with holes: the host's own code (its mean is a float32 sum in NumPy's order)
        S = np.empty((4, ht, wt), np.float32)
        cl.enqueue_copy(rt.queue, S, top_buf, is_blocking=True)
        with np.errstate(divide="ignore", invalid="ignore"):
            ok = S[3] > 0
            val = np.stack([np.where(ok, c / S[3], 0.0) for c in S[:3]]).astype(np.float32)
            if (~ok).any() and ok.any():
                mean = np.stack(list(S[:3]), axis=-1).sum(axis=(0, 1)) / S[3].sum()
                for v, m in zip(val, mean):
                    v[~ok] = m
        vbuf = cl.Buffer(rt.context, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=val)
    else:
        vbuf = scratch(f"pp_val{top}", 12 * ht * wt)
        PP_TOP(rt, (ht * wt,), top_buf, ht * wt, vbuf, options=opts)
    for k in range(top - 1, last - 1, -1):   # up a level: from level k + 1 to level k
        (buf, hh, ww), (_, hc, wc) = levels[k], levels[k + 1]
        rows = scratch(f"pp_rows{k}", 12 * hh * wc)
        PP_ROWS(rt, (wc, hh), vbuf, hc, wc, hh, rows, options=opts)
        out = scratch(f"pp_val{k}", 12 * hh * ww)
        PP_UP(rt, (ww, hh), buf, hh, ww, rows, wc, out, options=opts)
        vbuf = out
    return vbuf, min(top, last)


# ---------------------------------------------------------------------------
# the edge split
# ---------------------------------------------------------------------------
def device_split(fr: _Frame, tolerance):
    """:func:`defocus_cl._matte.split_edges` of the photo on the device: its ``edges``
    (``(ys, xs, share, near_coc)``, or None without a depth edge); the split pixels are given to
    their far surface on the device (its radius in ``fr``'s radii, its colour in the float32
    photo the slices read, marked for :func:`frame_maps`).  Made in one pass over the radii
    (the tiles' ranges) and work on the busy tiles' pixels only, as on the host.  ``fr.split``
    keeps ``(ys, xs, far colour, far radius)`` of the split pixels."""
    rt, tr = fr.rt, fr.tr
    H, W = fr.shape
    tile = _matte.EDGE_TILE
    busy, tx = _busy_tiles(fr, tolerance)
    ty, consts = fr.busy[2:]
    tiles = np.flatnonzero(tr.get(busy, (ty, tx), np.uint8)).astype(np.int32)
    fr.split = None
    if tiles.size == 0:
        return None
    nt = int(tiles.size)
    t_buf = tr.input(tiles)
    mixed = tr.zeros((H, W), np.uint8)
    EDGE_MIXED(rt, (tile * tile, nt), fr.c, fr.p, W, H, t_buf, nt, tile, tx, consts, mixed[0], options=fr.pix_opts)
    counts = tr.output((nt,), np.int32)
    EDGE_COUNT(rt, (nt,), mixed[0], W, H, t_buf, nt, tile, tx, counts[0], options=fr.pix_opts)
    cnt = tr.get(counts[0], (nt,), np.int32)
    N = int(cnt.sum())
    if N == 0:
        return None
    offsets = tr.input(np.r_[0, np.cumsum(cnt)[:-1]].astype(np.int32))
    ys, xs = tr.output((N,), np.int32), tr.output((N,), np.int32)
    EDGE_LIST(rt, (nt,), mixed[0], W, H, t_buf, nt, tile, tx, offsets, ys[0], xs[0], options=fr.pix_opts)
    off = np.array(_matte._offsets(_matte.SEARCH), np.int32)
    dy, dx = tr.input(off[:, 0]), tr.input(off[:, 1])
    split = tr.output((N,), np.uint8)
    far, c_far = tr.output((N, 3), np.float64), tr.output((N,), np.float64)
    c_near, share = tr.output((N,), np.float64), tr.output((N, 4), np.float32)
    EDGE_SPLIT(rt, (N,), fr.c, fr.p, mixed[0], W, H, ys[0], xs[0], N, dy, dx, len(off), consts, split[0], far[0],
               c_far[0], c_near[0], share[0], options=fr.pix_opts)
    # the split pixels become their far surface's (the mixed plane, read no more, marks them)
    EDGE_APPLY(rt, (N,), ys[0], xs[0], split[0], far[0], c_far[0], N, W, fr.c, fr.photo32()[0], mixed[0],
               options=fr.pix_opts)
    fr.done = mixed[0]
    sel = tr.get(split[0], (N,), np.uint8) != 0
    y, x = tr.get(ys[0], (N,), np.int32)[sel].astype(np.int64), tr.get(xs[0], (N,), np.int32)[sel].astype(np.int64)
    fr.split = (y, x, tr.get(far[0], (N, 3), np.float64)[sel], tr.get(c_far[0], (N,), np.float64)[sel])
    return y, x, tr.get(share[0], (N, 4), np.float32)[sel], tr.get(c_near[0], (N,), np.float64)[sel]


def split_edges(rgba, coc, tolerance, *, backend="opencl"):
    """:func:`defocus_cl._matte.split_edges` with its search on the device of ``backend`` (None:
    on the host): the same ``(rgba, coc, edges)``, new arrays (the inputs where nothing is split)."""
    be = slicing_backend(backend)
    if be is None or not be.rt.device.double_fp_config:
        return _matte.split_edges(rgba, coc, tolerance)
    rgba, c = np.asarray(rgba), np.array(coc, np.float64)
    with _LOCK:
        fr = _Frame(be.rt, rgba, c, split=True)
        edges = device_split(fr, tolerance)
        if edges is None:
            return rgba, coc, None
        ys, xs, far, _ = fr.split
        out = np.array(rgba, copy=True)
        out[ys, xs, :3] = far
        out[ys, xs, 3] = 1.0
        c_out = fr.tr.get(fr.c, c.shape, np.float64)
    return out, c_out, edges


# ---------------------------------------------------------------------------
# the slices
# ---------------------------------------------------------------------------
def _extents(fr, launcher, *args):
    """Per bit (0..3), the box ``(y0, y1, x0, x1)`` of the pixels that have it (None: none) in
    the ``h`` x ``w`` box (the last two of ``args``) of ``launcher`` (``rgbd_nearer_extents`` or
    ``rgbd_mask_extents``): its columns' first and last rows, reduced on the host."""
    w = args[-1]
    buf = fr.tr.scratch("extents", 32 * w)
    launcher(fr.rt, (w,), *args, buf)
    ext = fr.tr.get(buf, (w, 4, 2), np.int32)
    out = []
    for k in range(4):
        first, last = ext[:, k, 0], ext[:, k, 1]
        cols = np.nonzero(last >= 0)[0]
        out.append(None if cols.size == 0 else (int(first.min()), int(last.max()) + 1, int(cols[0]), int(cols[-1]) + 1))
    return out


def _grown(box, grow, h, w):
    """``box`` grown by ``grow`` within ``h`` x ``w`` (``_rgbd_masks._box_of``)."""
    y0, y1, x0, x1 = box
    return max(0, y0 - grow), min(h, y1 + grow), max(0, x0 - grow), min(w, x1 + grow)


def _meet(a, b):
    """The intersection of two boxes (None where empty)."""
    y0, y1, x0, x1 = max(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), min(a[3], b[3])
    return (y0, y1, x0, x1) if y0 < y1 and x0 < x1 else None


def _patch(fr, m, reach, box, tol, fill, opts):
    """Slice ``m``'s continuation and fill within ``box`` (the frame box its pixels' reach
    spans), as :func:`defocus_cl.rgbd.slices_from_maps` makes them: its patch (None: none)."""
    rt, tr = fr.rt, fr.tr
    W = fr.shape[1]
    front, back, t32, gain32, opaque, edge = fr.planes
    y0, y1, x0, x1 = box
    sh, sw = y1 - y0, x1 - x0
    nearer, edges, own = _extents(fr, NEARER_EXTENTS, front, back, opaque, edge, m, W, y0, x0, sh, sw)[:3]
    if nearer is None or own is None:   # nothing nearer within reach: nothing hidden
        return None
    # The host works on the nearer pixels' box grown by the reach.  Every mask is in nearer
    # pixels within reach + EDGE_WINDOW of the slice's own (continued, hidden) or of those (the
    # fill's sources, on its box), so it is made on the box of such pixels, O, grown by the
    # reach (every window a pixel of O reads): the same masks, on a fraction of the box where
    # the nearer surface is large.
    g = _grown(nearer, reach, sh, sw)
    o = _meet(_grown(own, reach + rgbd.EDGE_WINDOW, sh, sw), nearer)
    if o is None:
        return None
    g = _meet(_grown(o, reach, sh, sw), g)
    gy0, gx0 = y0 + g[0], x0 + g[2]
    gh, gw = g[1] - g[0], g[3] - g[2]
    n = gh * gw
    R = reach               # the row passes' windows read R px either side of a row
    pn = gh * (gw + 2 * R)
    with_edges = edges is not None and edges[0] < g[1] and g[0] < edges[1] and edges[2] < g[3] and g[2] < edges[3]
    cls, seeds = tr.scratch("cls", pn), tr.scratch("seeds", pn)
    grown, d1, d2, masks = (tr.scratch(k, n) for k in ("grown", "d1", "d2", "masks"))
    BOX_CLASS(rt, (gw + 2 * R, gh), front, back, opaque, edge, W, gy0, gx0, gh, gw, m, R, cls, options=opts)
    win = rgbd.EDGE_WINDOW
    # the own pixels dilated by the edge window (bit 0) and by the reach (bit 1): rows, then columns
    DILATE_ROWS(rt, (gw, gh), cls, R, gh, gw, 0, win, 0, reach, grown, options=opts)
    DILATE_COLS(rt, (gw,), grown, gh, gw, 0, win, 1, reach, d1, options=opts)
    SEEDS(rt, (gw + 2 * R, gh), cls, d1, R, gh, gw, seeds, options=opts)
    # the seeds dilated by 1 (bit 0) and by the reach (bit 1)
    DILATE_ROWS(rt, (gw, gh), seeds, R, gh, gw, 0, 1, 0, reach, grown, options=opts)
    DILATE_COLS(rt, (gw,), grown, gh, gw, 0, 1, 1, reach, d2, options=opts)
    SLICE_MASKS(rt, (gw, gh), cls, R, d1, d2, gh, gw, masks, options=opts)
    cb0 = _extents(fr, MASK_EXTENTS, masks, gw, 0, 0, gh, gw)[1] if with_edges else None
    if cb0 is not None:
        # the occluder test, on the candidates' box: the largest edge radius within reach, on
        # that box grown by the reach (every candidate's window; the host's box)
        rg = _grown(cb0, reach, gh, gw)
        rh, rw = rg[1] - rg[0], rg[3] - rg[2]
        edge_c = tr.scratch("edge_c", 4 * rh * (rw + 2 * R))
        EDGE_RADII(rt, (rw + 2 * R, rh), edge, fr.c, W, gy0 + rg[0], gx0 + rg[2], rh, rw, R, edge_c, options=opts)
        rows, near_edge = tr.scratch("edge_rows", 4 * rh * rw), tr.scratch("near_edge", 4 * rh * rw)
        MAX_ROWS(rt, (rw, rh), edge_c, R, rh, rw, reach, rows, options=opts)
        MAX_COLS(rt, (rw,), rows, rh, rw, reach, near_edge, options=opts)
        OCCLUDERS(rt, (rw, rh), near_edge, rg[0], rg[2], rh, rw, fr.c, W, gy0, gx0, gw, np.float32(2 * tol), masks,
                  options=opts)
    SLICE_SOURCES(rt, (gw, gh), cls, R, d2, gh, gw, masks, options=opts)
    hb, cb = _extents(fr, MASK_EXTENTS, masks, gw, 0, 0, gh, gw)[:2]
    patch = []
    if cb is not None:   # the continuation: the photo's own pixels, read where they lie
        patch.append(((gy0 + cb[0], gy0 + cb[1], gx0 + cb[2], gx0 + cb[3]), None,
                      (tr.crop(masks, gw, cb) & CONT) != 0))
    if fill and hb is not None:
        # the fill, on the box of the hidden pixels within reach (the push-pull's own box): the
        # slice's pixels there (its own share, the continuation) are its sources
        fb = _grown(hb, reach, gh, gw)
        fh, fw = fb[1] - fb[0], fb[3] - fb[2]
        has_src = _extents(fr, MASK_EXTENTS, masks, gw, fb[0], fb[2], fh, fw)[2] is not None
        source = 2 if has_src else 3      # the sources, or the fallback where there are none
        lvl0 = tr.scratch("pp0", 16 * fh * fw)
        FILL_SOURCES(rt, (fw, fh), front, back, t32, gain32, fr.rgba32[0], W, gy0 + fb[0], gx0 + fb[2], masks, gw,
                     fb[0], fb[2], fh, fw, m, source, lvl0, options=opts)
        # the pyramid up to level 1; its last step up made only on the hidden pixels' box
        val, k = _pyramid(rt, lvl0, fh, fw, opts, tr.scratch, last=1)
        wc = -(-fw // 2)
        if k:   # level 1's fill at level 0's rows (rgbd_pp_rows), then the step up where it is laid
            rows = tr.scratch("pp_rows0", 12 * fh * wc)
            PP_ROWS(rt, (wc, fh), val, -(-fh // 2), wc, fh, rows, options=opts)
            val = rows
        hh, hw = hb[1] - hb[0], hb[3] - hb[2]
        hv = tr.output((hh, hw, 4), np.float32)
        FILL_UP(rt, (hw, hh), lvl0, fh, fw, val, wc, k, hb[0] - fb[0], hb[2] - fb[2], masks, gw, hb[0], hb[2], hh, hw,
                hv[0], options=opts)
        patch.append(((gy0 + hb[0], gy0 + hb[1], gx0 + hb[2], gx0 + hb[3]), tr.read(hv),
                      (tr.crop(masks, gw, hb) & BEHIND) != 0))
    return patch or None


def _slice(fr, maps, levels, m, tol, fill, opts):
    """Slice ``m`` of :func:`device_slices` (None where the level holds no pixel)."""
    H, W = fr.shape
    here = (maps.tile_bits >> np.uint64(m)) & np.uint64(1) == 1
    rows, cols = np.nonzero(here.any(axis=1))[0], np.nonzero(here.any(axis=0))[0]
    if rows.size == 0:
        return None
    T = rgbd.TILE
    rows = (int(rows[0]) * T, min(H, (int(rows[-1]) + 1) * T) - 1)
    cols = (int(cols[0]) * T, min(W, (int(cols[-1]) + 1) * T) - 1)
    L = float(levels[m])
    nearer_max = float(np.max(np.abs(levels[:m]))) if m else 0.0
    reach = int(math.ceil(rgbd.REACH_SUPPORT * (abs(L) + nearer_max))) + 2 if m else 0
    # the box everything below reads: continuation and fill within reach of the slice's
    # pixels, and the depth edges within reach of those
    grow = 2 * reach + rgbd.EDGE_WINDOW + 1 if reach else 0
    box = (max(0, rows[0] - grow), min(H, rows[1] + 1 + grow), max(0, cols[0] - grow), min(W, cols[1] + 1 + grow))
    # (its own pixels are there: the tiles say where its front or back level is m)
    runs = rgbd.tile_runs(here, box, H, W)
    patch = _patch(fr, m, reach, box, tol, fill, opts) if m and reach else None
    # its bounds: where its own share is non-zero (counted in the maps' pass), and the patch's
    # boxes, which bound pixels that are all non-zero (continued pixels are opaque, filled ones
    # are made so)
    bit = np.uint64(1) << np.uint64(m)
    ys, xs = np.nonzero(maps.share_rows & bit)[0], np.nonzero(maps.share_cols & bit)[0]
    spans = [(int(ys[0]), int(ys[-1]) + 1, int(xs[0]), int(xs[-1]) + 1)] if ys.size else []
    spans += [p[0] for p in patch or ()]
    bbox = None if not spans else Box(min(s[0] for s in spans), max(s[1] for s in spans),
                                      min(s[2] for s in spans), max(s[3] for s in spans))
    return L, rgbd.Slice(maps, m, L, runs, patch, bbox)


def device_slices(fr: _Frame, maps, slicing, *, fill=True, progress=None):
    """:func:`defocus_cl.rgbd.slices_from_maps` on the device: each slice's continuation masks,
    boxes and fill made by kernels (``rgbd_masks.cl``, ``rgbd_fill.cl``), one slice after the
    other (each fills the device).  Uses up the maps as the host's does."""
    levels = slicing.levels
    n = len(levels)
    opts = _pp_options(fr.rt)
    out = []
    for m in range(n):
        r = _slice(fr, maps, levels, m, slicing.tolerance, fill, opts)
        if r is not None:
            out.append(r)
        if progress is not None:
            progress(m + 1, n, f"slice {m + 1}/{n}")
    maps.opaque = maps.edge = None   # the slices read only the photo, the levels and the weights
    fr.planes = fr.done = None
    if progress is not None:
        progress(n, n, "sliced")
    return out


def slice_photo(rgba, coc, slicing, *, split_edges=True, fill=True, progress=None, backend="opencl"):
    """``(slices, edges)``: the edge split of :func:`defocus_cl._matte.split_edges` (where
    ``split_edges``; ``edges`` None otherwise, or without a depth edge) and the slices of
    :func:`defocus_cl.rgbd.slice_layers` of what it leaves, on the OpenCL device of ``backend``
    (:func:`slicing_backend`; None: on the host), as ``Scene.from_depth`` makes them.  The
    same levels, masks and boxes as the host's, colours and alpha within float32 rounding of
    them (on the devices tested, their bits).  ``coc`` (float64) may be overwritten: the split
    gives its pixels their far surface's radius in place.  Falls back to the host where
    :func:`device_reason` says."""
    be = slicing_backend(backend)
    rgba, coc = np.asarray(rgba), np.asarray(coc, np.float64)
    if be is None or device_reason(be.rt, slicing) is not None:
        edges = None
        if split_edges:
            rgba, coc, edges = _matte.split_edges(rgba, coc, slicing.tolerance)
        return rgbd.slice_layers(rgba, coc, slicing, fill=fill, progress=progress), edges
    with _LOCK:   # one slicing at a time on the backend's queue and kernel objects
        fr = _Frame(be.rt, rgba, coc, split=split_edges)
        edges = device_split(fr, slicing.tolerance) if split_edges else None
        maps = frame_maps(fr, slicing)
        return device_slices(fr, maps, slicing, fill=fill, progress=progress), edges


def slice_layers(rgba, coc, slicing, *, fill=True, progress=None, backend="opencl"):
    """:func:`defocus_cl.rgbd.slice_layers` on the OpenCL device of ``backend`` (see
    :func:`slicing_backend`; None: all on the host): :func:`slice_photo` without the edge split."""
    return slice_photo(rgba, coc, slicing, split_edges=False, fill=fill, progress=progress, backend=backend)[0]
