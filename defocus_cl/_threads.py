"""Row bands of a large array worked on by a few threads at once.

NumPy's copies, comparisons and reductions release the GIL, so the host-side passes over a
layer (its one conversion copy, the validation reductions, the content mask) run on every
core when the frame is cut into bands of rows.  Small arrays run inline; the pool is made
on first use (nothing starts at import) and holds at most 4 threads.
"""
from __future__ import annotations

import os
import threading

#: arrays below this many elements are worked on inline (threads would cost more than they save)
MIN_ELEMENTS = 1 << 20
_pool = None
_lock = threading.Lock()


def _executor():
    global _pool
    with _lock:
        if _pool is None:
            from concurrent.futures import ThreadPoolExecutor
            _pool = ThreadPoolExecutor(max_workers=workers(), thread_name_prefix="defocus_cl")
        return _pool


def workers() -> int:
    return max(1, min(4, os.cpu_count() or 1))


def bands(rows: int, elements: int):
    """``[(r0, r1), ...]``: the rows cut into one band per worker (one band when small)."""
    n = workers() if elements >= MIN_ELEMENTS and threading.current_thread().name[:10] != "defocus_cl" else 1
    n = max(1, min(n, rows))
    edges = [rows * i // n for i in range(n + 1)]
    return [(a, b) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def map_bands(fn, rows: int, elements: int) -> list:
    """``[fn(r0, r1) for each band]``, the bands run at once on the pool."""
    parts = bands(rows, elements)
    if len(parts) == 1:
        return [fn(*parts[0])]
    futures = [_executor().submit(fn, a, b) for a, b in parts]
    return [f.result() for f in futures]
