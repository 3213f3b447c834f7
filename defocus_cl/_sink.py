"""Where a streamed render's passes land in its output file: the one sink that
:func:`defocus_cl.render_to_file` and its Dask form (:mod:`defocus_cl.distributed`) share.

EXR is written tiled, each pass as it arrives, with a tile edge that divides the pass edge;
other formats in bands of full rows, in plan order, so a pass that arrives early waits for
its band.  A non-finite pixel stops the write before anything of it reaches the file.
"""
from __future__ import annotations

import os

import numpy as np

from ._arrays import all_finite


def tile_for(plan, path):
    """The EXR tile edge of a streamed output (one that divides the pass edge); None for
    other formats, which are written in bands of full rows."""
    if os.path.splitext(os.fspath(path))[1].lower() != ".exr":
        return None
    size = plan.passes[0].region[1] - plan.passes[0].region[0] if len(plan.passes) > 1 else 64
    return next((t for t in (64, 32, 16, 8) if size % t == 0), None)


class PassSink:
    """Takes ``(k, region, pixels)`` for pass ``k`` of a plan, in any order, and writes it
    into ``writer`` (an :class:`~defocus_cl.io.StreamWriter` with the tile of :func:`tile_for`)."""

    def __init__(self, path, width, tile, writer=None):
        self.path, self.width, self.tile, self.writer = os.fspath(path), width, tile, writer
        self.early, self.next = {}, 0
        self.band = None   # [(y0, y1), rows, passes still to come]

    def __call__(self, k, region, pixels):
        y0, y1, x0, x1 = region
        if not all_finite(pixels):
            bad = int(np.count_nonzero(~np.isfinite(pixels).all(axis=2)))
            raise FloatingPointError(f"{self.path}: {bad} non-finite output pixel(s) in rows {y0}:{y1}, "
                                     f"columns {x0}:{x1}; nothing was written")
        if self.tile:
            self.writer.write_region(y0, y1, x0, x1, pixels)
            return
        self.early[k] = (region, pixels)
        while self.next in self.early:
            self._rows(*self.early.pop(self.next))
            self.next += 1

    def _rows(self, region, pixels):
        y0, y1, x0, x1 = region
        if self.band is None or self.band[0] != (y0, y1):
            # the backend's precision; passes across the band (its first starts at x = 0)
            self.band = [(y0, y1), np.zeros((y1 - y0, self.width, 4), pixels.dtype), -(-self.width // (x1 - x0))]
        self.band[1][:, x0:x1] = pixels
        self.band[2] -= 1
        if self.band[2] == 0:
            self.writer.write_rows(self.band[1])
            self.band = None
