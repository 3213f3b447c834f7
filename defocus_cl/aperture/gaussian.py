"""The Gaussian aperture: a separable kernel, each factor the exact pixel integral."""
from __future__ import annotations

import math

import numpy as np

from .._validate import positive_int
from ._spiral import SpiralSampled, _vogel
from .base import Aperture, Footprint


def _gauss1d(sigma: float) -> np.ndarray:
    h = int(math.ceil(3.0 * sigma))
    if h == 0:
        return np.ones(1)
    i = np.arange(-h, h + 1, dtype=np.float64)
    z = 1.0 / (sigma * math.sqrt(2.0))
    erf = np.vectorize(math.erf)
    g = 0.5 * (erf((i + 0.5) * z) - erf((i - 0.5) * z))
    return g / g.sum()


class Gaussian(SpiralSampled, Aperture):
    """Gaussian aperture: ``sigma = |c| / 2`` (per-axis standard deviation of the
    uniform disk of radius ``|c|``), truncated at ``3 sigma``.

    The kernel is the exact pixel integral of the Gaussian, separable, each
    1-D factor normalised in float64.

    Examples
    --------
    >>> k = Gaussian().kernel(2.0)
    >>> k.shape, round(float(k.sum()), 15)
    ((7, 7), 1.0)
    """

    name = "gaussian"
    support = 1.5
    cacheable = True

    def coverage(self, coc):
        """The Gaussian's exact pixel integral at ``sigma = |coc| / 2``: a separable footprint."""
        g = _gauss1d(abs(coc) / 2.0)
        w = np.outer(g, g)
        return Footprint(w, "separable" if g.size > 1 else "identity", g, coc, self.name)

    def samples(self, n):
        n = positive_int("samples", n)
        s = _vogel(n, radius=self.support, rotation=self.sample_rotation)
        w = np.exp(-np.sum(s * s, axis=1) / (2 * 0.25))
        return s, w / w.sum()
