"""Device memory of one OpenCL backend: the buffer pool and the host <-> device transfers.

Images are ``pyopencl.array.Array`` objects (``(H, W, 4)`` float32 for RGBA images).  Every
array :meth:`DeviceMemory.new` makes is tracked: its bytes count as live until it is freed,
and its buffer then waits, held by byte size, for the next array of that size (a fresh
buffer costs its first touch: ~1.5 ms per 4 MiB on PoCL).  Held buffers are given back when a
new size would pass :attr:`DeviceMemory.hold_limit`.

Transfers: on a device that works in host memory (CPUs, integrated GPUs) host arrays are
wrapped in place (``CL_MEM_USE_HOST_PTR``) and results mapped, not copied; elsewhere uploads
are enqueued without waiting (the host converts the next layer while the device works), and
each host copy stays referenced until the queue is known to have run it.
"""
from __future__ import annotations

import weakref

import numpy as np

__all__ = ["DeviceMemory"]


class DeviceMemory:
    """Buffer pool and transfers on ``runtime``'s context and queue.

    ``scratch_bytes``: a callable giving the bytes the convolution engine caches now (they
    count towards :attr:`peak_bytes` and :attr:`hold_limit`)."""

    def __init__(self, runtime, *, async_transfers=True, scratch_bytes=lambda: 0):
        self.rt = runtime
        #: enqueue uploads without waiting for them (the host copies stay referenced until the
        #: queue has run them)
        self.async_transfers = bool(async_transfers)
        self.scratch_bytes = scratch_bytes
        #: host memory the queue may still read: kept until a blocking call or a wait
        self.pending = []
        self.bytes_uploaded = 0
        self.bytes_downloaded = 0
        #: device bytes held by the arrays made here: now, and the most at once (``peak_bytes``
        #: counts the buffers held for reuse and the engine's scratch too)
        self.live_bytes = 0
        self.peak_bytes = 0
        #: buffers handed to the caller by a mapped download: they leave the pool for good
        self._given = set()
        #: buffers of freed arrays, by byte size
        self._held = {}
        self.held_bytes = 0
        #: what live + held + scratch may reach before held buffers are given back (None: any
        #: allocation of a size not held gives them all back, so the sum never passes the
        #: live peak)
        self.hold_limit = None

    @property
    def queue(self):
        return self.rt.queue

    @staticmethod
    def _cla():
        import pyopencl.array as cla
        return cla

    # -- the pool -------------------------------------------------------------------
    def note_peak(self):
        """Take the current total (live + held + scratch) into :attr:`peak_bytes`."""
        self.peak_bytes = max(self.peak_bytes, self.live_bytes + self.held_bytes + self.scratch_bytes())

    def reset_peak(self):
        self.peak_bytes = self.live_bytes + self.scratch_bytes()

    def new(self, shape, dtype=np.float32):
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
            self.give_back(n)
            buf = cl.Buffer(self.rt.context, cl.mem_flags.READ_WRITE, n)
        arr = self._cla().Array(self.queue, shape, dtype, data=buf)
        self.live_bytes += n
        self.note_peak()
        weakref.finalize(arr, self._recycle, buf, n)
        return arr

    def _recycle(self, buf, n):
        self.live_bytes -= n
        if buf.int_ptr in self._given:  # mapped into an array the caller now owns
            self._given.discard(buf.int_ptr)
            return
        self._held.setdefault(n, []).append(buf)
        self.held_bytes += n

    def hold_within(self, limit):
        """Let held buffers stay while live + held + scratch is at most ``limit`` bytes (None:
        give them all back whenever a size not held is asked for); gives back any excess now."""
        self.hold_limit = None if limit is None else int(limit)
        if limit is not None:
            self.give_back()

    def give_back(self, need=0):
        """Free held buffers until ``need`` more bytes fit under :attr:`hold_limit` (all of them
        when there is no limit)."""
        limit = self.hold_limit
        for size in sorted(self._held, reverse=True):
            bufs = self._held[size]
            while bufs and (limit is None or self.live_bytes + self.held_bytes + self.scratch_bytes() + need > limit):
                bufs.pop().release()
                self.held_bytes -= size
            if not bufs:
                del self._held[size]

    def release_held(self):
        """Free every held buffer, whatever the limit."""
        limit, self.hold_limit = self.hold_limit, None
        self.give_back()
        self.hold_limit = limit

    # -- transfers ------------------------------------------------------------------
    def upload(self, rgba):
        """An RGBA image from a host array or a device array (copied on the device)."""
        cla = self._cla()
        if isinstance(rgba, cla.Array):
            if rgba.dtype != np.float32 or rgba.ndim != 3 or rgba.shape[2] != 4 or not rgba.flags.c_contiguous:
                raise TypeError(f"device image must be a C-contiguous (H, W, 4) float32 pyopencl array, "
                                f"got shape {rgba.shape} dtype {rgba.dtype}")
            return self.copy(rgba)
        return self.resident(np.ascontiguousarray(rgba, dtype=np.float32))

    def resident(self, host):
        """``host`` (contiguous float32) on the device: wrapped in place where that is possible,
        else copied there (asynchronously when enabled).  Counted in :attr:`bytes_uploaded`."""
        self.bytes_uploaded += host.nbytes  # images only: the count a render's uploads are judged by
        return self._wrap(host) if self._wrappable(host) else self.to_device(host)

    def upload_window(self, host, box):
        """The window ``box = (y0, y1, x0, x1)`` of the host ``(H, W, 4)`` array ``host`` as an
        image of the window's shape, with no host copy: on a device in host memory a view into
        the wrapped rows ``y0:y1`` (its ``offset`` and ``strides`` say where the window lies,
        marked ``host_backed``), elsewhere a dense device array filled by one rectangular copy.
        A host array that is not C-contiguous float32 goes through :meth:`upload` (it needs its
        conversion copy anyway).  Counted in :attr:`bytes_uploaded` by the window's bytes."""
        import pyopencl as cl
        y0, y1, x0, x1 = (int(v) for v in box)
        H, W = host.shape[:2]
        if (y0, y1, x0, x1) == (0, H, 0, W) or host.dtype != np.float32 or not host.flags.c_contiguous:
            return self.upload(host[y0:y1, x0:x1])
        h, w = y1 - y0, x1 - x0
        band = host[y0:y1]  # whole rows: contiguous
        if self._wrappable(band):
            whole = self._wrap(band)
            self.bytes_uploaded += h * w * 16
            if w == W:
                return whole
            view = self._cla().Array(self.queue, (h, w, 4), np.float32, data=whole.base_data, offset=x0 * 16,
                                     strides=(W * 16, 16, 4))
            view.host_backed = True
            return view
        arr = self.new((h, w, 4), np.float32)
        ev = cl.enqueue_copy(self.queue, arr.data, host, buffer_origin=(0, 0, 0), host_origin=(x0 * 16, y0, 0),
                             region=(w * 16, h, 1), buffer_pitches=(w * 16, 0), host_pitches=(W * 16, 0),
                             is_blocking=not self.async_transfers)
        if self.async_transfers:
            self.pending.append((host, ev))   # the event too: see to_device
        self.bytes_uploaded += h * w * 16
        return arr

    @staticmethod
    def where(img):
        """``(buffer, pitch, origin)`` of an image: its buffer, pixels per row and the pixel index
        of its first pixel there (a window of :meth:`upload_window` lies inside a larger image;
        any other image has pitch = its width and origin 0)."""
        return img.base_data, img.strides[0] // 16, img.offset // 16

    def _wrappable(self, host) -> bool:
        """Whether ``host`` can be used in place: a device in host memory, and memory aligned
        for the float4 loads of every kernel (a runtime that wants more alignment for true
        zero copy copies instead, which is still correct)."""
        return (self.rt.limits.host_unified_memory and host.ctypes.data % 16 == 0
                and host.flags.writeable)  # pyopencl wraps only writable memory

    def _wrap(self, host):
        """An image over ``host`` itself (nothing is copied), marked ``host_backed``.  It is
        never pooled, and no operation may write it (``OpenCLBackend.under``, the one
        operation that writes its input, copies such an image first)."""
        import pyopencl as cl
        buf = cl.Buffer(self.rt.context, cl.mem_flags.READ_WRITE | cl.mem_flags.USE_HOST_PTR, hostbuf=host)
        arr = self._cla().Array(self.queue, host.shape, host.dtype, data=buf)
        arr.host_backed = True
        # the host memory is the buffer's storage: it lives as long as the image does (a result
        # the host computed, the FFT engine's, has no other owner)
        arr.host_memory = host
        # the memory must outlive the work enqueued on it, not just the array: kept until the
        # queue is known to have run it (as an asynchronous upload's host copy is)
        self.pending.append((host, buf))
        return arr

    def to_device(self, host):
        """A tracked device copy of a contiguous host array (asynchronous when enabled: the
        host array is kept until the queue has run the copy).  Not counted as an image upload."""
        import pyopencl as cl
        arr = self.new(host.shape, host.dtype)
        if self.async_transfers:
            # the copy's event is kept with the host array, not dropped nor left on the array:
            # pyopencl's event for a copy from host memory waits for it when it is destroyed, and
            # the copy waits for everything enqueued before it, so a temporary deleted while the
            # device was busy stalled the host there (1.3 ms of a 5 ms render, measured)
            ev = cl.enqueue_copy(self.queue, arr.data, host, is_blocking=False)
            self.pending.append((host, ev))
        else:
            arr.set(host, queue=self.queue)
        return arr

    def copy(self, img):
        """A tracked device copy of a device array."""
        import pyopencl as cl
        arr = self.new(img.shape, img.dtype)
        cl.enqueue_copy(self.queue, arr.data, img.data, byte_count=int(img.nbytes))
        return arr

    def zeros(self, shape):
        """A tracked ``shape + (4,)`` float32 array of zeros (``kernels/zero_fill.cl``: a
        store per work-item, on every core of a CPU device)."""
        from .cl_launch import ZERO_FILL
        arr = self.new(tuple(shape) + (4,), np.float32)
        n = int(np.prod(shape))
        if n:
            ZERO_FILL(self.rt, (n,), arr.data, n)
        return arr

    def download(self, img):
        """The array on the host.  On a device in host memory the buffer is mapped, not
        copied, and leaves the pool: the returned array owns it (a wrapped input is copied,
        so a result never aliases the caller's array)."""
        import pyopencl as cl
        if self.rt.limits.host_unified_memory and not getattr(img, "host_backed", False) and img.size:
            out, _ = cl.enqueue_map_buffer(self.queue, img.data, cl.map_flags.READ | cl.map_flags.WRITE, 0,
                                           img.shape, img.dtype, is_blocking=True)
            self._given.add(img.data.int_ptr)
        else:
            out = img.get(queue=self.queue)
        self.bytes_downloaded += out.nbytes
        self.pending.clear()  # a blocking read: everything enqueued before it has run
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
        pending = list(self.pending)
        self.pending.clear()

        def wait():
            ev.wait()
            pending.clear()
            return host
        return wait

    def finish(self):
        """Wait for the queue; every host copy it held is released."""
        self.queue.finish()
        self.pending.clear()
