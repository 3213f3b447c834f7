"""The built-in demo scene, generated procedurally with NumPy (no files, no download).

Three layers seen through an 85 mm f/1.4 portrait lens focused at 2 m on a
36 mm-wide sensor:

* ``background`` (10 m, behind focus): a brick wall with a string of small
  HDR lights (linear values up to ~40) that open into bokeh discs;
* ``subject``    (2 m, in focus): a shaded glossy ball on a post;
* ``foreground`` (1.2 m, in front of focus): a dark leafy branch entering
  from the left, a defocused silhouette.

All layers are linear premultiplied RGBA, float64, with antialiased edges.

>>> from defocus_cl.demo import demo_scene
>>> s = demo_scene(96, 64)
>>> len(s), s.shape, [round(c, 2) for c in s.cocs]
(3, (64, 96), [-2.4, 0.0, 2.87])
"""
from __future__ import annotations

import numpy as np

from .camera import ThinLens
from .scene import Layer, Scene

__all__ = ["demo_scene", "demo_camera", "demo_layers", "DEMO_SIZE", "DEMO_DEPTHS"]

#: default (width, height) in pixels
DEMO_SIZE = (384, 256)
#: depth in metres of each layer
DEMO_DEPTHS = {"foreground": 1.2, "subject": 2.0, "background": 10.0}


def demo_camera(width: int = DEMO_SIZE[0]) -> ThinLens:
    """85 mm f/1.4 focused at 2 m, 36 mm sensor width over ``width`` pixels."""
    return ThinLens.from_sensor_width(focal_length=0.085, f_number=1.4, focus_distance=2.0,
                                      sensor_width=0.036, image_width=int(width))


def _grid(h, w):
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    return x, y


def _cover(sd):
    """Antialiased coverage from a signed distance in pixels (< 0 inside)."""
    return np.clip(0.5 - sd, 0.0, 1.0)


def _value_noise(h, w, cell, rng):
    """Smooth value noise in [0, 1] with features about ``cell`` px wide."""
    gh, gw = int(np.ceil(h / cell)) + 2, int(np.ceil(w / cell)) + 2
    g = rng.random((gh, gw))
    x, y = _grid(h, w)
    fx, fy = x / cell, y / cell
    ix, iy = fx.astype(int), fy.astype(int)
    tx, ty = fx - ix, fy - iy
    tx, ty = tx * tx * (3 - 2 * tx), ty * ty * (3 - 2 * ty)
    a = g[iy, ix] * (1 - tx) + g[iy, ix + 1] * tx
    b = g[iy + 1, ix] * (1 - tx) + g[iy + 1, ix + 1] * tx
    return a * (1 - ty) + b * ty


def _background(h, w, s, rng):
    x, y = _grid(h, w)
    brick_h, brick_w = 14 * s, 34 * s
    row = np.floor(y / brick_h)
    xo = x + (row % 2) * brick_w / 2
    col = np.floor(xo / brick_w)
    u, v = xo - col * brick_w, y - row * brick_h
    mortar = np.minimum(np.minimum(u, brick_w - u), np.minimum(v, brick_h - v))
    in_brick = np.clip((mortar - 1.2 * s) / (0.8 * s), 0, 1)
    tint = np.random.default_rng(7).random((int(row.max()) + 2, int(col.max()) + 2))
    t = tint[row.astype(int), col.astype(int)]
    noise = 0.75 + 0.5 * _value_noise(h, w, 5 * s, rng)
    brick = np.stack([0.32 + 0.12 * t, 0.11 + 0.05 * t, 0.06 + 0.03 * t], axis=2) * noise[..., None]
    mortar_c = np.array([0.16, 0.15, 0.14])
    rgb = brick * in_brick[..., None] + mortar_c * (1 - in_brick[..., None])
    # warm falloff toward the bottom, a cooler top
    rgb *= (1.1 - 0.5 * (y / h))[..., None]
    # a string of lights hanging in a catenary across the upper part
    n = 13
    lx = (np.arange(n) + 0.5) * w / n
    ly = h * (0.10 + 0.20 * (1 - ((lx - w / 2) / (w / 2)) ** 2))
    colours = np.array([[1.0, 0.75, 0.35], [1.0, 0.55, 0.25], [0.9, 0.85, 0.6]])
    for k in range(n):
        d = np.hypot(x - lx[k], y - ly[k]) - 1.6 * s
        rgb += 40.0 * colours[k % 3] * _cover(d)[..., None]
    wire = np.abs(y - h * (0.10 + 0.20 * (1 - ((x - w / 2) / (w / 2)) ** 2))) - 0.4 * s
    rgb = rgb * (1 - 0.7 * _cover(wire)[..., None])
    return np.concatenate([rgb, np.ones((h, w, 1))], axis=2)


