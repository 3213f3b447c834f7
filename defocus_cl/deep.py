"""Deep OpenEXR input: a renderer's deep samples binned by circle of confusion into layers.

A deep pixel holds any number of samples, each with premultiplied colour and alpha at a
depth ``Z`` (a *point* sample), or spread evenly over ``Z .. ZBack`` (a *volume* sample,
``ZBack > Z``).  :func:`load_deep` turns them into a layered :class:`~defocus_cl.Scene`
for a given camera (docs/deep.md):

1. every sample gets its signed radius ``c(z) = K (1/d_o - 1/z)``
   (:meth:`~defocus_cl.ThinLens.coc`; ``z = inf`` is valid: ``c = K / d_o``); a volume
   sample covers ``c(Z) .. c(ZBack)``;
2. the range of ``c`` is cut into the fewest equal slices no wider than
   ``2 * coc_tolerance`` (their edges are :func:`defocus_cl.rgbd.coc_edges`), so no sample's
   blur radius moves by more than ``coc_tolerance`` px;
3. a volume sample is split across the slices it spans, Beer-Lambert style: the piece
   covering a fraction ``f`` of its depth extent gets alpha ``1 - (1 - a)^f`` and its colour
   scaled by the same ratio as its alpha (by ``f`` where ``a = 0``), so that the pieces
   composited with *over* give back the sample exactly;
4. a volume is also cut at the depths (``Z``, ``ZBack``) of the other samples of its pixel
   that fall inside it, so that a point inside fog sees only the fog in front of it;
5. within a slice each pixel's pieces are composited front to back (premultiplied *over*,
   ordered by depth), and the slice becomes one :class:`~defocus_cl.Layer` at its
   representative radius: the middle of the radii its pieces cover (exact for a slice whose
   samples share one depth, as a layered scene written as deep samples has).

Samples whose ``Z`` is NaN or not beyond the lens' focal length (zero, negative, or so near
that no real image forms) have no place in the scene: by default they are
dropped with one warning giving their count (``invalid_z="raise"`` refuses the file).  A
``ZBack`` that is NaN, before ``Z``, or infinite behind a finite ``Z`` makes the sample a point
sample at ``Z`` (counted in a warning too).

Two overlapping volume samples of one pixel are cut at each other's ends and their coincident
pieces merged into one medium (:func:`_merge_coincident`): the limit of the two interleaved
in ever thinner layers, which *over* in either order is not.
"""
from __future__ import annotations

import dataclasses
import math
import os
import warnings

import numpy as np

from . import io as dio
from .camera import FIELDS, ThinLens
from .errors import DefocusError
from .rgbd import DEFAULT_COC_TOLERANCE, coc_edges
from .scene import ALPHA_TOLERANCE, Layer, Scene
from ._cache import LRU
from ._validate import choice, finite_positive

__all__ = ["DeepImage", "DeepScene", "DeepFileError", "load_deep", "read_deep_exr", "write_deep_exr", "sliced_size",
           "DEFAULT_COC_TOLERANCE", "INVALID_Z"]

#: the most slices one scene may need (beyond it the radii or the Z units are wrong)
MAX_SLICES = 10000
# DEFAULT_COC_TOLERANCE, the largest change of a sample's blur radius the slicing allows (px),
# is the one of RGB-D slicing (defocus_cl.rgbd), imported above and handed on here.
#: policies for samples whose Z is NaN or not beyond the focal length (zero, negative, too near)
INVALID_Z = ("drop", "raise")
_COLOUR = dio.COLOUR_CHANNELS
#: the samples :func:`sliced_size` read, kept for the :func:`load_deep` of the same file that
#: follows it (the command line asks for both): taken out by that load, so held only between
_READ = LRU(1)
#: old names kept for one release, with a DeprecationWarning: ``old name -> new name``
_DEPRECATED = {"frame_size": "sliced_size"}


