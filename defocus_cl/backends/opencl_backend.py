"""OpenCL backend: hand-written kernels (``kernels/*.cl``) launched through pyopencl.

Images are ``pyopencl.array.Array`` objects of shape ``(H, W, 4)`` float32
(row-major float4 RGBA) that stay on the device between layers: a render
uploads each layer once and downloads the result once.  The context and
queue are injected or resolved lazily (``PYOPENCL_CTX`` honoured, nothing
happens at import); programs are built once per backend instance and their
``cl.Kernel`` objects cached (:class:`~defocus_cl.backends.cl_runtime.CLRuntime`).
No fast-math build flag is used anywhere.

Kernels: convolution (:mod:`~defocus_cl.backends.cl_convolve`), ``composite``
(coombs step fused with the EPC division), ``epc_divide``, ``mcb_under``,
``accumulate`` and ``rpb_gather``.
"""
from __future__ import annotations

import numpy as np

import weakref

from .base import register
from .cl_runtime import CLRuntime, round_up

_probe_cache: dict = {}


def _probe():
    """None when an OpenCL device is usable, else the reason (cached per process)."""
    if "reason" not in _probe_cache:
        try:
            import pyopencl as cl
        except ImportError:
            _probe_cache["reason"] = "pyopencl is not installed (pip install 'pyopencl[pocl]')"
        else:
            try:
                devices = [d for p in cl.get_platforms() for d in p.get_devices()]
                _probe_cache["reason"] = None if devices else "no OpenCL device found"
            except cl.Error as exc:
                _probe_cache["reason"] = f"no OpenCL platform found ({exc})"
    return _probe_cache["reason"]