def _subject(h, w, s):
    x, y = _grid(h, w)
    cx, cy, r = 0.58 * w, 0.50 * h, 0.22 * h
    d = np.hypot(x - cx, y - cy)
    ball = _cover(d - r)
    post = _cover(np.maximum(np.abs(x - cx) - 0.03 * h, cy - y)) * (1 - ball)
    # Lambert + specular shading of the ball, light from upper left
    nx, ny = (x - cx) / r, (y - cy) / r
    nz = np.sqrt(np.clip(1 - nx * nx - ny * ny, 0, 1))
    L = np.array([-0.5, -0.6, 0.62])
    L /= np.linalg.norm(L)
    lam = np.clip(nx * L[0] + ny * L[1] + nz * L[2], 0, 1)
    hv = L + np.array([0, 0, 1.0])
    hv /= np.linalg.norm(hv)
    spec = np.clip(nx * hv[0] + ny * hv[1] + nz * hv[2], 0, 1) ** 60
    base = np.array([0.05, 0.35, 0.45])
    stripes = 0.5 + 0.5 * np.cos(14 * np.arctan2(ny, nx + 1e-9))
    albedo = base * (0.75 + 0.25 * stripes[..., None])
    ball_rgb = albedo * (0.08 + 0.92 * lam[..., None]) + 6.0 * spec[..., None]
    post_rgb = np.array([0.20, 0.20, 0.22]) * (0.6 + 0.4 * np.cos((x - cx) / (0.03 * h) * 1.3))[..., None]
    a = ball + post
    rgb = ball_rgb * ball[..., None] + post_rgb * post[..., None]
    return np.concatenate([rgb, a[..., None]], axis=2)


def _foreground(h, w, s):
    x, y = _grid(h, w)
    a = np.zeros((h, w))
    # a branch: a thick quadratic curve from the left edge
    bx = np.linspace(-0.05 * w, 0.42 * w, 80)
    by = h * (0.95 - 0.55 * (bx / w + 0.05) - 0.6 * (bx / w) ** 2)
    for i in range(len(bx)):
        th = (5.0 - 3.5 * i / len(bx)) * s
        a = np.maximum(a, _cover(np.hypot(x - bx[i], y - by[i]) - th))
    rng = np.random.default_rng(3)
    for i in range(6, len(bx), 7):
        # a leaf: an ellipse at an angle, attached to the branch
        ang = rng.uniform(-1.3, 1.3) + (np.pi / 2 if i % 2 else -np.pi / 2) * 0.6
        ln, wd = rng.uniform(16, 24) * s, rng.uniform(6, 9) * s
        cx = bx[i] + np.cos(ang) * ln * 0.9
        cy = by[i] - np.sin(ang) * ln * 0.9
        u = (x - cx) * np.cos(ang) - (y - cy) * np.sin(ang)
        v = (x - cx) * np.sin(ang) + (y - cy) * np.cos(ang)
        q = np.sqrt((u / ln) ** 2 + (v / wd) ** 2)
        a = np.maximum(a, _cover((q - 1) * wd))
    rgb = np.array([0.02, 0.06, 0.015]) * a[..., None]
    return np.concatenate([rgb, a[..., None]], axis=2)


def demo_layers(width: int = DEMO_SIZE[0], height: int = DEMO_SIZE[1]):
    """``{name: rgba}`` of the three demo layers, front to back, float64 premultiplied."""
    w, h = int(width), int(height)
    if w < 8 or h < 8:
        raise ValueError(f"demo size must be at least 8x8 pixels, got {w}x{h}")
    s = h / 256.0  # feature scale
    rng = np.random.default_rng(2007)
    return {"foreground": _foreground(h, w, s), "subject": _subject(h, w, s),
            "background": _background(h, w, s, rng)}


def demo_scene(width: int = DEMO_SIZE[0], height: int = DEMO_SIZE[1]) -> Scene:
    """The demo :class:`~defocus_cl.Scene` with :func:`demo_camera`."""
    layers = demo_layers(width, height)
    return Scene([Layer(rgba, depth=DEMO_DEPTHS[name], name=name) for name, rgba in layers.items()],
                 camera=demo_camera(width))