def __getattr__(name):
    if name in _DEPRECATED:
        new = _DEPRECATED[name]
        warnings.warn(f"defocus_cl.deep.{name} is deprecated; use defocus_cl.deep.{new}", DeprecationWarning,
                      stacklevel=2)
        return globals()[new]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class DeepFileError(DefocusError, ValueError):
    """A deep image cannot make a scene (not deep, a channel missing, bad samples); the message
    names the file and the value."""


@dataclasses.dataclass
class DeepImage:
    """The samples of a deep image, pixel by pixel (row-major) and front to back as given.

    Attributes
    ----------
    height, width : int
    counts : ndarray, shape (height * width,), int64
        Samples of each pixel.
    rgba : ndarray, shape (S, 4), float32 or float64
        Premultiplied linear colour and alpha of the ``S = counts.sum()`` samples.
    z : ndarray, shape (S,)
        Front depth of each sample, metres (``inf``: at infinity).
    zback : ndarray, shape (S,)
        Back depth; equal to ``z`` for a point sample.
    attributes : dict
        The file's ``defocus_cl:*`` header attributes (the camera, when written by
        :func:`write_deep_exr`).
    source : str
        The file (or ``"deep image"``), named in messages.
    """

    height: int
    width: int
    counts: np.ndarray
    rgba: np.ndarray
    z: np.ndarray
    zback: np.ndarray
    attributes: dict = dataclasses.field(default_factory=dict)
    source: str = "deep image"

    def __post_init__(self):
        self.counts = np.asarray(self.counts, dtype=np.int64).reshape(-1)
        self.rgba = np.asarray(self.rgba)
        if self.rgba.dtype not in (np.float32, np.float64):
            self.rgba = self.rgba.astype(np.float64)
        self.z = np.asarray(self.z, dtype=np.float64).reshape(-1)
        self.zback = np.asarray(self.zback, dtype=np.float64).reshape(-1)
        n = int(self.counts.sum())
        if self.counts.size != self.height * self.width or (self.counts < 0).any():
            raise ValueError(f"{self.source}: counts must hold {self.height * self.width} non-negative sample "
                             f"counts ({self.width} x {self.height} px), got {self.counts.size}")
        if self.rgba.shape != (n, 4) or self.z.shape != (n,) or self.zback.shape != (n,):
            raise ValueError(f"{self.source}: {n} samples need rgba of shape ({n}, 4) and z, zback of shape "
                             f"({n},), got {self.rgba.shape}, {self.z.shape}, {self.zback.shape}")

    @property
    def pixel(self) -> np.ndarray:
        """The pixel (row-major index) of each sample."""
        return np.repeat(np.arange(self.counts.size), self.counts)

    @classmethod
    def from_scene(cls, scene: Scene) -> "DeepImage":
        """One point sample per layer and pixel where the layer holds anything, at the layer's
        depth (a layer placed by ``coc`` is put at the camera's depth for it)."""
        if not isinstance(scene, Scene):
            raise TypeError(f"scene must be a defocus_cl.Scene, got {type(scene).__name__}")
        H, W = scene.shape
        depths = []
        for lay, c in zip(scene.layers, scene.cocs):
            if lay.depth is not None:
                depths.append(float(lay.depth))
            elif scene.camera is None:
                raise ValueError(f"{lay.label}: is placed by coc={c!r} px and the scene has no camera to turn "
                                 "it into a depth; give the scene a camera (or the layer a depth)")
            elif c > scene.camera.coc(math.inf):
                raise ValueError(f"{lay.label}: coc={c!r} px lies beyond the radius of a plane at infinity "
                                 f"({scene.camera.coc(math.inf):.6g} px) for the scene's camera: no depth gives it")
            else:
                depths.append(scene.camera.depth_at_coc(c, clip=True))
        masks = [lay.content().reshape(-1) for lay in scene.layers]
        counts = np.sum(masks, axis=0).astype(np.int64)
        # pixel-major order, layers front to back within a pixel
        layer_of = np.concatenate([np.full(int(m.sum()), k) for k, m in enumerate(masks)])
        pix_of = np.concatenate([np.nonzero(m)[0] for m in masks])
        order = np.lexsort((layer_of, pix_of))
        layer_of, pix_of = layer_of[order], pix_of[order]
        rgba = np.empty((pix_of.size, 4), dtype=np.float64)
        for k, lay in enumerate(scene.layers):
            sel = layer_of == k
            rgba[sel] = lay.rgba.reshape(-1, 4)[pix_of[sel]]
        z = np.asarray(depths, dtype=np.float64)[layer_of]
        attrs = {} if scene.camera is None else scene.camera.to_attributes(dio.ATTR_PREFIX)
        return cls(H, W, counts, rgba, z, z.copy(), attrs, "scene")

    def camera(self):
        """The camera of the ``defocus_cl:*`` header attributes, or None when there are none."""
        try:
            return ThinLens.from_attributes(self.attributes, dio.ATTR_PREFIX)
        except (TypeError, ValueError) as exc:
            raise DeepFileError(f"{self.source}: camera attributes: {exc}") from None


