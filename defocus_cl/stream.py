"""File streaming: :func:`render_to_file` runs a render's plan pass by pass into an image file
(:class:`~defocus_cl.io.StreamWriter`), so the frame is never held whole."""
from __future__ import annotations

from ._sink import PassSink, tile_for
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
        tile = tile_for(p, path)
        sink = PassSink(path, W, tile)
        count = iter(range(len(p.passes)))

        with guard(), StreamWriter(path, H, W, 4, half=half, bits=bits, attributes=attributes, tile=tile) as writer:
            sink.writer = writer
            execute(p, sc, be, sink=lambda region, pixels: sink(next(count), region, pixels), progress=progress)
        return writer.path
    # a kernel that does not build under backend='auto': the whole file again on the next device
    return with_fallback(be, stream)