class OpenCLBackend:
    """Float32 OpenCL backend implementing :class:`~defocus_cl.backends.base.Backend`."""

    name = "opencl"
    dtype = np.dtype(np.float32)

    def __init__(self, context=None, queue=None):
        self.rt = CLRuntime(context=context, queue=queue)
        self._conv = None
        self.bytes_uploaded = 0
        self.bytes_downloaded = 0
        #: device bytes held by the arrays this backend made: now, and the most at once
        self.live_bytes = 0
        self.peak_bytes = 0

    # -- plumbing ---------------------------------------------------------------
    @property
    def queue(self):
        return self.rt.queue

    @property
    def conv(self):
        if self._conv is None:
            from .cl_convolve import ConvolutionEngine
            self._conv = ConvolutionEngine(self.rt)
        return self._conv

    def describe(self):
        return self.rt.describe()

    def _array(self):
        import pyopencl.array as cla
        return cla

    def _track(self, arr):
        """Count ``arr``'s device bytes until it is garbage-collected."""
        n = int(arr.nbytes)
        self.live_bytes += n
        self.peak_bytes = max(self.peak_bytes, self.live_bytes + self.scratch_bytes)
        weakref.finalize(arr, self._untrack, n)
        return arr

    def _untrack(self, n):
        self.live_bytes -= n

    @property
    def scratch_bytes(self) -> int:
        """Device bytes cached by the convolution engine (its scratch planes)."""
        if self._conv is None:
            return 0
        return int(sum(b.size for b in getattr(self._conv, "_scratch", {}).values()))

    def count_nonfinite(self, img) -> int:
        """Pixels of a device image with any NaN/Inf channel (counted on the device)."""
        cla = self._array()
        n = img.shape[0] * img.shape[1]
        count = cla.zeros(self.queue, 1, np.int32)
        self._launch1d(self._k("count_nonfinite.cl", "count_nonfinite"), n, img.data, np.int32(n), count.data)
        return int(count.get()[0])

    def release_scratch(self):
        """Free the convolution engine's cached scratch planes and weight tables."""
        if self._conv is not None:
            self._conv.release()

    def reset_peak(self):
        self.peak_bytes = self.live_bytes + self.scratch_bytes

    def _launch1d(self, kernel, n, *args):
        ls = self.rt.local_size_1d(kernel, 64)
        return kernel(self.queue, (round_up(n, ls),), (ls,), *args)

    def _k(self, filename, name, options=()):
        return self.rt.kernel(filename, name, options)

    # -- protocol -------------------------------------------------------------------
    def upload(self, rgba):
        cla = self._array()
        if isinstance(rgba, cla.Array):
            if rgba.dtype != np.float32 or rgba.ndim != 3 or rgba.shape[2] != 4 or not rgba.flags.c_contiguous:
                raise TypeError(f"device image must be a C-contiguous (H, W, 4) float32 pyopencl array, "
                                f"got shape {rgba.shape} dtype {rgba.dtype}")
            return self._track(rgba.copy(queue=self.queue))
        host = np.ascontiguousarray(rgba, dtype=np.float32)
        self.bytes_uploaded += host.nbytes
        return self._track(cla.to_device(self.queue, host))

    def download(self, img):
        out = img.get(queue=self.queue)
        self.bytes_downloaded += out.nbytes
        return out

    def zeros(self, shape):
        cla = self._array()
        return self._track(cla.zeros(self.queue, tuple(shape) + (4,), np.float32))

    def empty_like(self, img):
        return self._track(self._array().empty_like(img))

    def convolve(self, img, footprint):
        if footprint.kind == "identity":
            return self._track(img.copy(queue=self.queue))
        H, W = img.shape[:2]
        out = self.empty_like(img)
        self.conv.convolve(img.data, out.data, H, W, footprint)
        return out

    def beta(self, shape, footprint):
        cla = self._array()
        H, W = shape
        out = self._track(cla.empty(self.queue, (H, W), np.float32))
        self.conv.beta(out.data, H, W, footprint)
        return out

    def _launch2d(self, kernel, w, h, *args):
        lx, ly = self.rt.local_size_2d(kernel, (16, 8))
        return kernel(self.queue, (round_up(w, lx), round_up(h, ly)), (lx, ly), *args)

    def composite(self, acc, hp, beta=None, *, dst=(0, 0), src=(0, 0), size=None):
        h, w = size if size is not None else hp.shape[:2]
        k = self._k("composite.cl", "composite")
        self._launch2d(k, w, h, acc.data, np.int32(acc.shape[1]), np.int32(dst[1]), np.int32(dst[0]),
                       hp.data, (beta if beta is not None else hp).data, np.int32(hp.shape[1]),
                       np.int32(src[1]), np.int32(src[0]), np.int32(w), np.int32(h), np.int32(beta is not None))
        return acc

    def epc_divide(self, hp, beta):
        n = hp.shape[0] * hp.shape[1]
        self._launch1d(self._k("epc_divide.cl", "epc_divide"), n, hp.data, hp.data, beta.data, np.int32(n))
        return hp

    def under(self, acc, layer):
        n = layer.shape[0] * layer.shape[1]
        self._launch1d(self._k("mcb_under.cl", "mcb_under"), n, acc.data, layer.data, np.int32(n))
        return layer

    def add(self, a, b, *, dst=(0, 0), src=(0, 0), size=None):
        h, w = size if size is not None else b.shape[:2]
        k = self._k("accumulate.cl", "accumulate")
        self._launch2d(k, w, h, a.data, np.int32(a.shape[1]), np.int32(dst[1]), np.int32(dst[0]),
                       b.data, np.int32(b.shape[1]), np.int32(src[1]), np.int32(src[0]), np.int32(w), np.int32(h))
        return a

    def rpb(self, layers, cocs, samples, weights, *, out=None, tiles=None, tile_size=16, origin=(0, 0),
            mask=None, edges="zero"):
        import pyopencl as cl
        cla = self._array()
        H, W = layers[0].shape[:2]
        L = len(layers)
        plane = H * W
        stack = self._track(cla.empty(self.queue, (L, H, W, 4), np.float32))
        for k, lay in enumerate(layers):
            cl.enqueue_copy(self.queue, stack.data, lay.data, dst_offset=k * plane * 16, byte_count=plane * 16)
        samples = np.asarray(samples, np.float64)
        weights = np.asarray(weights, np.float64)
        off = samples[:, None, :] * np.asarray(cocs, np.float64)[None, :, None]  # (S, L, 2) in float64
        ioff = np.floor(off)
        taps = np.concatenate([ioff, off - ioff], axis=2).astype(np.float32)  # (ox, oy, fx, fy)
        focus = [k for k, c in enumerate(cocs) if c == 0]
        focus_layer = focus[0] if focus else -1
        taps_d = cla.to_device(self.queue, np.ascontiguousarray(taps.reshape(-1, 4)))
        w_d = cla.to_device(self.queue, weights.astype(np.float32))
        in_const = taps.nbytes + w_d.nbytes <= self.rt.device.max_constant_buffer_size // 2
        k = self._k("rpb_gather.cl", "rpb_gather", (f"-DSAMPLES_IN_CONSTANT={int(in_const)}",
                                                     f"-DCLAMP_EDGES={int(edges == 'clamp')}"))
        if out is None:
            out = self._track(cla.empty(self.queue, (H, W, 4), np.float32))
        oh, ow = out.shape[:2]
        if tiles is None:
            tiles = [(x, y) for y in range(0, oh, tile_size) for x in range(0, ow, tile_size)]
        if len(tiles) == 0:
            return out
        tiles_d = cla.to_device(self.queue, np.asarray(tiles, np.int32).reshape(-1))
        if mask is not None and mask.shape != (oh, ow):
            raise ValueError(f"rpb mask shape {mask.shape} differs from the output's {(oh, ow)}")
        mask_d = cla.to_device(self.queue, np.ascontiguousarray(mask if mask is not None else np.ones((1, 1), bool),
                                                                 dtype=np.uint8))
        ts = int(tile_size)
        if ts % 4:
            raise ValueError(f"rpb tile_size must be a multiple of 4, got {ts}")
        # a work-group spans (ts/4) x ts work-items of a tile and as many tiles as fit 64
        # work-items (a GPU wants whole warps; PoCL runs each group as one vector loop)
        limit = self.rt.max_work_group_size(k)
        dims = self.rt.device.max_work_item_sizes
        lx = min(ts // 4, dims[0], limit)
        ly = min(ts, dims[1], max(1, limit // lx))
        lz = max(1, min(dims[2], 64 // (lx * ly), limit // (lx * ly), len(tiles)))
        n_tiles = len(tiles)
        k(self.queue, (round_up(ts // 4, lx), round_up(ts, ly), round_up(n_tiles, lz)), (lx, ly, lz), out.data,
          tiles_d.data, np.int32(n_tiles), np.int32(ts), stack.data, taps_d.data, w_d.data,
          np.int32(len(weights)), np.int32(L), np.int32(H), np.int32(W), np.int32(focus_layer),
          np.int32(ow), np.int32(oh), np.int32(origin[1]), np.int32(origin[0]), mask_d.data,
          np.int32(mask is not None))
        return out

    def finish(self):
        self.queue.finish()


register("opencl", lambda **kw: OpenCLBackend(**kw), _probe)
