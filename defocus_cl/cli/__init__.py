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
    render and plan also take [--focus-map FILE] [--aperture-preview FILE [--preview-coc C]]
    defocus-cl info
    defocus-cl bench   [--quick] [-o DIR] [--doc FILE]   (needs pip install 'defocus_cl[bench]')

Render options: ``--model --aperture --boundary --backend --samples --nonfinite``.
``SCENE`` is a ``.toml`` scene file or a layered ``.exr``.  Errors print one
line (``--debug`` shows the traceback) and exit 1; Ctrl-C exits 130, SIGTERM 143.
Every output is written to a temporary name and renamed into place.

Where things are:

* :mod:`.app`: :func:`main`, :func:`build_parser` and :data:`COMMANDS`, the commands in ``--help`` order;
* one module per command or small group: :mod:`.render` (demo, render, plan, pack), :mod:`.sweep`,
  :mod:`.compare`, :mod:`.fit`, :mod:`.info` (info, bench); each has ``add_<name>(sub)`` and
  ``cmd_<name>(args)``;
* :mod:`.rgbd`: the flags of a photo with a depth map (``render photo.jpg --depth d.exr``);
* :mod:`.preview`: ``--focus-map``, ``--aperture-preview`` and ``--preview-coc`` of render and plan;
* :mod:`.frames`: ``sweep``'s ``--focus A:B:N``, ``--frames A-B`` and its ``-o`` frame pattern;
* :mod:`.progress`: :class:`WorkBar` and :class:`Progress` on stderr;
* ``_flags`` (the flags several commands share), ``_steps`` (the steps they share: load,
  render, write, summarise, the host memory check) and ``_base`` (:data:`PROG`,
  :class:`CLIError`, the defaults): the internals of the command modules.

To add a command, write ``add_<name>(sub)``, which registers a subparser with
``set_defaults(func=cmd_<name>)``, in a module of its own, and list it in :data:`COMMANDS`.
Import heavy modules inside ``cmd_<name>``, not at the top.  The names this package exports
(``__all__``) are the command line's public ones; the submodules are its rooms.
"""
from __future__ import annotations

from ._base import DEFAULTS, DEMO_DEFAULTS, PROG, CLIError
from .app import COMMANDS, build_parser, main
from .compare import COMPARE, cmd_compare
from .fit import cmd_fit
from .frames import frame_path, parse_frames, parse_range
from .info import cmd_bench, cmd_info
from .progress import PROGRESS_ENV, Progress, WorkBar
from .render import cmd_demo, cmd_pack, cmd_plan, cmd_render
from .sweep import cmd_sweep

__all__ = ["main", "build_parser", "COMMANDS", "CLIError", "PROG", "DEFAULTS", "DEMO_DEFAULTS", "COMPARE",
           "Progress", "WorkBar", "PROGRESS_ENV", "parse_range", "frame_path", "parse_frames",
           "cmd_demo", "cmd_render", "cmd_plan", "cmd_sweep", "cmd_compare", "cmd_fit", "cmd_pack", "cmd_info",
           "cmd_bench"]
