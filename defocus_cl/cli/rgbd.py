"""A photograph with a depth map on the command line: ``render photo.jpg --depth d.exr``.

The flags (:func:`add_rgbd_options`) are ``Scene.from_depth``'s keywords and the camera's;
:func:`render_rgbd` slices the photo in memory and renders it (docs/rgbd.md).
"""
from __future__ import annotations

import os
import sys

from ..options import DEPTH_KINDS
from ..rgbd import DEFAULT_COC_TOLERANCE
from ._base import PROG, CLIError
from ._flags import _budget, _forced, _on_cluster, _positive_float, _settings
from ._steps import _attributes, _backend, _render, _summary, _write
from .preview import write_previews
from .progress import WorkBar

__all__ = ["add_rgbd_options", "check_no_rgbd_flags", "is_rgbd_file", "render_rgbd"]

#: ``render --depth``'s options and the ``Scene.from_depth`` keywords they give
_RGBD_FLAGS = (("depth_kind", "kind"), ("depth_scale", "scale"), ("baseline", "baseline"),
               ("focal_px", "focal_px"), ("disparity_offset", "disparity_offset"), ("near", "near"),
               ("far", "far"), ("coc_tolerance", "coc_tolerance"))
_CAMERA_FLAGS = ("focal_length", "sensor_width", "pixel_pitch")


def add_rgbd_options(p):
    """The ``--depth`` group of ``render``: the depth map, how to read it, and the camera."""
    g = p.add_argument_group("a photograph with a depth map (SCENE is then the photo: render photo.jpg --depth d.exr)")
    g.add_argument("--depth", metavar="FILE", help="the depth map of the photo SCENE (EXR Z, 16-bit PNG, ...)")
    g.add_argument("--depth-kind", choices=DEPTH_KINDS,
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
                   help=f"largest blur-radius error slicing may add, pixels (default {DEFAULT_COC_TOLERANCE:g})")
    g.add_argument("--no-fill", action="store_true", help="leave hidden background empty instead of filling it")
    g.add_argument("--whole-edge-pixels", action="store_true",
                   help="leave each depth-edge pixel whole in the slice of its depth instead of splitting it "
                        "between the two surfaces (docs/rgbd.md)")
    g.add_argument("--highlights", action="store_true",
                   help="recover clipped highlights of an 8-bit photo before blurring (docs/rgbd.md)")
    g.add_argument("--focal-length", type=_positive_float, metavar="M", help="focal length, metres (0.05 is 50 mm)")
    g.add_argument("--sensor-width", type=_positive_float, metavar="M", help="sensor width, metres")
    g.add_argument("--pixel-pitch", type=_positive_float, metavar="M", help="pixel pitch, metres")


def check_no_rgbd_flags(args, *, rgbd_file=False):
    """Refuse the flags of a photo with a depth map on a command without ``--depth``.  On a
    scene file with an ``[rgbd]`` table (``rgbd_file``) ``--highlights``, ``--no-fill`` and ``--whole-edge-pixels``
    apply (they override its keys); the depth and camera flags are the table's own keys."""
    used = [f"--{a.replace('_', '-')}" for a, _ in _RGBD_FLAGS + tuple((c, c) for c in _CAMERA_FLAGS)
            if getattr(args, a, None) is not None]
    if rgbd_file:
        if used:
            raise CLIError(f"{args.scene}: {', '.join(used)} apply to a photo with --depth FILE; this scene file's "
                           "[rgbd] table and [camera] give them")
        return
    used += ["--no-fill"] if getattr(args, "no_fill", False) else []
    used += ["--whole-edge-pixels"] if getattr(args, "whole_edge_pixels", False) else []
    used += ["--highlights"] if getattr(args, "highlights", False) else []
    if used:
        raise CLIError(f"{', '.join(used)} apply to a photo with --depth FILE (or a scene file's [rgbd] table)")


def is_rgbd_file(path):
    """True when the scene file ``path`` is a photo with a depth map (an ``[rgbd]`` table)."""
    from ..scenefile import is_rgbd
    return is_rgbd(path)


def render_rgbd(args):
    """``render SCENE --depth FILE``: the photo SCENE sliced by its depth map, rendered, written."""
    from ..camera import ThinLens
    from ..scene import Scene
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
    from ..io import read_spec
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
    if args.nonfinite is not None:
        kw["nonfinite"] = args.nonfinite
    settings = _settings(args, None)
    be = _backend(args.backend)
    with WorkBar("render", force=_forced(args)) as bar:
        bar.note("slicing the depth map")
        scene = Scene.from_depth(args.scene, args.depth, camera=cam, focus_at=focus_at, fill=not args.no_fill,
                                 split_edges=not args.whole_edge_pixels,
                                 highlights=args.highlights, progress=bar, backend=be, **kw)
        looks = write_previews(scene, settings, args, args.scene, bar)
        attrs = _attributes(scene, settings, be, args.scene)
        attrs["defocus_cl:depth"] = os.path.basename(args.depth)
        attrs["defocus_cl:slices"] = len(scene)
        out, secs = _render(scene, settings, be, max_device_bytes=_budget(args), progress=bar)
        bar.note(f"writing {args.output}")
        _write(args.output, out, attrs, args)
    _summary(settings, be, scene, secs, args.output)
    print(f"{'slices':<8} {len(scene)} (coc_tolerance {scene.rgbd.coc_tolerance:g} px, focus "
          f"{scene.camera.focus_distance:.4g} m)")
    for line in looks:
        print(line)
    return 0
