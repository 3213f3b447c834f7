"""Apertures from images: a photographed out-of-focus point light, an oval, any shape
(docs/design.md §7).  The rim of a two-level image is cut and splatted in :mod:`._rim`."""
from __future__ import annotations

import hashlib
import math
import os
import warnings

import numpy as np

from .._validate import choice, finite_real, positive_int
from ._rim import _rim_polygons, _scatter_rim, _splat_rim
from ._squeeze import Squeezable, check_squeeze
from .base import Aperture

#: Rec. 709 luminance of linear RGB
_LUMA = (0.2126, 0.7152, 0.0722)
#: what ``ImageAperture(channels=)`` takes: one kernel (the luminance) or one per colour channel
CHANNELS = ("luminance", "rgb")


def _tent_integral(t):
    """``int_{-inf}^t max(0, 1 - |u|) du``."""
    t = np.clip(t, -1.0, 1.0)
    return np.where(t < 0, 0.5 * (t + 1.0) ** 2, 1.0 - 0.5 * (1.0 - t) ** 2)


def _axis_weights(edges, ray):
    """Share of each image pixel's mass (columns, between ``edges``) that kernel pixel ``d``
    receives: area coverage of ``[d - 1/2, d + 1/2]`` (``ray=False``) or the bilinear tent
    around ``d`` (``ray=True``).  Returns ``(A (2h+1, n), h, lo, hi, full)``: per kernel pixel the
    image pixels it touches (``lo..hi``) and whether its window lies inside the edges."""
    reach = 1.0 if ray else 0.5
    far = float(max(abs(edges[0]), abs(edges[-1])))
    h = max(int(math.ceil(far + reach)) - 1, 0)
    d = np.arange(-h, h + 1, dtype=np.float64)[:, None]
    e0, e1 = edges[None, :-1], edges[None, 1:]
    if ray:
        a = (_tent_integral(e1 - d) - _tent_integral(e0 - d)) / (e1 - e0)
    else:
        a = np.maximum(np.minimum(d + 0.5, e1) - np.maximum(d - 0.5, e0), 0.0) / (e1 - e0)
    touch = a > 0
    lo = np.where(touch.any(axis=1), touch.argmax(axis=1), 0)
    hi = np.where(touch.any(axis=1), touch.shape[1] - 1 - touch[:, ::-1].argmax(axis=1), -1)
    dd = d[:, 0]
    full = (dd - reach >= edges[0]) & (dd + reach <= edges[-1])
    return a, h, lo, hi, full


def _range_extrema(w, lo_x, hi_x, lo_y, hi_y):
    """Min and max of ``w`` over the box ``lo_y..hi_y x lo_x..hi_x`` of every kernel pixel."""
    H = w.shape[0]
    cmin = np.empty((H, lo_x.size))
    cmax = np.empty((H, lo_x.size))
    for k, (a, b) in enumerate(zip(lo_x.tolist(), hi_x.tolist())):
        if b < a:
            cmin[:, k], cmax[:, k] = 1.0, 0.0  # touches nothing: never uniform
        else:
            cmin[:, k] = w[:, a:b + 1].min(axis=1)
            cmax[:, k] = w[:, a:b + 1].max(axis=1)
    kmin = np.empty((lo_y.size, lo_x.size))
    kmax = np.empty((lo_y.size, lo_x.size))
    for k, (a, b) in enumerate(zip(lo_y.tolist(), hi_y.tolist())):
        if b < a:
            kmin[k], kmax[k] = 1.0, 0.0
        else:
            kmin[k] = cmin[a:b + 1].min(axis=0)
            kmax[k] = cmax[a:b + 1].max(axis=0)
    return kmin, kmax


