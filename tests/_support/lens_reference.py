"""Independent references for the lens field (docs/design.md §8), for tests only.

* :func:`brute_force_pixel`: one output pixel of the thin-lens ray integral under the field,
  integrated over a fine aperture grid straight from the formulas (tilt ramp, vignetting disk,
  squeeze through the aperture's indicator), with its own bilinear taps;
* :func:`exact_model`: ``convolve``, ``mcb`` and ``coombs`` computed with the exact per-pixel
  kernel (:func:`defocus_cl.planner.field.kernel_at` at every pixel), pixel by pixel, to
  measure what the planner's tiles add.
"""
from __future__ import annotations

import math

import numpy as np

from defocus_cl.planner.field import kernel_at


def _tap(img, x, y, boundary="zero"):
    """Bilinear value of ``img`` (H, W, 4) at real points ``(x, y)`` (arrays), zero outside."""
    H, W = img.shape[:2]
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]

    def px(xx, yy):
        ok = (xx >= 0) & (xx < W) & (yy >= 0) & (yy < H)
        v = img[np.clip(yy, 0, H - 1), np.clip(xx, 0, W - 1)]
        return np.where(ok[..., None], v, 0.0)
    return ((1 - fy) * ((1 - fx) * px(x0, y0) + fx * px(x0 + 1, y0))
            + fy * ((1 - fx) * px(x0, y0 + 1) + fx * px(x0 + 1, y0 + 1)))


def brute_force_pixel(layers, cocs, camera, X, Y, *, inside, support=1.0, n=601, channel_weights=None):
    """The ray integral at frame pixel ``(X, Y)``: layers front to back (base radii ``cocs``), the
    camera's tilt and vignetting straight from their definitions, the aperture ``inside(sx, sy)``
    (a bool of aperture points; support ``support``) on an ``n x n`` grid.  A colour aperture's
    ``channel_weights(sx, sy)`` (``(..., 3)``, red, green, blue) weighs each channel's rays on its
    own, normalised by its own sum, the alpha by the green's (docs/design.md §7)."""
    H, W = layers[0].shape[:2]
    cx, cy = (W - 1) / 2.0, (H - 1) / 2.0
    tx, ty = (math.radians(t) for t in camera.focus_tilt)
    g = camera.aperture_radius / camera.focus_distance
    ramp = g * ((X - cx) * math.tan(ty) + (Y - cy) * math.tan(tx))
    u = (np.arange(n) + 0.5) / n * 2 * support - support
    sx, sy = np.meshgrid(u, u)
    keep = inside(sx, sy)
    rho = math.hypot(X - cx, Y - cy) / math.hypot(cx, cy)
    if camera.vignetting and rho > 0:
        ux, uy = (X - cx) / math.hypot(X - cx, Y - cy), (Y - cy) / math.hypot(X - cx, Y - cy)
        ox, oy = camera.vignetting * rho * support * ux, camera.vignetting * rho * support * uy
        keep &= (sx - ox) ** 2 + (sy - oy) ** 2 <= support * support
    wch = None if channel_weights is None else channel_weights(sx, sy)[keep]
    sx, sy = sx[keep], sy[keep]
    T = np.ones(sx.shape)
    acc = np.zeros(4) if wch is None else np.zeros((sx.size, 4))
    for lay, c0 in zip(layers, cocs):
        c = c0 + ramp
        v = _tap(lay, X + c * sx, Y + c * sy)
        if wch is None:
            acc += (T[:, None] * v).sum(axis=0)
        else:
            acc += T[:, None] * v
        T = T * (1.0 - v[:, 3])
    if wch is None:
        return acc / sx.size
    w = wch[:, [0, 1, 2, 1]]   # the alpha by the green's weights
    return (w * acc).sum(axis=0) / w.sum(axis=0)


def _per_pixel(img, kern):
    """``out(x) = sum_d K_x(d) img(x + d)``, zero outside; ``kern[y][x]`` the weights at x."""
    H, W, C = img.shape
    h = max(k.shape[0] for row in kern for k in row) // 2
    pad = np.zeros((H + 2 * h, W + 2 * h, C))
    pad[h:h + H, h:h + W] = img
    out = np.zeros((H, W, C))
    for y in range(H):
        for x in range(W):
            k = kern[y][x]
            r = k.shape[0] // 2
            win = pad[y + h - r:y + h + r + 1, x + h - r:x + h + r + 1]
            out[y, x] = np.tensordot(k, win, axes=([0, 1], [0, 1]))
    return out


def kernels(field, ap, model, c, shape):
    H, W = shape
    return [[kernel_at(field, ap, model, c, float(x), float(y)).weights for x in range(W)] for y in range(H)]


def exact_model(model, layers, cocs, field, ap, *, dominant=None):
    """``model`` in ``("convolve", "mcb", "coombs")`` over float64 layers (front to back) with
    the exact kernel at every pixel."""
    shape = layers[0].shape[:2]
    if model == "convolve":
        flat = np.zeros(layers[0].shape)
        T = np.ones(shape)
        for lay in layers:
            flat += T[..., None] * lay
            T = T * (1 - lay[..., 3])
        return _per_pixel(flat, kernels(field, ap, "convolve", dominant, shape))
    if model == "mcb":
        out = np.zeros(layers[0].shape)
        T = np.ones(shape)
        for lay, c in zip(layers, cocs):
            out += _per_pixel(T[..., None] * lay, kernels(field, ap, "mcb", c, shape))
            T = T * (1 - lay[..., 3])
        out[..., 3] = np.clip(out[..., 3], 0, 1)
        return out
    C = _per_pixel(layers[-1], kernels(field, ap, model, cocs[-1], shape))
    for lay, c in zip(layers[-2::-1], cocs[-2::-1]):
        hp = _per_pixel(lay, kernels(field, ap, model, c, shape))
        C = hp + (1 - hp[..., 3:4]) * C
    return C
