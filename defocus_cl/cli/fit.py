"""``fit``: the layers' blur radii, or the camera, fitted to a photograph."""
from __future__ import annotations

import argparse
import os
import sys

from ..geometry import Box
from ..options import MODELS, RENDER_DEFAULTS
from ._base import PROG, CLIError
from ._flags import (_backend_option, _forced, _nonfinite_option, _output_option, _positive_float, _positive_int,
                     _progress_option, _squeeze_option)
from ._steps import _backend, _load
from .progress import WorkBar

__all__ = ["add_fit", "cmd_fit"]


def _parse_region(s):
    try:
        x0, y0, x1, y1 = (int(v) for v in s.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X0,Y0,X1,Y1 pixels such as 0,0,256,128, got {s!r}") from None
    return Box.from_xyxy(x0, y0, x1, y1)


def add_fit(sub):
    """Add the ``fit`` command to the subparsers ``sub``."""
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
                        f"[defaults], else {RENDER_DEFAULTS['aperture']})")
    _squeeze_option(p)
    _backend_option(p)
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
    from ..fitting import fit, write_fitted_scene
    from ..io import read_image, write_image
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
    aperture = args.aperture or sf.defaults.get("aperture") or RENDER_DEFAULTS["aperture"]
    names = [a.strip() for a in aperture.split(",")] if isinstance(aperture, str) and "," in aperture else aperture
    photo = read_image(args.photo)
    be = _backend(args.backend)
    import warnings
    with WorkBar("fit", force=_forced(args)) as bar, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = fit(scene, photo, model=args.model, aperture=names, region=args.region,
                  fit="camera" if args.camera else "radii", f_number=args.fit_f_number, backend=be,
                  samples=args.samples if args.samples is not None else sf.defaults.get("samples"),
                  boundary=sf.defaults.get("boundary", RENDER_DEFAULTS["boundary"]), max_radius=args.max_radius,
                  progress=bar, squeeze=args.squeeze if args.squeeze is not None else sf.defaults.get("squeeze"))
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
