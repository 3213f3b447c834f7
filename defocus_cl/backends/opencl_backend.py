"""OpenCL backend: hand-written kernels (``kernels/*.cl``) launched through pyopencl.

Images are ``pyopencl.array.Array`` objects of shape ``(H, W, 4)`` float32
(row-major float4 RGBA) that stay on the device between layers: a render
uploads each layer once and downloads the result once.  The context and
queue are injected or resolved lazily (``PYOPENCL_CTX`` honoured, nothing
happens at import); programs are built once per backend instance and their
``cl.Kernel`` objects cached (:class:`~defocus_cl.backends.cl_runtime.CLRuntime`).
No fast-math build flag is used anywhere.

The backend is three pieces: device memory (:class:`~defocus_cl.backends.cl_memory.DeviceMemory`:
the buffer pool and the host <-> device transfers), the convolution engine
(:mod:`~defocus_cl.backends.cl_convolve`) and, here, the other primitives, each one launch of
a kernel declared in :mod:`~defocus_cl.backends.cl_launch` (``composite``: the coombs step
fused with the EPC division; ``composite_channel``: one colour channel of it, for a colour
aperture; ``epc_divide``, ``under``, ``add``, ``rpb_gather`` (``rpb_gather_colour`` with a colour
aperture's per-channel weights), the channel kernels and ``count_nonfinite``).  A colour
aperture's channel convolves two channels, not four: ``convolve_composite_channel`` folds the
channel and the alpha into an image about half as wide (``fold_channel``).  ``convolve_composite`` is one convolution whose last stage
is that coombs step (the convolved layer is never stored), and ``upload_window`` hands a
window of a host layer to it where it lies (wrapped on a device in host memory: no copy).
"""
from __future__ import annotations

import numpy as np

from ..aperture import Footprint
from ..geometry import Point
from . import cl_launch as K
from .base import MIN_RATIO_COVERAGE, Backend, check_boundary, check_field, check_front, check_weights
from .cl_memory import DeviceMemory
from .cl_runtime import CLRuntime

_probe_cache: dict = {}
#: the identity footprint: a dense copy of a window image
_IDENTITY = Footprint(np.ones((1, 1)), "identity")


def probe():
    """None when an OpenCL device is usable, else the reason (cached per process)."""
    if "reason" not in _probe_cache:
        try:
            from .cl_devices import import_cl
            cl = import_cl()
        except ImportError:
            _probe_cache["reason"] = "pyopencl is not installed (pip install 'pyopencl[pocl]')"
        else:
            try:
                devices = [d for p in cl.get_platforms() for d in p.get_devices()]
                _probe_cache["reason"] = None if devices else "no OpenCL device found"
            except cl.Error as exc:
                _probe_cache["reason"] = f"no OpenCL platform found ({exc})"
    return _probe_cache["reason"]


