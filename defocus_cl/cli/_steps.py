"""The steps several commands share: load a scene, apply the camera flags, render, label,
write and summarise the output; the host memory check; the Dask cluster of a command.

Heavy modules (the renderer, ``io``, the backends) are imported inside the functions, so that
``defocus-cl --help`` starts quickly.
"""
from __future__ import annotations

import os
import sys
import time

from .._version import __version__
from ..options import RAY_MODELS, RENDER_KEYS
from ._base import PROG, CLIError
from ._flags import _pointed_focus, _settings, _squeezed


def _load(path, stream=False, args=None, frame=None, progress=None):
    from ..scenefile import load_scene
    return load_scene(path, stream=stream, nonfinite=getattr(args, "nonfinite", None), frame=frame, progress=progress,
                      rgbd=_rgbd_overrides(args))


def _rgbd_overrides(args):
    """The ``[rgbd]`` keys a command's flags override (``--highlights``, ``--no-fill``,
    ``--whole-edge-pixels``), or None."""
    out = {}
    if getattr(args, "highlights", False):
        out["highlights"] = True
    if getattr(args, "no_fill", False):
        out["fill"] = False
    if getattr(args, "whole_edge_pixels", False):
        out["split_edges"] = False
    return out or None


def _camera_for(scene, args, source, *, focus=None):
    """The scene with ``--focus``/``--f-number``/``--focus-tilt``/``--vignetting`` applied."""
    focus = getattr(args, "focus", None) if focus is None else focus
    fnum = getattr(args, "f_number", None)
    tilt, vig = getattr(args, "focus_tilt", None), getattr(args, "vignetting", None)
    if focus is None and fnum is None and tilt is None and vig is None:
        return scene
    if scene.camera is None:
        given = [n for n, v in (("--focus", focus), ("--f-number", fnum), ("--focus-tilt", tilt),
                                ("--vignetting", vig)) if v is not None]
        raise CLIError(f"{source}: {'/'.join(given)} need a camera, but the scene has none "
                       "(its layers give coc in pixels)")
    if tilt is not None or vig is not None:
        lens = {k: v for k, v in (("focus_tilt", tilt), ("vignetting", vig)) if v is not None}
        try:
            scene = scene.with_camera(scene.camera.with_lens(**lens))
        except ValueError as exc:
            raise CLIError(f"{source}: {exc}") from None
        if focus is None and fnum is None:
            return scene
    if scene.rgbd is None and all(lay.depth is None for lay in scene.input_layers):
        print(f"{PROG}: warning: {source}: every layer gives a coc, so --focus/--f-number change nothing",
              file=sys.stderr)
    cam = scene.camera
    if focus is not None:
        cam = cam.with_focus(focus)
    if fnum is not None:
        cam = cam.with_f_number(fnum)
    return scene.with_camera(cam)


def _backend(name):
    from ..backends.registry import get_backend
    return get_backend(name)


def _model_options(settings) -> dict:
    """The render options a command's settings give (model, aperture, boundary, samples; the
    aperture with its squeeze, when the settings give one)."""
    out = {k: settings[k] for k in RENDER_KEYS}
    if settings.get("squeeze") is not None:
        out["aperture"] = _squeezed(settings)
    return out


def _aperture_text(settings) -> str:
    """The settings' aperture as the summary and the sheet's title say it."""
    s = settings.get("squeeze")
    return str(settings["aperture"]) + (f", squeeze {s:g}" if s is not None else "")


#: what a command refused for its memory says to do instead
_STREAM_ADVICE = "`render --stream` renders a scene file of any size in about a band of rows"


def _require_host_memory(what, h, w, n, be, frames=1):
    """Refuse, before allocating, a render that cannot fit the host's memory."""
    from ..planner import memory
    memory.require_host_memory(what, h, w, n, be, frames=frames, advice=_STREAM_ADVICE)


