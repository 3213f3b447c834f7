"""``--focus-map FILE`` and ``--aperture-preview FILE`` of ``render`` and ``plan``: what is in
focus and what the kernel looks like across the frame, written before anything renders
(:mod:`defocus_cl.preview`; docs/cli_and_files.md, "Looking before rendering").

:func:`check_preview_outputs` refuses a path that cannot be written before any work;
:func:`write_previews` draws and writes the images (atomically, as every output) and returns
the lines the command prints about them.
"""
from __future__ import annotations

import argparse
import math
import os

from .._version import __version__
from ._base import CLIError

__all__ = ["add_preview_options", "check_preview_outputs", "write_previews"]


def _finite_float(s):
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {s!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {s!r}")
    return v


def add_preview_options(p):
    """The ``--focus-map``, ``--aperture-preview`` and ``--preview-coc`` flags."""
    g = p.add_argument_group("look before rendering (written before the render; plan writes them and renders "
                             "nothing)")
    g.add_argument("--focus-map", metavar="FILE",
                   help="write the focus map: the in-focus image dimmed, green where |c| <= 0.5 px, warm (yellow "
                        "to red) in front of the focus, cool (cyan to blue) behind, saturating at the frame's "
                        "largest |c|; a legend under the frame (.png, .tif, .exr)")
    g.add_argument("--aperture-preview", metavar="FILE",
                   help="write the aperture's kernel at the frame's corners, edge midpoints and centre (tilt and "
                        "vignetting of the camera included) as a 3 x 3 sheet (.png, .tif, .exr)")
    g.add_argument("--preview-coc", type=_finite_float, metavar="C",
                   help="the signed c (px) of --aperture-preview (default: that of the scene's layer of largest |c|)")


def check_preview_outputs(args):
    """Refuse, before any work, a preview path that cannot be written (an unknown extension, a
    folder that does not exist, a folder, the render's own output) and a ``--preview-coc``
    without ``--aperture-preview``."""
    from ..io import OUTPUT_FORMATS
    given = [(flag, p) for flag, p in (("--focus-map", getattr(args, "focus_map", None)),
                                       ("--aperture-preview", getattr(args, "aperture_preview", None)))
             if p is not None]
    if getattr(args, "preview_coc", None) is not None and getattr(args, "aperture_preview", None) is None:
        raise CLIError("--preview-coc is the c of --aperture-preview FILE; give that too")
    seen = {}
    out = getattr(args, "output", None)
    if out is not None:
        seen[os.path.abspath(out)] = "-o"
    for flag, path in given:
        if os.path.isdir(path):
            raise CLIError(f"{flag} {path}: is a directory")
        folder = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(folder):
            raise CLIError(f"{flag} {path}: directory {folder} does not exist")
        ext = os.path.splitext(path)[1].lower()
        if ext not in OUTPUT_FORMATS:
            what = f"{ext!r} files" if ext else "a file without an extension"
            raise CLIError(f"{flag} {path}: cannot write {what}; name it with one of {sorted(OUTPUT_FORMATS)}")
        other = seen.setdefault(os.path.abspath(path), flag)
        if other != flag:
            raise CLIError(f"{flag} {path}: {other} writes that file too; name another")


def write_previews(scene, settings, args, source, bar=None):
    """Write the previews ``args`` asks for of ``scene`` (render settings ``settings``, scene
    file ``source``); returns the lines to print."""
    fm, ap = getattr(args, "focus_map", None), getattr(args, "aperture_preview", None)
    if fm is None and ap is None:
        return []
    import numpy as np

    from .. import preview
    from ..io import write_image
    from ..scenefile import camera_attributes
    P = "defocus_cl:"
    attrs = {P + "version": __version__, P + "scene": os.path.basename(source), **camera_attributes(scene.camera)}
    lines = []
    if fm is not None:
        if bar is not None:
            bar.note(f"writing the focus map {fm}")
        c = preview.coc_map(scene)
        s = preview.default_saturation(c)
        write_image(fm, preview.focus_map(scene, saturate=s, legend=True, coc=c),
                    attributes={**attrs, P + "focus_map_saturation": s})
        finite = c[np.isfinite(c)]
        sharp = float((np.abs(finite) <= preview.IN_FOCUS_COC).mean()) if finite.size else 0.0
        span = f"c {finite.min():+.3g} to {finite.max():+.3g} px, " if finite.size else "nothing in the frame, "
        lines.append(f"{'map':<8} {fm} (focus map: {span}{100 * sharp:.0f}% in focus, |c| <= "
                     f"{preview.IN_FOCUS_COC:g} px; colours saturate at |c| = {s:.3g} px)")
    if ap is not None:
        if bar is not None:
            bar.note(f"writing the aperture preview {ap}")
        kernels = preview.preview_kernels(scene, aperture=settings["aperture"], coc=args.preview_coc)
        c = kernels[4].coc
        write_image(ap, preview.aperture_preview(scene, aperture=settings["aperture"], coc=args.preview_coc),
                    attributes={**attrs, P + "aperture": str(settings["aperture"]), P + "preview_coc": c})
        least = min(k.passed for k in kernels)
        lines.append(f"{'kernels':<8} {ap} (aperture preview: {settings['aperture']} at c {c:+.3g} px, 9 frame "
                     "positions" + (f"; the vignetting passes {100 * least:.0f}% at the corners" if least < 1 else "")
                     + ")")
    return lines
