"""RGB-D slicing with its per-pixel work on an OpenCL device (``Scene.from_depth(...,
backend="opencl")``; docs/rgbd.md §6).  The host (:mod:`defocus_cl.rgbd`) is the reference.

* :func:`coc_slices`: the levels from per-bin least and greatest radii (two reads, no sort):
  the host's :class:`~defocus_cl.rgbd.Slicing` exactly.
* :func:`device_maps`: the per-pixel maps every slice is made of, in one pass over the photo
  and its radii (``kernels/rgbd_slice.cl``): the assignment
  (:meth:`~defocus_cl.rgbd.Slicing.assign`'s float64 operations in its order, contraction
  off, so each pixel's two levels and back share ``t`` are the host's bits); the back level's
  weight ``t / (1 - a (1 - t))`` in float64 rounded once to float32; opaque pixels; depth
  edges; a bit per level per tile of :data:`~defocus_cl.rgbd.TILE` px, and per row and column
  a bit per level whose share is non-zero there (the host scans each slice's share for them).
* :func:`push_pull`: the fill's pyramid (``kernels/rgbd_fill.cl``), a kernel per level, the
  host's float32 operations in its order.

Each slice's boxes, the masks of its continuation and its fill's sources are made on the host
from these maps by the host's own code (:func:`defocus_cl.rgbd.slices_from_maps`).  A device
without float64, or a slicing of more than 64 levels, slices on the host
(:func:`device_reason` says why).
"""
from __future__ import annotations

import threading

import numpy as np

from . import rgbd
from ._validate import finite_positive
from .backends.cl_launch import BUFFER, I32, Launcher

__all__ = ["coc_slices", "slice_layers", "device_maps", "push_pull", "slicing_backend", "device_reason", "LAUNCHERS",
           "MAX_LEVELS"]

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
    ("window", I32), ("W", I32), ("H", I32), ("colmax", BUFFER), ("front", BUFFER), ("back", BUFFER), ("t32", BUFFER),
    ("gain32", BUFFER), ("opaque", BUFFER), ("edge", BUFFER), ("nonzero", BUFFER)), local=(16, 8))
COLUMN_MAX = Launcher(_FILE, "rgbd_column_max", (("coc", BUFFER), ("window", I32), ("W", I32), ("H", I32),
                                                 ("colmax", BUFFER)), local=(16, 8))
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
PP_PREMUL = Launcher(_PP, "rgbd_pp_premul", (("lvl", BUFFER), ("n", I32)))
PP_HALVE = Launcher(_PP, "rgbd_pp_halve", (("src", BUFFER), ("h", I32), ("w", I32), ("dst", BUFFER), ("h2", I32),
                                           ("w2", I32)), local=(16, 8))
PP_TOP = Launcher(_PP, "rgbd_pp_top", (("lvl", BUFFER), ("n", I32), ("val", BUFFER)))
PP_ROWS = Launcher(_PP, "rgbd_pp_rows", (("coarse", BUFFER), ("hc", I32), ("wc", I32), ("h", I32), ("rows", BUFFER)),
                   local=(16, 8))
PP_UP = Launcher(_PP, "rgbd_pp_up", (("lvl", BUFFER), ("h", I32), ("w", I32), ("rows", BUFFER), ("wc", I32),
                                     ("val", BUFFER)), local=(16, 8))
