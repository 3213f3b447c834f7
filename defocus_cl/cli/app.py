"""The parser of ``defocus-cl`` and :func:`main`: run a command, print a problem as one line."""
from __future__ import annotations

import argparse
import sys

from .._version import __version__
from ._base import PROG, CLIError
from ._flags import _use_device
from .compare import add_compare
from .fit import add_fit
from .info import add_bench, add_info
from .render import add_demo, add_pack, add_plan, add_render
from .sweep import add_sweep

__all__ = ["COMMANDS", "build_parser", "main"]


#: subcommand registrars, in ``--help`` order: each ``add_<name>(sub)`` registers a subparser with
#: ``set_defaults(func=cmd_<name>)``
COMMANDS = [add_demo, add_render, add_plan, add_sweep, add_compare, add_fit, add_pack, add_info, add_bench]


def build_parser():
    """The ``defocus-cl`` argument parser, with every command of :data:`COMMANDS`."""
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
    """Run ``defocus-cl`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status:
    0, 1 for an error (one line on stderr), 2 for no command, 130 on Ctrl-C, 143 on SIGTERM."""
    parser = build_parser()
    args = parser.parse_args(argv)
    debug = getattr(args, "debug", False)
    if getattr(args, "func", None) is None:
        parser.print_help(sys.stderr)
        return 2
    import signal
    import warnings
    from .._interrupt import guard
    from ..errors import Terminated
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
        from ..errors import DefocusError
        if isinstance(exc, (CLIError, DefocusError, ValueError, TypeError, OSError)):
            print(f"{PROG}: error: {_one_line(exc)}", file=sys.stderr)
        else:
            print(f"{PROG}: internal error: {type(exc).__name__}: {_one_line(exc)} "
                  "(rerun with --debug for the traceback)", file=sys.stderr)
        return 1
    finally:
        warnings.formatwarning = formatwarning

