"""Points and boxes of the public API, with named fields.

A point is ``(x, y)``, as :meth:`~defocus_cl.Scene.focus_at` takes it.  A box is
half-open in frame pixels; its fields keep the order boxes have always had in this
package, ``(y0, y1, x0, x1)``, so a :class:`Box` unpacks exactly as the plain tuples it
replaces, and code that reads it by name never depends on that order.

>>> from defocus_cl.geometry import Box, Point
>>> b = Box.from_xyxy(10, 20, 110, 70)
>>> b
Box(y0=20, y1=70, x0=10, x1=110)
>>> b.width, b.height, b.xyxy
(100, 50, (10, 20, 110, 70))
>>> Point(3, 4).x
3
"""
from __future__ import annotations

from typing import NamedTuple

__all__ = ["Box", "Point"]


class Point(NamedTuple):
    """A pixel position: ``x`` to the right, ``y`` down, from the frame's top-left corner."""
    x: int
    y: int


class Box(NamedTuple):
    """A half-open pixel box: rows ``y0 <= y < y1``, columns ``x0 <= x < x1``."""
    y0: int
    y1: int
    x0: int
    x1: int

    @classmethod
    def from_xyxy(cls, x0, y0, x1, y1) -> "Box":
        """The box with corners ``(x0, y0)`` (inclusive) and ``(x1, y1)`` (exclusive)."""
        return cls(y0, y1, x0, x1)

    @property
    def width(self) -> int:
        return self.x1 - self.x0

    @property
    def height(self) -> int:
        return self.y1 - self.y0

    @property
    def xyxy(self) -> tuple:
        """``(x0, y0, x1, y1)``: the corners, points first-x as :class:`Point` is."""
        return (self.x0, self.y0, self.x1, self.y1)

    @property
    def origin(self) -> Point:
        """The top-left corner as a :class:`Point`."""
        return Point(self.x0, self.y0)