def read_deep_exr(path, *, progress=None) -> DeepImage:
    """Read a deep OpenEXR file's samples (channels ``R, G, B, A, Z``, optional ``ZBack``).

    Raises :class:`DeepFileError` naming the file for a flat image and for missing or
    mismatched channels; :class:`~defocus_cl.io.ImageIOError` when it cannot be read.
    ``progress(done, total, what)`` is called after each channel read."""
    path = os.fspath(path)
    if not dio.is_deep(path):
        raise DeepFileError(f"{path}: is not a deep image (no deep samples in its header); a flat EXR is "
                            "read with load_scene (layered EXR) or read_image")
    names = [str(n) for n in dio.read_spec(path)[2]]
    if "Z" not in names:
        raise DeepFileError(f"{path}: has no Z channel (channels: {', '.join(names)}); a deep image for "
                            "defocus needs each sample's depth in Z")
    if "A" not in names:
        per = [n for n in ("AR", "AG", "AB") if n in names]
        what = (f"per-channel alpha {', '.join(per)} is not supported" if per else "has no alpha channel A")
        raise DeepFileError(f"{path}: {what} (channels: {', '.join(names)}); samples need one alpha A")
    have = [c for c in _COLOUR if c in names]
    if have and len(have) < 3:
        missing = [c for c in _COLOUR if c not in names]
        raise DeepFileError(f"{path}: mismatched colour channels: has {', '.join(have)} but not "
                            f"{', '.join(missing)} (channels: {', '.join(names)})")
    grey = not have
    if grey and "Y" not in names:
        raise DeepFileError(f"{path}: has no colour channels R, G, B (or Y) (channels: {', '.join(names)})")
    wanted = (("Y",) if grey else _COLOUR) + ("A", "Z", "ZBack")
    h, w, _, attrs, counts, values = dio.read_deep(path, wanted, progress=progress)
    n = int(counts.sum())
    rgba = np.empty((n, 4), dtype=np.float32)
    for k, c in enumerate(_COLOUR):
        rgba[:, k] = values["Y" if grey else c]
    rgba[:, 3] = values["A"]
    z = values["Z"].astype(np.float64)
    zback = values["ZBack"].astype(np.float64) if "ZBack" in values else z.copy()
    return DeepImage(h, w, counts, rgba, z, zback, attrs, path)


