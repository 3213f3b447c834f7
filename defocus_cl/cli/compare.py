"""``compare``: every model side by side on one contact sheet, with intensity profiles."""
from __future__ import annotations

import argparse
import os

from .._version import __version__
from ..options import RAY_MODELS, RENDER_DEFAULTS
from ._base import CLIError
from ._flags import (_backend_option, _forced, _nonfinite_option, _output_option, _positive_float, _positive_int,
                     _progress_option, _squeeze_option)
from ._steps import _aperture_text, _backend, _prepared, _render, _require_host_memory
from .progress import WorkBar

__all__ = ["COMPARE", "add_compare", "cmd_compare"]


#: the panels of ``compare``: (label, model, boundary); the reference, rpb, comes last
COMPARE = (("in focus", None, None), ("convolve", "convolve", "zero"), ("mcb", "mcb", "zero"),
           ("coombs", "coombs", "zero"), ("coombs epc", "coombs", "epc"), ("auto", "auto", "zero"),
           ("rpb", "rpb", "zero"))


def add_compare(sub):
    """Add the ``compare`` command to the subparsers ``sub``."""
    p = sub.add_parser("compare", help="every model side by side, with intensity profiles",
                       description="Render SCENE with every model and write one labelled contact sheet with a "
                                   "one-row intensity profile under each image (rpb, the ray-traced reference, "
                                   "dashed in every profile).")
    p.add_argument("scene", metavar="SCENE")
    _output_option(p, help="sheet image (.png, .tif or .exr)")
    p.add_argument("--row", type=int, help="image row of the profiles (default: the middle)")
    p.add_argument("--aperture", metavar="A", help="aperture (default: the scene file's [defaults], else "
                                                    f"{RENDER_DEFAULTS['aperture']})")
    _squeeze_option(p)
    _backend_option(p)
    p.add_argument("--samples", type=_positive_int, metavar="S", help="aperture samples of rpb and auto")
    p.add_argument("--focus", type=_positive_float, metavar="D", help="refocus at D metres")
    p.add_argument("--f-number", type=_positive_float, metavar="N", help="change the f-number")
    p.add_argument("--no-matplotlib", action="store_true", help="draw with NumPy even if matplotlib is installed")
    _nonfinite_option(p)
    _progress_option(p)
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS)
    p.set_defaults(func=cmd_compare)


def cmd_compare(args):
    from .. import _sheet
    from ..scenefile import scene_size
    h, w, n = scene_size(args.scene)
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
        title += f"  aperture {_aperture_text(settings)}  backend {be.name}"
        sheet = _sheet.draw(panels, row, title=title, reference=len(panels) - 1,
                            use_matplotlib=False if args.no_matplotlib else None)
        from ..io import srgb_to_linear, write_image
        write_image(args.output, srgb_to_linear(sheet), attributes={"defocus_cl:version": __version__})
    print(f"compare: {len(panels)} panels, profiles of row {row}, {'; '.join(times)}")
    print(f"{'wrote':<8} {args.output}")
    return 0
