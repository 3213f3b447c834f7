"""Every OpenCL kernel the package launches, declared once: its file, its arguments (a name and
a scalar dtype, or :data:`BUFFER`) and its launch shape.

A :class:`Launcher` is plain data until it is called with a
:class:`~defocus_cl.backends.cl_runtime.CLRuntime`: it then fetches the kernel from the
runtime's cache (built with the ``-D`` options of the call), declares its argument dtypes to
pyopencl once per kernel object (``set_scalar_arg_dtypes``, as pyopencl's own
``ElementwiseKernel`` does, so callers pass plain Python numbers), checks the argument count
and enqueues it over ``extent`` work-items, rounded up to whole work-groups.  The work-group
shape is the declared preference cut to what the kernel and the device allow
(:meth:`CLRuntime.local_size_1d`, :meth:`CLRuntime.local_size_2d`), or the declared
function's choice.  ``tests/test_kernel_sources.py`` checks every declaration against the
kernel's own signature in ``kernels/*.cl`` and that every ``__kernel`` has one.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .cl_runtime import round_up

__all__ = ["BUFFER", "Launcher", "LAUNCHERS"]

#: an argument that is a device buffer (``cl.Buffer``, an array's ``.data``)
BUFFER = None
I32 = np.dtype(np.int32)
I64 = np.dtype(np.int64)
F32 = np.dtype(np.float32)


@dataclass(frozen=True)
class Launcher:
    """One ``__kernel`` of ``kernels/<file>``, its arguments and its launch shape.

    Parameters
    ----------
    file, kernel : str
        The ``.cl`` file and the ``__kernel`` function in it.
    args : tuple of (str, dtype or None)
        Every argument in order: its name (as in the source) and its scalar dtype, or
        :data:`BUFFER` for a buffer.
    local : tuple of int, or callable
        Preferred work-group shape (one entry per dimension; cut to the kernel's and the
        device's limits), or ``local(runtime, kernel, extent) -> shape``.
    local_cpu : tuple of int, optional
        The preferred shape on CPU code paths (``runtime.is_cpu``), when it differs.
    """

    file: str
    kernel: str
    args: tuple
    local: tuple | Callable = (64,)
    local_cpu: tuple | None = None

    @property
    def dtypes(self) -> tuple:
        return tuple(None if t is BUFFER else np.dtype(t) for _, t in self.args)

    def bind(self, runtime, options=()):
        """The kernel object on ``runtime`` (built with ``options``), its argument dtypes declared."""
        k = runtime.kernel(self.file, self.kernel, tuple(options))
        if getattr(k, "_dc_launcher", None) is not self:  # once per kernel object
            k.set_scalar_arg_dtypes(list(self.dtypes))
            k._dc_launcher = self
            k._dc_local = None  # its work-group shape, worked out at its first launch
        return k

    def local_size(self, runtime, kernel, extent) -> tuple:
        """The work-group shape of a launch over ``extent`` on ``runtime`` (a declared shape is
        worked out once per kernel object: asking the runtime costs a few ms per launch)."""
        if callable(self.local):
            return tuple(self.local(runtime, kernel, extent))
        shape = getattr(kernel, "_dc_local", None)
        if shape is None:
            pref = self.local_cpu if (self.local_cpu is not None and runtime.is_cpu) else self.local
            shape = (runtime.local_size_1d(kernel, pref[0]),) if len(pref) == 1 else \
                tuple(runtime.local_size_2d(kernel, pref))
            kernel._dc_local = shape
        return shape

    def __call__(self, runtime, extent, *args, options=(), wait_for=None):
        """Enqueue the kernel over ``extent`` work-items (one entry per dimension) with ``args``
        (in the declared order) on ``runtime``'s queue; returns the event."""
        if len(args) != len(self.args):
            names = ", ".join(n for n, _ in self.args)
            raise TypeError(f"{self.kernel} takes {len(self.args)} arguments ({names}), got {len(args)}")
        extent = tuple(int(e) for e in extent)
        k = self.bind(runtime, options)
        local = self.local_size(runtime, k, extent)
        grid = tuple(round_up(max(e, 1), l) for e, l in zip(extent, local))
        return k(runtime.queue, grid, local, *args, wait_for=wait_for)


def tile_groups(runtime, kernel, extent):
    """``rpb_gather``'s work-group: ``(tile_size / 4) x tile_size`` work-items of a tile and as
    many tiles as fit 64 work-items (a GPU wants whole warps; PoCL runs each group as one
    vector loop)."""
    qx, ts, n_tiles = extent
    limit = runtime.max_work_group_size(kernel)
    dims = runtime.limits.max_work_item_sizes
    lx = min(qx, dims[0], limit)
    ly = min(ts, dims[1], max(1, limit // lx))
    lz = max(1, min(dims[2], 64 // (lx * ly), limit // (lx * ly), n_tiles))
    return lx, ly, lz


def _pixels(*names):
    return tuple((n, I32) for n in names)


REGION = _pixels("w", "h")

COMPOSITE = Launcher("composite.cl", "composite", (
    ("acc", BUFFER), *_pixels("acc_pitch", "acc_x0", "acc_y0"), ("hp", BUFFER), ("beta", BUFFER),
    *_pixels("src_pitch", "src_x0", "src_y0"), *REGION, ("has_beta", I32)), local=(16, 8))
COMPOSITE_CHANNEL = Launcher("composite.cl", "composite_channel", (
    ("acc", BUFFER), *_pixels("acc_pitch", "acc_x0", "acc_y0"), ("hp", BUFFER), *_pixels("src_pitch", "src_x0", "src_y0"),
    ("beta", BUFFER), *_pixels("beta_pitch", "beta_x0", "beta_y0"), *REGION,
    *_pixels("has_beta", "channel", "with_alpha", "add", "fold_at", "fold_shift")), local=(16, 8))
ZERO_FILL = Launcher("zero_fill.cl", "zero_fill", (("dst", BUFFER), ("n", I32)), local=(64,))
ADD = Launcher("add.cl", "add", (
    ("a", BUFFER), *_pixels("a_pitch", "a_x0", "a_y0"), ("b", BUFFER), *_pixels("b_pitch", "b_x0", "b_y0"),
    *REGION), local=(16, 8))
ADD_WEIGHTED = Launcher("add.cl", "add_weighted", (
    ("a", BUFFER), *_pixels("a_pitch", "a_x0", "a_y0"), ("b", BUFFER), *_pixels("b_pitch", "b_x0", "b_y0"),
    *REGION, ("wx", BUFFER), ("wy", BUFFER), ("plane", I32)), local=(16, 8))
UNDER = Launcher("under.cl", "under", (("acc", BUFFER), ("layer", BUFFER), ("n", I32)))
EPC_DIVIDE = Launcher("epc_divide.cl", "epc_divide", (("out", BUFFER), ("hp", BUFFER), ("beta", BUFFER),
                                                      ("n", I32)))
COUNT_NONFINITE = Launcher("count_nonfinite.cl", "count_nonfinite", (("img", BUFFER), ("n", I32),
                                                                     ("count", BUFFER)))
EXPAND_CHANNELS = Launcher("channels.cl", "expand_channels", (("dst", BUFFER), ("src", BUFFER), ("n", I32),
                                                              ("C", I32)))
PACK_CHANNELS = Launcher("channels.cl", "pack_channels", (("dst", BUFFER), ("src", BUFFER), ("n", I32),
                                                          ("C", I32)))
FOLD_CHANNEL = Launcher("channels.cl", "fold_channel", (
    ("dst", BUFFER), ("src", BUFFER), ("src_pitch", I32), ("src_origin", I64), *_pixels("H", "W", "Wf", "shift", "channel")),
    local=(16, 8))
ALPHA_PLANE = Launcher("rpb_gather.cl", "alpha_plane", (("dst", BUFFER), ("src", BUFFER), ("n", I32)))

_RAYS_HEAD = (("out", BUFFER), ("tiles", BUFFER), ("n_tiles", I32), ("tile_size", I32), ("layers", BUFFER),
              ("taps", BUFFER), ("weights", BUFFER), ("n_samples", I32), ("wsum", F32))
RPB_GATHER = Launcher("rpb_gather.cl", "rpb_gather", (
    *_RAYS_HEAD, *_pixels("n_layers", "H", "W", "focus_layer", "out_w", "out_h", "ox", "oy"), ("mask", BUFFER),
    ("has_mask", I32), ("front", BUFFER), ("front_alpha", BUFFER), ("front_split", I32)), local=tile_groups)
RPB_GATHER_COLOUR = Launcher("rpb_gather.cl", "rpb_gather_colour", (
    *(a for a in _RAYS_HEAD if a[0] != "wsum"), ("wsum_r", F32), ("wsum_g", F32), ("wsum_b", F32),
    *_pixels("n_layers", "H", "W", "focus_layer", "out_w", "out_h", "ox", "oy"), ("mask", BUFFER),
    ("has_mask", I32)), local=tile_groups)
RPB_GATHER_PAIR = Launcher("rpb_gather.cl", "rpb_gather_pair", (
    *(("layer1", BUFFER) if n == "layers" else (n, t) for n, t in _RAYS_HEAD),
    *_pixels("H", "W", "out_w", "out_h", "ox", "oy"), ("mask", BUFFER), ("front", BUFFER), ("front_alpha", BUFFER),
    ("back", BUFFER)), local=tile_groups)
RPB_GATHER_FIELD = Launcher("rpb_gather.cl", "rpb_gather_field", (
    *(("points", BUFFER) if n == "taps" else (n, t) for n, t in _RAYS_HEAD if n != "wsum"), ("cocs", BUFFER),
    *_pixels("n_layers", "H", "W", "out_w", "out_h", "ox", "oy"), ("mask", BUFFER), ("has_mask", I32),
    *((n, F32) for n in ("ramp0", "gx", "gy", "o0x", "o0y", "kv", "R"))), local=tile_groups)

PREFIX_ROWS = Launcher("convolve_field.cl", "prefix_rows", (
    ("img", BUFFER), ("pre", BUFFER), *_pixels("ww", "wh", "pad", "row0")), local=(64,), local_cpu=(1,))
CONVOLVE_FIELD = Launcher("convolve_field.cl", "convolve_field", (
    ("img", BUFFER), ("pre", BUFFER), ("dst", BUFFER), *_pixels("ww", "wh", "pad", "rx0", "ry0", "rw", "rh", "fx0",
                                                                 "fy0", "sx0"),
    *((n, F32) for n in ("c0", "gx", "gy", "o0x", "o0y", "kv", "R", "squeeze")), ("vig", I32), ("K", F32),
    *_pixels("m_max", "epc"), ("need", BUFFER), ("has_need", I32), ("tiles", BUFFER), ("table", BUFFER),
    ("table_mode", I32), ("tstride", I32), ("levels", BUFFER), ("nlev", I32)), local=(16, 8),
    local_cpu=(1, 1))
TILE_CONTENT = Launcher("convolve_field.cl", "tile_content", (
    ("img", BUFFER), ("tiles", BUFFER), *_pixels("ww", "wh", "ntx", "nty")), local=(8, 8), local_cpu=(1, 1))

CONVOLVE_LAYOUT = Launcher("convolve_layout.cl", "convolve_layout", (
    ("src", BUFFER), ("src_pitch", I32), ("src_origin", I64), ("lay", BUFFER),
    *_pixels("H", "W", "Q", "h", "pitch", "rows", "want_prefix")),
    local=(64,), local_cpu=(4,))
CONVOLVE_SPANS = Launcher("convolve_spans.cl", "convolve_spans", (
    ("lay", BUFFER), ("hl", BUFFER), ("dst", BUFFER), *_pixels("H", "W", "Q", "h", "pitch", "tile_rows"),
    ("spans", BUFFER), ("wsh", F32), ("wsl", F32), ("taps", BUFFER), ("tapw", BUFFER), ("chunks", BUFFER),
    ("nchunks", I32), ("acc", BUFFER), *_pixels("acc_pitch", "acc_x0", "acc_y0"), ("beta", BUFFER),
    ("has_beta", I32), *_pixels("reg_x0", "reg_y0", "reg_w", "reg_h")), local=(32, 4), local_cpu=(1, 1))
CONVOLVE_BETA = Launcher("convolve_beta.cl", "convolve_beta", (
    ("dst", BUFFER), *_pixels("H", "W", "h"), ("shi", BUFFER), ("slo", BUFFER)), local=(16, 16), local_cpu=(64, 1))

#: every launcher, by ``(file, kernel)``
LAUNCHERS = {(v.file, v.kernel): v for v in (COMPOSITE, COMPOSITE_CHANNEL, ZERO_FILL, ADD, ADD_WEIGHTED, UNDER, EPC_DIVIDE,
                                             COUNT_NONFINITE, EXPAND_CHANNELS, PACK_CHANNELS, FOLD_CHANNEL, ALPHA_PLANE,
                                             RPB_GATHER, RPB_GATHER_COLOUR, RPB_GATHER_PAIR, RPB_GATHER_FIELD,
                                             PREFIX_ROWS, CONVOLVE_FIELD, TILE_CONTENT,
                                             CONVOLVE_LAYOUT, CONVOLVE_SPANS, CONVOLVE_BETA)}