def write_deep_exr(path, source):
    """Write a deep OpenEXR file atomically: ``source`` a :class:`~defocus_cl.Scene` (each
    layer's pixels with anything in them become point samples at the layer's depth, with the
    camera in the header) or a :class:`DeepImage`.  Channels ``R, G, B, A, Z`` (float), and
    ``ZBack`` when any sample is a volume.  Returns ``path``.

    Examples
    --------
    >>> import numpy as np, os, tempfile, defocus_cl as dc
    >>> from defocus_cl import deep
    >>> cam = dc.ThinLens(focal_length=0.05, f_number=2, focus_distance=2.0, pixel_pitch=1e-4)
    >>> scene = dc.Scene([dc.Layer(np.full((4, 5, 4), 0.5), depth=1.5),
    ...                   dc.Layer(np.ones((4, 5, 4)), depth=4.0)], camera=cam)
    >>> path = deep.write_deep_exr(os.path.join(tempfile.mkdtemp(), "shot.exr"), scene)
    >>> back = deep.load_deep(path)      # the camera comes from the file's header
    >>> len(back), [round(c, 6) for c in back.cocs] == [round(c, 6) for c in scene.cocs]
    (2, True)
    """
    if isinstance(source, Scene):
        source = DeepImage.from_scene(source)
    if not isinstance(source, DeepImage):
        raise TypeError(f"source must be a defocus_cl.Scene or a DeepImage, got {type(source).__name__}")
    values = {c: source.rgba[:, k] for k, c in enumerate(_COLOUR + ("A",))}
    values["Z"] = source.z
    if np.any(source.zback != source.z):
        values["ZBack"] = source.zback
    return dio.write_deep(path, source.height, source.width, source.counts, values,
                          attributes=source.attributes)


# ---------------------------------------------------------------------------
# slicing
# ---------------------------------------------------------------------------
def _ranges(starts, lengths):
    """``concatenate([arange(s, s + n) for s, n in zip(starts, lengths)])``, vectorised."""
    lengths = np.asarray(lengths, dtype=np.int64)
    first = np.repeat(np.cumsum(lengths) - lengths, lengths)
    return np.repeat(np.asarray(starts, dtype=np.int64), lengths) + (np.arange(int(lengths.sum())) - first)


def _checked(deep: DeepImage, invalid_z: str, camera: ThinLens) -> DeepImage:
    """``deep`` with the input policy (module docs) applied: bad colour or alpha raises,
    invalid Z is dropped (with a warning) or raises, bad ZBack becomes a point sample."""
    src = deep.source
    rgba = deep.rgba
    bad_a = ~np.isfinite(rgba[:, 3])
    if bad_a.any():
        raise DeepFileError(f"{src}: {int(bad_a.sum())} sample(s) have NaN/Inf alpha")
    lo, hi = (float(rgba[:, 3].min()), float(rgba[:, 3].max())) if rgba.size else (0.0, 0.0)
    if lo < -ALPHA_TOLERANCE or hi > 1 + ALPHA_TOLERANCE:
        raise DeepFileError(f"{src}: sample alpha must lie in [0, 1], got range [{lo:.6g}, {hi:.6g}]")
    clamp = lo < 0 or hi > 1
    if clamp:
        n = int(np.count_nonzero((rgba[:, 3] < 0) | (rgba[:, 3] > 1)))
        warnings.warn(f"{src}: {n} sample alpha value(s) within {ALPHA_TOLERANCE} outside [0, 1] clamped",
                      RuntimeWarning, stacklevel=4)
        rgba = rgba.copy()
        np.clip(rgba[:, 3], 0.0, 1.0, out=rgba[:, 3])
    bad_c = ~np.isfinite(rgba[:, :3]).all(axis=1)
    if bad_c.any():
        raise DeepFileError(f"{src}: {int(bad_c.sum())} sample(s) have NaN/Inf colour")
    z, zb = deep.z, deep.zback
    bad_z = ~(z > camera.focal_length)    # NaN, zero, negative, too near (and -inf); +inf is valid
    keep = ~bad_z
    if bad_z.any():
        i = int(np.nonzero(bad_z)[0][0])
        p = int(deep.pixel[i])
        first = f"first at pixel (x={p % deep.width}, y={p // deep.width}): Z = {float(z[i])!r}"
        if invalid_z == "raise":
            raise DeepFileError(f"{src}: {int(bad_z.sum())} sample(s) have an invalid Z (NaN, or not beyond the "
                                f"focal length {camera.focal_length:g} m; "
                                f"{first}); pass invalid_z='drop' to leave them out")
        warnings.warn(f"{src}: {int(bad_z.sum())} sample(s) with an invalid Z (NaN, or not beyond the focal "
                      f"length {camera.focal_length:g} m; {first}) "
                      "dropped", RuntimeWarning, stacklevel=4)
    with np.errstate(invalid="ignore"):
        bad_zb = keep & ~((zb >= z) & ~(np.isinf(zb) & np.isfinite(z)))
    zb = np.where(bad_zb, z, zb)
    if bad_zb.any():
        warnings.warn(f"{src}: {int(bad_zb.sum())} sample(s) with a ZBack that is NaN, before Z or infinite "
                      "taken as point samples at Z", RuntimeWarning, stacklevel=4)
    if keep.all() and not bad_zb.any() and not clamp:
        return deep
    pix = deep.pixel[keep]
    counts = np.bincount(pix, minlength=deep.counts.size).astype(np.int64)
    return DeepImage(deep.height, deep.width, counts, rgba[keep], z[keep], zb[keep], deep.attributes, src)


