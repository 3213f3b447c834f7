"""What kind of array a value is, and whether its values are finite, decided in one place
(no pyopencl import needed)."""
from __future__ import annotations

import math
import mmap

import numpy as np

from . import _threads


def is_device_array(x) -> bool:
    """True for a ``pyopencl.array.Array`` (checked by module, so pyopencl is not imported)."""
    return type(x).__module__.split(".")[0] == "pyopencl" and hasattr(x, "get")


def all_finite(a) -> bool:
    """Every value of the float array ``a`` is finite: one sum per band of rows decides the
    common case (a NaN or an Inf shows in it; a finite sum proves none is there), and only a
    non-finite sum -- NaN/Inf, or finite values summing past the float range -- looks at each
    value."""
    def band_sum(r0, r1):
        with np.errstate(invalid="ignore", over="ignore"):
            return float(np.sum(a[r0:r1]))
    rows = a.shape[0] if a.ndim else 1
    if math.isfinite(sum(_threads.map_bands(band_sum, rows, a.size) if a.ndim else [float(a)])):
        return True
    return bool(np.all(np.isfinite(a)))


#: arrays at least this large come from huge pages where the system lends them on request
#: (a fresh 64 MiB array's first touch took 20-40 ms in 4 KiB pages, 11 ms in 2 MiB ones)
HUGE_BYTES = 8 << 20


def host_empty(shape, dtype=np.float64):
    """An uninitialised array; a large one on transparent huge pages (``MADV_HUGEPAGE``) where
    the system has them, else ``np.empty``."""
    dtype = np.dtype(dtype)
    n = int(np.prod(shape)) * dtype.itemsize
    if n < HUGE_BYTES or not hasattr(mmap, "MADV_HUGEPAGE"):
        return np.empty(shape, dtype)
    try:
        m = mmap.mmap(-1, n, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
        m.madvise(mmap.MADV_HUGEPAGE)
    except (OSError, ValueError, AttributeError):
        return np.empty(shape, dtype)
    return np.frombuffer(m, dtype).reshape(shape)  # the array keeps the mapping alive