def _as_grey(image, label):
    """A 2-D float64 array of an aperture image: greyscale as it is, colour as luminance (with a
    warning), a 4-channel image's colour (its alpha where the colour is all zero)."""
    a = np.asarray(image)
    if a.dtype == np.bool_ or np.issubdtype(a.dtype, np.integer):
        raise TypeError(f"{label}: image has dtype {a.dtype}; pass linear float data, or a file path "
                        "(8/16-bit files are linearised when read)")
    if not np.issubdtype(a.dtype, np.floating):
        raise TypeError(f"{label}: image has unsupported dtype {a.dtype}; use float16, float32 or float64")
    a = a.astype(np.float64)
    if a.ndim == 3 and a.shape[2] in (1, 2):
        a = a[..., 0]
    elif a.ndim == 3 and a.shape[2] in (3, 4):
        rgb = a[..., :3]
        if not np.any(rgb) and a.shape[2] == 4:
            a = a[..., 3]
        elif np.array_equal(rgb[..., 0], rgb[..., 1]) and np.array_equal(rgb[..., 0], rgb[..., 2]):
            a = rgb[..., 0]
        else:
            warnings.warn(f"{label}: a colour image; its luminance (Rec. 709) is the aperture", RuntimeWarning,
                          stacklevel=4)
            a = rgb @ np.asarray(_LUMA)
    if a.ndim != 2 or a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"{label}: image must have shape (H, W) or (H, W, C) with C <= 4, got {np.shape(image)}")
    bad = ~np.isfinite(a)
    if bad.any():
        raise ValueError(f"{label}: image has {int(bad.sum())} non-finite (NaN/Inf) pixel(s)")
    if a.min() < 0:
        raise ValueError(f"{label}: image has {int((a < 0).sum())} negative pixel(s) (min {float(a.min())!r}); "
                         "an aperture is non-negative")
    if not a.max() > 0:
        raise ValueError(f"{label}: image is all zero: no aperture to take")
    return a


def _as_rgb(image, label):
    """An ``(H, W, 3)`` float64 array of a colour aperture image (``channels="rgb"``): a colour
    image's red, green and blue; a greyscale one (or a 4-channel image whose colour is all zero:
    its alpha) the same in all three.  Each channel is checked as :func:`_as_grey` checks the
    image, and must hold some light."""
    a = np.asarray(image)
    if a.dtype == np.bool_ or np.issubdtype(a.dtype, np.integer) or not np.issubdtype(a.dtype, np.floating):
        return _as_grey(image, label)  # its dtype error
    a = a.astype(np.float64)
    if a.ndim == 3 and a.shape[2] in (3, 4) and (np.any(a[..., :3]) or a.shape[2] == 3):
        rgb = np.ascontiguousarray(a[..., :3])
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            grey = _as_grey(image, label)
        return np.repeat(grey[..., None], 3, axis=2)
    if rgb.shape[0] == 0 or rgb.shape[1] == 0:
        raise ValueError(f"{label}: image must have shape (H, W) or (H, W, C) with C <= 4, got {np.shape(image)}")
    bad = ~np.isfinite(rgb)
    if bad.any():
        raise ValueError(f"{label}: image has {int(bad.sum())} non-finite (NaN/Inf) value(s)")
    if rgb.min() < 0:
        raise ValueError(f"{label}: image has {int((rgb < 0).sum())} negative value(s) (min {float(rgb.min())!r}); "
                         "an aperture is non-negative")
    for k, letter in enumerate("RGB"):
        if not rgb[..., k].max() > 0:
            raise ValueError(f"{label}: channels='rgb' but its {letter} channel is all zero: every channel "
                             "of a colour aperture needs some light (or use channels='luminance')")
    return rgb


def _luminance(rgb):
    """The Rec. 709 luminance of ``rgb`` (a grey image's one channel exactly, as :func:`_as_grey`
    takes it)."""
    if np.array_equal(rgb[..., 0], rgb[..., 1]) and np.array_equal(rgb[..., 0], rgb[..., 2]):
        return np.ascontiguousarray(rgb[..., 0])
    return rgb @ np.asarray(_LUMA)