def _coc_range(deep, cf, cb, tolerance):
    """``(c_min, c_max)`` of the samples, refused when it needs more than MAX_SLICES slices."""
    lo, hi = float(cf.min()), float(cb.max())
    if (hi - lo) / (2.0 * tolerance) > MAX_SLICES:
        raise DeepFileError(f"{deep.source}: the samples' blur radii span {lo:.6g} .. {hi:.6g} px, more than "
                            f"{MAX_SLICES} slices of {2 * tolerance:g} px; check the camera and the units of Z "
                            "(z_scale), or raise coc_tolerance")
    return lo, hi


def _slice_count(deep: DeepImage, camera: ThinLens, tolerance: float) -> int:
    """The layers :func:`_slice` makes, at most (a volume ending on a slice edge may leave
    that slice empty), from the samples' radii alone: no pixel is composited."""
    if deep.z.size == 0:
        raise DeepFileError(f"{deep.source}: has no valid samples: nothing to make a scene of")
    cf, cb = camera.coc(deep.z), camera.coc(deep.zback)
    edges = coc_edges(*_coc_range(deep, cf, cb, tolerance), tolerance)
    n = edges.size - 1
    k0 = np.clip(np.searchsorted(edges, cf, side="right") - 1, 0, n - 1)
    k1 = np.clip(np.searchsorted(edges, cb, side="right") - 1, 0, n - 1)
    spans = np.zeros(n + 1, dtype=np.int64)
    np.add.at(spans, k0, 1)
    np.add.at(spans, k1 + 1, -1)
    return int(np.count_nonzero(np.cumsum(spans)[:n]))