class OpenCLBackend(Backend):
    """Float32 OpenCL backend implementing :class:`~defocus_cl.backends.base.Backend`.

    ``async_transfers``: enqueue uploads without waiting for them; ``profile``: the device
    limits the code shapes itself by (:class:`~defocus_cl.backends.cl_runtime.CLRuntime`);
    ``device``: which OpenCL device (``defocus-cl info`` lists them)."""

    name = "opencl"
    dtype = np.dtype(np.float32)
    device_resident = True

    def __init__(self, context=None, queue=None, async_transfers=True, profile=None, device=None):
        self.rt = CLRuntime(context=context, queue=queue, profile=profile, device=device)
        #: the buffer pool and the transfers (``execute`` bounds what it holds, through
        #: :meth:`hold_within`, by the plan's device estimate)
        self.mem = DeviceMemory(self.rt, async_transfers=async_transfers, scratch_bytes=lambda: self.scratch_bytes)
        self._conv = None

    # -- the pieces ---------------------------------------------------------------------
    @property
    def queue(self):
        return self.rt.queue

    @property
    def conv(self):
        """The convolution engine (made at the first convolution)."""
        if self._conv is None:
            from .cl_convolve import ConvolutionEngine
            self._conv = ConvolutionEngine(self.rt)
            self._conv.before_grow = self.mem.give_back
        return self._conv

    # what the memory counts, as the backend's own attributes
    async_transfers = property(lambda self: self.mem.async_transfers, doc="Uploads are enqueued without waiting.")
    bytes_uploaded = property(lambda self: self.mem.bytes_uploaded, doc="Bytes of images uploaded so far.")
    bytes_downloaded = property(lambda self: self.mem.bytes_downloaded, doc="Bytes downloaded so far.")
    live_bytes = property(lambda self: self.mem.live_bytes, doc="Device bytes of the arrays alive now.")
    peak_bytes = property(lambda self: self.mem.peak_bytes,
                          doc="The most device bytes at once: live + held for reuse + scratch.")
    held_bytes = property(lambda self: self.mem.held_bytes, doc="Device bytes held for reuse.")
    hold_limit = property(lambda self: self.mem.hold_limit, doc="What live + held + scratch may reach.")

    def describe(self):
        return self.rt.describe()

    def device_limits(self):
        lim = self.rt.limits
        return lim.global_mem_size, lim.max_mem_alloc_size

    def scratch_estimate(self, shape, footprint):
        from .cl_convolve import ConvolutionEngine
        return ConvolutionEngine.scratch_estimate(shape, footprint)

    @property
    def scratch_bytes(self) -> int:
        """Device bytes cached by the convolution engine (its scratch planes)."""
        return 0 if self._conv is None else self._conv.scratch_bytes

    def release_scratch(self):
        """Free the convolution engine's cached scratch planes and weight tables, and the
        buffers held for reuse."""
        if self._conv is not None:
            self._conv.release()
        self.mem.release_held()

    def hold_within(self, limit):
        """Let held buffers stay while live + held + scratch is at most ``limit`` bytes (None:
        give them all back whenever a size not held is asked for); gives back any excess now."""
        self.mem.hold_within(limit)

    def reset_peak(self):
        self.mem.reset_peak()

    # -- transfers (DeviceMemory) -----------------------------------------------------------
    def upload(self, rgba):
        return self.mem.upload(rgba)

    def download(self, img):
        """The image as a host array (mapped, not copied, on a device in host memory)."""
        return self.mem.download(img)

    def download_async(self, img):
        """Start copying ``img`` to the host; returns ``wait()`` giving the host array."""
        return self.mem.download_async(img)

    def from_device(self, array):
        """A device copy of ``array`` when it lives on this backend's context."""
        if array.context.int_ptr != self.rt.context.int_ptr:
            return None
        return self.mem.upload(array)

    def zeros(self, shape):
        return self.mem.zeros(shape)

    def empty_like(self, img):
        return self.mem.new(img.shape, img.dtype)

    def finish(self):
        self.mem.finish()

    # -- kernels ------------------------------------------------------------------------
    def upload_window(self, rgba, box):
        """The window of a host layer without a host copy (wrapped in place on a device in host
        memory, one rectangular copy elsewhere): :meth:`DeviceMemory.upload_window`."""
        return self.mem.upload_window(rgba, box)

    def convolve(self, img, footprint):
        buf, pitch, origin = self.mem.where(img)
        H, W = img.shape[:2]
        if footprint.kind == "identity" and pitch == W and origin == 0:
            return self.mem.copy(img)
        out = self.mem.new((H, W, 4), np.float32)
        self.conv.convolve(buf, out.data, H, W, footprint, src_pitch=pitch, src_origin=origin)
        self.mem.note_peak()  # the engine's scratch may have grown
        return out

    def convolution_seconds(self, shape, footprint):
        """The convolution engine's cost model in seconds on a CPU device (None on others: a
        GPU's images would make a host round trip to reach the FFT engine)."""
        if not self.rt.is_cpu:
            return None
        return self.conv.seconds(shape, footprint)

    def convolve_composite(self, acc, img, footprint, beta=None, *, at=Point(0, 0), src_at=Point(0, 0), size=None):
        """The coombs step of ``convolve(img, footprint)`` fused into the convolution's last
        stage (``convolve_spans.cl``, ``DC_FUSE``): the convolved layer is never stored."""
        if footprint.kind == "identity" or self.conv.plan(footprint).path == "identity":
            return self.composite(acc, img, beta, at=at, src_at=src_at, size=size)
        from .cl_convolve import FusedComposite
        buf, pitch, origin = self.mem.where(img)
        H, W = img.shape[:2]
        fuse = FusedComposite(acc.data, acc.shape[1], tuple(at), tuple(src_at), tuple(size) if size is not None
                              else (H, W), None if beta is None else beta.data)
        self.conv.convolve(buf, None, H, W, footprint, src_pitch=pitch, src_origin=origin, fuse=fuse)
        self.mem.note_peak()
        return acc

    def beta(self, shape, footprint):
        H, W = shape
        out = self.mem.new((H, W), np.float32)
        self.conv.beta(out.data, H, W, footprint)
        self.mem.note_peak()
        return out

    def composite(self, acc, hp, beta=None, *, at=Point(0, 0), src_at=Point(0, 0), size=None):
        h, w = size if size is not None else hp.shape[:2]
        (ax, ay), (sx, sy) = at, src_at
        buf, pitch, origin = self.mem.where(hp)
        if beta is not None and (pitch, origin) != (hp.shape[1], 0):  # beta has the window's own layout
            hp = self.convolve(hp, _IDENTITY)
            buf, pitch, origin = hp.data, hp.shape[1], 0
        oy, ox = divmod(origin, pitch)
        K.COMPOSITE(self.rt, (w, h), acc.data, acc.shape[1], ax, ay, buf, (beta.data if beta is not None else buf),
                    pitch, sx + ox, sy + oy, w, h, int(beta is not None))
        return acc

    def composite_channel(self, acc, hp, channel, beta=None, *, at=Point(0, 0), src_at=Point(0, 0), size=None,
                          alpha=False, add=False):
        """One colour channel of the coombs step (MCB's sum with ``add``), ``composite.cl``'s
        ``composite_channel``: ``hp`` read where it lies (a window of a host layer too)."""
        h, w = size if size is not None else hp.shape[:2]
        (ax, ay), (sx, sy) = at, src_at
        buf, pitch, origin = self.mem.where(hp)
        oy, ox = divmod(origin, pitch)
        self._composite_channel(acc, (ax, ay), buf, pitch, sx + ox, sy + oy, beta, hp.shape[1], sx, sy, w, h,
                                channel, alpha, add, 0, 0)
        return acc

    def _composite_channel(self, acc, at, buf, pitch, x0, y0, beta, beta_pitch, bx0, by0, w, h, channel, alpha, add,
                           fold_at, fold_shift):
        """``composite_channel``'s launch: ``buf`` (pitch ``pitch``) read from ``(x0, y0)``, or
        folded (``fold_at > 0``), ``beta`` (pitch ``beta_pitch``) from ``(bx0, by0)``."""
        K.COMPOSITE_CHANNEL(self.rt, (w, h), acc.data, acc.shape[1], int(at[0]), int(at[1]), buf, pitch, x0, y0,
                            beta.data if beta is not None else buf, beta_pitch, bx0, by0, w, h, int(beta is not None),
                            int(channel), int(bool(alpha)), int(bool(add)), int(fold_at), int(fold_shift))

    def convolve_composite_channel(self, acc, img, footprint, channel, beta=None, *, at=Point(0, 0),
                                   src_at=Point(0, 0), size=None, alpha=False, add=False):
        """One channel of a colour aperture's coombs step (MCB's sum with ``add``): the image's
        channel and alpha folded into an image about half as wide (``channels.cl``,
        ``fold_channel``: its two halves side by side, each a kernel's half-width wider), that
        convolved, and ``composite_channel`` reading the two halves back; where the kernel is
        too wide for a fold to save work, the whole image is convolved."""
        if footprint.kind == "identity" or self.conv.plan(footprint).path == "identity":
            return self.composite_channel(acc, img, channel, beta, at=at, src_at=src_at, size=size, alpha=alpha,
                                          add=add)
        H, W = img.shape[:2]
        h_, w_ = size if size is not None else (H, W)
        (ax, ay), (sx, sy) = at, src_at
        half = footprint.half
        fold_at = (W + 1) // 2
        if fold_at + half >= W:  # no narrower: convolve all four channels
            hp = self.convolve(img, footprint)
            self._composite_channel(acc, (ax, ay), hp.data, W, sx, sy, beta, W, sx, sy, w_, h_, channel, alpha, add,
                                    0, 0)
            return acc
        buf, pitch, origin = self.mem.where(img)
        Wf, shift = fold_at + half, fold_at - half
        folded = self.mem.new((H, Wf, 4), np.float32)
        K.FOLD_CHANNEL(self.rt, (Wf, H), folded.data, buf, pitch, origin, H, W, Wf, shift, int(channel))
        conv = self.mem.new((H, Wf, 4), np.float32)
        self.conv.convolve(folded.data, conv.data, H, Wf, footprint)
        self.mem.note_peak()
        del folded
        self._composite_channel(acc, (ax, ay), conv.data, Wf, sx, sy, beta, W, sx, sy, w_, h_, channel, alpha, add,
                                fold_at, shift)
        return acc

    def epc_divide(self, hp, beta):
        n = hp.shape[0] * hp.shape[1]
        K.EPC_DIVIDE(self.rt, (n,), hp.data, hp.data, beta.data, n)
        return hp

    def under(self, acc, layer):
        if getattr(layer, "host_backed", False):  # writes its input: never the caller's memory
            layer = self.mem.copy(layer)
        n = layer.shape[0] * layer.shape[1]
        K.UNDER(self.rt, (n,), acc.data, layer.data, n)
        return layer

    def add(self, a, b, *, at=Point(0, 0), src_at=Point(0, 0), size=None, weights=None):
        h, w = size if size is not None else b.shape[:2]
        (ax, ay), (sx, sy) = at, src_at
        if weights is None:
            K.ADD(self.rt, (w, h), a.data, a.shape[1], ax, ay, b.data, b.shape[1], sx, sy, w, h)
        else:
            plane = not isinstance(weights, tuple)
            wx, wy = (weights, np.ones(1)) if plane else weights
            wx, wy = (self.mem.to_device(np.ascontiguousarray(t, dtype=np.float32)) for t in (wx, wy))
            K.ADD_WEIGHTED(self.rt, (w, h), a.data, a.shape[1], ax, ay, b.data, b.shape[1], sx, sy, w, h,
                           wx.data, wy.data, int(plane))
        return a

    def convolve_field(self, img, region, spec, need=None):
        """The lens field's per-pixel disk kernel (``convolve_field.cl``): ``img`` (the window)
        convolved over ``region = (y0, y1, x0, x1)`` of it, the result the region's size.  On a
        CPU a work-item is 16 pixels of a row in explicit vector lanes (contiguous loads); on a
        GPU one pixel."""
        buf, pitch, origin = self.mem.where(img)
        wh, ww = img.shape[:2]
        if pitch != ww or origin != 0:
            img = self.mem.copy(img)
        y0, y1, x0, x1 = region
        lanes = 16 if self.rt.is_cpu else 1
        opts = (("-DDC_LANES=16",) if lanes == 16 else ()) + (("-DDC_RAY=1",) if spec.ray else ()) + \
            (("-DDC_LEVEL_BLEND=1",) if spec.levels else ())
        pad = spec.pad((wh, ww))
        pre = self.mem.new((wh, 3 * (ww + 2 * pad), 4), np.float32)   # 12 planes of ww + 2 pad floats
        aux = ("-DDC_RAY=1",) if spec.ray else ()  # the prefix and tile kernels do not read DC_LANES
        # only the rows the region's kernels reach (a layer's window can be the whole frame
        # around a small region: auto uploads every layer over its pass)
        reach = spec.row_reach((wh, ww))
        ra, rb = max(0, y0 - reach), min(wh, y1 + reach)
        K.PREFIX_ROWS(self.rt, (rb - ra,), img.data, pre.data, ww, wh, pad, ra, options=aux)
        out = self.mem.new((y1 - y0, x1 - x0, 4), np.float32)
        first = spec.fx0 + x0
        sx0 = first - first % lanes
        n = -(-(spec.fx0 + x1 - sx0) // lanes)
        nd = self.mem.to_device(np.ascontiguousarray(need, dtype=np.uint8)) if need is not None else pre
        ntx, nty = -(-ww // 16), -(-wh // 16)
        tiles = self.mem.new((nty, ntx), np.uint8)
        K.TILE_CONTENT(self.rt, (ntx, nty), img.data, tiles.data, ww, wh, ntx, nty, options=aux)
        # the arguments every launch shares, around the kernel's terms (the levels' writer takes its K)
        lead = (img.data, pre.data, out.data, ww, wh, pad, x0, y0, x1 - x0, y1 - y0, spec.fx0, spec.fy0, sx0)
        trail = (nd.data, int(need is not None), tiles.data)
        common = (*lead, *spec.args(), *trail)
        if spec.levels:
            # the level blend: a launch of one work-item per level fills the table with each
            # level's kernel (its own K), the second blends them
            nlev = len(spec.levels)
            stride = spec.table_floats((wh, ww), 1)
            groups = 2 * nlev - 3     # each two and each three consecutive levels
            table = self.mem.new((nlev * stride + groups * spec.group_floats((wh, ww)),), np.float32)
            lv = self.mem.to_device(spec.level_array())
            K.CONVOLVE_FIELD(self.rt, (1, nlev), *lead, *spec.args(K=spec.level_K), *trail, table.data, 5, stride,
                             lv.data, nlev, options=opts)
            K.CONVOLVE_FIELD(self.rt, (groups, 1), *common, table.data, 7, stride, lv.data, nlev, options=opts)
            K.CONVOLVE_FIELD(self.rt, (n, y1 - y0), *common, table.data, 6, stride, lv.data, nlev, options=opts)
            del table, lv
        elif spec.row_shared or spec.column_shared:
            # one kernel per row (per column): a launch of one work-item per row (per work-item
            # column) fills its table first, the second reads it
            by_col = spec.column_shared
            keys, nv = (n, lanes) if by_col else (y1 - y0, 1)
            stride = spec.table_floats((wh, ww), nv)
            table = self.mem.new((keys * stride,), np.float32)
            K.CONVOLVE_FIELD(self.rt, (n, 1) if by_col else (1, y1 - y0), *common, table.data, 3 if by_col else 1,
                             stride, pre.data, 0, options=opts)
            K.CONVOLVE_FIELD(self.rt, (n, y1 - y0), *common, table.data, 4 if by_col else 2, stride, pre.data, 0,
                             options=opts)
            del table
        else:
            K.CONVOLVE_FIELD(self.rt, (n, y1 - y0), *common, pre.data, 0, 0, pre.data, 0, options=opts)
        del pre
        self.mem.note_peak()
        return out

    def count_nonfinite(self, img) -> int:
        """Pixels of a device image with any NaN/Inf channel (counted on the device)."""
        import pyopencl.array as cla
        n = img.shape[0] * img.shape[1]
        count = cla.zeros(self.queue, 1, np.int32)
        K.COUNT_NONFINITE(self.rt, (n,), img.data, n, count.data)
        return int(count.get()[0])

    def upload_channels(self, image):
        """``(H, W, C)`` host data as an RGBA image, expanded on the device (``channels.cl``):
        the host neither pads nor copies a float32 C-contiguous input on unified memory."""
        C = image.shape[2]
        if C == 4:
            return self.upload(image)
        H, W = image.shape[:2]
        raw = self.mem.resident(np.ascontiguousarray(image, dtype=np.float32))  # alive until enqueued
        out = self.mem.new((H, W, 4), np.float32)
        K.EXPAND_CHANNELS(self.rt, (H * W,), out.data, raw.data, H * W, C)
        return out

    def download_channels(self, img, channels):
        """The first ``channels`` channels, packed on the device (``channels.cl``) before they
        come back: a ``(H, W, 1)`` result moves a quarter of the bytes."""
        if channels == 4:
            return self.download(img)
        H, W = img.shape[:2]
        packed = self.mem.new((H, W, channels), np.float32)
        K.PACK_CHANNELS(self.rt, (H * W,), packed.data, img.data, H * W, channels)
        return self.download(packed)

    def rpb(self, layers, cocs, samples, weights, *, out=None, tiles=None, tile_size=16, offset=Point(0, 0),
            mask=None, boundary="zero", front=None, back=None, field=None, support=1.0, ramps=None):
        import pyopencl as cl
        H, W = layers[0].shape[:2]
        check_front(front, back, layers, cocs, check_boundary(boundary), mask)
        check_field(field, front)
        ox, oy = offset
        L = len(layers)
        plane = H * W
        if out is None:
            out = self.mem.new((H, W, 4), np.float32)
        oh, ow = out.shape[:2]
        if tiles is None:
            tiles = [(x, y) for y in range(0, oh, tile_size) for x in range(0, ow, tile_size)]
        if len(tiles) == 0:
            return out
        if mask is not None and mask.shape != (oh, ow):
            raise ValueError(f"rpb mask shape {mask.shape} differs from the output's {(oh, ow)}")
        ts = int(tile_size)
        if ts % 4:
            raise ValueError(f"rpb tile_size must be a multiple of 4, got {ts}")
        if back is None:  # the general kernel reads the layers as one stack
            stack = self.mem.new((L, H, W, 4), np.float32)
            for k, lay in enumerate(layers):
                cl.enqueue_copy(self.queue, stack.data, lay.data, dst_offset=k * plane * 16, byte_count=plane * 16)
        else:             # the pair kernel reads the back layer itself
            stack = layers[1]
        samples = np.asarray(samples, np.float64)
        weights = check_weights(samples, weights, front)
        if field is not None:
            return self._rpb_field(out, tiles, ts, stack, samples, weights, cocs, H, W, ow, oh, ox, oy, mask,
                                   boundary, field, support, [1.0] * L if ramps is None else ramps)
        off = samples[:, None, :] * np.asarray(cocs, np.float64)[None, :, None]  # (S, L, 2) in float64
        ioff = np.floor(off)
        taps = np.concatenate([ioff, off - ioff], axis=2).astype(np.float32)  # (ox, oy, fx, fy)
        focus = [k for k, c in enumerate(cocs) if c == 0]
        # the ray tables go through the tracked, asynchronous path like the layers (a blocking
        # to_device here waited for every convolution enqueued before it)
        taps_d = self.mem.to_device(np.ascontiguousarray(taps.reshape(-1, 4)))
        colour = weights.ndim == 2
        w32 = np.ascontiguousarray(weights[:, [0, 1, 2, 1]] if colour else weights, dtype=np.float32)
        w_d = self.mem.to_device(w32)
        wsum = np.sum(w32, axis=0, dtype=np.float64)  # the sum of the weights the kernel reads (per channel)
        in_const = taps.nbytes + w_d.nbytes <= self.rt.limits.max_constant_buffer_size // 2
        options = (f"-DSAMPLES_IN_CONSTANT={int(in_const)}", f"-DBOUNDARY_EPC={int(boundary == 'epc')}",
                   f"-DMIN_RATIO_COVERAGE={MIN_RATIO_COVERAGE!r}f")
        tiles_d = self.mem.to_device(np.ascontiguousarray(np.asarray(tiles, np.int32).reshape(-1)))
        mask_d = self.mem.to_device(np.ascontiguousarray(mask if mask is not None else np.ones((1, 1)),
                                                         dtype=np.uint8))
        if front is not None:
            front_alpha = self.mem.new((H, W), np.float32)
            # from the program built for the gather (its options): no build of its own
            K.ALPHA_PLANE(self.rt, (plane,), front_alpha.data, layers[0].data, plane, options=options)
            front_d, front_alpha_d = front.data, front_alpha.data
        else:
            front_d, front_alpha_d = mask_d.data, mask_d.data  # not read
        n_tiles = len(tiles)
        extent = (ts // 4, ts, n_tiles)
        if colour:
            K.RPB_GATHER_COLOUR(self.rt, extent, out.data, tiles_d.data, n_tiles, ts, stack.data, taps_d.data, w_d.data,
                                len(weights), *(float(v) for v in wsum[:3]), L, H, W, focus[0] if focus else -1,
                                ow, oh, ox, oy, mask_d.data, int(mask is not None), options=options)
            return out
        head = (out.data, tiles_d.data, n_tiles, ts, stack.data, taps_d.data, w_d.data, len(weights), float(wsum))
        if back is None:
            K.RPB_GATHER(self.rt, extent, *head, L, H, W, focus[0] if focus else -1, ow, oh, ox, oy, mask_d.data,
                         int(mask is not None), front_d, front_alpha_d, int(front is not None), options=options)
        else:
            K.RPB_GATHER_PAIR(self.rt, extent, *head, H, W, ow, oh, ox, oy, mask_d.data, front_d, front_alpha_d,
                              back.data, options=options)
        return out

    def _rpb_field(self, out, tiles, ts, stack, samples, weights, cocs, H, W, ow, oh, ox, oy, mask, boundary,
                   field, support, ramps):
        """:meth:`rpb` under a lens field: ``rpb_gather_field`` (per-pixel c and aperture)."""
        pts = self.mem.to_device(np.ascontiguousarray(samples, dtype=np.float32))
        colour = weights.ndim == 2  # a colour aperture's: (w_r, w_g, w_b, w_g) per sample
        w_d = self.mem.to_device(np.ascontiguousarray(weights[:, [0, 1, 2, 1]] if colour else weights, dtype=np.float32))
        c_d = self.mem.to_device(np.concatenate([np.asarray(cocs, np.float32), np.asarray(ramps, np.float32)]))
        in_const = pts.nbytes + w_d.nbytes + c_d.nbytes <= self.rt.limits.max_constant_buffer_size // 2
        # the ramp constant along rows at every layer (no tilt, or one about the horizontal axis):
        # the 4 pixels of a work-item (one row) share their taps; else on a CPU they run in vector
        # lanes all the same (a GPU keeps each pixel's own loop, with a third of the registers)
        flat = not colour and all(float(r) * float(field[1]) == 0.0 for r in ramps)
        options = (f"-DSAMPLES_IN_CONSTANT={int(in_const)}", f"-DBOUNDARY_EPC={int(boundary == 'epc')}",
                   f"-DMIN_RATIO_COVERAGE={MIN_RATIO_COVERAGE!r}f") + (("-DCOLOUR_WEIGHTS=1",) if colour else ()) \
            + (("-DFIELD_FLAT=1",) if flat else ()) \
            + (("-DFIELD_VECTOR=1",) if self.rt.is_cpu and not colour and not flat else ())
        tiles_d = self.mem.to_device(np.ascontiguousarray(np.asarray(tiles, np.int32).reshape(-1)))
        mask_d = self.mem.to_device(np.ascontiguousarray(mask if mask is not None else np.ones((1, 1)),
                                                         dtype=np.uint8))
        n_tiles = len(tiles)
        K.RPB_GATHER_FIELD(self.rt, (ts // 4, ts, n_tiles), out.data, tiles_d.data, n_tiles, ts, stack.data,
                           pts.data, w_d.data, len(weights), c_d.data, len(cocs), H, W, ow, oh, ox, oy, mask_d.data,
                           int(mask is not None), *(float(t) for t in field), float(support), options=options)
        return out
