"""What every module of the command line starts from: its name, its error and its defaults."""
from __future__ import annotations

from ..options import RENDER_DEFAULTS

PROG = "defocus-cl"
#: the built-in render options of a command on a scene file (the file's [defaults] win)
DEFAULTS = dict(RENDER_DEFAULTS)
#: the demo shows the border correction: its scene continues past the frame
DEMO_DEFAULTS = dict(RENDER_DEFAULTS, boundary="epc")


class CLIError(Exception):
    """A usage problem found after parsing; printed as one line."""
