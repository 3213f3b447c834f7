"""``sweep``: a focus pull (``--focus A:B:N``) or the frames of a sequence (``--frames A-B``)
rendered as numbered, resumable frames, here or on a Dask cluster."""
from __future__ import annotations

import os
import time

from ._base import CLIError
from ._flags import (_cluster_options, _format_options, _nonfinite_option, _on_cluster, _output_option,
                     _render_options, _settings)
from ._steps import (_attributes, _backend, _camera_for, _check_output_flags, _Cluster, _load, _model_options,
                     _render, _require_host_memory, _write)
from .frames import frame_path, parse_frames, parse_range
from .progress import Progress

__all__ = ["add_sweep", "cmd_sweep"]


def add_sweep(sub):
    """Add the ``sweep`` command to the subparsers ``sub``."""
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
    _format_options(p, half="write half-float EXR frames")
    _nonfinite_option(p)
    _cluster_options(p, "the frames")
    p.set_defaults(func=cmd_sweep)


def _check_existing(path, focus):
    """True if ``path`` is a finished frame of this sweep (EXR headers are checked)."""
    if not os.path.exists(path):
        return False
    if os.path.splitext(path)[1].lower() == ".exr":
        from ..io import read_header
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
    from ..scenefile import check_frames, frame_camera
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
    from .. import distributed
    from ..scenefile import file_defaults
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
