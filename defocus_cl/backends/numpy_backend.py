"""NumPy float64 backend: the reference every OpenCL kernel is tested against.

Convolution is spatial, so pixels whose exact value is 0 stay 0 and non-negative data stays
non-negative (the host FFT engine runs here only when asked, ``engine="fft"``: this backend
is the tests' oracle):

* ``spans`` footprints (disk, polygon, any kernel): per kernel row, one run of
  equal weight from float64 row prefix sums plus the fractional taps;
* ``separable`` footprints (Gaussian): two 1-D passes;
* ``identity``: a copy, bit for bit.

The ray gather samples each layer bilinearly at ``x + c_k s`` with zero
outside the frame.
"""
from __future__ import annotations

import math
import warnings

import numpy as np

from ..aperture import Footprint
from ..geometry import Point
from .base import (MIN_RATIO_COVERAGE, Backend, check_boundary, check_field, check_front, check_weights,
                   composite_channel)


def _pad(img, h):
    H, W, C = img.shape
    pad = np.zeros((H + 2 * h, W + 2 * h, C))
    pad[h:h + H, h:h + W] = img
    return pad


def convolve_spans(img: np.ndarray, fp: Footprint) -> np.ndarray:
    H, W, C = img.shape
    h = fp.half
    pad = _pad(img, h)
    Q = np.zeros((H + 2 * h, W + 2 * h + 1, C))
    np.cumsum(pad, axis=1, out=Q[:, 1:])
    out = np.zeros((H, W, C))
    tmp = np.empty((H, W, C))
    for dy, lo, hi, w, tdx, tw in fp.rows:
        r0 = h + dy
        if hi >= lo:
            np.subtract(Q[r0:r0 + H, h + hi + 1:h + hi + 1 + W], Q[r0:r0 + H, h + lo:h + lo + W], out=tmp)
            tmp *= w
            out += tmp
        for dx, wt in zip(tdx.tolist(), tw.tolist()):
            np.multiply(pad[r0:r0 + H, h + dx:h + dx + W], wt, out=tmp)
            out += tmp
    return out


def convolve_separable(img: np.ndarray, w1d: np.ndarray) -> np.ndarray:
    H, W, C = img.shape
    h = w1d.size // 2
    pad = np.zeros((H, W + 2 * h, C))
    pad[:, h:h + W] = img
    mid = np.zeros((H, W, C))
    for i, wt in enumerate(w1d.tolist()):
        mid += wt * pad[:, i:i + W]
    pad = np.zeros((H + 2 * h, W, C))
    pad[h:h + H] = mid
    out = np.zeros((H, W, C))
    for i, wt in enumerate(w1d.tolist()):
        out += wt * pad[i:i + H]
    return out


def convolve(img: np.ndarray, fp: Footprint) -> np.ndarray:
    """Same-size zero-padded gather convolution of an ``(H, W, C)`` float64 array."""
    if fp.kind == "identity":
        return img.copy()
    if fp.kind == "separable":
        return convolve_separable(img, fp.w1d)
    return convolve_spans(img, fp)


def _bilinear_shift(pad, p, H, W, dx, dy):
    """Values at ``x + (dx, dy)`` of the image stored in ``pad`` with a zero margin ``p``."""
    ix, iy = math.floor(dx), math.floor(dy)
    fx, fy = dx - ix, dy - iy
    y0, x0 = p + iy, p + ix
    a = pad[y0:y0 + H, x0:x0 + W]
    if fx == 0.0 and fy == 0.0:
        return a
    b = pad[y0:y0 + H, x0 + 1:x0 + 1 + W]
    c = pad[y0 + 1:y0 + 1 + H, x0:x0 + W]
    d = pad[y0 + 1:y0 + 1 + H, x0 + 1:x0 + 1 + W]
    return (1.0 - fy) * ((1.0 - fx) * a + fx * b) + fy * ((1.0 - fx) * c + fx * d)


def _bilinear_points(flat, Wp, p, X, Y, dx, dy):
    """Bilinear values at ``(X + dx, Y + dy)`` (``X, Y`` integer pixel arrays, ``dx, dy`` real
    shifts broadcast with them) of an image stored row-major in ``flat`` with width ``Wp`` and
    a margin ``p`` (the lens field's taps: docs/design.md §8)."""
    fx, fy = np.floor(dx), np.floor(dy)
    i0 = ((Y + p + fy) * Wp + (X + p + fx)).astype(np.intp)
    tx, ty = (dx - fx)[..., None], (dy - fy)[..., None]
    top = flat[i0] * (1.0 - tx) + flat[i0 + 1] * tx
    bot = flat[i0 + Wp] * (1.0 - tx) + flat[i0 + Wp + 1] * tx
    return top * (1.0 - ty) + bot * ty


