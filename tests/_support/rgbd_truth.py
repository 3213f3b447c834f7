"""The exact thin-lens image of a textured plane tilted through depth (the RGB-D seam reference).

The plane's signed circle of confusion is affine in its in-focus image position ``u``
(``1/z`` is affine on a plane seen in perspective, and ``c = K (1/d_o - 1/z)``):
``c(u) = a + b . u``.  The ray from sensor point ``x`` through normalised aperture point
``s`` meets a plane of radius ``c`` at image position ``x + c s`` (docs/design.md §2,
"Rays"), so it meets this plane where ``u = x + (a + b . u) s``, solved exactly:
``v = x + a s``, ``u = v + s (b . v) / (1 - b . s)``.  The texture is a sum of sinusoids,
so both its value at ``u`` and its average over a pixel (the in-focus input image) are
exact.  The image is the texture averaged over the aperture (a uniform disk, sunflower
samples) and over each sensor pixel (an R2 low-discrepancy offset per sample); where the
hit point falls outside the frame the plane ends (alpha 0), as the sliced layers do.
Used by tests/test_rgbd.py and benchmarks/bench_rgbd.py.
"""
from __future__ import annotations

import numpy as np

#: (period px, direction rad, amplitude); three channels take phases 0, 2, 4 rad
WAVES = ((9.0, 0.3, 0.08), (14.0, 1.9, 0.1), (23.0, 0.9, 0.12), (37.0, 2.6, 0.1))


def _waves(kind):
    if kind == "smooth":
        return WAVES
    if kind == "fine":   # adds a 5 px and a 6.5 px wave: detail near the in-focus band's scale
        return WAVES + ((5.0, 0.6, 0.06), (6.5, 2.2, 0.06))
    raise ValueError(kind)


def texture(ux, uy, kind="smooth", box=False):
    """RGB of the texture at ``(ux, uy)``; ``box=True``: averaged over the unit pixel."""
    out = np.full(np.shape(ux) + (3,), 0.5)
    for period, ang, amp in _waves(kind):
        kx, ky = 2 * np.pi / period * np.cos(ang), 2 * np.pi / period * np.sin(ang)
        g = amp * (np.sinc(kx / (2 * np.pi)) * np.sinc(ky / (2 * np.pi)) if box else 1.0)
        ph = kx * ux + ky * uy
        for ch in range(3):
            out[..., ch] += g * np.sin(ph + 2.0 * ch)
    return out


def plane(height, width, c_near=-10.0, c_far=20.0, slope_y=0.25):
    """``(a, (bx, by))``: radius ``c_near`` at the left edge to ``c_far`` at the right, and a
    little change along y too (``slope_y`` of the x range across the frame's height)."""
    bx = (c_far - c_near) / (width - 1)
    by = slope_y * (c_far - c_near) / max(height - 1, 1) * 0.1
    return c_near, (bx, by)


def coc_map(height, width, a, b):
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    return a + b[0] * xx + b[1] * yy


def truth(height, width, a, b, samples=2048, kind="smooth"):
    """Premultiplied RGBA (H, W, 4) float64 of the plane through a disk aperture."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    k = np.arange(samples) + 0.5
    r = np.sqrt(k / samples)
    th = k * np.pi * (3.0 - np.sqrt(5.0))
    sx, sy = r * np.cos(th), r * np.sin(th)
    g = 1.32471795724474602596  # the plastic number: R2 offsets for the sensor pixel
    jx = np.mod(0.5 + np.arange(samples) / g, 1.0) - 0.5
    jy = np.mod(0.5 + np.arange(samples) / g ** 2, 1.0) - 0.5
    acc = np.zeros((height, width, 4))
    bx, by = b
    for i in range(samples):
        vx = xx + jx[i] + a * sx[i]
        vy = yy + jy[i] + a * sy[i]
        bv = bx * vx + by * vy
        q = bv / (1.0 - (bx * sx[i] + by * sy[i]))
        ux, uy = vx + sx[i] * q, vy + sy[i] * q
        inside = (ux >= -0.5) & (ux < width - 0.5) & (uy >= -0.5) & (uy < height - 0.5)
        acc[..., :3] += texture(ux, uy, kind) * inside[..., None]
        acc[..., 3] += inside
    return acc / samples


def psnr(a, b, peak=1.0):
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(peak * peak / mse)
