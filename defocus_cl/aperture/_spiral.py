"""The Vogel (golden-angle) spiral: evenly spread points on a disk, the built-in apertures'
ray samples."""
from __future__ import annotations

import math

import numpy as np

from .._validate import finite_real

GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


def _vogel(n: int, radius: float = 1.0, rotation: float = 0.0):
    i = np.arange(n, dtype=np.float64)
    rho = radius * np.sqrt((i + 0.5) / n)
    th = i * GOLDEN_ANGLE + rotation
    return np.stack([rho * np.cos(th), rho * np.sin(th)], axis=1)



class SpiralSampled:
    """What the disk and the Gaussian share: ray samples on the Vogel spiral turned by
    ``sample_rotation`` (the spiral, not the aperture: two renders with different rotations
    have independent sampling errors, so a reference should not share the spiral), their one
    parameter and so their cache key."""

    def __init__(self, *, sample_rotation: float = 0.0):
        self.sample_rotation = finite_real("sample_rotation", sample_rotation)

    def key(self):
        return (self.name, self.sample_rotation)