def field_reach(cocs, samples, field, shape, ramps=None):
    """Largest ``|c_k(x) s|`` of a ray over a window of ``shape`` under the lens field's terms
    ``field`` (:func:`defocus_cl.lens.window_terms`; ``ramps`` as in :meth:`Backend.rpb`)."""
    far = float(np.max(np.hypot(samples[:, 0], samples[:, 1]))) if len(samples) else 0.0
    ramp0, gx, gy = field[:3]
    H, W = shape
    ramps = [1.0] * len(cocs) if ramps is None else ramps
    at = [ramp0 + gx * x + gy * y for x in (0, W - 1) for y in (0, H - 1)]
    return max(abs(c + f * r) for c, f in zip(cocs, ramps) for r in at) * far


def ray_gather_field(layers, cocs, samples, weights, field, support, boundary="zero", ramps=None, pixels=None):
    """The reference ray gather under a lens field (docs/design.md §8), float64: output pixel
    ``x`` takes the rays ``x + c_k(x) s`` with ``c_k(x) = c_k + ramp(x)`` and only the samples
    with ``|s - support * shift(x)| <= support``, renormalised per pixel by their weights.
    ``field = (ramp0, gx, gy, o0x, o0y, kv)`` in the layers' window coordinates
    (:func:`defocus_cl.lens.window_terms`); ``ramps``: per layer, the factor on the ramp.
    ``pixels``: ``(ys, xs)`` of the pixels wanted (default all); returns their ``(n, 4)``
    values, or the ``(H, W, 4)`` image without ``pixels``."""
    check_boundary(boundary)
    H, W, _ = layers[0].shape
    ramps = [1.0] * len(cocs) if ramps is None else list(ramps)
    ramp0, gx, gy, o0x, o0y, kv = field
    if pixels is None:
        Y, X = (a.ravel() for a in np.mgrid[:H, :W])
    else:
        Y, X = (np.asarray(a, np.intp) for a in pixels)
    ramp = ramp0 + gx * X + gy * Y
    vx, vy = support * (o0x + kv * X), support * (o0y + kv * Y)
    p = int(math.ceil(field_reach(cocs, samples, field, (H, W), ramps))) + 2
    mode = "edge" if boundary == "epc" else "constant"
    flats = [np.pad(l, ((p, p), (p, p), (0, 0)), mode=mode).reshape(-1, l.shape[2]) for l in layers]
    Wp = W + 2 * p
    cs = [c + f * ramp for c, f in zip(cocs, ramps)]
    # per sample and channel: a colour aperture's (m, 3) weights, each channel its own sum (the
    # alpha the green's); one weight for all four otherwise
    w4 = _channel_weights(weights) if weights.ndim == 2 else np.repeat(weights[:, None], 4, axis=1)
    acc = np.zeros((X.size, 4))
    wsum = np.zeros((X.size, 4))
    chunk = max(1, (1 << 20) // max(X.size, 1))  # samples at a time: a few MB of taps
    for s0 in range(0, len(w4), chunk):
        sx, sy = samples[s0:s0 + chunk, 0, None], samples[s0:s0 + chunk, 1, None]
        wv = w4[s0:s0 + chunk]
        T = np.ones((sx.shape[0], X.size))
        if kv != 0.0:
            T[(sx - vx) ** 2 + (sy - vy) ** 2 > support * support] = 0.0
        wsum += np.einsum("sn,sc->nc", T, wv)
        for k in range(len(layers)):
            v = _bilinear_points(flats[k], Wp, p, X, Y, cs[k] * sx, cs[k] * sy)
            acc += np.einsum("sn,sc,snc->nc", T, wv, v)
            T = T * (1.0 - v[..., 3])
            if not T.any():
                break
    out = acc / np.where(wsum > 0, wsum, 1.0)
    np.clip(out[:, 3], 0.0, 1.0, out=out[:, 3])
    return out if pixels is not None else out.reshape(H, W, 4)


def _weight_plane(weights):
    """``add(weights=)`` as a plane: ``(wx, wy)`` -> ``outer(wy, wx)``; a plane as it is."""
    if isinstance(weights, tuple):
        wx, wy = (np.asarray(t, np.float64) for t in weights)
        return wy[:, None] * wx[None, :]
    return np.asarray(weights, np.float64)


def _coverage_ratio(sampled, exact):
    """The factor on the front's convolved colour: its coverage as these rays see it over its
    exact coverage (a ratio estimator: the front's colour then errs with the same coverage
    error as the layers behind, with opposite sign, as in the plain gather); 1 where the
    exact coverage is below :data:`MIN_RATIO_COVERAGE` (colour under alpha 0 included)."""
    ok = exact >= MIN_RATIO_COVERAGE
    return np.where(ok, sampled / np.where(ok, exact, 1.0), 1.0)


def _channel_weights(weights):
    """A colour aperture's ``(m, 3)`` sample weights as ``(m, 4)``: red, green, blue and the
    green's again for the alpha (the output's alpha is the green channel's)."""
    return np.ascontiguousarray(weights[:, [0, 1, 2, 1]])


def ray_gather_colour(layers, cocs, samples, weights, boundary="zero"):
    """:func:`ray_gather` with a colour aperture's weights ``(m, 3)`` (docs/design.md §3,
    "rpb"): the same rays and one transmittance ``T``, each colour channel weighted by its own
    ``w_s,ch`` and normalised by its own sum, the alpha by the green's."""
    check_boundary(boundary)
    H, W, _ = layers[0].shape
    w4 = _channel_weights(weights)
    reach = max(abs(c) for c in cocs) * float(np.max(np.abs(samples))) if len(samples) else 0.0
    p = int(math.ceil(reach)) + 2
    mode = "edge" if boundary == "epc" else "constant"
    pads = [None if c == 0 else np.pad(l, ((p, p), (p, p), (0, 0)), mode=mode) for l, c in zip(layers, cocs)]
    acc = np.zeros((H, W, 4))
    tau = [np.zeros((H, W, 4)) if c == 0 else None for c in cocs]
    T = np.empty((H, W))
    for (sx, sy), wv in zip(samples.tolist(), w4):
        T.fill(1.0)
        for k, c in enumerate(cocs):
            if c == 0:
                v = layers[k]
                tau[k] += T[..., None] * wv
            else:
                v = _bilinear_shift(pads[k], p, H, W, c * sx, c * sy)
                acc += T[..., None] * wv * v
            T *= 1.0 - v[..., -1]
            if not T.any():
                break
    wsum = w4.sum(axis=0)
    out = acc / wsum
    for k, c in enumerate(cocs):
        if c == 0:
            out += tau[k] / wsum * layers[k]
    np.clip(out[..., 3], 0.0, 1.0, out=out[..., 3])
    return out


def ray_gather(layers, cocs, samples, weights, boundary="zero", front=None, back=None, modes=None):
    """Reference ray gather (docs/design.md §3), float64.

    ``out = sum_s w_s sum_k T_k(x, s) P_k(x + c_k s) / sum_s w_s`` with
    ``T_k = prod_{j<k} (1 - A_j(x + c_j s))``.  Layers with ``c_k = 0`` are
    factored as ``P_k(x) * sum_s w_s T_k / sum_s w_s``, so an opaque in-focus
    front layer comes out exactly.  ``boundary="zero"``: rays leaving the layers
    see nothing; ``"epc"``: they see the nearest edge pixel (the scene is
    taken to continue past the frame; ``"clamp"``, deprecated, is ``"epc"``).  ``front``, ``back``, ``modes``: see
    ``Backend.rpb`` (the front's colour term from its convolution; with ``back``, per pixel
    ``modes == 2`` takes the complementary estimator ``back - E[A_0 P_1]``).
    """
    if boundary == "clamp":
        warnings.warn("ray_gather(boundary='clamp') is deprecated: pass boundary='epc'", DeprecationWarning,
                      stacklevel=2)
        boundary = "epc"
    check_boundary(boundary)
    H, W, _ = layers[0].shape
    reach = max(abs(c) for c in cocs) * float(np.max(np.abs(samples))) if len(samples) else 0.0
    p = int(math.ceil(reach)) + 2
    if boundary == "epc":
        pads = [None if c == 0 else np.pad(l, ((p, p), (p, p), (0, 0)), mode="edge") for l, c in zip(layers, cocs)]
    else:
        pads = [None if c == 0 else _pad(l, p) for l, c in zip(layers, cocs)]
    acc = np.zeros((H, W, 4))
    tau = [np.zeros((H, W)) if c == 0 else None for c in cocs]
    sa = np.zeros((H, W))       # sampled coverage of the front (when its colour comes from `front`)
    comp = None if back is None else (modes == 2)
    wsum = 0.0
    T = np.empty((H, W))
    for (sx, sy), w in zip(samples.tolist(), weights.tolist()):
        T.fill(1.0)
        wsum += w
        for k, c in enumerate(cocs):
            if c == 0:
                v = layers[k]
                tau[k] += w * T
            elif k == 0 and front is not None:
                v = _bilinear_shift(pads[k][..., 3:], p, H, W, c * sx, c * sy)
                sa += w * v[..., 0]
            else:
                v = _bilinear_shift(pads[k], p, H, W, c * sx, c * sy)
                g = T if comp is None else np.where(comp, 1.0 - T, T)  # 1 - T = A_0 for two layers
                acc += (w * g)[..., None] * v
            T *= 1.0 - v[..., -1]
            if comp is None and not T.any():
                break
    out = acc / wsum
    if comp is not None:
        out[comp] = back[comp] - out[comp]
    if front is not None:
        out[..., :3] += front[..., :3] * _coverage_ratio(sa / wsum, front[..., 3])[..., None]
        out[..., 3] += sa / wsum
    for k, c in enumerate(cocs):
        if c == 0:
            out += (tau[k] / wsum)[..., None] * layers[k]
    np.clip(out[..., 3], 0.0, 1.0, out=out[..., 3])  # coverage of a ray bundle; rounding may pass 1
    return out


class NumpyBackend(Backend):
    """Float64 reference backend (images are ``(H, W, 4)`` NumPy arrays)."""

    name = "numpy"
    dtype = np.dtype(np.float64)

    def upload(self, rgba):
        return np.array(rgba, dtype=np.float64, order="C")

    def download(self, img):
        return img

    def zeros(self, shape):
        return np.zeros(tuple(shape) + (4,))

    def convolve(self, img, footprint):
        return convolve(img, footprint)

    def beta(self, shape, footprint):
        return convolve(np.ones(tuple(shape) + (1,)), footprint)

    def composite(self, acc, hp, beta=None, *, at=Point(0, 0), src_at=Point(0, 0), size=None):
        h, w = size if size is not None else hp.shape[:2]
        (ax, ay), (sx, sy) = at, src_at
        v = hp[sy:sy + h, sx:sx + w]
        if beta is not None:
            b = beta[sy:sy + h, sx:sx + w]
            with np.errstate(divide="ignore", invalid="ignore"):
                v = np.where(b > 0, v / np.where(b > 0, b, 1.0), 0.0)
        a = np.clip(v[..., 3:4], 0.0, 1.0)
        region = acc[ay:ay + h, ax:ax + w]
        res = (1.0 - a) * region
        res[..., :3] += v[..., :3]
        res[..., 3:4] += a
        region[...] = res
        return acc

    def epc_divide(self, hp, beta):
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.where(beta > 0, hp / np.where(beta > 0, beta, 1.0), 0.0)
        np.clip(out[..., 3], 0.0, 1.0, out=out[..., 3])
        return out

    def composite_channel(self, acc, hp, channel, beta=None, *, at=Point(0, 0), src_at=Point(0, 0), size=None,
                          alpha=False, add=False):
        return composite_channel(acc, hp, channel, beta, at, src_at, size, alpha, add)

    def convolve_composite_channel(self, acc, img, footprint, channel, beta=None, *, at=Point(0, 0),
                                   src_at=Point(0, 0), size=None, alpha=False, add=False):
        """The channel's and the alpha's convolution only (two of the four channels)."""
        hp = img if footprint.kind == "identity" else convolve(img[..., [channel, 3]], footprint)
        if footprint.kind != "identity":  # as a four-channel image: the channel in its place
            full = np.zeros(hp.shape[:2] + (4,))
            full[..., channel], full[..., 3] = hp[..., 0], hp[..., 1]
            hp = full
        return composite_channel(acc, hp, channel, beta, at, src_at, size, alpha, add)

    def under(self, acc, layer):
        q = (1.0 - acc[..., 3:4]) * layer
        acc += q
        return q

    def add(self, a, b, *, at=Point(0, 0), src_at=Point(0, 0), size=None, weights=None):
        h, w = size if size is not None else b.shape[:2]
        (ax, ay), (sx, sy) = at, src_at
        region = a[ay:ay + h, ax:ax + w]
        if weights is None:
            region += b[sy:sy + h, sx:sx + w]
        else:
            wts = _weight_plane(weights)
            region += wts[..., None] * b[sy:sy + h, sx:sx + w]
        np.clip(region[..., 3], 0.0, 1.0, out=region[..., 3])  # MCB's summed alpha passes 1 at edges
        return a

    def convolve_field(self, img, region, spec, need=None):
        from ..lens_kernel import convolve_field
        return convolve_field(img, region, spec, need)

    def rpb(self, layers, cocs, samples, weights, *, out=None, tiles=None, tile_size=16, offset=Point(0, 0),
            mask=None, boundary="zero", front=None, back=None, field=None, support=1.0, ramps=None):
        check_front(front, back, layers, cocs, check_boundary(boundary), mask)
        check_field(field, front)
        samples = np.asarray(samples, np.float64)
        weights = check_weights(samples, weights, front)
        H, W = layers[0].shape[:2]
        ox, oy = offset
        if out is None:
            out = np.zeros((H, W, 4))
        oh, ow = out.shape[:2]
        if tiles is None:
            tiles = [(x, y) for y in range(0, oh, tile_size) for x in range(0, ow, tile_size)]
        if field is not None:  # per-pixel rays: gather the wanted pixels of the window at once
            want = np.zeros((oh, ow), bool)
            for (x, y) in tiles:
                want[y:y + tile_size, x:x + tile_size] = True
            if mask is not None:
                want &= mask != 0
            ys, xs = np.nonzero(want)
            inside = (ys + oy >= 0) & (ys + oy < H) & (xs + ox >= 0) & (xs + ox < W)
            ys, xs = ys[inside], xs[inside]
            if ys.size:
                out[ys, xs] = ray_gather_field(layers, list(cocs), samples, weights, field, support, boundary,
                                               ramps, pixels=(ys + oy, xs + ox))
            return out
        reach = max(abs(c) for c in cocs) * float(np.max(np.abs(samples))) if len(samples) else 0.0
        halo = int(math.ceil(reach)) + 2
        # merge tiles of one tile row into runs: fewer, larger gathers
        rows = {}
        for (x, y) in tiles:
            rows.setdefault(y, []).append(x)
        for y0, xs in rows.items():
            xs.sort()
            runs, start, prev = [], xs[0], xs[0]
            for x in xs[1:]:
                if x != prev + tile_size:
                    runs.append((start, prev + tile_size))
                    start = x
                prev = x
            runs.append((start, prev + tile_size))
            y1 = min(y0 + tile_size, oh)
            for x0, x1 in runs:
                x1 = min(x1, ow)
                # layer-window coordinates of this run, with its halo
                ly0, ly1, lx0, lx1 = y0 + oy, y1 + oy, x0 + ox, x1 + ox
                cy0, cy1 = max(ly0 - halo, 0), min(ly1 + halo, H)
                cx0, cx1 = max(lx0 - halo, 0), min(lx1 + halo, W)
                crop = [l[cy0:cy1, cx0:cx1] for l in layers]
                fr = None if front is None else front[cy0:cy1, cx0:cx1]
                bk = None if back is None else back[cy0:cy1, cx0:cx1]
                md = None
                if back is not None:  # the estimator choices, in layer-window coordinates of the crop
                    md = np.zeros((cy1 - cy0, cx1 - cx0), np.uint8)
                    md[ly0 - cy0:ly1 - cy0, lx0 - cx0:lx1 - cx0] = mask[y0:y1, x0:x1]
                if weights.ndim == 2:
                    r = ray_gather_colour(crop, list(cocs), samples, weights, boundary)
                else:
                    r = ray_gather(crop, list(cocs), samples, weights, boundary, fr, bk, md)
                r = r[ly0 - cy0:ly1 - cy0, lx0 - cx0:lx1 - cx0]
                if mask is None:
                    out[y0:y1, x0:x1] = r
                else:
                    m = mask[y0:y1, x0:x1] != 0
                    out[y0:y1, x0:x1][m] = r[m]
        return out

    def describe(self):
        return "NumPy float64 reference (host CPU)"
