"""The regular polygon (straight blades): exact area coverage by polygon clipping, and the exact
ray kernel of any polygon (:func:`polygon_ray_coverage`)."""
from __future__ import annotations

import math

import numpy as np

from .._validate import finite_real, positive_int
from ._polygons import _clip_halfplane, _shoelace, _splat_cells
from ._spiral import _vogel
from ._squeeze import Squeezable, check_squeeze
from .base import Aperture


class Polygon(Squeezable, Aperture):
    """Regular ``blades``-sided aperture inscribed in the unit circle.

    ``rotation`` (radians) turns the first vertex from the +x axis towards +y
    (image y points down).  Coverage is the exact area of each pixel inside
    the polygon (polygon clipping), normalised in float64.  ``squeeze`` (``0.25 <= s <= 4``,
    default 1) stretches it vertically: its vertices' ``y`` times ``s`` (clipped exactly as
    ever), its samples' too, and its ``support`` ``max(1, s)``.

    Examples
    --------
    >>> k = Polygon(6).kernel(4.0)
    >>> k.shape, round(float(k.sum()), 15)
    ((9, 9), 1.0)
    """

    name = "polygon"
    cacheable = True

    def __init__(self, blades: int = 6, rotation: float = 0.0, *, squeeze: float = 1.0,
                 sample_rotation: float = 0.0):
        if isinstance(blades, bool) or not isinstance(blades, (int, np.integer)) or blades < 3:
            raise ValueError(f"blades must be an integer >= 3, got {blades!r}")
        self.blades = int(blades)
        self.rotation = finite_real("rotation", rotation)
        self.sample_rotation = finite_real("sample_rotation", sample_rotation)
        self.squeeze = check_squeeze(squeeze)

    def key(self):
        return (self.name, self.blades, self.rotation, self.sample_rotation, self.squeeze)

    def __repr__(self):
        return f"Polygon(blades={self.blades}, rotation={self.rotation!r}, squeeze={self.squeeze!r})"

    def _unit_vertices(self):
        """The vertices of the unsqueezed polygon, on the unit circle."""
        t = self.rotation + 2 * math.pi * np.arange(self.blades) / self.blades
        return np.stack([np.cos(t), np.sin(t)], axis=1)

    def vertices(self, scale=1.0):
        """The polygon's vertices (squeezed: ``y`` times ``squeeze``) times ``scale``."""
        v = self._unit_vertices()
        v[:, 1] *= self.squeeze   # exact for squeeze = 1
        return scale * v

    def coverage(self, coc):
        """The exact area of each pixel inside the polygon scaled by the signed ``coc`` (a ray
        ``x + c s``: ``c < 0`` is the point reflection)."""
        verts = self.vertices(coc)
        s = self.squeeze
        half = int(math.floor(max(1.0, s) * abs(coc) + 0.5))
        d = np.arange(-half, half + 1, dtype=np.float64)
        X, Y = np.meshgrid(d, d)
        X, Y = X.ravel(), Y.ravel()
        P = X.size
        # start from the polygon itself for every pixel and clip it by the pixel box
        px = np.tile(verts[:, 0], (P, 1))
        py = np.tile(verts[:, 1], (P, 1))
        cnt = np.full(P, self.blades, dtype=np.int64)
        for (a, b, cc) in ((1.0, 0.0, X + 0.5), (-1.0, 0.0, -(X - 0.5)),
                           (0.0, 1.0, Y + 0.5), (0.0, -1.0, -(Y - 0.5))):
            px, py, cnt = _clip_halfplane(px, py, cnt, a, b, cc)
        area = _shoelace(px, py, cnt).reshape(2 * half + 1, 2 * half + 1)
        # exact 0 / 1 for pixels wholly outside / inside (keeps the span structure exact): a
        # pixel corner (x, y) is inside the squeezed polygon when (x, y / s) is inside the
        # unsqueezed one, which lies within its edges' apothem
        n = np.stack([np.cos(self.rotation + math.pi * (2 * np.arange(self.blades) + 1) / self.blades),
                      np.sin(self.rotation + math.pi * (2 * np.arange(self.blades) + 1) / self.blades)], 1)
        if coc < 0:
            n = -n
        apo = abs(coc) * math.cos(math.pi / self.blades)
        Xg, Yg = np.meshgrid(d, d)
        corners = [(-0.5, -0.5), (-0.5, 0.5), (0.5, -0.5), (0.5, 0.5)]
        inside = np.ones_like(area, dtype=bool)
        for (ox, oy) in corners:
            proj = (Xg + ox)[..., None] * n[:, 0] + ((Yg + oy) / s)[..., None] * n[:, 1]
            inside &= np.all(proj <= apo, axis=-1)
        area = np.where(inside, 1.0, np.clip(area, 0.0, 1.0))
        area[area < 1e-15] = 0.0
        return area

    def samples(self, n):
        n = positive_int("samples", n)
        frac = self.blades * math.sin(2 * math.pi / self.blades) / (2 * math.pi)
        m = int(math.ceil(n / frac)) + 8
        s = _vogel(m, rotation=self.sample_rotation)
        verts = self._unit_vertices()
        inside = np.ones(m, dtype=bool)
        for i in range(self.blades):
            a, b = verts[i], verts[(i + 1) % self.blades]
            cross = (b[0] - a[0]) * (s[:, 1] - a[1]) - (b[1] - a[1]) * (s[:, 0] - a[0])
            inside &= cross >= 0
        s = s[inside]
        if self.squeeze != 1.0:
            s[:, 1] *= self.squeeze
        return s, np.full(len(s), 1.0 / len(s))


def polygon_ray_coverage(vertices) -> np.ndarray:
    """A uniform polygon (``vertices`` ``(n, 2)`` in pixels, x then y, about the centre)
    convolved with the bilinear tent, sampled at pixel centres: what rays with bilinear taps
    converge to, exactly (the polygon's :func:`disk_ray_coverage`).  Returns ``(2 h + 1)^2``
    weights, ``h = floor(max |v| + 1)``, summing to the polygon's area."""
    v = np.asarray(vertices, dtype=np.float64)
    h = int(math.floor(float(np.abs(v).max()) + 1.0))
    cells = np.arange(-h, h, dtype=np.int64)
    I, J = (a.ravel() for a in np.meshgrid(cells, cells))
    k = np.zeros((2 * h + 1, 2 * h + 1))
    _splat_cells(k, h, np.tile(v[:, 0], (I.size, 1)), np.tile(v[:, 1], (I.size, 1)),
                 np.full(I.size, len(v), dtype=np.int64), I, J, np.ones(I.size))
    # the shoelace sign follows the vertex order: a clockwise polygon integrates negative
    return np.maximum(k if k.sum() >= 0 else -k, 0.0)
