"""The commands on one scene: ``demo`` (the built-in scene), ``render`` (a scene file, in memory,
streamed or on a Dask cluster; a photo with ``--depth`` through :mod:`.rgbd`), ``plan`` (what a
render would run, printed) and ``pack`` (a scene as one layered EXR).  ``render`` and ``plan``
also write the focus map and the aperture preview (:mod:`.preview`)."""
from __future__ import annotations

import argparse
import time

from ._base import DEMO_DEFAULTS, CLIError
from ._flags import (_budget, _budget_option, _cluster_options, _focus_at_options, _forced, _format_options,
                     _nonfinite_option, _on_cluster, _output_option, _progress_option, _render_options, _settings)
from ._steps import (_attributes, _backend, _camera_for, _check_output_flags, _Cluster, _fits_in_memory, _load,
                     _model_options, _prepared, _render, _require_host_memory, _summary, _write)
from .preview import add_preview_options, check_preview_outputs, write_previews
from .progress import WorkBar
from .rgbd import add_rgbd_options, check_no_rgbd_flags, is_rgbd_file, render_rgbd

__all__ = ["add_demo", "cmd_demo", "add_render", "cmd_render", "add_plan", "cmd_plan", "add_pack", "cmd_pack"]


def _parse_size(s):
    try:
        w, h = (int(v) for v in s.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 384x256, got {s!r}") from None
    if w < 8 or h < 8 or w > 16384 or h > 16384:
        raise argparse.ArgumentTypeError(f"size must be between 8x8 and 16384x16384, got {s!r}")
    return w, h


def add_demo(sub):
    """Add the ``demo`` command to the subparsers ``sub``."""
    p = sub.add_parser("demo", help="render the built-in layered scene (no input files)",
                       description="Render the built-in 3-layer scene (brick wall with lights at 10 m, a ball "
                                   "in focus at 2 m, a leafy branch at 1.2 m) through an 85 mm f/1.4 lens.")
    _output_option(p, "defocus_demo.png", "output image (default defocus_demo.png)")
    p.add_argument("--size", type=_parse_size, default=None, metavar="WxH", help="image size (default 384x256)")
    p.add_argument("--save-scene", metavar="EXR", help="also write the demo's layers as a layered EXR")
    _render_options(p, base=DEMO_DEFAULTS)
    _format_options(p)
    _progress_option(p)
    p.set_defaults(func=cmd_demo)


def cmd_demo(args):
    from ..demo import DEMO_SIZE, demo_scene
    w, h = args.size or DEMO_SIZE
    settings = _settings(args, None, DEMO_DEFAULTS)
    _require_host_memory(f"demo --size {w}x{h}", h, w, 3, _backend(args.backend))
    with WorkBar("demo", force=_forced(args)) as bar:
        bar.note(f"building the {w} x {h} scene")
        scene = _camera_for(demo_scene(w, h), args, "demo")
        if args.save_scene:
            bar.note(f"writing {args.save_scene}")
            from ..scenefile import save_layered_exr
            save_layered_exr(args.save_scene, scene, defaults=settings)
        be = _backend(args.backend)
        out, secs = _render(scene, settings, be, progress=bar)
        bar.note(f"writing {args.output}")
        _write(args.output, out, _attributes(scene, settings, be, "demo"), args)
    _summary(settings, be, scene, secs, args.output)
    if args.save_scene:
        print(f"{'scene':<8} {args.save_scene}")
    return 0


def add_render(sub):
    """Add the ``render`` command to the subparsers ``sub``."""
    p = sub.add_parser("render", help="render a scene file to an image",
                       description="Render SCENE (.toml or layered .exr) to OUT (.exr float, .png/.tif sRGB).")
    p.add_argument("scene", metavar="SCENE", help="scene file (.toml, layered .exr or deep .exr)")
    _output_option(p)
    _render_options(p)
    _format_options(p, half="write a half-float EXR (fails if a value exceeds 65504)",
                    bits="PNG (8, 16) / TIFF (8, 16, 32) bit depth")
    p.add_argument("--stream", action="store_true",
                   help="read the layer images a region at a time and write OUT pass by pass: host memory "
                        "stays about a band of rows, however large the frame")
    _budget_option(p)
    _nonfinite_option(p)
    _progress_option(p)
    _cluster_options(p, "the passes of a --stream render (implies --stream)")
    _focus_at_options(p)
    add_preview_options(p)
    add_rgbd_options(p)
    p.set_defaults(func=cmd_render)


def _close_file_layers(scene):
    """Close a streamed scene's file layers: their tiled caches go now, not at exit."""
    from ..scene import FileLayer
    for lay in scene.input_layers:
        if isinstance(lay, FileLayer):
            lay.close()


def cmd_render(args):
    check_preview_outputs(args)
    if getattr(args, "depth", None) is not None:
        return render_rgbd(args)
    rgbd_file = is_rgbd_file(args.scene)
    check_no_rgbd_flags(args, rgbd_file=rgbd_file)
    if rgbd_file:
        if args.stream or _on_cluster(args):
            raise CLIError(f"{args.scene}: --stream and --workers/--scheduler read layer files region by region; "
                           "an [rgbd] photo is sliced in memory")
        stream = False
    else:
        stream = _on_cluster(args) or args.stream or not _fits_in_memory(args)  # from the headers, before any pixel
    with WorkBar("render", force=_forced(args)) as bar:
        # streamed layers are scanned (validated, cached) as they load: the bar shows it
        scene, settings, be = _prepared(args, stream=stream, progress=bar if stream else None)
        looks = write_previews(scene, settings, args, args.scene, bar)
        attrs = _attributes(scene, settings, be, args.scene)
        if _on_cluster(args):
            from ..distributed import render_to_file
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
            from ..stream import render_to_file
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
    for line in looks:
        print(line)
    return 0


def add_plan(sub):
    """Add the ``plan`` command to the subparsers ``sub``."""
    p = sub.add_parser("plan", help="print what a render would run where, and its memory",
                       description="Print the plan of rendering SCENE (dc.plan): per pass, per layer, "
                                   "the operation, its region, kernel path and bytes; auto's tiles per "
                                   "model; the peak device memory. Renders nothing.")
    p.add_argument("scene", metavar="SCENE", help="scene file (.toml, layered .exr or deep .exr)")
    _render_options(p)
    _budget_option(p)
    _nonfinite_option(p)
    _focus_at_options(p)
    add_preview_options(p)
    p.set_defaults(func=cmd_plan)


def cmd_plan(args):
    from ..planner import plan
    check_preview_outputs(args)
    scene, settings, be = _prepared(args)
    print(plan(scene, max_device_bytes=_budget(args), backend=be, **_model_options(settings)))
    if scene.rgbd is not None:
        print(f"rgbd: {len(scene)} slices from the depth map (coc_tolerance {scene.rgbd.coc_tolerance:g} px)")
    for line in write_previews(scene, settings, args, args.scene):
        print(line)
    return 0


def add_pack(sub):
    """Add the ``pack`` command to the subparsers ``sub``."""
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
    from ..scenefile import save_layered_exr
    sf = _load(args.scene)
    save_layered_exr(args.output, sf.scene, defaults=sf.defaults, half=args.half)
    print(f"pack: {len(sf.scene.input_layers)} layer(s) -> {args.output}")
    return 0