def _fits_in_memory(args):
    """False (with a note) when ``render``'s frame would not fit the host's memory at once."""
    from ..planner import memory
    from ..scenefile import scene_size
    h, w, n = scene_size(args.scene)
    need, avail = memory.host_need(h, w, n, _backend(args.backend))
    if avail is None or need <= avail:
        return True
    gib = memory.format_gib
    print(f"{PROG}: note: {args.scene}: {w} x {h} px with {n} layer(s) needs about {gib(need)} of host memory "
          f"at once, {gib(avail)} is available: rendering with --stream (a band of rows at a time)",
          file=sys.stderr)
    return False


def _prepared(args, *, stream=False, progress=None):
    """``(scene, settings, backend)`` of a command on one SCENE file (``progress``: the scan
    of streamed layers)."""
    sf = _load(args.scene, stream=stream, args=args, progress=progress)
    return (_camera_for(sf.scene, args, args.scene, focus=_pointed_focus(sf.scene, args)),
            _settings(args, sf.defaults), _backend(args.backend))


def _render(scene, settings, backend, max_device_bytes=None, progress=None):
    from ..renderer import render
    t0 = time.perf_counter()
    out = render(scene, backend=backend, max_device_bytes=max_device_bytes, progress=progress,
                 **_model_options(settings))
    return out, time.perf_counter() - t0


def _attributes(scene, settings, backend, source):
    from ..scenefile import camera_attributes
    P = "defocus_cl:"
    attrs = {P + "version": __version__, P + "model": settings["model"], P + "aperture": str(settings["aperture"]),
             P + "boundary": settings["boundary"], P + "backend": f"{backend.name}: {backend.describe()}",
             P + "cocs": ",".join(f"{c:.6g}" for c in scene.cocs)}
    if settings["samples"] is not None and settings["model"] in RAY_MODELS:
        attrs[P + "samples"] = int(settings["samples"])
    if settings.get("squeeze") is not None:
        attrs[P + "squeeze"] = float(settings["squeeze"])
    if source:
        attrs[P + "scene"] = os.path.basename(source)
    attrs.update(camera_attributes(scene.camera))
    return attrs


def _check_output_flags(path, args):
    ext = os.path.splitext(path)[1].lower()
    if ext == ".exr" and getattr(args, "bits", None) is not None:
        raise CLIError(f"{path}: --bits applies to PNG/TIFF outputs; EXR is float (or --half)")
    if ext != ".exr" and getattr(args, "half", False):
        raise CLIError(f"{path}: --half applies to EXR outputs only")


def _write(path, image, attrs, args):
    from ..io import write_image
    _check_output_flags(path, args)
    return write_image(path, image, half=getattr(args, "half", False), bits=getattr(args, "bits", None),
                       attributes=attrs)


def _summary(settings, backend, scene, seconds, out):
    cocs = ", ".join(f"{c:.3g}" for c in scene.cocs)
    lines = [("model", f"{settings['model']} (aperture {_aperture_text(settings)}, boundary {settings['boundary']}"
                       + (f", {settings['samples']} samples" if settings["samples"] and settings["model"] in RAY_MODELS
                          else "") + ")"),
             ("backend", backend.name),
             ("device", backend.describe()),
             ("size", f"{scene.width} x {scene.height} px, {len(scene)} layers (coc {cocs} px)"),
             ("time", f"{seconds:.3f} s"),
             ("wrote", out)]
    for k, v in lines:
        print(f"{k:<8} {v}")


class _Cluster:
    """``with _Cluster(args) as client``: the command's Dask client; its dashboard on stderr."""

    def __init__(self, args):
        self.args, self.ctx = args, None

    def __enter__(self):
        from .. import distributed
        self.ctx = distributed.cluster(self.args.workers, self.args.scheduler)
        client = self.ctx.__enter__()
        link = distributed.dashboard(client)
        where = (f"{self.args.workers} local worker(s)" if self.args.workers else self.args.scheduler)
        print(f"{PROG}: dask cluster: {where}" + (f", dashboard {link}" if link else ""), file=sys.stderr)
        return client

    def __exit__(self, *exc):
        return self.ctx.__exit__(*exc)