def _slice(deep: DeepImage, camera: ThinLens, tolerance: float, progress=None):
    """``(layers, edges, error)``: one layer per non-empty slice, front to back, the slice
    edges in px, and the largest distance in px of any piece's radius from its slice's."""
    if deep.z.size == 0:
        raise DeepFileError(f"{deep.source}: has no valid samples: nothing to make a scene of")
    # each pixel's samples by depth (front, then back, then file order)
    first = np.lexsort((deep.zback, deep.z, deep.pixel))
    z, zb, sample_pix = deep.z[first], deep.zback[first], deep.pixel[first]
    cf, cb = camera.coc(z), camera.coc(zb)
    edges = coc_edges(*_coc_range(deep, cf, cb, tolerance), tolerance)
    n = edges.size - 1
    zedge = camera.depth_at_coc(edges, clip=True)

    def slice_of(c):
        return np.clip(np.searchsorted(edges, c, side="right") - 1, 0, n - 1)

    k0, k1 = slice_of(cf), slice_of(cb)
    point = zb == z
    k1 = np.where(point, k0, k1)

    # a volume with another sample of its pixel inside it is cut at that sample's depths too
    # (and at the slice edges), so that every piece of a pixel and slice lies in front of or
    # behind every other: over in depth order is then their composite
    vol = np.flatnonzero(~point)
    counts = deep.counts
    start = (np.cumsum(counts) - counts)[sample_pix[vol]]
    o_own = np.repeat(vol, counts[sample_pix[vol]])
    j = _ranges(start, counts[sample_pix[vol]])
    c_own, c_val = np.concatenate([o_own, o_own]), np.concatenate([z[j], zb[j]])
    inner = (c_val > z[c_own]) & (c_val < zb[c_own])
    c_own, c_val = c_own[inner], c_val[inner]
    tangled = np.zeros(z.size, dtype=bool)
    if c_own.size:
        tv = np.unique(c_own)
        tangled[tv] = True
        own = np.concatenate([tv, tv, np.repeat(tv, k1[tv] - k0[tv]), c_own])
        val = np.concatenate([z[tv], zb[tv], zedge[_ranges(k0[tv] + 1, k1[tv] - k0[tv])], c_val])
        order = np.lexsort((val, own))
        own, val = own[order], val[order]
        same = (own[1:] == own[:-1]) & (val[1:] > val[:-1])
        t_lo, t_hi, t_src = val[:-1][same], val[1:][same], own[:-1][same]
        t_k = slice_of(camera.coc(0.5 * (t_lo + t_hi)))

    layers, error = [], 0.0
    for k in range(n):
        # the other samples' pieces in slice k, already by pixel and depth
        src = np.flatnonzero((k0 <= k) & (k1 >= k) & ~tangled)
        pt = point[src]
        zlo = np.where(pt, z[src], np.maximum(z[src], zedge[k]))
        zhi = np.where(pt, z[src], np.minimum(zb[src], zedge[k + 1]))
        keep = pt | (zhi > zlo)
        src, zlo, zhi = src[keep], zlo[keep], zhi[keep]
        if c_own.size:
            t = t_k == k
            if t.any():
                src = np.concatenate([src, t_src[t]])
                zlo, zhi = np.concatenate([zlo, t_lo[t]]), np.concatenate([zhi, t_hi[t]])
                order = np.lexsort((src, zhi, zlo, sample_pix[src]))
                src, zlo, zhi = src[order], zlo[order], zhi[order]
        if progress is not None:
            progress(k, n, f"slice {k + 1}/{n}")
        if src.size == 0:
            continue
        pt = point[src]
        with np.errstate(invalid="ignore"):   # inf - inf of points at infinity, unused
            f = np.where(pt, 1.0, (zhi - zlo) / np.where(pt, 1.0, zb[src] - z[src]))
        layers.append(_slice_layer(deep, camera, first[src], sample_pix[src], pt, f,
                                   camera.coc(zlo), camera.coc(zhi), len(layers)))
        error = max(error, layers[-1][1])
    if progress is not None:
        progress(n, n, f"{len(layers)} layers")
    return [lay for lay, _ in layers], edges, error


def _merge_coincident(pix, point, clo, chi, rgba):
    """Volume pieces of one pixel over the same depths (next to each other in the order given)
    merged into one medium: alpha ``1 - prod(1 - a_i)``; colour
    ``(sum of u_i c_i / a_i) * alpha / U`` with ``u_i = -log(1 - a_i)``, ``U = sum u_i`` (a piece
    of alpha 0 adds its colour ``c_i`` to the sum; ``U = 0`` gives the sum itself), and where a
    piece is opaque, the mean colour of the opaque pieces.  This is the limit of the two media
    interleaved in ever thinner layers; *over* in either order is not."""
    vol = ~point
    same = np.zeros(pix.size, dtype=bool)
    same[1:] = vol[1:] & vol[:-1] & (pix[1:] == pix[:-1]) & (clo[1:] == clo[:-1]) & (chi[1:] == chi[:-1])
    if not same.any():
        return pix, rgba
    starts = np.flatnonzero(~same)
    a = rgba[:, 3]
    opaque = a >= 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(opaque, 0.0, -np.log1p(-np.minimum(a, 1.0)))
        w = np.where((a > 0)[:, None], rgba[:, :3] * (u / np.where(a > 0, a, 1.0))[:, None], rgba[:, :3])
    U = np.add.reduceat(u, starts)
    n_opaque = np.add.reduceat(opaque.astype(np.int64), starts)
    alpha = np.where(n_opaque > 0, 1.0, -np.expm1(-U))
    with np.errstate(divide="ignore", invalid="ignore"):
        colour = np.add.reduceat(w, starts) * np.where(U > 0, alpha / np.where(U > 0, U, 1.0), 1.0)[:, None]
        opaque_colour = (np.add.reduceat(np.where(opaque[:, None], rgba[:, :3], 0.0), starts)
                         / np.maximum(n_opaque, 1)[:, None])
    out = np.empty((starts.size, 4))
    out[:, :3] = np.where((n_opaque > 0)[:, None], opaque_colour, colour)
    out[:, 3] = alpha
    return pix[starts], out


