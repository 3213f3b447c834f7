"""``defocus-cl``: the command line (also ``python -m defocus_cl``).

Commands::

    defocus-cl demo    [-o defocus_demo.png] [--size 384x256] [--save-scene layers.exr] [render options]
    defocus-cl render  SCENE -o OUT [--focus D | --focus-at X,Y | --focus-layer NAME] [--f-number N] [render options]
                       [--half] [--bits B] [--stream [--workers N | --scheduler tcp://HOST:PORT]]
    defocus-cl render  photo.jpg --depth depth.exr [--depth-kind K] --focal-length M --f-number N
                       (--sensor-width M | --pixel-pitch M) [--focus-at X,Y] -o OUT
    defocus-cl sweep   SCENE --focus A:B:N -o frames/out.%04d.exr [--start 1] [--force] [render options]
    defocus-cl sweep   SCENE --frames 1001-1100 -o frames/out.%04d.exr [--workers N | --scheduler ADDR]
    defocus-cl compare SCENE -o sheet.png [--row Y] [--focus D] [--f-number N] [render options]
    defocus-cl fit     SCENE PHOTO [--region X0,Y0,X1,Y1] [--camera] [-o fitted.toml] [--residual R.exr]
    defocus-cl pack    SCENE -o layers.exr [--half]
    defocus-cl plan    SCENE [--max-device-mb MB] [render options]   (prints the plan, renders nothing)
    defocus-cl info
    defocus-cl bench   [--quick] [-o DIR] [--doc FILE]   (needs pip install 'defocus_cl[bench]')

Render options: ``--model --aperture --boundary --backend --samples --nonfinite``.
``SCENE`` is a ``.toml`` scene file or a layered ``.exr``.  Errors print one
line (``--debug`` shows the traceback) and exit 1; Ctrl-C exits 130, SIGTERM 143.
Every output is written to a temporary name and renamed into place.

To add a command, write ``_add_<name>(sub)`` registering a subparser with
``set_defaults(func=...)`` and list it in :data:`COMMANDS`.
"""
from __future__ import annotations

import argparse
import math
import os
import re
import sys
import time

from ._version import __version__
from .options import BACKENDS, BOUNDARIES, MODELS, RAY_MODELS, RENDER_DEFAULTS, RENDER_KEYS

PROG = "defocus-cl"
DEFAULTS = dict(RENDER_DEFAULTS)
#: the demo shows the border correction: its scene continues past the frame
DEMO_DEFAULTS = dict(RENDER_DEFAULTS, boundary="epc")


class CLIError(Exception):
    """A usage problem found after parsing; printed as one line."""


# ---------------------------------------------------------------------------
# shared helpers
# ---------------------------------------------------------------------------
def _render_options(p, *, focus=True, base=None):
    """``base``: the built-in defaults of a command without a scene file (the demo's)."""
    if base is None:
        g = p.add_argument_group("render options (each default: the scene file's [defaults], else the built-in)")
        where = "the scene file's [defaults], else "
        base = DEFAULTS
    else:
        g = p.add_argument_group("render options")
        where = ""
    g.add_argument("--model", choices=MODELS, help=f"defocus model (default: {where}{base['model']})")
    g.add_argument("--aperture", metavar="A",
                   help=f"disk | gaussian | polygon | polygon:N (default: {where}{base['aperture']})")
    g.add_argument("--boundary", choices=BOUNDARIES, help=f"frame boundary (default: {where}{base['boundary']})")
    g.add_argument("--backend", default="auto", choices=BACKENDS,
                   help="compute backend (default auto: OpenCL if a device exists)")
    _device_option(g)
    g.add_argument("--samples", type=_positive_int, metavar="S",
                   help=f"aperture samples of rpb/auto (default: {where}the model's own)")
    if focus:
        g.add_argument("--focus", type=_positive_float, metavar="D", help="refocus at D metres")
    g.add_argument("--f-number", type=_positive_float, metavar="N", help="change the f-number")
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                   help="show tracebacks on errors")


