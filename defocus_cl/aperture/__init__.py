"""Aperture functions and their two discretisations (docs/design.md §2).

One aperture function ``a(s)`` on the normalised lens disk serves every model:

* :meth:`Aperture.footprint` rasterises it at a signed circle of confusion ``c`` with
  exact per-pixel area coverage, normalised to sum 1 in float64.  The
  footprint is in *gather* form: ``out(x) = sum_d F[d] P(x + d)``, the same
  direction as a ray ``x + c s`` (docs/design.md §2, "Rays"); for a point-symmetric
  aperture this is ordinary convolution ``h * P``, and for an asymmetric one
  the sign of ``c`` mirrors it, as the thin lens does.
* :meth:`Aperture.samples` gives weighted points ``s`` for the ray model.

Apertures: :class:`Disk` (uniform pillbox, the default), :class:`Gaussian`
(``sigma = |c| / 2``, the standard deviation per axis of a uniform disk of
radius ``|c|``, truncated at ``3 sigma = 1.5 |c|``) and :class:`Polygon`
(``n`` straight blades inscribed in the unit circle, rotated by
``rotation`` radians; y points down) and :class:`ImageAperture` (any
non-negative image: a photographed out-of-focus point light, an oval, a
custom shape; ``get_aperture("bokeh.png")`` reads one; ``channels="rgb"`` or
``"rgbimage:bokeh.png"``: a colour aperture, a kernel per colour channel).  The disk, the polygon and
the image take ``squeeze=s`` (``0.25 <= s <= 4``, :data:`SQUEEZE_RANGE`): anamorphic, the
kernel ``|c|`` wide and ``s |c|`` tall (``_squeeze``).  A user's aperture
subclasses :class:`Aperture` and implements ``coverage(coc)`` and
``samples(n)`` (see there).

The rooms: ``base`` (:class:`Aperture`, :class:`Footprint`: the hooks, their checks
and the cache), ``disk``, ``gaussian``, ``polygon``, ``image`` (the built-in
apertures), ``registry`` (:func:`get_aperture`); ``_polygons`` (polygon clipping and
moments), ``_rim`` (an image's antialiased rim), ``_spiral`` (sample points) and ``_squeeze``
(the squeeze the disk, polygon and image share) are
shared internals.
"""
from __future__ import annotations

from ._spiral import GOLDEN_ANGLE
from ._squeeze import SQUEEZE_RANGE, check_squeeze
from .base import Aperture, Footprint
from .disk import Disk, disk_coverage, disk_ray_coverage
from .gaussian import Gaussian
from .image import ImageAperture
from .polygon import Polygon, polygon_ray_coverage
from .registry import APERTURES, IMAGE_EXTENSIONS, get_aperture, is_image_path

__all__ = ["Aperture", "Disk", "Gaussian", "Polygon", "ImageAperture", "Footprint", "get_aperture", "APERTURES",
           "IMAGE_EXTENSIONS", "is_image_path", "disk_coverage", "disk_ray_coverage", "polygon_ray_coverage",
           "GOLDEN_ANGLE", "SQUEEZE_RANGE", "check_squeeze"]
