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

from .base import MIN_RATIO_COVERAGE, Backend, check_front
from .cl_runtime import CLRuntime, round_up

_probe_cache: dict = {}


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
    """Float32 OpenCL backend implementing :class:`~defocus_cl.backends.base.Backend`."""

    name = "opencl"
    dtype = np.dtype(np.float32)
    device_resident = True

    def __init__(self, context=None, queue=None, async_transfers=True, profile=None, device=None):
        self.rt = CLRuntime(context=context, queue=queue, profile=profile, device=device)
        #: enqueue uploads without waiting for them (the host converts the next layer while the
        #: device works); the host copies stay referenced until the queue has run them
        self.async_transfers = bool(async_transfers)
        self._pending = []
        self._conv = None
        self.bytes_uploaded = 0
        self.bytes_downloaded = 0
        #: device bytes held by the arrays this backend made: now, and the most at once
        #: (``peak_bytes`` counts the recycled buffers held and the engine's scratch too)
        self.live_bytes = 0
        self.peak_bytes = 0
        #: buffers handed to the caller by a mapped download: they leave the pool for good
        self._given = set()
        #: buffers of freed arrays, by byte size, reused for the next array of that size (a
        #: fresh buffer costs its first touch: ~1.5 ms per 4 MiB on PoCL)
        self._held = {}
        self.held_bytes = 0
        #: what live + held + scratch may reach before held buffers are given back (None: any
        #: allocation of a size not held gives them all back, so the sum never passes the
        #: live peak); ``execute`` sets it to the plan's device estimate
        self.hold_limit = None

    # -- plumbing ---------------------------------------------------------------
    @property
    def queue(self):
        return self.rt.queue

    @property
    def conv(self):
        if self._conv is None:
            from .cl_convolve import ConvolutionEngine
            self._conv = ConvolutionEngine(self.rt)
            self._conv.before_grow = self._give_back
        return self._conv

    def describe(self):
        return self.rt.describe()

    def device_limits(self):
        lim = self.rt.limits
        return lim.global_mem_size, lim.max_mem_alloc_size

    def scratch_estimate(self, shape, footprint):
        from .cl_convolve import ConvolutionEngine
        return ConvolutionEngine.scratch_estimate(shape, footprint)

    def from_device(self, array):
        """A device copy of ``array`` when it lives on this backend's context."""
        if array.context.int_ptr != self.rt.context.int_ptr:
            return None
        return self.upload(array)

    def _array(self):
        import pyopencl.array as cla
        return cla

    def _note_peak(self):
        self.peak_bytes = max(self.peak_bytes, self.live_bytes + self.held_bytes + self.scratch_bytes)

    def _new(self, shape, dtype=np.float32):
        """An uninitialised tracked device array; its buffer is a held one of the same size when
        there is one.  The queue is in order, so work enqueued on a freed array's buffer has
        run before anything enqueued later writes it again."""
        import pyopencl as cl
        shape = tuple(int(d) for d in shape)
        n = max(int(np.prod(shape)) * np.dtype(dtype).itemsize, 1)
        free = self._held.get(n)
        if free:
            buf = free.pop()
            self.held_bytes -= n
        else:
            self._give_back(n)
            buf = cl.Buffer(self.rt.context, cl.mem_flags.READ_WRITE, n)
        arr = self._array().Array(self.queue, shape, dtype, data=buf)
        self.live_bytes += n
        self._note_peak()
        weakref.finalize(arr, self._recycle, buf, n)
        return arr

    def hold_within(self, limit):
        """Let held buffers stay while live + held + scratch is at most ``limit`` bytes (None:
        give them all back whenever a size not held is asked for); gives back any excess now."""
        self.hold_limit = None if limit is None else int(limit)
        if limit is not None:
            self._give_back()

    def _recycle(self, buf, n):
        self.live_bytes -= n
        if buf.int_ptr in self._given:  # mapped into an array the caller now owns
            self._given.discard(buf.int_ptr)
            return
        self._held.setdefault(n, []).append(buf)
        self.held_bytes += n

    def _give_back(self, need=0):
        """Free held buffers until ``need`` more bytes fit under ``hold_limit`` (all of them
        when there is no limit)."""
        limit = self.hold_limit
        for size in sorted(self._held, reverse=True):
            bufs = self._held[size]
            while bufs and (limit is None or self.live_bytes + self.held_bytes + self.scratch_bytes + need > limit):
                bufs.pop().release()
                self.held_bytes -= size
            if not bufs:
                del self._held[size]

    @property
    def scratch_bytes(self) -> int:
        """Device bytes cached by the convolution engine (its scratch planes)."""
        if self._conv is None:
            return 0
        return self._conv.scratch_bytes

    def count_nonfinite(self, img) -> int:
        """Pixels of a device image with any NaN/Inf channel (counted on the device)."""
        cla = self._array()
        n = img.shape[0] * img.shape[1]
        count = cla.zeros(self.queue, 1, np.int32)
        self._launch1d(self._k("count_nonfinite.cl", "count_nonfinite"), n, img.data, np.int32(n), count.data)
        return int(count.get()[0])

    def release_scratch(self):
        """Free the convolution engine's cached scratch planes and weight tables, and the
        buffers held for reuse."""
        if self._conv is not None:
            self._conv.release()
        limit, self.hold_limit = self.hold_limit, None
        self._give_back()
        self.hold_limit = limit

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
            return self._copy(rgba)
        return self._resident(np.ascontiguousarray(rgba, dtype=np.float32))

    def _resident(self, host):
        """``host`` (contiguous float32) on the device: wrapped in place where that is possible,
        else copied there (asynchronously when enabled)."""
        self.bytes_uploaded += host.nbytes  # images only: the count a render's uploads are judged by
        return self._wrap(host) if self._wrappable(host) else self._to_device(host)

    def _wrappable(self, host) -> bool:
        """Whether ``host`` can be used in place: a device in host memory, and memory aligned
        for the float4 loads of every kernel (a runtime that wants more alignment for true
        zero copy copies instead, which is still correct)."""
        return (self.rt.limits.host_unified_memory and host.ctypes.data % 16 == 0
                and host.flags.writeable)  # pyopencl wraps only writable memory

    def _wrap(self, host):
        """An image over ``host`` itself (a device in host memory: nothing is copied).  It is
        never pooled, and no operation writes it (:meth:`under`, the one protocol operation
        that writes its input, copies a wrapped image first)."""
        import pyopencl as cl
        buf = cl.Buffer(self.rt.context, cl.mem_flags.READ_WRITE | cl.mem_flags.USE_HOST_PTR, hostbuf=host)
        arr = self._array().Array(self.queue, host.shape, host.dtype, data=buf)
        arr.host_backed = True
        # the memory must outlive the work enqueued on it, not just the array: kept until the
        # queue is known to have run it (as an asynchronous upload's host copy is)
        self._pending.append((host, buf))
        return arr

    def _to_device(self, host):
        """A tracked device copy of a contiguous host array (asynchronous when enabled: the
        host array is kept until the queue has run the copy)."""
        arr = self._new(host.shape, host.dtype)
        if self.async_transfers:
            arr.set(host, queue=self.queue, async_=True)
            self._pending.append(host)
        else:
            arr.set(host, queue=self.queue)
        return arr

    def _copy(self, img):
        import pyopencl as cl
        arr = self._new(img.shape, img.dtype)
        cl.enqueue_copy(self.queue, arr.data, img.data, byte_count=int(img.nbytes))
        return arr

    def download(self, img):
        """The image as a host array.  On a device in host memory the buffer is mapped, not
        copied, and leaves the pool: the returned array owns it (a wrapped input is copied,
        so a result never aliases the caller's array)."""
        import pyopencl as cl
        if self.rt.limits.host_unified_memory and not getattr(img, "host_backed", False) and img.size:
            out, _ = cl.enqueue_map_buffer(self.queue, img.data, cl.map_flags.READ | cl.map_flags.WRITE, 0,
                                           img.shape, img.dtype,
                                           is_blocking=True)
            self._given.add(img.data.int_ptr)
        else:
            out = img.get(queue=self.queue)
        self.bytes_downloaded += out.nbytes
        self._pending.clear()  # a blocking read: everything enqueued before it has run
        return out

    def download_async(self, img):
        """Start copying ``img`` to the host; returns ``wait()`` giving the host array (the
        queue goes on with what is enqueued next meanwhile)."""
        import pyopencl as cl
        if not self.async_transfers:
            out = self.download(img)
            return lambda: out
        host = np.empty(img.shape, img.dtype)
        ev = cl.enqueue_copy(self.queue, host, img.data, is_blocking=False)
        self.bytes_downloaded += host.nbytes
        pending = list(self._pending)
        self._pending.clear()

        def wait():
            ev.wait()
            pending.clear()
            return host
        return wait

    def zeros(self, shape):
        import pyopencl as cl
        arr = self._new(tuple(shape) + (4,), np.float32)
        cl.enqueue_fill_buffer(self.queue, arr.data, np.float32(0), 0, int(arr.nbytes))
        return arr

    def empty_like(self, img):
        return self._new(img.shape, img.dtype)

    def convolve(self, img, footprint):
        if footprint.kind == "identity":
            return self._copy(img)
        H, W = img.shape[:2]
        out = self.empty_like(img)
        self.conv.convolve(img.data, out.data, H, W, footprint)
        self._note_peak()  # the engine's scratch may have grown
        return out

    def beta(self, shape, footprint):
        H, W = shape
        out = self._new((H, W), np.float32)
        self.conv.beta(out.data, H, W, footprint)
        self._note_peak()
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

    def upload_channels(self, image):
        """``(H, W, C)`` host data as an RGBA image, expanded on the device (``channels.cl``):
        the host neither pads nor copies a float32 C-contiguous input on unified memory."""
        C = image.shape[2]
        if C == 4:
            return self.upload(image)
        H, W = image.shape[:2]
        raw = self._resident(np.ascontiguousarray(image, dtype=np.float32))  # alive until enqueued
        out = self._new((H, W, 4), np.float32)
        self._launch1d(self._k("channels.cl", "expand_channels"), H * W, out.data, raw.data, np.int32(H * W),
                       np.int32(C))
        return out

    def download_channels(self, img, channels):
        """The first ``channels`` channels, packed on the device (``channels.cl``) before they
        come back: a ``(H, W, 1)`` result moves a quarter of the bytes."""
        if channels == 4:
            return self.download(img)
        H, W = img.shape[:2]
        packed = self._new((H, W, channels), np.float32)
        self._launch1d(self._k("channels.cl", "pack_channels"), H * W, packed.data, img.data, np.int32(H * W),
                       np.int32(channels))
        return self.download(packed)

    def under(self, acc, layer):
        if getattr(layer, "host_backed", False):  # writes its input: never the caller's memory
            layer = self._copy(layer)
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
            mask=None, edges="zero", front=None, back=None):
        import pyopencl as cl
        H, W = layers[0].shape[:2]
        check_front(front, back, layers, cocs, edges, mask)
        L = len(layers)
        plane = H * W
        if out is None:
            out = self._new((H, W, 4), np.float32)
        oh, ow = out.shape[:2]
        if tiles is None:
            tiles = [(x, y) for y in range(0, oh, tile_size) for x in range(0, ow, tile_size)]
        if len(tiles) == 0:
            return out
        if back is None:  # the general kernel reads the layers as one stack
            stack = self._new((L, H, W, 4), np.float32)
            for k, lay in enumerate(layers):
                cl.enqueue_copy(self.queue, stack.data, lay.data, dst_offset=k * plane * 16, byte_count=plane * 16)
        else:             # the pair kernel reads the back layer itself
            stack = layers[1]
        samples = np.asarray(samples, np.float64)
        weights = np.asarray(weights, np.float64)
        off = samples[:, None, :] * np.asarray(cocs, np.float64)[None, :, None]  # (S, L, 2) in float64
        ioff = np.floor(off)
        taps = np.concatenate([ioff, off - ioff], axis=2).astype(np.float32)  # (ox, oy, fx, fy)
        focus = [k for k, c in enumerate(cocs) if c == 0]
        focus_layer = focus[0] if focus else -1
        # the ray tables go through the tracked, asynchronous path like the layers (a blocking
        # to_device here waited for every convolution enqueued before it)
        taps_d = self._to_device(np.ascontiguousarray(taps.reshape(-1, 4)))
        w32 = weights.astype(np.float32)
        w_d = self._to_device(w32)
        wsum = np.float32(np.sum(w32, dtype=np.float64))  # the sum of the weights the kernel reads
        in_const = taps.nbytes + w_d.nbytes <= self.rt.limits.max_constant_buffer_size // 2
        options = (f"-DSAMPLES_IN_CONSTANT={int(in_const)}", f"-DCLAMP_EDGES={int(edges == 'clamp')}",
                   f"-DMIN_RATIO_COVERAGE={MIN_RATIO_COVERAGE!r}f")
        k = self._k("rpb_gather.cl", "rpb_gather" if back is None else "rpb_gather_pair", options)
        if mask is not None and mask.shape != (oh, ow):
            raise ValueError(f"rpb mask shape {mask.shape} differs from the output's {(oh, ow)}")
        tiles_d = self._to_device(np.ascontiguousarray(np.asarray(tiles, np.int32).reshape(-1)))
        mask_d = self._to_device(np.ascontiguousarray(mask if mask is not None else np.ones((1, 1)), dtype=np.uint8))
        if front is not None:
            front_alpha = self._new((H, W), np.float32)
            # from the program already built for the gather (no second build of the file)
            self._launch1d(self._k("rpb_gather.cl", "alpha_plane", options), plane, front_alpha.data, layers[0].data,
                           np.int32(plane))
            front_d, front_alpha_d = front.data, front_alpha.data
        else:
            front_d, front_alpha_d = mask_d.data, mask_d.data  # not read
        ts = int(tile_size)
        if ts % 4:
            raise ValueError(f"rpb tile_size must be a multiple of 4, got {ts}")
        # a work-group spans (ts/4) x ts work-items of a tile and as many tiles as fit 64
        # work-items (a GPU wants whole warps; PoCL runs each group as one vector loop)
        limit = self.rt.max_work_group_size(k)
        dims = self.rt.limits.max_work_item_sizes
        lx = min(ts // 4, dims[0], limit)
        ly = min(ts, dims[1], max(1, limit // lx))
        lz = max(1, min(dims[2], 64 // (lx * ly), limit // (lx * ly), len(tiles)))
        n_tiles = len(tiles)
        grid = ((round_up(ts // 4, lx), round_up(ts, ly), round_up(n_tiles, lz)), (lx, ly, lz))
        head = (out.data, tiles_d.data, np.int32(n_tiles), np.int32(ts), stack.data, taps_d.data, w_d.data,
                np.int32(len(weights)), wsum)
        if back is None:
            k(self.queue, *grid, *head, np.int32(L), np.int32(H), np.int32(W), np.int32(focus_layer),
              np.int32(ow), np.int32(oh), np.int32(origin[1]), np.int32(origin[0]), mask_d.data,
              np.int32(mask is not None), front_d, front_alpha_d, np.int32(front is not None))
        else:
            k(self.queue, *grid, *head, np.int32(H), np.int32(W), np.int32(ow), np.int32(oh),
              np.int32(origin[1]), np.int32(origin[0]), mask_d.data, front_d, front_alpha_d, back.data)
        return out

    def finish(self):
        self.queue.finish()
        self._pending.clear()
