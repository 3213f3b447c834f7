"""Frame numbers and focus ranges of ``sweep``: ``--focus A:B:N``, ``--frames A-B`` and the
``-o`` pattern the frames are numbered into (its field is :data:`defocus_cl.scenefile.FRAME_FIELD`,
as an image sequence's in a scene file)."""
from __future__ import annotations

import argparse
import math
import re

from ._base import CLIError

__all__ = ["parse_range", "frame_path", "parse_frames"]


def parse_range(s):
    """``"A:B:N"`` -> N focus distances from A to B metres (inclusive)."""
    parts = s.split(":")
    if len(parts) != 3:
        raise CLIError(f"--focus {s!r}: expected A:B:N (from A to B metres in N frames), e.g. 1.5:6:24")
    try:
        a, b = float(parts[0]), float(parts[1])
        n = int(parts[2])
    except ValueError:
        raise CLIError(f"--focus {s!r}: A and B must be numbers (metres) and N an integer") from None
    if not (math.isfinite(a) and math.isfinite(b)) or a <= 0 or b <= 0:
        raise CLIError(f"--focus {s!r}: focus distances must be finite and > 0 metres")
    if n < 1:
        raise CLIError(f"--focus {s!r}: N must be >= 1 frames, got {n}")
    if n == 1:
        return [a]
    return [a + (b - a) * i / (n - 1) for i in range(n)]


def frame_path(pattern, number):
    """``pattern`` (one printf integer field such as ``%04d``) filled with ``number``."""
    from ..scenefile import frame_fields
    if not frame_fields(pattern)[1]:
        raise CLIError(f"-o {pattern!r}: needs one frame-number field such as %04d (e.g. frames/out.%04d.exr)")
    return pattern % number


def parse_frames(s):
    """``"A-B"`` (or ``"A"``) -> the frame numbers A to B (inclusive)."""
    m = re.fullmatch(r"\s*(-?\d+)\s*(?:-\s*(-?\d+)\s*)?", s)
    if not m:
        raise argparse.ArgumentTypeError(f"expected frames A-B such as 1001-1100, got {s!r}")
    a = int(m.group(1))
    b = a if m.group(2) is None else int(m.group(2))
    if b < a:
        raise argparse.ArgumentTypeError(f"frames {s!r}: the last frame {b} is before the first {a}")
    return list(range(a, b + 1))