class ImageAperture(Squeezable, Aperture):
    """An aperture from an image: a photographed out-of-focus point light, an oval, any shape.

    ``image`` is a path (read through :mod:`defocus_cl.io`: linear light) or an array
    ``(H, W)`` / ``(H, W, C)``; a colour image is taken as its luminance, with a warning.  The
    shape is centred on its centroid and normalised.  ``radius`` is the aperture's own radius in
    *image* pixels, not a blur radius: that image distance maps to the layer's blur radius
    ``|c|`` (default: half the image's larger side, so a shape drawn to touch the frame has
    radius ``|c|``; ``"moment"``: the radius of the disk with the same second moment).  The
    attribute ``radius`` holds it, in image pixels.
    The kernel at ``c`` is the area coverage of the scaled image (each image pixel a uniform
    square; in a two-level image -- a uniform, antialiased shape -- each rim pixel the part of its
    square behind a straight edge across the local gradient, which covers the pixel's value),
    point-reflected (rotated 180 degrees) for ``c < 0`` as the thin lens does;
    pixels that see only one image value get exactly that weight, so a shape whose kernel rows
    are single spans convolves in O(r) per pixel.  The ray model draws its samples from the
    image (low-discrepancy points weighted by the image; in a two-level image a rim pixel's
    covered part at the top value), and :meth:`ray_footprint` is exactly what they converge to
    (the same squares and cut rim pixels integrated against the bilinear tent).
    ``squeeze`` (``0.25 <= s <= 4``, default 1) stretches the image vertically by ``s`` (its
    kernels, its samples' ``y``; its ``support`` times ``max(1, s)``).

    ``channels="rgb"`` (opt-in; the default ``"luminance"`` is the above) makes a colour
    aperture: each of the image's red, green and blue has its own kernel, normalised on its own
    (:attr:`channel_apertures`, :meth:`~Aperture.channel_footprints`), all shifted together so
    that the luminance's centroid is the kernel centre, with the luminance's box and support;
    the rays take one set of points weighted per channel (:meth:`channel_samples`).  The models
    composite each channel with its own blurred alpha; the output alpha is the green's
    (docs/design.md §7).  The aperture's own :meth:`footprint` and :meth:`samples` stay the
    luminance's (what a monochrome consumer, ``dc.blur`` or the preview, sees).

    Examples
    --------
    >>> import numpy as np
    >>> img = np.zeros((9, 9)); img[2:7, 2:7] = 1.0          # a square aperture
    >>> k = ImageAperture(img, radius=2.5).kernel(2.5)
    >>> k.shape, round(float(k.sum()), 15), bool(np.all(k == k[2, 2]))
    ((5, 5), 1.0, True)
    """

    name = "image"
    ray_footprint_exact = True
    cacheable = True

    def __init__(self, image, *, radius=None, name=None, squeeze: float = 1.0, sample_rotation: float = 0.0,
                 channels: str = "luminance"):
        self.channels = choice("channels", channels, set(CHANNELS))
        self.path = None
        if isinstance(image, (str, os.PathLike)):
            self.path = os.fspath(image)
            from .. import io as dio  # only an image file needs it (OpenImageIO is imported there, lazily)
            image = dio.read_image(self.path)
        label = f"aperture image {self.path!r}" if self.path else "aperture image"
        if name is not None:
            self.name = str(name)
        elif self.path:
            self.name = os.path.basename(self.path)
        if self.channels == "rgb":
            rgb = _as_rgb(image, label)
            grey = _luminance(rgb)
        else:
            grey = _as_grey(image, label)
        self.sample_rotation = finite_real("sample_rotation", sample_rotation)
        self.squeeze = check_squeeze(squeeze)
        Hf, Wf = grey.shape
        total = grey.sum()
        ys, xs = np.arange(Hf) + 0.5, np.arange(Wf) + 0.5
        cy = float((grey.sum(axis=1) * ys).sum() / total)
        cx = float((grey.sum(axis=0) * xs).sum() / total)
        rows, cols = np.nonzero(grey.any(axis=1))[0], np.nonzero(grey.any(axis=0))[0]
        box = (int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1)
        y0, y1, x0, x1 = box
        if radius is None:
            image_radius = max(Hf, Wf) / 2.0
        elif isinstance(radius, str) and radius == "moment":
            X, Y = np.meshgrid(xs[x0:x1] - cx, ys[y0:y1] - cy)
            image_radius = math.sqrt(2.0 * float((grey[y0:y1, x0:x1] / total * (X * X + Y * Y)).sum()))
            if not image_radius > 0:
                raise ValueError(f"{label}: radius='moment' of a one-pixel shape is 0; give radius= in pixels")
        else:
            image_radius = finite_real("radius", radius)
            if image_radius <= 0:
                raise ValueError(f"{label}: radius must be > 0 image pixels (or 'moment'), got {radius!r}")
        self._shape_from(grey, total, cx, cy, box, float(image_radius))
        self._channel_aps = None
        if self.channels == "rgb":
            # each channel its own kernel, normalised on its own, on the luminance's centre, box
            # and support (so that the three share sample points and one vignetting disk)
            aps = []
            for k, letter in enumerate("rgb"):
                ch = object.__new__(ImageAperture)
                ch.channels, ch.path, ch.name = "luminance", self.path, f"{self.name}[{letter}]"
                ch.sample_rotation, ch.squeeze = self.sample_rotation, self.squeeze
                ch._shape_from(rgb[..., k], rgb[..., k].sum(), cx, cy, box, self.radius,
                               support=self._unsqueezed_support)
                ch._channel_aps = None
                aps.append(ch)
            self._channel_aps = tuple(aps)
            self._digest = hashlib.blake2b("".join(a._digest for a in aps).encode() + self._digest.encode(),
                                           digest_size=16).hexdigest()

    def _shape_from(self, grey, total, cx, cy, box, image_radius, support=None):
        """The weights, edges, rim and support of the image ``grey`` (its sum ``total``) over its
        box ``(y0, y1, x0, x1)``, centred on ``(cx, cy)`` (image pixels) and scaled by
        ``image_radius``; ``support``: the unsqueezed support to take instead of its own."""
        y0, y1, x0, x1 = box
        w = grey[y0:y1, x0:x1] / total
        self.radius = float(image_radius)
        #: image pixel edges in units of image_radius (so that scaling by |coc| gives layer pixels),
        #: from the centroid
        self._ex = (np.arange(x0, x1 + 1, dtype=np.float64) - cx) / image_radius
        self._ey = (np.arange(y0, y1 + 1, dtype=np.float64) - cy) / image_radius
        w = np.ascontiguousarray(w)
        w.flags.writeable = False
        self._w = w
        #: rim pixels of a two-level shape, each cut by its straight edge (area coverage only)
        self._rim = _rim_polygons(w)
        if self._rim is not None:
            inner = w.copy()
            inner[self._rim[0], self._rim[1]] = 0.0
            self._rim_mass = w[self._rim[0], self._rim[1]]
            self._w_inner = inner
        if support is None:
            ny, nx = np.nonzero(w)
            fx = np.maximum(np.abs(self._ex[nx]), np.abs(self._ex[nx + 1]))
            fy = np.maximum(np.abs(self._ey[ny]), np.abs(self._ey[ny + 1]))
            support = float(np.sqrt(fx * fx + fy * fy).max()) * (1 + 1e-12)
        self._unsqueezed_support = support
        self._digest = hashlib.blake2b(w.tobytes() + np.asarray([cx, cy, image_radius]).tobytes() + str(w.shape).encode(),
                                       digest_size=16).hexdigest()

    def key(self):
        if self._channel_aps is None:
            return (self.name, self._digest, self.sample_rotation, self.squeeze)
        return (self.name, self._digest, self.sample_rotation, self.squeeze, self.channels)

    def __repr__(self):
        what = repr(self.path) if self.path else f"<{self._w.shape[1]}x{self._w.shape[0]} array>"
        extra = f", channels={self.channels!r}" if self._channel_aps is not None else ""
        return f"ImageAperture({what}, radius={self.radius!r}, squeeze={self.squeeze!r}{extra})"

    @property
    def channel_apertures(self):
        """With ``channels="rgb"``: the three monochrome apertures of the red, green and blue
        channels (each normalised on its own, all on the luminance's centroid, box and support);
        None with ``channels="luminance"``."""
        return self._channel_aps

    def with_squeeze(self, squeeze):
        """A copy of this aperture with squeeze ``squeeze`` (checked; its channels' too)."""
        new = super().with_squeeze(squeeze)
        if self._channel_aps is not None:
            new._channel_aps = tuple(a.with_squeeze(new.squeeze) for a in self._channel_aps)
        return new

    @property
    def weights(self) -> np.ndarray:
        """The image's normalised weights over its non-zero bounding box (read-only)."""
        return self._w

    def _kernel(self, coc, ray):
        sgn = 1.0 if coc > 0 else -1.0
        radius = abs(coc)   # the blur radius, in layer pixels
        tall = radius * self.squeeze   # the vertical one (the image stretched by the squeeze)
        rim = self._rim
        w, ex, ey = self._w, self._ex * radius, self._ey * tall
        spread = w if rim is None else self._w_inner
        if sgn < 0:  # point reflection: the image rotated by 180 degrees
            w, ex, ey, spread = w[::-1, ::-1], -ex[::-1], -ey[::-1], spread[::-1, ::-1]
        ax, hx, lox, hix, fullx = _axis_weights(ex, ray)
        ay, hy, loy, hiy, fully = _axis_weights(ey, ray)
        h = max(hx, hy)
        k = np.zeros((2 * h + 1, 2 * h + 1))
        k[h - hy:h + hy + 1, h - hx:h + hx + 1] = ay @ spread @ ax.T
        if rim is not None:  # rim pixels: their covered part, not their whole square
            image_radius = self.radius
            x0, y0 = self._ex[0], self._ey[0]
            (_splat_rim if ray else _scatter_rim)(k, h, rim, self._rim_mass, lambda u: sgn * radius * (x0 + u / image_radius),
                                                  lambda v: sgn * tall * (y0 + v / image_radius))
        # a kernel pixel that sees one image value v (and no rim pixel's edge) gets exactly
        # v / (pixel area), so that equal weights stay equal (the span structure of a uniform
        # shape is exact)
        kmin, kmax = _range_extrema(w, lox, hix, loy, hiy)
        area = (ex[1] - ex[0]) * (ey[1] - ey[0])
        uniform = (kmin == kmax) & fully[:, None] & fullx[None, :]
        if rim is not None:
            edge = np.zeros(w.shape)
            edge[rim[0], rim[1]] = 1.0
            if sgn < 0:
                edge = edge[::-1, ::-1]
            uniform &= _range_extrema(edge, lox, hix, loy, hiy)[1] == 0
        sub = k[h - hy:h + hy + 1, h - hx:h + hx + 1]
        sub[uniform] = kmax[uniform] / area
        # a pixel covered to rounding (the sum of its parts) is full: it joins its row's span
        full = self._w.max() / area
        k[k >= full * (1.0 - 1e-9)] = full
        k[k < 1e-300] = 0.0
        return k

    def coverage(self, coc):
        """The area coverage of the image scaled to ``|coc|`` (point-reflected for ``coc < 0``)."""
        return self._kernel(coc, ray=False)

    def ray_coverage(self, coc):
        """The same image integrated against the bilinear tent: what its samples converge to."""
        return self._kernel(coc, ray=True)

    def samples(self, n):
        """Points of a low-discrepancy (R2) sequence over the shape's bounding box, each
        weighted by the image value under it (in a two-level image, a rim pixel's covered part
        weighs the top value and the rest 0, as in the kernels); points of weight 0 are dropped.
        With ``channels="rgb"`` these are the luminance's (:meth:`channel_samples` gives the
        channels' weights)."""
        u, v, px, py, s = self._points(n)
        wt = self._weights_at(u, v, px, py)
        keep = wt > 0
        wt = wt[keep]
        return s[keep], wt / wt.sum()

    def channel_samples(self, n):
        """With ``channels="rgb"``: one set of points (:meth:`samples`' sequence over the shared
        box) and per point the weight of each channel, ``(m, 3)``, each column summing to 1 (a
        point is kept where some channel has weight); with ``channels="luminance"``, None."""
        if self._channel_aps is None:
            return None
        u, v, px, py, s = self._points(n)
        wt = np.stack([a._weights_at(u, v, px, py) for a in self._channel_aps], axis=1)
        keep = wt.max(axis=1) > 0
        wt = wt[keep]
        sums = [np.ascontiguousarray(wt[:, k]).sum() for k in range(3)]  # as samples() sums them
        return s[keep], wt / np.asarray(sums)

    def _points(self, n):
        """``(u, v, px, py, s)``: the R2 sequence's unit coordinates over the box, the image
        pixel under each, and the aperture points ``s`` (squeezed)."""
        n = positive_int("samples", n)
        w = self._w
        fill = np.count_nonzero(w) / w.size
        m = int(math.ceil(n / fill)) + 8
        g = 1.32471795724474602596  # the plastic number
        i = np.arange(1, m + 1, dtype=np.float64)
        off = (self.sample_rotation / (2 * math.pi)) % 1.0
        u = (0.5 + off + i / g) % 1.0
        v = (0.5 + off + i / (g * g)) % 1.0
        H, W = w.shape
        px = np.minimum((u * W).astype(np.int64), W - 1)
        py = np.minimum((v * H).astype(np.int64), H - 1)
        x = self._ex[0] + u * (self._ex[-1] - self._ex[0])
        y = self._ey[0] + v * (self._ey[-1] - self._ey[0])
        if self.squeeze != 1.0:
            y = y * self.squeeze
        return u, v, px, py, np.stack([x, y], axis=1)

    def _weights_at(self, u, v, px, py):
        """The image's weight at the points of :meth:`_points`."""
        w = self._w
        H, W = w.shape
        wt = w[py, px]
        if self._rim is not None:  # a rim pixel of a two-level shape: its covered part, at the top value
            iy, ix, _, _, _, (nx, ny, off) = self._rim
            at = np.full(w.shape, -1, dtype=np.int64)
            at[iy, ix] = np.arange(iy.size)
            q = at[py, px]
            on = q >= 0
            qq = q[on]
            inside = nx[qq] * (u[on] * W) + ny[qq] * (v[on] * H) <= off[qq]
            wt[on] = np.where(inside, w.max(), 0.0)
        return wt