#: the kernels of this module, as ``backends.cl_launch.LAUNCHERS`` keys them
LAUNCHERS = {(v.file, v.kernel): v for v in (MAPS, COLUMN_MAX, TILE_BITS, SHARE_BITS, BIN_RANGE, PP_PREMUL,
                                                       PP_HALVE, PP_TOP, PP_ROWS, PP_UP)}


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
    memory (else copied), outputs mapped back there (else read)."""

    def __init__(self, rt):
        import pyopencl as cl
        self.cl, self.rt = cl, rt
        self.unified = bool(rt.limits.host_unified_memory)
        self.keep = []

    def input(self, host):
        cl = self.cl
        host = np.ascontiguousarray(host)
        mf = cl.mem_flags
        if self.unified and host.ctypes.data % 64 == 0 and host.flags.writeable:
            buf = cl.Buffer(self.rt.context, mf.READ_ONLY | mf.USE_HOST_PTR, hostbuf=host)
        else:
            buf = cl.Buffer(self.rt.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=host)
        self.keep.append((host, buf))
        return buf

    def output(self, shape, dtype):
        n = int(np.prod(shape)) * np.dtype(dtype).itemsize
        return self.cl.Buffer(self.rt.context, self.cl.mem_flags.READ_WRITE, size=max(n, 1)), tuple(shape), dtype

    def read(self, out):
        cl = self.cl
        buf, shape, dtype = out
        if self.unified:
            arr, _ = cl.enqueue_map_buffer(self.rt.queue, buf, cl.map_flags.READ | cl.map_flags.WRITE, 0, shape,
                                           dtype, is_blocking=True)
            return arr
        arr = np.empty(shape, dtype)
        cl.enqueue_copy(self.rt.queue, arr, buf, is_blocking=True)
        return arr


def device_maps(rt, rgba, coc, slicing) -> "rgbd.PixelMaps":
    """The per-pixel maps of :func:`defocus_cl.rgbd.slice_layers` made on ``rt``'s device."""
    H, W = coc.shape
    n = len(slicing)
    first = np.nonzero(np.r_[True, slicing.cluster[1:] != slicing.cluster[:-1]])[0]
    last = np.r_[first[1:] - 1, n - 1]
    tr = _Transfers(rt)
    double = rgba.dtype == np.float64
    pix = rgba if double else np.asarray(rgba, np.float32)
    opts = ("-DRGBD_PIX_DOUBLE=1",) if double else ()
    c_buf = tr.input(np.asarray(coc, np.float64))
    p_buf = tr.input(pix)
    tables = [tr.input(np.asarray(a, dt)) for a, dt in (
        (slicing.levels, np.float64), (slicing.snapped, np.uint8), (first, np.int32), (last, np.int32),
        (slicing.lower[first], np.float64), (slicing.upper[first], np.float64))]
    outs = [tr.output((H, W), dt) for dt in (np.int8, np.int8, np.float32, np.float32, np.uint8, np.uint8,
                                             np.uint8)]
    r = rgbd.EDGE_WINDOW
    colmax = tr.output((H, W + 2 * r), np.float64)
    COLUMN_MAX(rt, (W + 2 * r, H), c_buf, r, W, H, colmax[0])
    step = tr.input(np.array([2.0 * slicing.tolerance]))
    MAPS(rt, (W, H), c_buf, p_buf, *tables, first.size, n, step, r, W, H, colmax[0],
         *(o[0] for o in outs), options=opts)
    tile = rgbd.TILE
    tx, ty = -(-W // tile), -(-H // tile)
    tiles = tr.output((ty, tx), np.uint64)
    TILE_BITS(rt, (tx, ty), outs[0][0], outs[1][0], W, H, tile, tx, ty, tiles[0])
    rows, cols = tr.output((H,), np.uint64), tr.output((W,), np.uint64)
    SHARE_BITS(rt, (H,), outs[0][0], outs[1][0], outs[6][0], W, H, 0, rows[0])
    SHARE_BITS(rt, (W,), outs[0][0], outs[1][0], outs[6][0], W, H, 1, cols[0])
    front, back, t32, gain32, opaque, edge = (tr.read(o) for o in outs[:6])   # not the share flags
    rgba32 = pix if not double else np.asarray(rgba, np.float32)
    return rgbd.PixelMaps(rgba32, front, back, t32, gain32, opaque.view(bool), edge.view(bool), tr.read(tiles),
                      None, tr.read(rows), tr.read(cols))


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
    ``weight`` (h, w, float32, >= 0) in, the three filled planes out (a kernel per pyramid
    level, enqueued without a wait; a coarsest level with holes, a strip, is finished on the
    host as there)."""
    cl = rt.cl
    h, w = weight.shape
    opts = _pp_options(rt)
    tr = _Transfers(rt)
    lvl0 = np.empty((4, h, w), np.float32)
    lvl0[:3] = colour
    lvl0[3] = weight
    mf = cl.mem_flags
    levels = [(cl.Buffer(rt.context, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=lvl0), h, w)]
    PP_PREMUL(rt, (h * w,), levels[0][0], h * w, options=opts)
    # where each level has a hole, from the weights' signs alone (a block's mean is > 0 where
    # one of its weights is: no underflow in a few dozen halvings), so no level waits for one
    have = weight > 0
    holes = not have.all()
    while min(levels[-1][1:]) > 1 and holes:
        src, hh, ww = levels[-1]
        h2, w2 = -(-hh // 2), -(-ww // 2)
        dst = cl.Buffer(rt.context, mf.READ_WRITE, size=16 * h2 * w2)
        PP_HALVE(rt, (w2, h2), src, hh, ww, dst, h2, w2, options=opts)
        have = np.pad(have, ((0, hh % 2), (0, ww % 2)))
        have = have[0::2, 0::2] | have[1::2, 0::2] | have[0::2, 1::2] | have[1::2, 1::2]
        holes = not have.all()
        levels.append((dst, h2, w2))
    top, ht, wt = levels[-1]
    if holes:   # a strip with holes: the host's own code (its mean is a float32 sum in NumPy's order)
        S = np.empty((4, ht, wt), np.float32)
        cl.enqueue_copy(rt.queue, S, top, is_blocking=True)
        with np.errstate(divide="ignore", invalid="ignore"):
            ok = S[3] > 0
            val = np.stack([np.where(ok, c / S[3], 0.0) for c in S[:3]]).astype(np.float32)
            if (~ok).any() and ok.any():
                mean = np.stack(list(S[:3]), axis=-1).sum(axis=(0, 1)) / S[3].sum()
                for v, m in zip(val, mean):
                    v[~ok] = m
        vbuf = cl.Buffer(rt.context, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=val)
    else:
        vbuf = cl.Buffer(rt.context, mf.READ_WRITE, size=12 * ht * wt)
        PP_TOP(rt, (ht * wt,), top, ht * wt, vbuf, options=opts)
    for (buf, hh, ww), (_, hc, wc) in zip(reversed(levels[:-1]), reversed(levels[1:])):
        rows = cl.Buffer(rt.context, mf.READ_WRITE, size=12 * hh * wc)
        PP_ROWS(rt, (wc, hh), vbuf, hc, wc, hh, rows, options=opts)
        out = cl.Buffer(rt.context, mf.READ_WRITE, size=12 * hh * ww)
        PP_UP(rt, (ww, hh), buf, hh, ww, rows, wc, out, options=opts)
        vbuf = out
    return tr.read((vbuf, (3, h, w), np.float32))


def slice_layers(rgba, coc, slicing, *, fill=True, progress=None, backend="opencl"):
    """:func:`defocus_cl.rgbd.slice_layers` with its per-pixel pass on the OpenCL device of
    ``backend`` (see :func:`slicing_backend`; None: all on the host): the same slices, the
    levels of every pixel identical, colours and alpha within float32 rounding of the host's
    (on the devices tested, its bits).  Falls back to the host where :func:`device_reason` says."""
    be = slicing_backend(backend)
    if be is None:
        return rgbd.slice_layers(rgba, coc, slicing, fill=fill, progress=progress)
    rt = be.rt
    rgba, coc = np.asarray(rgba), np.asarray(coc, np.float64)
    if device_reason(rt, slicing) is not None:
        return rgbd.slice_layers(rgba, coc, slicing, fill=fill, progress=progress)
    maps = device_maps(rt, rgba, coc, slicing)

    def pyramid(colour, weight):   # slices run on threads: one fill on the queue at a time
        with _LOCK:
            return push_pull(rt, np.asarray(colour, np.float32), weight)
    return rgbd.slices_from_maps(maps, coc, slicing, fill=fill, progress=progress, push_pull=pyramid)
