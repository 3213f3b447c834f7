"""Anamorphic squeeze: what :class:`~defocus_cl.aperture.Disk`, ``Polygon`` and ``ImageAperture``
share (docs/design.md §2, "Aperture").

A squeeze ``s`` stretches the aperture vertically: the kernel's horizontal radius stays ``|c|``
and its vertical one becomes ``s |c|`` (the area is not kept: a squeezed kernel covers ``s``
times the area, and is normalised to sum 1 as every footprint is).  The ray samples are the
unsqueezed ones with ``y`` multiplied by ``s`` (same weights), and ``support`` grows to
``max(1, s)`` times the unsqueezed one, so the planner's reach follows.  ``squeeze=1`` is
the unsqueezed aperture, bit for bit.
"""
from __future__ import annotations

import copy
import math
import numbers

#: the squeezes an aperture takes: ``SQUEEZE_RANGE[0] <= s <= SQUEEZE_RANGE[1]``
SQUEEZE_RANGE = (0.25, 4.0)


def check_squeeze(value) -> float:
    """``value`` as a float in :data:`SQUEEZE_RANGE`; a ``ValueError`` naming ``squeeze`` and the
    value otherwise (a ``TypeError`` for what is not a real number)."""
    lo, hi = SQUEEZE_RANGE
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"squeeze must be a real number in [{lo:g}, {hi:g}], got {value!r} ({type(value).__name__})")
    v = float(value)
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ValueError(f"squeeze must be a finite number in [{lo:g}, {hi:g}], got {value!r}")
    return v


class Squeezable:
    """The squeeze of an aperture: ``squeeze``, the ``support`` it grows, and
    :meth:`with_squeeze`.  A class that mixes it in (before :class:`Aperture`) applies
    ``squeeze`` in its kernels and samples; its ``support`` is ``max(1, squeeze)`` times the
    unsqueezed one (1, or what the class assigns to ``support``)."""

    squeeze = 1.0
    _unsqueezed_support = 1.0

    @property
    def support(self) -> float:
        """``max(1, squeeze)`` times the unsqueezed aperture's support."""
        return max(1.0, self.squeeze) * self._unsqueezed_support

    @support.setter
    def support(self, value):   # a subclass that declares its own (unsqueezed) support
        self._unsqueezed_support = value

    def with_squeeze(self, squeeze):
        """A copy of this aperture with squeeze ``squeeze`` (checked)."""
        new = copy.copy(self)
        new.squeeze = check_squeeze(squeeze)
        return new