def _slice_layer(deep, camera, sample, pix, point, f, clo, chi, index):
    """``(layer, error)`` of one slice from its pieces, ordered by pixel and depth: ``sample``
    the index of each piece's sample in ``deep``, ``f`` its fraction of the sample's extent,
    ``clo .. chi`` the radii it covers."""
    rgba = deep.rgba[sample].astype(np.float64)
    a = rgba[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        ap = np.where(point | (a >= 1.0), a, -np.expm1(f * np.log1p(-a)))   # 1 - (1 - a)^f
        scale = np.where(point, 1.0, np.where(a > 0, ap / np.where(a > 0, a, 1.0), f))
    rgba[:, :3] *= scale[:, None]
    rgba[:, 3] = ap
    pix, rgba = _merge_coincident(pix, point, clo, chi, rgba)
    new = np.ones(pix.size, dtype=bool)
    new[1:] = pix[1:] != pix[:-1]
    idx = np.arange(pix.size)
    rank = idx - np.maximum.accumulate(np.where(new, idx, 0))
    H, W = deep.height, deep.width
    out = np.zeros((H * W, 4))
    T = np.ones(H * W)
    for r in range(int(rank.max()) + 1):       # front to back: premultiplied over
        s = np.flatnonzero(rank == r)
        p = pix[s]
        out[p] += T[p, None] * rgba[s]
        T[p] *= 1.0 - rgba[s, 3]
    lo, hi = float(clo.min()), float(chi.max())
    rep = 0.5 * (lo + hi)
    img = out.reshape(H, W, 4).astype(np.float32)
    depth = camera.depth_at_coc(rep, clip=True)
    name = f"slice{index}"
    layer = Layer(img, depth=depth, name=name) if math.isfinite(depth) else Layer(img, coc=rep, name=name)
    layer.placed_by_depth = True  # at infinity: placed by its radius, still a depth
    return layer, max(rep - lo, hi - rep)


class DeepScene(Scene):
    """A :class:`~defocus_cl.Scene` sliced from deep samples (see :func:`load_deep`).

    Besides the scene's own attributes: ``deep`` (the checked samples), ``coc_tolerance``,
    ``coc_edges`` (the slice edges in px; empty slices make no layer) and ``coc_error`` (the
    largest distance in px of a sample's radius from its layer's, at most ``coc_tolerance``).
    :meth:`with_camera` slices the samples again for the new camera, so the tolerance holds
    after a refocus or a new f-number too.
    """

    def __init__(self, deep: DeepImage, *, camera: ThinLens, coc_tolerance=DEFAULT_COC_TOLERANCE, progress=None):
        if not isinstance(deep, DeepImage):
            raise TypeError(f"deep must be a DeepImage, got {type(deep).__name__}")
        if not isinstance(camera, ThinLens):
            raise TypeError(f"camera must be a ThinLens, got {type(camera).__name__}")
        self.coc_tolerance = finite_positive("coc_tolerance", coc_tolerance)
        self.deep = deep
        layers, self.coc_edges, self.coc_error = _slice(deep, camera, self.coc_tolerance, progress)
        super().__init__(layers, camera=camera)

    def with_camera(self, camera: ThinLens) -> "DeepScene":
        """The same samples sliced for ``camera``."""
        return DeepScene(self.deep, camera=camera, coc_tolerance=self.coc_tolerance)


def _file_key(path):
    """``(path, modification time, size)`` of a file, or None when it cannot be looked at."""
    try:
        st = os.stat(path)
        return os.path.abspath(os.fspath(path)), st.st_mtime_ns, st.st_size
    except (OSError, TypeError, ValueError):
        return None


def _prepared(source, camera, coc_tolerance, invalid_z, z_scale, progress=None, quiet=False):
    """``(checked samples, camera, tolerance)`` of :func:`load_deep`'s arguments."""
    choice("invalid_z", invalid_z, set(INVALID_Z))
    tol = finite_positive("coc_tolerance", coc_tolerance)
    scale = finite_positive("z_scale", z_scale)
    if isinstance(source, DeepImage):
        deep = source
    else:
        key = _file_key(source)
        deep = _READ.get(key) if key is not None else None
        _READ.clear()
        if deep is None:
            deep = read_deep_exr(source, progress=progress)
        if quiet and key is not None:
            _READ.put(key, deep)
    if scale != 1.0:
        deep = dataclasses.replace(deep, z=deep.z * scale, zback=deep.zback * scale)
    if camera is None:
        camera = deep.camera()
        if camera is None:
            raise DeepFileError(f"{deep.source}: needs a camera to place its samples and its header has none "
                                f"({', '.join(dio.ATTR_PREFIX + a for a in FIELDS)}): pass "
                                "camera=ThinLens(...), or use a TOML scene file with [camera] and "
                                "[deep] image = ...")
    elif not isinstance(camera, ThinLens):
        raise TypeError(f"camera must be a ThinLens, got {type(camera).__name__}")
    if not quiet:
        return _checked(deep, invalid_z, camera), camera, tol
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return _checked(deep, invalid_z, camera), camera, tol


def sliced_size(source, *, camera=None, coc_tolerance=DEFAULT_COC_TOLERANCE, invalid_z="drop", z_scale=1.0):
    """``(height, width, layers)`` of the scene :func:`load_deep` slices ``source`` into (same
    arguments), from its samples' depths without compositing any pixel (the layer count is an
    upper bound: a volume that ends on a slice edge may leave a slice empty).  The samples are
    read and checked, and kept for a :func:`load_deep` of the same file that follows.
    (``frame_size``, its old name, is deprecated.)"""
    deep, camera, tol = _prepared(source, camera, coc_tolerance, invalid_z, z_scale, quiet=True)
    return deep.height, deep.width, _slice_count(deep, camera, tol)


def load_deep(source, *, camera=None, coc_tolerance=DEFAULT_COC_TOLERANCE, invalid_z="drop", z_scale=1.0,
              progress=None) -> DeepScene:
    """A layered scene from a deep OpenEXR file (or a :class:`DeepImage`).

    Parameters
    ----------
    source : str, os.PathLike or DeepImage
        A deep EXR with channels ``R, G, B`` (or ``Y``), ``A``, ``Z`` and optionally
        ``ZBack``; premultiplied linear colour, as OpenEXR defines.
    camera : ThinLens, optional
        The camera the scene is seen through; default the ``defocus_cl:*`` camera in the
        file's header (as :func:`write_deep_exr` writes it).  One of the two is needed.
    coc_tolerance : float
        The most, in pixels, that any sample's blur radius may move to its layer's (> 0);
        the fewest slices that keep it are made (module docs).
    invalid_z : {"drop", "raise"}
        Samples whose ``Z`` is NaN or not beyond the focal length (zero, negative, nearer than
        any real image forms): leave them out with a warning that
        counts them, or raise :class:`DeepFileError`.
    z_scale : float
        Metres per unit of the file's ``Z`` and ``ZBack`` (> 0): ``0.01`` for a renderer
        that writes centimetres.  ``Z`` is the planar depth in front of the lens.
    progress : callable, optional
        ``progress(done, total, what)`` (as :func:`defocus_cl.render` calls it): after each
        channel read, then after each slice.

    Returns
    -------
    DeepScene
        A :class:`~defocus_cl.Scene` (one layer per non-empty slice) that every model renders.
    """
    deep, camera, tol = _prepared(source, camera, coc_tolerance, invalid_z, z_scale, progress)
    return DeepScene(deep, camera=camera, coc_tolerance=tol, progress=progress)
