"""The flags several commands share, and reading them back from the parsed arguments.

Every choice list comes from :mod:`defocus_cl.options` (and the aperture names from
:mod:`defocus_cl.aperture`); none is kept here.
"""
from __future__ import annotations

import argparse
import math
import os

from ..aperture import APERTURES, SQUEEZE_RANGE, check_squeeze
from ..options import APERTURE_OPTIONS, BACKENDS, BOUNDARIES, ENGINES, ENGINE_ENV, MODELS, NONFINITE, RENDER_KEYS
from ._base import DEFAULTS, CLIError
from .progress import PROGRESS_ENV

#: the bit depths an integer output takes (PNG 8/16, TIFF 8/16/32)
_BITS = (8, 16, 32)
#: what ``--aperture`` takes, for its help
_APERTURE_HELP = " | ".join(list(APERTURES) + ["polygon:N", "an image file",
                                                "rgbimage:FILE (an image, one kernel per colour channel)"])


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
                   help=f"{_APERTURE_HELP} (default: {where}{base['aperture']})")
    _squeeze_option(g, where)
    g.add_argument("--boundary", choices=BOUNDARIES, help=f"frame boundary (default: {where}{base['boundary']})")
    _backend_option(g)
    g.add_argument("--samples", type=_positive_int, metavar="S",
                   help=f"aperture samples of rpb/auto (default: {where}the model's own)")
    if focus:
        g.add_argument("--focus", type=_positive_float, metavar="D", help="refocus at D metres")
    g.add_argument("--f-number", type=_positive_float, metavar="N", help="change the f-number")
    g.add_argument("--focus-tilt", type=_parse_tilt, metavar="TX,TY",
                   help="tilt the plane of focus: Z = D - X tan(TY) - Y tan(TX), degrees (a miniature look: "
                        "TX < 0 for ground receding upwards; docs/design.md section 8)")
    g.add_argument("--vignetting", type=_vignetting, metavar="V",
                   help="optical vignetting, the cat's eye at the frame's corners (0 <= V < 2; 1: the corner "
                        "pixels see two disks' intersection one radius apart)")
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                   help="show tracebacks on errors")


def _squeeze_option(p, where="the scene file's [defaults], else "):
    lo, hi = SQUEEZE_RANGE
    p.add_argument("--squeeze", type=_squeeze, metavar="S",
                   help=f"anamorphic squeeze of the disk, polygon or image aperture: the blur S times as tall as "
                        f"wide ({lo:g} <= S <= {hi:g}; default: {where}1)")


def _squeeze(s):
    try:
        return check_squeeze(float(s))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [{SQUEEZE_RANGE[0]:g}, {SQUEEZE_RANGE[1]:g}], "
                                         f"got {s!r}") from None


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
    """model/aperture/boundary/samples (and the aperture's squeeze, when one is given): command
    line, else scene file, else ``base``.  A squeeze the aperture does not take is refused here,
    before anything is read or rendered."""
    out = dict(base)
    out.update({k: v for k, v in (file_defaults or {}).items() if v is not None})
    for k in RENDER_KEYS + APERTURE_OPTIONS:
        v = getattr(args, k, None)
        if v is not None:
            out[k] = v
    if out.get("squeeze") is not None:
        _squeezed(out)
    return out


def _squeezed(settings):
    """The aperture of ``settings`` with its ``squeeze``, or a one-line error."""
    from ..aperture import get_aperture
    try:
        return get_aperture(settings["aperture"], squeeze=settings["squeeze"])
    except (ValueError, TypeError) as exc:
        raise CLIError(str(exc)) from None


def _nonfinite_option(p):
    p.add_argument("--nonfinite", choices=NONFINITE,
                   help="NaN/Inf colour where alpha > 0 in a layer: raise an error, or replace it with 0 "
                        "(default: the scene file's nonfinite keys, else raise)")


def _backend_option(p):
    """``--backend`` and ``--device``: what computes."""
    p.add_argument("--backend", default="auto", choices=BACKENDS,
                   help="compute backend (default auto: OpenCL if a device exists)")
    _device_option(p)
    p.add_argument("--engine", choices=ENGINES,
                   help=f"convolution engine per layer: auto (spatial kernels or the host FFT, whichever the "
                        f"planner predicts faster where it keeps the accuracy; 'plan' prints each choice), "
                        f"spatial or fft (default: ${ENGINE_ENV}, else auto)")


def _device_option(p):
    p.add_argument("--device", metavar="DEV",
                   help="OpenCL device: P:D (platform:device, as 'defocus-cl info' lists them), or words of "
                        "its description, e.g. intel, 'pocl 3.1', nvidia (default: $DEFOCUS_CL_DEVICE, else "
                        "auto's choice)")


def _use_device(args):
    """``--device``: checked against the devices there are, then in force for the whole command
    (as ``$DEFOCUS_CL_DEVICE``, so that local Dask workers take it too); ``--engine`` likewise
    (as ``$DEFOCUS_CL_ENGINE``)."""
    if getattr(args, "engine", None) is not None:
        os.environ[ENGINE_ENV] = args.engine
    spec = getattr(args, "device", None)
    if spec is None:
        return
    from ..backends import cl_devices
    try:
        cl_devices.select(spec)
    except ValueError as exc:
        raise CLIError(str(exc).replace(f"device={spec!r}", f"--device {spec!r}", 1)) from None
    except Exception as exc:  # no OpenCL at all
        raise CLIError(f"--device {spec}: no OpenCL platform ({exc})") from None
    if getattr(args, "backend", "auto") == "numpy":
        raise CLIError(f"--device {spec} names an OpenCL device, but --backend is numpy")
    os.environ[cl_devices.DEVICE_ENV] = spec


def _budget_option(p):
    p.add_argument("--max-device-mb", type=_positive_float, metavar="MB",
                   help="device memory one pass may use; larger renders run tile by tile (same image)")


def _budget(args):
    mb = getattr(args, "max_device_mb", None)
    return None if mb is None else int(mb * 2**20)


def _parse_tilt(s):
    try:
        tx, ty = (float(v) for v in s.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two angles TX,TY in degrees such as -20,0, got {s!r}") from None
    if not all(math.isfinite(t) and abs(t) < 90 for t in (tx, ty)):
        raise argparse.ArgumentTypeError(f"expected angles strictly between -90 and 90 degrees, got {s!r}")
    return tx, ty


def _vignetting(s):
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {s!r}") from None
    if not (math.isfinite(v) and 0 <= v < 2):
        raise argparse.ArgumentTypeError(f"expected a number >= 0 and < 2, got {s!r}")
    return v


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


def _format_options(p, half="write a half-float EXR", bits="PNG/TIFF bit depth"):
    """``--half`` and ``--bits``: how an output file stores its values."""
    p.add_argument("--half", action="store_true", help=half)
    p.add_argument("--bits", type=int, choices=_BITS, help=bits)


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