def _positive_float(s):
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {s!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {s!r}")
    return v


def _positive_int(s):
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {s!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {s!r}")
    return v


def _settings(args, file_defaults, base=DEFAULTS):
    """model/aperture/boundary/samples: command line, else scene file, else ``base``."""
    out = dict(base)
    out.update({k: v for k, v in (file_defaults or {}).items() if v is not None})
    for k in RENDER_KEYS:
        v = getattr(args, k, None)
        if v is not None:
            out[k] = v
    return out


def _nonfinite_option(p):
    p.add_argument("--nonfinite", choices=("raise", "zero"),
                   help="NaN/Inf colour where alpha > 0 in a layer: raise an error, or replace it with 0 "
                        "(default: the scene file's nonfinite keys, else raise)")


def _load(path, stream=False, args=None, frame=None, progress=None):
    from .scenefile import load_scene
    return load_scene(path, stream=stream, nonfinite=getattr(args, "nonfinite", None), frame=frame, progress=progress)


def _camera_for(scene, args, source, *, focus=None):
    """The scene with ``--focus``/``--f-number`` applied."""
    focus = getattr(args, "focus", None) if focus is None else focus
    fnum = getattr(args, "f_number", None)
    if focus is None and fnum is None:
        return scene
    if scene.camera is None:
        raise CLIError(f"{source}: --focus/--f-number need a camera, but the scene has none "
                       "(its layers give coc in pixels)")
    if scene.rgbd is None and all(lay.depth is None for lay in scene.input_layers):
        print(f"{PROG}: warning: {source}: every layer gives a coc, so --focus/--f-number change nothing",
              file=sys.stderr)
    cam = scene.camera
    if focus is not None:
        cam = cam.with_focus(focus)
    if fnum is not None:
        cam = cam.with_f_number(fnum)
    return scene.with_camera(cam)


def _device_option(p):
    p.add_argument("--device", metavar="DEV",
                   help="OpenCL device: P:D (platform:device, as 'defocus-cl info' lists them), or words of "
                        "its description, e.g. intel, 'pocl 3.1', nvidia (default: $DEFOCUS_CL_DEVICE, else "
                        "auto's choice)")


def _use_device(args):
    """``--device``: checked against the devices there are, then in force for the whole command
    (as ``$DEFOCUS_CL_DEVICE``, so that local Dask workers take it too)."""
    spec = getattr(args, "device", None)
    if spec is None:
        return
    from .backends import cl_devices
    try:
        cl_devices.select(spec)
    except ValueError as exc:
        raise CLIError(str(exc).replace(f"device={spec!r}", f"--device {spec!r}", 1)) from None
    except Exception as exc:  # no OpenCL at all
        raise CLIError(f"--device {spec}: no OpenCL platform ({exc})") from None
    if getattr(args, "backend", "auto") == "numpy":
        raise CLIError(f"--device {spec} names an OpenCL device, but --backend is numpy")
    os.environ[cl_devices.DEVICE_ENV] = spec


def _backend(name):
    from .backends.registry import get_backend
    return get_backend(name)


def _model_options(settings) -> dict:
    """The render options a command's settings give (model, aperture, boundary, samples)."""
    return {k: settings[k] for k in RENDER_KEYS}


def _budget_option(p):
    p.add_argument("--max-device-mb", type=_positive_float, metavar="MB",
                   help="device memory one pass may use; larger renders run tile by tile (same image)")


def _budget(args):
    mb = getattr(args, "max_device_mb", None)
    return None if mb is None else int(mb * 2**20)


def _gib(n):
    return f"{n / 2**30:.1f} GiB"


def _host_need(h, w, n, be, frames=1):
    """``(bytes an in-memory render needs, bytes available or None)``."""
    from .planner import memory
    return memory.host_frame_bytes(h, w, n, be.dtype.itemsize, frames=frames), memory.available_host_bytes()


def _require_host_memory(what, h, w, n, be, frames=1):
    """Refuse, before allocating, a render that cannot fit the host's memory."""
    need, avail = _host_need(h, w, n, be, frames)
    if avail is not None and need > avail:
        from .errors import HostMemoryError
        raise HostMemoryError(f"{what}: {w} x {h} px with {n} layer(s) needs about {_gib(need)} ({need} bytes) of "
                              f"host memory, {_gib(avail)} ({avail} bytes) is available; `render --stream` "
                              "renders a scene file of any size in about a band of rows")


def _fits_in_memory(args):
    """False (with a note) when ``render``'s frame would not fit the host's memory at once."""
    from .scenefile import frame_size
    h, w, n = frame_size(args.scene)
    need, avail = _host_need(h, w, n, _backend(args.backend))
    if avail is None or need <= avail:
        return True
    print(f"{PROG}: note: {args.scene}: {w} x {h} px with {n} layer(s) needs about {_gib(need)} of host memory "
          f"at once, {_gib(avail)} is available: rendering with --stream (a band of rows at a time)",
          file=sys.stderr)
    return False


def _prepared(args, *, stream=False, progress=None):
    """``(scene, settings, backend)`` of a command on one SCENE file (``progress``: the scan
    of streamed layers)."""
    sf = _load(args.scene, stream=stream, args=args, progress=progress)
    return (_camera_for(sf.scene, args, args.scene, focus=_pointed_focus(sf.scene, args)),
            _settings(args, sf.defaults), _backend(args.backend))


# ---------------------------------------------------------------------------
# focus where you point; photographs with depth maps
# ---------------------------------------------------------------------------
def _parse_xy(s):
    try:
        x, y = (int(v) for v in s.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a pixel X,Y such as 120,80, got {s!r}") from None
    return x, y


def _focus_at_options(p):
    g = p.add_argument_group("focus where you point")
    g.add_argument("--focus-at", type=_parse_xy, metavar="X,Y",
                   help="focus on the surface seen at pixel X,Y (the depth map's value, or the front-most layer "
                        "covering it)")
    g.add_argument("--focus-layer", metavar="NAME", help="focus on the layer called NAME")


def _pointed_focus(scene, args):
    """The focus distance ``--focus-at`` / ``--focus-layer`` point at (None: neither given)."""
    at, layer = getattr(args, "focus_at", None), getattr(args, "focus_layer", None)
    given = [n for n, v in (("--focus", getattr(args, "focus", None)), ("--focus-at", at),
                            ("--focus-layer", layer)) if v is not None]
    if len(given) > 1:
        raise CLIError(f"give one of {', '.join(given)}, not several")
    if at is None and layer is None:
        return None
    if scene.camera is None:
        raise CLIError(f"{' '.join(given)} needs a camera, but the scene has none (its layers give coc in pixels)")
    if at is not None:
        d = scene.depth_at(*at)
        if not math.isfinite(d):
            raise CLIError(f"--focus-at {at[0]},{at[1]}: the surface there is infinitely far; a thin lens cannot "
                           "focus at infinity here (give --focus D)")
        return d
    return scene.layer_depth(layer)


#: ``render --depth``'s options and the ``Scene.from_depth`` keywords they give
_RGBD_FLAGS = (("depth_kind", "kind"), ("depth_scale", "scale"), ("baseline", "baseline"),
               ("focal_px", "focal_px"), ("disparity_offset", "disparity_offset"), ("near", "near"),
               ("far", "far"), ("coc_tolerance", "coc_tolerance"))
_CAMERA_FLAGS = ("focal_length", "sensor_width", "pixel_pitch")


def _rgbd_options(p):
    g = p.add_argument_group("a photograph with a depth map (SCENE is then the photo: render photo.jpg --depth d.exr)")
    g.add_argument("--depth", metavar="FILE", help="the depth map of the photo SCENE (EXR Z, 16-bit PNG, ...)")
    g.add_argument("--depth-kind", choices=("metric", "disparity", "inverse"),
                   help="metric (metres x --depth-scale; default), disparity (pixels; needs --baseline and "
                        "--focal-px), inverse (relative inverse depth; needs --near and --far)")
    g.add_argument("--depth-scale", type=_positive_float, metavar="S", help="metres per stored unit (16-bit PNG "
                                                                           "in mm: 0.001)")
    g.add_argument("--baseline", type=_positive_float, metavar="M", help="stereo baseline, metres (disparity)")
    g.add_argument("--focal-px", type=_positive_float, metavar="PX", help="focal length in pixels (disparity)")
    g.add_argument("--disparity-offset", type=float, default=None, metavar="PX", help="added to every disparity")
    g.add_argument("--near", type=_positive_float, metavar="M", help="nearest depth, metres (inverse)")
    g.add_argument("--far", type=float, metavar="M", help="farthest depth, metres, or inf (inverse)")
    g.add_argument("--coc-tolerance", type=_positive_float, metavar="PX",
                   help="largest blur-radius error slicing may add, pixels (default 0.5)")
    g.add_argument("--no-fill", action="store_true", help="leave hidden background empty instead of filling it")
    g.add_argument("--highlights", action="store_true",
                   help="recover clipped highlights of an 8-bit photo before blurring (docs/rgbd.md)")
    g.add_argument("--focal-length", type=_positive_float, metavar="M", help="focal length, metres (0.05 is 50 mm)")
    g.add_argument("--sensor-width", type=_positive_float, metavar="M", help="sensor width, metres")
    g.add_argument("--pixel-pitch", type=_positive_float, metavar="M", help="pixel pitch, metres")


def _check_no_rgbd_flags(args):
    used = [f"--{a.replace('_', '-')}" for a, _ in _RGBD_FLAGS + tuple((c, c) for c in _CAMERA_FLAGS)
            if getattr(args, a, None) is not None]
    used += ["--no-fill"] if getattr(args, "no_fill", False) else []
    used += ["--highlights"] if getattr(args, "highlights", False) else []
    if used:
        raise CLIError(f"{', '.join(used)} apply to a photo with --depth FILE (or a scene file's [rgbd] table)")


def _is_rgbd_file(path):
    from .scenefile import is_rgbd
    return is_rgbd(path)


def _render_rgbd(args):
    from .camera import ThinLens
    from .scene import Scene
    if args.stream or _on_cluster(args):
        raise CLIError("--stream and --workers/--scheduler read layer files region by region; a photo with --depth "
                       "is sliced in memory")
    if args.focus_layer is not None:
        raise CLIError("--focus-layer names a layer of a scene file; a photo with --depth has none (use --focus-at)")
    if args.focal_length is None or args.f_number is None:
        raise CLIError(f"{args.scene}: a photo with --depth needs the camera: --focal-length M and --f-number N "
                       "(and --sensor-width M or --pixel-pitch M)")
    if args.focal_length >= 1.0:
        raise CLIError(f"--focal-length is in metres (50 mm is 0.05), got {args.focal_length:g}")
    if (args.sensor_width is None) == (args.pixel_pitch is None):
        raise CLIError("give exactly one of --sensor-width M or --pixel-pitch M")
    if args.focus is not None and args.focus_at is not None:
        raise CLIError("give one of --focus and --focus-at, not both")
    from .io import read_spec
    h, w, _, _ = read_spec(args.scene)
    pitch = args.pixel_pitch if args.pixel_pitch is not None else args.sensor_width / w
    focus_at = args.focus_at
    if args.focus is None and focus_at is None:
        focus_at = (w // 2, h // 2)
        print(f"{PROG}: note: no --focus or --focus-at: focusing on the centre pixel {focus_at[0]},{focus_at[1]}",
              file=sys.stderr)
    try:
        cam = ThinLens(focal_length=args.focal_length, f_number=args.f_number,
                       focus_distance=args.focus if args.focus is not None else max(1.0, 2 * args.focal_length),
                       pixel_pitch=pitch)
    except ValueError as exc:
        raise CLIError(f"camera: {exc}") from None
    kw = {k: getattr(args, a) for a, k in _RGBD_FLAGS if getattr(args, a) is not None}
    settings = _settings(args, None)
    be = _backend(args.backend)
    with WorkBar("render", force=_forced(args)) as bar:
        bar.note("slicing the depth map")
        scene = Scene.from_depth(args.scene, args.depth, camera=cam, focus_at=focus_at, fill=not args.no_fill,
                                 highlights=args.highlights, nonfinite=args.nonfinite or "raise", progress=bar, **kw)
        attrs = _attributes(scene, settings, be, args.scene)
        attrs["defocus_cl:depth"] = os.path.basename(args.depth)
        attrs["defocus_cl:slices"] = len(scene)
        out, secs = _render(scene, settings, be, max_device_bytes=_budget(args), progress=bar)
        bar.note(f"writing {args.output}")
        _write(args.output, out, attrs, args)
    _summary(settings, be, scene, secs, args.output)
    print(f"{'slices':<8} {len(scene)} (coc_tolerance {scene.rgbd.coc_tolerance:g} px, focus "
          f"{scene.camera.focus_distance:.4g} m)")
    return 0


def _render(scene, settings, backend, max_device_bytes=None, progress=None):
    from .renderer import render
    t0 = time.perf_counter()
    out = render(scene, backend=backend, max_device_bytes=max_device_bytes, progress=progress,
                 **_model_options(settings))
    return out, time.perf_counter() - t0


def _attributes(scene, settings, backend, source):
    from .scenefile import camera_attributes
    P = "defocus_cl:"
    attrs = {P + "version": __version__, P + "model": settings["model"], P + "aperture": str(settings["aperture"]),
             P + "boundary": settings["boundary"], P + "backend": f"{backend.name}: {backend.describe()}",
             P + "cocs": ",".join(f"{c:.6g}" for c in scene.cocs)}
    if settings["samples"] is not None and settings["model"] in RAY_MODELS:
        attrs[P + "samples"] = int(settings["samples"])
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
    from .io import write_image
    _check_output_flags(path, args)
    return write_image(path, image, half=getattr(args, "half", False), bits=getattr(args, "bits", None),
                       attributes=attrs)


def _summary(settings, backend, scene, seconds, out):
    cocs = ", ".join(f"{c:.3g}" for c in scene.cocs)
    lines = [("model", f"{settings['model']} (aperture {settings['aperture']}, boundary {settings['boundary']}"
                       + (f", {settings['samples']} samples" if settings["samples"] and settings["model"] in RAY_MODELS
                          else "") + ")"),
             ("backend", backend.name),
             ("device", backend.describe()),
             ("size", f"{scene.width} x {scene.height} px, {len(scene)} layers (coc {cocs} px)"),
             ("time", f"{seconds:.3f} s"),
             ("wrote", out)]
    for k, v in lines:
        print(f"{k:<8} {v}")


def _output_option(p, default=None, help="output file (.exr, .png, .tif)"):
    p.add_argument("-o", "--output", required=default is None, default=default, metavar="OUT", help=help)


def _cluster_options(p, what):
    g = p.add_argument_group("Dask cluster (pip install 'defocus_cl[distributed]'; docs/distributed.md)")
    x = g.add_mutually_exclusive_group()
    x.add_argument("--workers", type=_positive_int, metavar="N",
                   help=f"render {what} on N local worker processes (an embedded Dask LocalCluster)")
    x.add_argument("--scheduler", metavar="ADDR",
                   help=f"render {what} on the workers of a running Dask scheduler, e.g. tcp://host:8786 "
                        "(inputs and outputs on storage every worker sees)")


def _on_cluster(args):
    return getattr(args, "workers", None) is not None or getattr(args, "scheduler", None) is not None


class _Cluster:
    """``with _Cluster(args) as client``: the command's Dask client; its dashboard on stderr."""

    def __init__(self, args):
        self.args, self.ctx = args, None

    def __enter__(self):
        from . import distributed
        self.ctx = distributed.cluster(self.args.workers, self.args.scheduler)
        client = self.ctx.__enter__()
        link = distributed.dashboard(client)
        where = (f"{self.args.workers} local worker(s)" if self.args.workers else self.args.scheduler)
        print(f"{PROG}: dask cluster: {where}" + (f", dashboard {link}" if link else ""), file=sys.stderr)
        return client

    def __exit__(self, *exc):
        return self.ctx.__exit__(*exc)


# ---------------------------------------------------------------------------
# demo
# ---------------------------------------------------------------------------
def _parse_size(s):
    try:
        w, h = (int(v) for v in s.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 384x256, got {s!r}") from None
    if w < 8 or h < 8 or w > 16384 or h > 16384:
        raise argparse.ArgumentTypeError(f"size must be between 8x8 and 16384x16384, got {s!r}")
    return w, h


def _add_demo(sub):
    p = sub.add_parser("demo", help="render the built-in layered scene (no input files)",
                       description="Render the built-in 3-layer scene (brick wall with lights at 10 m, a ball "
                                   "in focus at 2 m, a leafy branch at 1.2 m) through an 85 mm f/1.4 lens.")
    _output_option(p, "defocus_demo.png", "output image (default defocus_demo.png)")
    p.add_argument("--size", type=_parse_size, default=None, metavar="WxH", help="image size (default 384x256)")
    p.add_argument("--save-scene", metavar="EXR", help="also write the demo's layers as a layered EXR")
    _render_options(p, base=DEMO_DEFAULTS)
    p.add_argument("--half", action="store_true", help="write a half-float EXR")
    p.add_argument("--bits", type=int, choices=[8, 16, 32], help="PNG/TIFF bit depth")
    _progress_option(p)
    p.set_defaults(func=cmd_demo)


def cmd_demo(args):
    from .demo import DEMO_SIZE, demo_scene
    w, h = args.size or DEMO_SIZE
    settings = _settings(args, None, DEMO_DEFAULTS)
    _require_host_memory(f"demo --size {w}x{h}", h, w, 3, _backend(args.backend))
    with WorkBar("demo", force=_forced(args)) as bar:
        bar.note(f"building the {w} x {h} scene")
        scene = _camera_for(demo_scene(w, h), args, "demo")
        if args.save_scene:
            bar.note(f"writing {args.save_scene}")
            from .scenefile import save_layered_exr
            save_layered_exr(args.save_scene, scene, defaults=settings)
        be = _backend(args.backend)
        out, secs = _render(scene, settings, be, progress=bar)
        bar.note(f"writing {args.output}")
        _write(args.output, out, _attributes(scene, settings, be, "demo"), args)
    _summary(settings, be, scene, secs, args.output)
    if args.save_scene:
        print(f"{'scene':<8} {args.save_scene}")
    return 0


# ---------------------------------------------------------------------------
# render
# ---------------------------------------------------------------------------
def _add_render(sub):
    p = sub.add_parser("render", help="render a scene file to an image",
                       description="Render SCENE (.toml or layered .exr) to OUT (.exr float, .png/.tif sRGB).")
    p.add_argument("scene", metavar="SCENE", help="scene file (.toml, layered .exr or deep .exr)")
    _output_option(p)
    _render_options(p)
    p.add_argument("--half", action="store_true", help="write a half-float EXR (fails if a value exceeds 65504)")
    p.add_argument("--bits", type=int, choices=[8, 16, 32], help="PNG (8, 16) / TIFF (8, 16, 32) bit depth")
    p.add_argument("--stream", action="store_true",
                   help="read the layer images a region at a time and write OUT pass by pass: host memory "
                        "stays about a band of rows, however large the frame")
    _budget_option(p)
    _nonfinite_option(p)
    _progress_option(p)
    _cluster_options(p, "the passes of a --stream render (implies --stream)")
    _focus_at_options(p)
    _rgbd_options(p)
    p.set_defaults(func=cmd_render)


def _close_file_layers(scene):
    """Close a streamed scene's file layers: their tiled caches go now, not at exit."""
    from .scene import FileLayer
    for lay in scene.input_layers:
        if isinstance(lay, FileLayer):
            lay.close()


def cmd_render(args):
    if getattr(args, "depth", None) is not None:
        return _render_rgbd(args)
    _check_no_rgbd_flags(args)
    if _is_rgbd_file(args.scene):
        if args.stream or _on_cluster(args):
            raise CLIError(f"{args.scene}: --stream and --workers/--scheduler read layer files region by region; "
                           "an [rgbd] photo is sliced in memory")
        stream = False
    else:
        stream = _on_cluster(args) or args.stream or not _fits_in_memory(args)  # from the headers, before any pixel
    with WorkBar("render", force=_forced(args)) as bar:
        # streamed layers are scanned (validated, cached) as they load: the bar shows it
        scene, settings, be = _prepared(args, stream=stream, progress=bar if stream else None)
        attrs = _attributes(scene, settings, be, args.scene)
        if _on_cluster(args):
            from .distributed import render_to_file
            _check_output_flags(args.output, args)
            try:
                with _Cluster(args) as client:
                    t0 = time.perf_counter()
                    render_to_file(scene, args.output, client=client, backend=args.backend,
                                   max_device_bytes=_budget(args), half=args.half, bits=args.bits, attributes=attrs,
                                   progress=bar, **_model_options(settings))
                    secs = time.perf_counter() - t0
            finally:
                _close_file_layers(scene)
        elif stream:
            from .stream import render_to_file
            _check_output_flags(args.output, args)
            t0 = time.perf_counter()
            try:
                render_to_file(scene, args.output, backend=be, max_device_bytes=_budget(args), half=args.half,
                               bits=args.bits, attributes=attrs, progress=bar, **_model_options(settings))
            finally:
                _close_file_layers(scene)
            secs = time.perf_counter() - t0
        else:
            out, secs = _render(scene, settings, be, max_device_bytes=_budget(args), progress=bar)
            bar.note(f"writing {args.output}")
            _write(args.output, out, attrs, args)
    _summary(settings, be, scene, secs, args.output)
    return 0


# ---------------------------------------------------------------------------
# sweep
# ---------------------------------------------------------------------------
def parse_range(s):
    """``"A:B:N"`` -> N focus distances from A to B metres (inclusive)."""
    parts = s.split(":")
    if len(parts) != 3:
        raise CLIError(f"--focus {s!r}: expected A:B:N (from A to B metres in N frames), e.g. 1.5:6:24")
    try:
        a, b = float(parts[0]), float(parts[1])
        n = int(parts[2])
    except ValueError:
        raise CLIError(f"--focus {s!r}: A and B must be numbers (metres) and N an integer") from None
    if not (math.isfinite(a) and math.isfinite(b)) or a <= 0 or b <= 0:
        raise CLIError(f"--focus {s!r}: focus distances must be finite and > 0 metres")
    if n < 1:
        raise CLIError(f"--focus {s!r}: N must be >= 1 frames, got {n}")
    if n == 1:
        return [a]
    return [a + (b - a) * i / (n - 1) for i in range(n)]


_FRAME_FIELD = re.compile(r"%[-+ #0]*\d*[diu]")


def frame_path(pattern, number):
    """``pattern`` (one printf integer field such as ``%04d``) filled with ``number``."""
    rest = pattern.replace("%%", "")
    if len(_FRAME_FIELD.findall(rest)) != 1 or rest.count("%") != 1:
        raise CLIError(f"-o {pattern!r}: needs one frame-number field such as %04d (e.g. frames/out.%04d.exr)")
    return pattern % number


def parse_frames(s):
    """``"A-B"`` (or ``"A"``) -> the frame numbers A to B (inclusive)."""
    m = re.fullmatch(r"\s*(-?\d+)\s*(?:-\s*(-?\d+)\s*)?", s)
    if not m:
        raise argparse.ArgumentTypeError(f"expected frames A-B such as 1001-1100, got {s!r}")
    a = int(m.group(1))
    b = a if m.group(2) is None else int(m.group(2))
    if b < a:
        raise argparse.ArgumentTypeError(f"frames {s!r}: the last frame {b} is before the first {a}")
    return list(range(a, b + 1))


class Progress:
    """A plain-text progress bar on stderr (redrawn in place on a terminal)."""

    def __init__(self, total, stream=None, width=24):
        self.total, self.width = total, width
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self.rendered = 0
        self._len = 0

    def update(self, done, note="", rendered=False):
        self.rendered += bool(rendered)
        k = int(round(self.width * done / max(self.total, 1)))
        bar = "#" * k + "-" * (self.width - k)
        elapsed = time.perf_counter() - self.t0
        rate = f"  {elapsed / self.rendered:.2f} s/frame" if self.rendered else ""
        left = self.total - done
        eta = f"  ETA {elapsed / self.rendered * left:.0f} s" if self.rendered and left else ""
        line = f"sweep [{bar}] {done}/{self.total}  {note}{rate}{eta}"
        if self.tty:
            self.stream.write("\r" + line.ljust(self._len))
            self._len = len(line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self):
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


#: ``DEFOCUS_CL_PROGRESS=1`` forces the work bar where stderr is not a terminal (one final
#: line), ``=0`` turns it off; ``--progress`` / ``--no-progress`` say the same per command
PROGRESS_ENV = "DEFOCUS_CL_PROGRESS"


def _progress_option(p):
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar on stderr (default: on a terminal, for work that runs over a second; "
                        f"{PROGRESS_ENV}=1/0 says the same)")


def _forced(args):
    flag = getattr(args, "progress", None)
    if flag is not None:
        return flag
    env = os.environ.get(PROGRESS_ENV, "").strip().lower()
    return {"1": True, "true": True, "yes": True, "0": False, "false": False, "no": False}.get(env)


class WorkBar:
    """The progress of a command's renders on stderr; the bar itself is the API's
    ``progress(done, total, what)`` callback (:func:`defocus_cl.render`).

    On a terminal it appears once the work has run ``delay`` seconds (quick work prints
    nothing), is redrawn in place, and its elapsed time is refreshed while one long step
    runs.  Anywhere else (a log file, a pipe) it draws nothing; forced (``force=True``), it
    writes one final line.  ``force=False`` turns it off."""

    def __init__(self, label, *, stream=None, force=None, delay=1.0, width=24):
        import threading
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.label, self.width, self.delay = label, width, delay
        self.enabled = self.tty if force is None else bool(force)
        self.t0 = time.perf_counter()
        self.frac, self.count, self.what = 0.0, "", ""
        self.shown = False
        self._len, self._drawn = 0, 0.0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._ticker = None
        if self.enabled and self.tty:
            self._ticker = threading.Thread(target=self._tick, name="defocus-cl progress", daemon=True)
            self._ticker.start()

    def __call__(self, done, total, what=""):
        self._set(done / total if total else 0.0, f"{done}/{total} steps", what)

    def part(self, i, n, what):
        """The callback for part ``i`` (from 0) of ``n`` renders (``compare``: one per model)."""
        def progress(done, total, _what=""):
            self._set((i + (done / total if total else 0.0)) / n, f"{i + 1}/{n} renders", what)
        progress(0, 1)
        return progress

    def note(self, what):
        """Say what runs now (a step that reports no progress of its own)."""
        self._set(self.frac, self.count, what)

    def _set(self, frac, count, what):
        with self._lock:
            self.frac, self.count, self.what = min(max(frac, 0.0), 1.0), count, what
        self._draw()

    def line(self):
        k = int(round(self.width * self.frac))
        parts = [f"{self.label} [{'#' * k}{'-' * (self.width - k)}]", self.count, self.what,
                 f"{time.perf_counter() - self.t0:.1f} s"]
        return "  ".join(p for p in parts if p)

    def _draw(self, final=False):
        if not (self.enabled and self.tty):
            return
        now = time.perf_counter()
        if not final and (now - self.t0 < self.delay or now - self._drawn < 0.1):
            return  # quick work shows nothing; a redraw at most every 0.1 s
        with self._lock:
            self._drawn = now
            line = self.line()
            self.stream.write("\r" + line.ljust(self._len))
            self._len = len(line)
            self.shown = True
            self.stream.flush()

    def _tick(self):
        while not self._stop.wait(0.25):
            self._draw()

    def close(self):
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join()
        if not self.enabled:
            return
        if self.tty:
            if self.shown:
                self._draw(final=True)
                self.stream.write("\n")
        else:
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _add_sweep(sub):
    p = sub.add_parser("sweep", help="render a focus pull as numbered frames (resumable)",
                       description="Render SCENE refocused from A to B metres in N frames. Frames that already "
                                   "exist are skipped, so an interrupted sweep resumes where it stopped.")
    p.add_argument("scene", metavar="SCENE")
    p.add_argument("--focus", metavar="A:B:N", help="focus from A to B metres in N frames")
    p.add_argument("--frames", metavar="A-B", type=parse_frames,
                   help="frames A to B of a sequence (the scene file's %%04d images and [[camera.keys]]); "
                        "the outputs are numbered by frame; with --focus, N must be the number of frames")
    _output_option(p, help="frame pattern with a number field, e.g. frames/out.%%04d.exr")
    p.add_argument("--start", type=int, default=1, help="number of the first frame without --frames (default 1)")
    p.add_argument("--force", action="store_true", help="re-render frames that already exist")
    _render_options(p, focus=False)
    p.add_argument("--half", action="store_true", help="write half-float EXR frames")
    p.add_argument("--bits", type=int, choices=[8, 16, 32], help="PNG/TIFF bit depth")
    _nonfinite_option(p)
    _cluster_options(p, "the frames")
    p.set_defaults(func=cmd_sweep)


def _check_existing(path, focus):
    """True if ``path`` is a finished frame of this sweep (EXR headers are checked)."""
    if not os.path.exists(path):
        return False
    if os.path.splitext(path)[1].lower() == ".exr":
        from .io import read_header
        import numpy as np
        try:
            hdr = read_header(path)
        except Exception as exc:
            raise CLIError(f"{path}: exists but cannot be read ({exc}); remove it or pass --force") from None
        got = hdr.get("defocus_cl:focus_distance")
        if got is not None and focus is not None and float(np.float32(got)) != float(np.float32(focus)):
            raise CLIError(f"{path}: exists but was rendered at focus {got:g} m, not {focus:g} m; "
                           "remove it or pass --force")
    return True


def cmd_sweep(args):
    numbers = args.frames
    if args.focus is None and numbers is None:
        raise CLIError("sweep needs --focus A:B:N (a focus pull) and/or --frames A-B (a sequence)")
    focuses = parse_range(args.focus) if args.focus is not None else [None] * len(numbers)
    if numbers is not None and len(focuses) != len(numbers):
        raise CLIError(f"--focus {args.focus} gives {len(focuses)} frame(s) but --frames gives {len(numbers)}")
    numbers = numbers or [args.start + i for i in range(len(focuses))]
    frames = args.frames or [None] * len(numbers)
    paths = [frame_path(args.output, k) for k in numbers]
    from .scenefile import check_frames, frame_camera
    # every frame's images and sizes from their headers: a missing frame fails before any render
    h, w, n = check_frames(args.scene, args.frames or [None])
    cluster = _on_cluster(args)
    if not cluster:
        _require_host_memory(f"sweep {args.scene}", h, w, n, _backend(args.backend))
    elif args.workers:  # N local workers hold a frame each (a --scheduler's workers are elsewhere)
        _require_host_memory(f"sweep {args.scene} --workers {args.workers}", h, w, n, _backend(args.backend),
                             frames=args.workers)
    cameras = [frame_camera(args.scene, f) for f in (args.frames or [None])]
    if args.focus is not None and cameras[0] is None:
        raise CLIError(f"{args.scene}: a focus sweep needs a camera, but the scene has none")
    if args.f_number is not None and cameras[0] is None:
        raise CLIError(f"{args.scene}: --f-number needs a camera, but the scene has none (its layers give coc "
                       "in pixels)")
    # the focus each frame is rendered at (None: no camera), what an existing frame must match
    wanted = [fo if fo is not None else (None if cam is None else cam.focus_distance)
              for fo, cam in zip(focuses, cameras * (len(focuses) if len(cameras) == 1 else 1))]
    directory = os.path.dirname(os.path.abspath(paths[0]))
    os.makedirs(directory, exist_ok=True)
    # check every existing frame first: a mismatch fails before anything is rendered
    exists = [False if args.force else _check_existing(p, f) for p, f in zip(paths, wanted)]
    prog = Progress(len(paths))
    skipped = sum(exists)
    try:
        if cluster:
            _sweep_on_cluster(args, paths, frames, focuses, exists, prog)
        else:
            _sweep_here(args, paths, frames, focuses, exists, prog)
    finally:
        prog.close()
    done = len(paths) - skipped
    print(f"sweep: {done} frame(s) rendered, {skipped} existing skipped: {paths[0]} .. {paths[-1]}")
    return 0


def _sweep_here(args, paths, frames, focuses, exists, prog):
    be, sf = None, None
    for i, (frame, focus, path) in enumerate(zip(frames, focuses, paths)):
        what = f"focus {focus:.4g} m" if focus is not None else f"frame {frame}"
        if exists[i] and os.path.exists(path):
            prog.update(i + 1, f"{what} (exists, skipped)")
            continue
        if sf is None or frame is not None:
            sf = _load(args.scene, args=args, frame=frame)
            settings = _settings(args, sf.defaults)
        scene = _camera_for(sf.scene, args, args.scene, focus=focus)
        if be is None:
            be = _backend(args.backend)
        out, _ = _render(scene, settings, be)
        _write(path, out, _attributes(scene, settings, be, args.scene), args)
        prog.update(i + 1, what, rendered=True)


def _frame_attributes(settings, source, scene, backend):
    """A sweep frame's header, made on the worker that rendered it."""
    return _attributes(scene, settings, backend, source)


def _sweep_on_cluster(args, paths, frames, focuses, exists, prog):
    import functools
    from . import distributed
    from .scenefile import file_defaults
    settings = _settings(args, file_defaults(args.scene, frames[0]))
    todo = [i for i in range(len(paths)) if not (exists[i] and os.path.exists(paths[i]))]
    base = 0
    for i in range(len(paths)):
        if i not in todo:
            base += 1
            prog.update(base, f"{paths[i]} (exists, skipped)")
    _check_output_flags(paths[0], args)
    with _Cluster(args) as client:
        prog.t0 = time.perf_counter()  # the rate is the frames', not the cluster's start-up
        distributed.sweep(args.scene, [paths[i] for i in todo], frames=[frames[i] for i in todo],
                          focus=[focuses[i] for i in todo], f_number=[args.f_number] * len(todo), client=client,
                          backend=args.backend, nonfinite=args.nonfinite, half=args.half, bits=args.bits,
                          attributes=functools.partial(_frame_attributes, settings, args.scene),
                          progress=lambda done, total, what: done and prog.update(base + done, "on the cluster",
                                                                                 rendered=True),
                          **_model_options(settings))


# ---------------------------------------------------------------------------
# compare
# ---------------------------------------------------------------------------
#: the panels of ``compare``: (label, model, boundary); the reference, rpb, comes last
COMPARE = (("in focus", None, None), ("convolve", "convolve", "zero"), ("mcb", "mcb", "zero"),
           ("coombs", "coombs", "zero"), ("coombs epc", "coombs", "epc"), ("auto", "auto", "zero"),
           ("rpb", "rpb", "zero"))


def _add_compare(sub):
    p = sub.add_parser("compare", help="every model side by side, with intensity profiles",
                       description="Render SCENE with every model and write one labelled contact sheet with a "
                                   "one-row intensity profile under each image (rpb, the ray-traced reference, "
                                   "dashed in every profile).")
    p.add_argument("scene", metavar="SCENE")
    _output_option(p, help="sheet image (.png, .tif or .exr)")
    p.add_argument("--row", type=int, help="image row of the profiles (default: the middle)")
    p.add_argument("--aperture", metavar="A", help="aperture (default: the scene file's [defaults], else disk)")
    p.add_argument("--backend", default="auto", choices=BACKENDS)
    _device_option(p)
    p.add_argument("--samples", type=_positive_int, metavar="S", help="aperture samples of rpb and auto")
    p.add_argument("--focus", type=_positive_float, metavar="D", help="refocus at D metres")
    p.add_argument("--f-number", type=_positive_float, metavar="N", help="change the f-number")
    p.add_argument("--no-matplotlib", action="store_true", help="draw with NumPy even if matplotlib is installed")
    _nonfinite_option(p)
    _progress_option(p)
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS)
    p.set_defaults(func=cmd_compare)


def cmd_compare(args):
    from . import _sheet
    from .scenefile import frame_size
    h, w, n = frame_size(args.scene)
    _require_host_memory(f"compare {args.scene}", h, w, n, _backend(args.backend), frames=len(COMPARE))
    scene, settings, be = _prepared(args)
    row = scene.height // 2 if args.row is None else args.row
    if not 0 <= row < scene.height:
        raise CLIError(f"--row {row}: must be within 0..{scene.height - 1} for {args.scene}")
    panels, times = [], []
    renders = [c for c in COMPARE if c[1] is not None]
    with WorkBar("compare", force=_forced(args)) as bar:
        for label, model, boundary in COMPARE:
            if model is None:
                panels.append((label, scene.composite()))
                continue
            s = dict(settings, model=model, boundary=boundary)
            out, secs = _render(scene, s, be, progress=bar.part(len(times), len(renders), label))
            times.append(f"{label} {secs:.2f}s")
            if model in RAY_MODELS and settings["samples"]:
                label = f"{label} {settings['samples']} samples"
            panels.append((label, out))
        bar.note("drawing the sheet")
        cam = scene.camera
        title = os.path.basename(args.scene)
        if cam is not None:
            title += (f"  f={cam.focal_length * 1000:g}mm f/{cam.f_number:g} focus {cam.focus_distance:g}m")
        title += f"  aperture {settings['aperture']}  backend {be.name}"
        sheet = _sheet.draw(panels, row, title=title, reference=len(panels) - 1,
                            use_matplotlib=False if args.no_matplotlib else None)
        from .io import srgb_to_linear, write_image
        write_image(args.output, srgb_to_linear(sheet), attributes={"defocus_cl:version": __version__})
    print(f"compare: {len(panels)} panels, profiles of row {row}, {'; '.join(times)}")
    print(f"{'wrote':<8} {args.output}")
    return 0


# ---------------------------------------------------------------------------
# pack
# ---------------------------------------------------------------------------
def _add_pack(sub):
    p = sub.add_parser("pack", help="write a scene as one layered EXR",
                       description="Write SCENE as a multi-part EXR: one part per layer with its "
                                   "defocus_cl:depth or defocus_cl:coc, the camera and the defaults; "
                                   "readable as a SCENE by every command.")
    p.add_argument("scene", metavar="SCENE")
    _output_option(p, help="layered .exr")
    p.add_argument("--half", action="store_true", help="half-float parts")
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS)
    p.set_defaults(func=cmd_pack)


def cmd_pack(args):
    from .scenefile import save_layered_exr
    sf = _load(args.scene)
    save_layered_exr(args.output, sf.scene, defaults=sf.defaults, half=args.half)
    print(f"pack: {len(sf.scene.input_layers)} layer(s) -> {args.output}")
    return 0


# ---------------------------------------------------------------------------
# plan
# ---------------------------------------------------------------------------
def _add_plan(sub):
    p = sub.add_parser("plan", help="print what a render would run where, and its memory",
                       description="Print the plan of rendering SCENE (dc.plan): per pass, per layer, "
                                   "the operation, its region, kernel path and bytes; auto's tiles per "
                                   "model; the peak device memory. Renders nothing.")
    p.add_argument("scene", metavar="SCENE", help="scene file (.toml, layered .exr or deep .exr)")
    _render_options(p)
    _budget_option(p)
    _nonfinite_option(p)
    _focus_at_options(p)
    p.set_defaults(func=cmd_plan)


def cmd_plan(args):
    from .planner import plan
    scene, settings, be = _prepared(args)
    print(plan(scene, max_device_bytes=_budget(args), backend=be, **_model_options(settings)))
    if scene.rgbd is not None:
        print(f"rgbd: {len(scene)} slices from the depth map (coc_tolerance {scene.rgbd.coc_tolerance:g} px)")
    return 0


# ---------------------------------------------------------------------------
# info
# ---------------------------------------------------------------------------
def _add_info(sub):
    p = sub.add_parser("info", help="OpenCL platforms and devices, whether the kernels build there, what 'auto' "
                                    "picks, versions")
    p.add_argument("--no-check", action="store_true",
                   help="do not build the kernels on each device (the check runs in a child process, once "
                        "per device and driver: later runs read its verdict)")
    _device_option(p)
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS)
    p.set_defaults(func=cmd_info)


def _version(mod):
    try:
        from importlib.metadata import version
        return version(mod)
    except Exception:
        return None


def _print_devices(cl, platforms, check=True):
    """Every platform and device, ``auto``'s order, and whether the kernels build there."""
    from .backends import cl_devices
    from .backends.cl_runtime import kernel_files, kernel_source
    found = cl_devices.devices(cl)
    order = {d.key: i for i, d in enumerate(cl_devices.auto_order(found))}
    programs = [(f, kernel_source(f), ()) for f in kernel_files()]
    print("OpenCL platforms (P:D is what --device, device= and PYOPENCL_CTX take):")
    for i, pf in enumerate(platforms):
        print(f"  [{i}] {pf.name.strip()}  ({pf.version.strip()})")
        try:
            devices = pf.get_devices()
        except cl.Error as exc:
            print(f"      no devices ({exc})")
            continue
        for j, d in enumerate(devices):
            info = next(x for x in found if (x.platform_index, x.device_index) == (i, j))
            kind = cl.device_type.to_string(d.type)
            print(f"      {i}:{j} {d.name.strip()}  [{kind}] {d.max_compute_units} compute units, "
                  f"{d.global_mem_size / 2**30:.1f} GiB, max alloc {d.max_mem_alloc_size / 2**30:.1f} GiB, "
                  f"max work-group {d.max_work_group_size}, {d.version.strip()}, driver {d.driver_version.strip()}")
            rank = f"auto's choice #{order[info.key] + 1}" if info.key in order else "not in auto's order"
            if not check:
                print(f"          {rank}; kernels not checked (--no-check)")
                continue
            reasons = cl_devices.build_verdicts(info, programs)
            bad = [(f, r) for (f, _, _), r in zip(programs, reasons) if r is not None]
            if bad:
                print(f"          {rank}; kernels DO NOT BUILD: " + "; ".join(
                    f"{f}: {r.strip().splitlines()[0][:160]}" for f, r in bad))
            else:
                print(f"          {rank}; kernels build ({len(programs)} programs, default options)")


def cmd_info(args):
    import platform
    import numpy as np
    print(f"defocus_cl {__version__}  (python {platform.python_version()}, numpy {np.__version__})")
    try:
        import OpenImageIO as oiio
        fmts = oiio.get_string_attribute("format_list").split(",")
        want = [f for f in ("openexr", "png", "tiff", "jpeg") if f in fmts]
        print(f"OpenImageIO {oiio.__version__}  (formats used here: {', '.join(want)})")
    except ImportError:
        print("OpenImageIO: not installed (pip install OpenImageIO): image files cannot be read or written")
    try:
        from .backends.cl_devices import import_cl
        cl = import_cl()
    except ImportError:
        print("pyopencl: not installed (pip install 'pyopencl[pocl]')")
        cl = None
    if cl is not None:
        print(f"pyopencl {cl.VERSION_TEXT}")
        if os.environ.get("PYOPENCL_CTX") is not None:
            print(f"PYOPENCL_CTX={os.environ['PYOPENCL_CTX']!r}")
        try:
            platforms = cl.get_platforms()
        except cl.Error as exc:
            platforms = []
            print(f"OpenCL platforms: none ({exc}); install PoCL (pip install 'pyopencl[pocl]') or a GPU driver")
        if platforms:
            _print_devices(cl, platforms, check=not args.no_check)
    from .backends.registry import available_backends, get_backend
    print(f"backends available: {', '.join(available_backends())}")
    try:
        be = get_backend("auto", quiet=True)
        print(f"backend 'auto' picks: {be.name}: {be.describe()}")
    except Exception as exc:
        print(f"backend 'auto' fails: {type(exc).__name__}: {exc}")
    return 0


# ---------------------------------------------------------------------------
# bench
# ---------------------------------------------------------------------------
def _add_bench(sub):
    from . import bench  # numpy and the standard library only; the bench extra is imported when it runs
    p = sub.add_parser("bench", help="speed against error: every model, aperture and backend (BENCHMARKS.md)",
                       description="Render a fixed suite of scenes built from scikit-image's photographs in the "
                                   "thesis' five focus cases with every model, aperture and backend; time each "
                                   "render and score it against converged rpb; measure scaling; write "
                                   "BENCHMARKS.md, plots and comparison sheets. The full run takes about 20 "
                                   "minutes on 2 cores; --quick checks the pipeline in under a minute. Needs "
                                   f"{bench.INSTALL_HINT}.")
    bench.add_arguments(p)
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS)
    p.set_defaults(func=cmd_bench)


def cmd_bench(args):
    from . import bench
    missing = bench.missing_dependencies()
    if missing:
        raise CLIError(f"bench needs {', '.join(missing)} (the bench extra): {bench.INSTALL_HINT}")
    return bench.run(args)


# ---------------------------------------------------------------------------
# main
# ---------------------------------------------------------------------------
#: subcommand registrars, in --help order


# ---------------------------------------------------------------------------
# fit
# ---------------------------------------------------------------------------
def _parse_region(s):
    try:
        x0, y0, x1, y1 = (int(v) for v in s.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X0,Y0,X1,Y1 pixels such as 0,0,256,128, got {s!r}") from None
    return x0, y0, x1, y1


def _add_fit(sub):
    p = sub.add_parser("fit", help="fit the layers' blur radii (or the camera) to a photograph",
                       description="Fit each layer's blur radius (or, with --camera, the focus distance) so that "
                                   "a render of SCENE matches PHOTO (linear light, the scene's size; an exposure "
                                   "gain and offset are fitted alongside); print the fit and write the fitted "
                                   "scene file.")
    p.add_argument("scene", metavar="SCENE", help="scene file (.toml or layered .exr): the layers and the start")
    p.add_argument("photo", metavar="PHOTO", help="the photograph (.exr, .png, .tif, ...)")
    p.add_argument("--region", type=_parse_region, metavar="X0,Y0,X1,Y1",
                   help="compare these pixels only (half-open; default the frame)")
    p.add_argument("--camera", action="store_true",
                   help="fit the camera's focus distance (layers with depths) instead of each radius")
    p.add_argument("--fit-f-number", action="store_true", help="with --camera: fit the f-number too")
    p.add_argument("--model", choices=MODELS, default="auto",
                   help="model of the fit (default auto, whose kernel is the ray model's: photographs follow it)")
    p.add_argument("--aperture", metavar="A[,B]",
                   help="aperture, or several to compare, e.g. disk,gaussian (default: the scene file's "
                        "[defaults], else disk)")
    p.add_argument("--backend", default="auto", choices=BACKENDS)
    _device_option(p)
    p.add_argument("--samples", type=_positive_int, metavar="S", help="aperture samples of rpb and auto")
    p.add_argument("--max-radius", type=_positive_float, metavar="PX", help="largest radius searched")
    _output_option(p, "", "fitted scene file (.toml, or .exr; default SCENE's name + _fit, here)")
    p.add_argument("--residual", metavar="FILE", help="also write the residual photo - fit over the region (.exr)")
    _nonfinite_option(p)
    _progress_option(p)
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS)
    p.set_defaults(func=cmd_fit)


def cmd_fit(args):
    import numpy as np
    from .fitting import fit, write_fitted_scene
    from .io import read_image, write_image
    sf = _load(args.scene, args=args)
    scene = sf.scene
    ext = os.path.splitext(args.scene)[1].lower()
    out = args.output or os.path.splitext(os.path.basename(args.scene))[0] + "_fit" + (".toml" if ext == ".toml"
                                                                                      else ".exr")
    if os.path.splitext(out)[1].lower() not in (".toml", ".exr"):
        raise CLIError(f"{out}: the fitted scene is written as .toml or .exr")
    if os.path.splitext(out)[1].lower() == ".toml" and ext != ".toml":
        raise CLIError(f"{out}: a .toml fitted scene needs a .toml SCENE; write .exr for {args.scene}")
    if args.residual and os.path.splitext(args.residual)[1].lower() not in (".exr", ".tif", ".tiff"):
        raise CLIError(f"{args.residual}: the residual is signed: write .exr (or float .tif)")
    if args.fit_f_number and not args.camera:
        raise CLIError("--fit-f-number needs --camera")
    aperture = args.aperture or sf.defaults.get("aperture") or "disk"
    names = [a.strip() for a in aperture.split(",")] if isinstance(aperture, str) and "," in aperture else aperture
    photo = read_image(args.photo)
    be = _backend(args.backend)
    import warnings
    with WorkBar("fit", force=_forced(args)) as bar, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = fit(scene, photo, model=args.model, aperture=names, region=args.region,
                  fit="camera" if args.camera else "radii", f_number=args.fit_f_number, backend=be,
                  samples=args.samples if args.samples is not None else sf.defaults.get("samples"),
                  boundary=sf.defaults.get("boundary", "zero"), max_radius=args.max_radius, progress=bar)
        bar.note(f"writing {out}")
        write_fitted_scene(res, args.scene, out)
        if args.residual:
            r = res.residual if res.residual.ndim == 3 else res.residual[..., None].repeat(3, axis=2)
            img = np.concatenate([r, np.ones(r.shape[:2] + (1,))], axis=2).astype(np.float32)
            write_image(args.residual, img, bits=32 if not args.residual.lower().endswith(".exr") else None,
                        attributes={"defocus_cl:residual": "photo - (gain * render + offset)"})
    for w in caught:  # one line each (the summary's notes say the bounds again)
        print(f"{PROG}: warning: {w.message}", file=sys.stderr)
    print(res.summary())
    print(f"{'backend':<8} {be.name}")
    print(f"{'wrote':<8} {out}" + (f", {args.residual}" if args.residual else ""))
    return 0


COMMANDS = [_add_demo, _add_render, _add_plan, _add_sweep, _add_compare, _add_fit, _add_pack, _add_info, _add_bench]


def build_parser():
    parser = argparse.ArgumentParser(
        prog=PROG, description="Optical defocus of layered depth scenes (Coombs 2007 models, OpenCL).",
        epilog="Run 'defocus-cl demo' to render the built-in scene.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("--debug", action="store_true", default=False, help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in COMMANDS:
        add(sub)
    return parser


def _one_line(exc):
    msg = str(exc).strip() or type(exc).__name__
    first, _, rest = msg.partition("\n")
    return first + (" [...] (--debug shows all)" if rest.strip() else "")


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    debug = getattr(args, "debug", False)
    if getattr(args, "func", None) is None:
        parser.print_help(sys.stderr)
        return 2
    import signal
    import warnings
    from ._interrupt import guard
    from .errors import Terminated
    formatwarning = warnings.formatwarning
    # a warning is one line a user can read ("defocus-cl: warning: ..."), not Python's file:line
    # form; recorded warnings (the API's callers, tests) are untouched
    warnings.formatwarning = lambda message, category, *_a, **_k: f"{PROG}: warning: {message}\n"
    try:
        with guard((signal.SIGINT, signal.SIGTERM)):  # both stop the work and remove temporary files
            _use_device(args)
            return int(args.func(args) or 0)
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"{PROG}: interrupted (no partial output was left)", file=sys.stderr)
        return 130
    except Terminated as exc:
        if debug:
            raise
        print(f"{PROG}: terminated (no partial output was left)", file=sys.stderr)
        return 128 + exc.signum
    except Exception as exc:
        if debug:
            raise
        from .errors import DefocusError
        if isinstance(exc, (CLIError, DefocusError, ValueError, TypeError, OSError)):
            print(f"{PROG}: error: {_one_line(exc)}", file=sys.stderr)
        else:
            print(f"{PROG}: internal error: {type(exc).__name__}: {_one_line(exc)} "
                  "(rerun with --debug for the traceback)", file=sys.stderr)
        return 1
    finally:
        warnings.formatwarning = formatwarning


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
