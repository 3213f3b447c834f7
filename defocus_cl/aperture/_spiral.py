"""The Vogel (golden-angle) spiral: evenly spread points on a disk, the built-in apertures'
ray samples."""
from __future__ import annotations

import math

import numpy as np

GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


def _vogel(n: int, radius: float = 1.0, rotation: float = 0.0):
    i = np.arange(n, dtype=np.float64)
    rho = radius * np.sqrt((i + 0.5) / n)
    th = i * GOLDEN_ANGLE + rotation
    return np.stack([rho * np.cos(th), rho * np.sin(th)], axis=1)

