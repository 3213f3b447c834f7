"""File streaming: :func:`render_to_file` runs a render's plan pass by pass into an image file
(:class:`~defocus_cl.io.StreamWriter`), so the frame is never held whole."""
from __future__ import annotations

import os

import numpy as np

from ._arrays import all_finite
from ._interrupt import guard
from .backends.registry import get_backend
from .planner import DEFAULT_MAX_PASS, plan as make_plan
from .renderer import execute, with_fallback
from .scene import as_scene

__all__ = ["render_to_file"]


def render_to_file(scene, path, *, half=False, bits=None, attributes=None, max_pass=None, progress=None,
                   client=None, **options):
    """Render ``scene`` into an image file pass by pass; the frame is never held whole.

    Takes :func:`render`'s options (``model``, ``aperture``, ``boundary``, ``backend``,
    ``samples``, ``max_device_bytes``) plus ``max_pass`` (:func:`defocus_cl.plan`) and
    :func:`defocus_cl.io.write_image`'s ``half``/``bits``/``attributes``.  EXR is written
    tiled, each pass as it is done; other formats by bands of full rows.  With
    :class:`~defocus_cl.FileLayer` layers the host holds, besides the plan, the passes'
    windows (each layer read by the tiles a pass needs: from the file when it is tiled, else
    from the tiled cache its scan made), and for a non-EXR output one band of full rows --
    whatever the frame's size.  The file appears only when every pixel is
    written (a failure leaves no partial file and an existing file untouched); a non-finite
    output pixel is an error, not a written value.  ``progress(done, total, what)`` as for
    :func:`defocus_cl.execute`.  Ctrl-C stops it and leaves no file (an existing one untouched).
    ``client``: a ``distributed.Client``; each pass then runs on one of its workers
    (:func:`defocus_cl.distributed.render_to_file`, the same image).

    Examples
    --------
    >>> import numpy as np, os, tempfile, defocus_cl as dc
    >>> sc = dc.Scene([dc.Layer(np.ones((40, 30, 4)), coc=3.0)])
    >>> path = dc.render_to_file(sc, os.path.join(tempfile.mkdtemp(), "out.exr"), max_pass=16)
    >>> dc.io.read_image(path).shape
    (40, 30, 4)
    """
    if client is not None:
        from .distributed import render_to_file as on_cluster
        return on_cluster(scene, path, client=client, half=half, bits=bits, attributes=attributes,
                          max_pass=max_pass, progress=progress, **options)
    from .io import StreamWriter  # OpenImageIO: imported when a file is written
    sc = as_scene(scene)
    be = get_backend(options.pop("backend", "auto"), context=options.pop("context", None),
                     queue=options.pop("queue", None))

    def stream(be):
        # passes bound the host memory of a stream: every model keeps the ray models' pass cap
        p = make_plan(sc, max_pass=DEFAULT_MAX_PASS if max_pass is None else max_pass, backend=be, **options)
        H, W = p.shape
        band = {"rows": None, "box": None, "left": 0}
        # EXR is written tiled, each pass as it comes (tiles that divide the pass edge);
        # other formats by bands of full rows
        size = p.passes[0].region[1] - p.passes[0].region[0] if len(p.passes) > 1 else 64
        tile = next((t for t in (64, 32, 16, 8) if size % t == 0), None)
        if os.path.splitext(os.fspath(path))[1].lower() != ".exr":
            tile = None

        def sink(region, pixels):
            y0, y1, x0, x1 = region
            if not all_finite(pixels):
                n = int(np.count_nonzero(~np.isfinite(pixels).all(axis=2)))
                raise FloatingPointError(f"{path}: {n} non-finite output pixel(s) in rows {y0}:{y1}, "
                                         f"columns {x0}:{x1}; nothing was written")
            if tile:
                writer.write_region(y0, y1, x0, x1, pixels)
                return
            if band["box"] != (y0, y1):
                band["rows"] = np.zeros((y1 - y0, W, 4), pixels.dtype)  # the backend's precision
                band["box"] = (y0, y1)
                band["left"] = -(-W // (x1 - x0))  # passes across the band (its first starts at x = 0)
            band["rows"][:, x0:x1] = pixels
            band["left"] -= 1
            if band["left"] == 0:
                writer.write_rows(band["rows"])
                band["rows"] = None

        with guard(), StreamWriter(path, H, W, 4, half=half, bits=bits, attributes=attributes, tile=tile) as writer:
            execute(p, sc, be, sink=sink, progress=progress)
        return writer.path
    # a kernel that does not build under backend='auto': the whole file again on the next device
    return with_fallback(be, stream)
