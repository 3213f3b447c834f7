"""Photographs with depth maps: an RGB(A) image and a per-pixel depth become layered slices.

How it works, and where it fails, is in docs/rgbd.md.  In short:

1. **Depth to inverse depth** (:func:`inverse_depth`): metric depth (metres, times
   ``scale``), disparity (``z = baseline * focal_px / (d + disparity_offset)``) or relative
   inverse depth as monocular estimators give it (mapped affinely in ``1/z`` onto ``near``
   and ``far``, or through two reference pixels of known depth).  Unknown depth (NaN,
   ``<= 0``, no disparity) is filled by one policy (:func:`fill_unknown`: the farthest
   known depth around the hole) with a warning naming the pixel count; infinite depth is
   valid (``c = K / d_o``).
2. **Slices in circle-of-confusion space** (:func:`coc_slices`): ``c = K (1/d_o - 1/z)``
   is linear in ``1/z``; the fewest levels such that every pixel's blur radius is within
   ``coc_tolerance`` px of a level, and a pixel between two levels is shared between
   exactly those two (at most ``2 coc_tolerance`` apart), its light split linearly in
   ``c``.  A level sits at ``c = 0`` whenever the focus plane is inside the data, so a
   refocused surface is sharp exactly.
3. **No seams, and plausible hidden content** (:func:`slice_layers`): the two shares of a
   pixel are made so that *over* gives the pixel back exactly; a farther slice continues
   under the nearer ones with their own colour where the surface is continuous, and with
   a push-pull fill of its own colour across a depth edge, as far as the nearer slices'
   blur can reveal it.

This module imports only NumPy and the package's lowest floors; ``Scene.from_depth`` builds
the :class:`~defocus_cl.Layer` objects from what it returns.
"""
from __future__ import annotations

import dataclasses
import math
import threading
import warnings

import numpy as np

from . import _threads
from .geometry import Box
from ._validate import finite_positive
from ._rgbd_masks import _box_of, _dilate, _fill, _max_box   # rgbd._fill, _box_of: bench_rgbd_edges swaps the fill

__all__ = ["DEPTH_KINDS", "DEFAULT_COC_TOLERANCE", "Slicing", "RGBDSource", "coc_slices", "coc_edges", "inverse_depth",
           "fill_unknown",
           "slice_layers", "Slice", "recover_highlights", "HIGHLIGHT_THRESHOLD", "HIGHLIGHT_GAIN", "EDGE_WINDOW",
           "REACH_SUPPORT"]

#: the depth encodings :func:`inverse_depth` understands
DEPTH_KINDS = ("metric", "disparity", "inverse")
#: the largest error, in pixels of blur radius, that slicing may add to any pixel (or deep sample:
#: :mod:`defocus_cl.deep` takes its default from here)
DEFAULT_COC_TOLERANCE = 0.5
#: a depth edge: ``c`` rises by more than ``2 coc_tolerance`` within this many pixels
EDGE_WINDOW = 2
#: reach of the fill in units of the blur radii (1.5: the Gaussian aperture's support)
REACH_SUPPORT = 1.5
#: highlight recovery: sRGB-encoded level above which a pixel counts as near clipping
HIGHLIGHT_THRESHOLD = 0.9
#: highlight recovery: the factor a fully clipped (encoded 1.0) pixel is scaled by
HIGHLIGHT_GAIN = 8.0


# ---------------------------------------------------------------------------
# slicing in circle-of-confusion space
# ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Slicing:
    """Slice levels in signed circle of confusion (pixels) and how values map onto them.

    ``levels`` is sorted (front first).  ``snapped[i]`` is True for a level that stands for a
    cluster of values no wider than ``2 tolerance``, all of which go to it whole;
    ``cluster[i]`` numbers the cluster (a run of values without a gap wider than
    ``2 tolerance``) the level belongs to.
    """

    levels: np.ndarray
    snapped: np.ndarray
    cluster: np.ndarray
    lower: np.ndarray  #: smallest value of each level's cluster
    upper: np.ndarray  #: largest value of each level's cluster
    tolerance: float

    def __len__(self):
        return int(self.levels.size)

    def assign(self, coc):
        """``(front, back, t)`` per value: the two levels sharing it and the back's share.

        ``front == back`` (and ``t == 0``) where a value goes whole to one level: a snapped
        cluster, or a value equal to a level.  Otherwise ``levels[front] < coc <
        levels[back]`` are neighbours of one cluster and ``t = (coc - levels[front]) /
        (levels[back] - levels[front])``: the front level carries ``1 - t`` of the value's
        light and the back ``t``, so the light-weighted mean radius is ``coc`` exactly.
        Values outside every cluster (not given to :func:`coc_slices`) go to the nearest
        level."""
        c = np.asarray(coc, dtype=np.float64)
        L = self.levels
        first = np.nonzero(np.r_[True, self.cluster[1:] != self.cluster[:-1]])[0]
        lastl = np.r_[first[1:] - 1, L.size - 1]
        clo = self.lower[first]
        k = np.clip(np.searchsorted(clo, c, side="right") - 1, 0, first.size - 1)
        f, l = first[k], lastl[k]
        i = np.clip(np.searchsorted(L, c, side="right") - 1, f, np.maximum(l - 1, f))
        j = np.minimum(i + 1, l)
        run = (j > i) & ~self.snapped[i]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(run, (c - L[i]) / np.where(run, L[j] - L[i], 1.0), 0.0)
        t = np.clip(t, 0.0, 1.0)
        front = np.where(run & (t >= 1.0), j, i)
        back = np.where(run & (t > 0.0) & (t < 1.0), j, front)
        t = np.where(back != front, t, 0.0)
        # a value in a gap between clusters (not given to coc_slices): the nearest level, whole
        gap = (c > self.upper[f]) & (k + 1 < first.size)
        if np.any(gap):
            nxt = first[np.minimum(k + 1, first.size - 1)]
            near_next = np.abs(L[nxt] - c) < np.abs(c - L[l])
            g = np.where(near_next, nxt, l)
            front = np.where(gap, g, front)
            back = np.where(gap, g, back)
            t = np.where(gap, 0.0, t)
        return front, back, t


def coc_edges(c_min, c_max, coc_tolerance=DEFAULT_COC_TOLERANCE) -> np.ndarray:
    """The fewest evenly spaced radii from ``c_min`` to ``c_max`` (both included) no more than
    ``2 coc_tolerance`` apart, as float64.

    ``n + 1`` values for ``n = max(1, ceil((c_max - c_min) / (2 coc_tolerance)))`` (a
    quotient a rounding error above a whole number counts as that number), so every value
    between two neighbours lies within ``coc_tolerance`` of the nearer one, and of their middle.
    ``c_min == c_max`` gives the two ends, equal.  Both slicings stand on it: the levels of a
    run of values in :func:`coc_slices`, and the slice edges of deep samples
    (:mod:`defocus_cl.deep`).

    >>> coc_edges(-1.0, 2.0, 0.5).tolist()
    [-1.0, 0.0, 1.0, 2.0]
    """
    tol = finite_positive("coc_tolerance", coc_tolerance)
    lo, hi = float(c_min), float(c_max)
    n = max(1, int(math.ceil((hi - lo) / (2.0 * tol) - 1e-12)))
    return np.linspace(lo, hi, n + 1)


def _even(a, b, tol):
    """Levels from ``a`` to ``b`` (both included): one when ``b <= a``, else :func:`coc_edges`."""
    return [float(a)] if b <= a else coc_edges(a, b, tol).tolist()


def coc_slices(coc, coc_tolerance=DEFAULT_COC_TOLERANCE, *, anchor=0.0) -> Slicing:
    """The fewest slice levels (signed circle of confusion, px) for the values ``coc``.

    Contract, for every finite value ``v`` of ``coc`` (NaN/Inf are ignored):

    * ``v`` lies within ``coc_tolerance`` of a level;
    * if ``v`` is not on a level it is shared (:meth:`Slicing.assign`) between the two
      levels around it, which are at most ``2 coc_tolerance`` apart, its light split
      linearly in ``c`` (so the light-weighted mean radius is exactly ``v``), or it belongs
      to a *snapped* cluster: a run of values no wider than ``2 coc_tolerance`` that goes
      whole to the one level at its middle;
    * values are grouped into clusters where sorted neighbours are no more than
      ``2 coc_tolerance`` apart; every cluster's smallest and largest values are levels
      (unless snapped), so a scene of a few exact depths gets exactly those levels;
    * when ``anchor`` (default 0, the focus plane) lies inside a cluster, it is a level, so a
      surface in focus is sharp exactly.

    The count is at most ``ceil(width / (2 coc_tolerance)) + 2`` per cluster; the levels
    between a cluster's ends are :func:`coc_edges`.  Deep-image samples are binned another
    way (:mod:`defocus_cl.deep`: equal slices from the smallest radius to the largest, which
    a volume sample may span, each sample whole in its slice) on the same :func:`coc_edges`.

    Examples
    --------
    >>> s = coc_slices([-3.0, -3.0, 0.0, 5.0])
    >>> s.levels.tolist()
    [-3.0, 0.0, 5.0]
    >>> coc_slices(np.linspace(-1.0, 2.0, 7)).levels.tolist()
    [-1.0, 0.0, 1.0, 2.0]
    """
    tol = finite_positive("coc_tolerance", coc_tolerance)
    v = np.asarray(coc, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        raise ValueError("coc_slices: no finite circle-of-confusion values to slice")
    u = np.unique(v)
    breaks = np.nonzero(np.diff(u) > 2 * tol)[0]
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks, [u.size - 1]])
    return slicing_of_clusters([(float(u[s]), float(u[e])) for s, e in zip(starts, ends)], tol, anchor=anchor)


def slicing_of_clusters(bounds, tol, *, anchor=0.0) -> Slicing:
    """The :class:`Slicing` of :func:`coc_slices` from its clusters: ``bounds`` lists the
    smallest and the largest value ``(a, b)`` of each, ascending (the device finds them
    without sorting: :func:`defocus_cl.rgbd_device.coc_slices`)."""
    levels, snapped, cluster, lower, upper = [], [], [], [], []
    for k, (a, b) in enumerate(bounds):
        if a <= anchor <= b:
            if max(anchor - a, b - anchor) <= tol:
                lv, snap = [float(anchor)], a < b
            else:
                # a side within tol of the anchor needs no level of its own: it snaps to the anchor
                lv = (_even(a, anchor, tol)[:-1] if anchor - a > tol else []) + \
                     (_even(anchor, b, tol) if b - anchor > tol else [float(anchor)])
                snap = False
        elif b - a <= 2 * tol:
            lv, snap = [0.5 * (a + b)], a < b
        else:
            lv, snap = _even(a, b, tol), False
        levels += lv
        snapped += [snap] * len(lv)
        cluster += [k] * len(lv)
        lower += [a] * len(lv)
        upper += [b] * len(lv)
    return Slicing(levels=np.array(levels), snapped=np.array(snapped, bool), cluster=np.array(cluster),
                   lower=np.array(lower), upper=np.array(upper), tolerance=tol)


@dataclasses.dataclass
class RGBDSource:
    """What a scene made by ``Scene.from_depth`` was sliced from, kept so that a new camera
    (``Scene.with_camera``) slices it again: premultiplied ``rgba`` (H, W, 4), inverse depth
    (1/m, 0 at infinity, unknowns filled) and the slicing options; ``backend``: the OpenCL
    backend that makes the per-pixel maps (None: the host)."""

    rgba: np.ndarray
    inverse_depth: np.ndarray
    name: str = "rgbd"
    coc_tolerance: float = DEFAULT_COC_TOLERANCE
    fill: bool = True
    split_edges: bool = True
    backend: object = None


# ---------------------------------------------------------------------------
# depth maps
# ---------------------------------------------------------------------------
def _real(name, value):
    return finite_positive(name, value)


def inverse_depth(depth, *, kind="metric", scale=None, baseline=None, focal_px=None, disparity_offset=0.0,
                  near=None, far=None, references=None, name="depth"):
    """Inverse depth ``1/z`` (1/m; 0 at infinity) of a depth map, NaN where unknown.

    ``kind``:

    * ``"metric"``: ``z = depth * scale`` metres (``scale`` default 1; a 16-bit PNG in
      millimetres has ``scale=0.001``).  ``+inf`` is infinitely far (valid); NaN, ``<= 0``
      and ``-inf`` are unknown.
    * ``"disparity"``: pixels; ``z = baseline * focal_px / (depth + disparity_offset)``
      with ``baseline`` in metres and ``focal_px`` the focal length in pixels of the
      disparity map.  A disparity (plus offset) ``<= 0``, NaN or inf is unknown.
    * ``"inverse"``: relative inverse depth (larger is nearer, any affine scale), as
      monocular estimators give it.  Either ``near`` and ``far`` (metres; ``far`` may be
      ``inf``): the largest value maps to ``near``, the smallest to ``far``, affinely in
      ``1/z``; or ``references=((x0, y0, z0), (x1, y1, z1))``: two pixels of known depth.
      Values that map beyond infinity are unknown.
    """
    if kind not in DEPTH_KINDS:
        raise ValueError(f"{name}: depth kind must be one of {list(DEPTH_KINDS)}, got {kind!r}")
    d = np.asarray(depth)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.ndim != 2 or d.size == 0:
        raise ValueError(f"{name}: a depth map must be (H, W) or (H, W, 1), got shape {d.shape}")
    if not (np.issubdtype(d.dtype, np.floating) or np.issubdtype(d.dtype, np.integer)) or d.dtype == np.bool_:
        raise TypeError(f"{name}: depth has dtype {d.dtype}; pass numbers (float, or integer units)")
    d = d.astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        if kind == "metric":
            if baseline is not None or focal_px is not None or near is not None or far is not None \
                    or references is not None:
                raise ValueError(f"{name}: kind='metric' takes scale= only (baseline, focal_px, near, far and "
                                 "references are for the disparity and inverse kinds)")
            s = 1.0 if scale is None else _real(f"{name}: scale", scale)
            z = d * s
            w = np.where(z > 0, 1.0 / np.where(z > 0, z, 1.0), np.nan)
            w[np.isposinf(z)] = 0.0
        elif kind == "disparity":
            if baseline is None or focal_px is None:
                raise ValueError(f"{name}: kind='disparity' needs baseline= (metres) and focal_px= (the focal "
                                 f"length in pixels), got baseline={baseline!r}, focal_px={focal_px!r}")
            bf = _real(f"{name}: baseline", baseline) * _real(f"{name}: focal_px", focal_px)
            off = float(disparity_offset)
            if not math.isfinite(off):
                raise ValueError(f"{name}: disparity_offset must be finite, got {disparity_offset!r}")
            dd = (d if scale is None else d * _real(f"{name}: scale", scale)) + off
            w = np.where(np.isfinite(dd) & (dd > 0), dd / bf, np.nan)
        else:
            v = d if scale is None else d * _real(f"{name}: scale", scale)
            ok = np.isfinite(v)
            if not ok.any():
                raise ValueError(f"{name}: no finite value in the relative inverse depth")
            if references is not None:
                if near is not None or far is not None:
                    raise ValueError(f"{name}: give near/far or references, not both")
                try:
                    (x0, y0, z0), (x1, y1, z1) = references
                except (TypeError, ValueError):
                    raise ValueError(f"{name}: references must be ((x0, y0, z0), (x1, y1, z1)): two pixels and "
                                     f"their depths in metres, got {references!r}") from None
                pts = []
                for x, y, z in ((x0, y0, z0), (x1, y1, z1)):
                    if not (isinstance(x, (int, np.integer)) and isinstance(y, (int, np.integer))
                            and 0 <= x < v.shape[1] and 0 <= y < v.shape[0]):
                        raise ValueError(f"{name}: reference pixel ({x!r}, {y!r}) is outside the "
                                         f"{v.shape[1]} x {v.shape[0]} depth map")
                    zz = _real(f"{name}: reference depth", z)
                    pts.append((float(v[y, x]), 1.0 / zz))
                (v0, w0), (v1, w1) = pts
                if not (math.isfinite(v0) and math.isfinite(v1)) or v0 == v1:
                    raise ValueError(f"{name}: the two reference pixels must hold different finite values, got "
                                     f"{v0!r} and {v1!r}")
                a = (w1 - w0) / (v1 - v0)
                w = w0 + a * (v - v0)
            else:
                if near is None or far is None:
                    raise ValueError(f"{name}: kind='inverse' needs near= and far= (metres) or references=, got "
                                     f"near={near!r}, far={far!r}")
                n = _real(f"{name}: near", near)
                if isinstance(far, bool) or not isinstance(far, (int, float, np.floating, np.integer)) \
                        or not far > 0:
                    raise ValueError(f"{name}: far must be > 0 metres (or inf), got {far!r}")
                if not float(far) > n:
                    raise ValueError(f"{name}: far ({far!r}) must exceed near ({near!r})")
                lo, hi = float(v[ok].min()), float(v[ok].max())
                wf, wn = (0.0 if math.isinf(far) else 1.0 / float(far)), 1.0 / n
                if hi == lo:
                    w = np.where(ok, wn, np.nan)
                else:
                    w = wf + (v - lo) / (hi - lo) * (wn - wf)
            w = np.where(ok & (w >= 0), w, np.nan)
    return w


def read_photo(image, *, encoding=None, alpha_mode="premultiplied", highlights=False, name="rgbd"):
    """``(rgba, name)``: the photograph :meth:`defocus_cl.Scene.from_depth` slices, from a file
    (:func:`defocus_cl.io.read_image`) or an array (:func:`defocus_cl.io.decode_array`), with
    the opt-in highlight recovery (:func:`recover_highlights`) applied."""
    import os
    from . import io
    from ._validate import choice
    choice("from_depth: encoding", "linear" if encoding is None else encoding, io.ENCODINGS)
    choice("from_depth: alpha_mode", alpha_mode, io.ALPHA_MODES)
    if isinstance(image, (str, os.PathLike)):
        rgba, levels = io.read_image(image), None
        name = name if name != "rgbd" else str(image)
    else:
        srgb = encoding == "srgb"
        rgba, levels = io.decode_array(image, encoding="srgb" if srgb else "linear",
                                       alpha_mode="auto" if srgb else alpha_mode, name="from_depth: image")
    if highlights:
        opts = dict(highlights) if isinstance(highlights, dict) else {}
        levels = io.srgb_level(rgba) if levels is None else levels
        rgba = np.array(rgba, np.float64)
        rgba[..., :3] = recover_highlights(rgba[..., :3], levels, **opts)
    return rgba, name


def focus_inverse_depth(w, focus_at) -> float:
    """The inverse depth ``w`` (1/m) at the pixel ``focus_at = (x, y)`` that ``Scene.from_depth``
    focuses on; a clear error for a pixel outside the map or infinitely far."""
    try:
        fx, fy = focus_at
    except (TypeError, ValueError):
        raise ValueError(f"from_depth: focus_at must be a pixel (x, y), got {focus_at!r}") from None
    H, W = w.shape
    for v, n, lim in ((fx, "x", W), (fy, "y", H)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= v < lim:
            raise ValueError(f"from_depth: focus_at {n} must be an integer pixel in 0..{lim - 1}, got {v!r}")
    wf = float(w[fy, fx])
    if wf == 0:
        raise ValueError(f"from_depth: focus_at ({fx}, {fy}) is infinitely far; give the camera a finite "
                         "focus distance instead")
    return wf


def fill_unknown(w, *, name="depth"):
    """Fill NaN inverse depth with the farthest (smallest ``1/z``) known value around each hole.

    Unknown pixels are usually background seen by one camera only (stereo), so a hole takes
    the farthest depth found at its own scale: a pyramid of 2x2 minima of the known values,
    read back from the finest level that knows the pixel.  Warns with the pixel count."""
    bad = np.isnan(w)
    n = int(np.count_nonzero(bad))
    if n == 0:
        return w
    if n == w.size:
        raise ValueError(f"{name}: every pixel's depth is unknown (NaN, <= 0 or no disparity)")
    warnings.warn(f"{name}: {n} pixel(s) of unknown depth (NaN, <= 0 or no disparity) set to the farthest "
                  "known depth around them", RuntimeWarning, stacklevel=3)
    pyr = [np.where(bad, np.inf, w)]
    while np.isinf(pyr[-1]).any() and min(pyr[-1].shape) > 1:
        a = pyr[-1]
        h, wd = a.shape
        a = np.pad(a, ((0, h % 2), (0, wd % 2)), constant_values=np.inf)
        pyr.append(np.minimum(np.minimum(a[0::2, 0::2], a[1::2, 0::2]), np.minimum(a[0::2, 1::2], a[1::2, 1::2])))
    top = pyr[-1]
    if np.isinf(top).any():
        top = np.where(np.isinf(top), np.min(top[np.isfinite(top)]), top)
    for lvl in reversed(pyr[:-1]):
        up = np.repeat(np.repeat(top, 2, axis=0), 2, axis=1)[:lvl.shape[0], :lvl.shape[1]]
        top = np.where(np.isinf(lvl), up, lvl)
    return top


#: tile size of the map of which levels are present where (slice_layers)
TILE = 32


def _tile_levels(front, back, n):
    """``(ceil(H / TILE), ceil(W / TILE))`` uint64: bit ``m`` set where a pixel of the tile
    has ``front`` or ``back`` equal to ``m`` (``n <= 64``)."""
    H, W = front.shape
    one = np.uint64(1)
    bits = (one << front.astype(np.uint64)) | (one << back.astype(np.uint64))
    th, tw = -(-H // TILE), -(-W // TILE)
    bits = np.pad(bits, ((0, th * TILE - H), (0, tw * TILE - W)))
    return np.bitwise_or.reduce(np.bitwise_or.reduce(bits.reshape(th, TILE, tw, TILE), axis=3), axis=1)


def tile_runs(here, box, H, W):
    """``[((y0, y1), (x0, x1)), ...]``: the frame rows and columns a slice's own pixels lie in,
    inside ``box``: per run of tile rows of ``here`` (its tile map) with the same span of
    tiles, or ``box`` itself without a tile map."""
    if here is None:
        y0, y1, x0, x1 = box
        return [((y0, y1), (x0, x1))]
    out = []
    for ty in np.nonzero(here.any(axis=1))[0].tolist():
        cols = np.nonzero(here[ty])[0]
        a, b = ty * TILE, min(H, (ty + 1) * TILE)
        c0, c1 = int(cols[0]) * TILE, min(W, (int(cols[-1]) + 1) * TILE)
        if out and out[-1][0][1] == a and out[-1][1] == (c0, c1):
            out[-1] = ((out[-1][0][0], b), (c0, c1))
        else:
            out.append(((a, b), (c0, c1)))
    return out


class PixelMaps:
    """What every slice's pixels are made from: the photo (premultiplied float32) and, per
    pixel, the two levels sharing it, the weights of their shares, whether it is opaque and
    whether it is on a depth edge; where the levels lie (``tile_bits``: a bit per level per
    tile of :data:`TILE` px, or, past 64 levels, the level range of every row and column);
    and optionally, per row and per column, a bit per level whose share is non-zero there
    (``share_rows``, ``share_cols``: the device path counts them in its pass; without them
    each slice scans its own share).  The host (:func:`slice_layers`) and the device
    (:mod:`defocus_cl.rgbd_device`) make the same maps; the slices are made from them alike."""

    def __init__(self, rgba32, front, back, t32, gain32, opaque, edge, tile_bits=None, ranges=None,
                 share_rows=None, share_cols=None):
        self.rgba32, self.front, self.back, self.t32, self.gain32 = rgba32, front, back, t32, gain32
        self.opaque, self.edge, self.tile_bits, self.ranges = opaque, edge, tile_bits, ranges
        self.share_rows, self.share_cols = share_rows, share_cols

    def share(self, m, box):
        """Level ``m``'s share of the pixels of ``box``: ``(1 - t) P`` where it is the front
        level, ``P t / (1 - a (1 - t))`` (alpha likewise) where it is the back one, else 0."""
        y0, y1, x0, x1 = box
        fr, bk = self.front[y0:y1, x0:x1], self.back[y0:y1, x0:x1]
        o_f = fr == m
        o_b = (bk == m) & ~o_f
        weight = np.where(o_f, 1.0 - self.t32[y0:y1, x0:x1],
                          np.where(o_b, self.gain32[y0:y1, x0:x1], np.float32(0.0)))
        return self.rgba32[y0:y1, x0:x1] * weight[..., None]


def _any_channel(px):
    """``(h, w)``: any of the four float32 channels of ``px`` non-zero (-0.0 is zero), on the
    bits: two 64-bit words per pixel, sign bits masked off."""
    v = px.view(np.uint64)
    return ((v[..., 0] | v[..., 1]) & np.uint64(0x7FFFFFFF7FFFFFFF)) != 0


def _region(maps, m, runs, patch, box):
    """Slice ``m``'s premultiplied float32 pixels over ``box``: its own share on the ``runs``
    that hold its pixels, then the ``patch`` of continuation and fill (None: none): pieces
    ``(box, values, mask)``, where ``values`` None reads the photo itself (the continuation)."""
    y0, y1, x0, x1 = box
    out = np.zeros((y1 - y0, x1 - x0, 4), np.float32)
    for (a, b), (c0, c1) in runs:
        a, b, c0, c1 = max(a, y0), min(b, y1), max(c0, x0), min(c1, x1)
        if a < b and c0 < c1:
            out[a - y0:b - y0, c0 - x0:c1 - x0] = maps.share(m, (a, b, c0, c1))
    for (py0, py1, px0, px1), pv, pm in patch or ():
        a, b, c0, c1 = max(py0, y0), min(py1, y1), max(px0, x0), min(px1, x1)
        if a < b and c0 < c1:
            src = maps.rgba32[a:b, c0:c1] if pv is None else pv[a - py0:b - py0, c0 - px0:c1 - px0]
            np.copyto(out[a - y0:b - y0, c0 - x0:c1 - x0], src, where=pm[a - py0:b - py0, c0 - px0:c1 - px0, None])
    return out


class Slice:
    """One slice of :func:`slice_layers`, kept as what makes its pixels rather than as a
    frame of them: the photo's share on the slice's own pixels (from the per-pixel maps all
    slices share) and a patch of continuation and fill under nearer slices.  ``region(box)``
    gives the premultiplied float32 pixels of a box; ``bbox`` (a
    :class:`~defocus_cl.geometry.Box`) bounds every non-zero pixel (None: none); ``rgba`` makes
    the whole frame."""

    def __init__(self, maps, m, level, runs, patch, bbox):
        self._maps, self._m, self.level, self._runs, self._patch, self.bbox = maps, m, level, runs, patch, bbox
        self.shape = maps.front.shape

    def region(self, box) -> np.ndarray:
        y0, y1, x0, x1 = (int(v) for v in box)
        return _region(self._maps, self._m, self._runs, self._patch, (y0, y1, x0, x1))

    @property
    def rgba(self) -> np.ndarray:
        H, W = self.shape
        return self.region((0, H, 0, W))


# ---------------------------------------------------------------------------
# the slices
# ---------------------------------------------------------------------------
def slice_layers(rgba, coc, slicing: Slicing, *, fill=True, progress=None):
    """The slices of premultiplied ``rgba`` (H, W, 4) whose pixels have signed radii ``coc``.

    Returns ``[(level, slice), ...]`` front to back, one per level that holds a pixel; each
    :class:`Slice` makes its premultiplied float32 pixels per region (``slice.region(box)``;
    ``slice.rgba``: the frame), so a render reads only the windows it needs and no frame of
    each slice is ever written.  Per pixel of alpha ``a`` and colour ``P`` shared between a
    front level (``1 - t``) and a back one (``t``): the front slice holds ``(1 - t) P``, the
    back ``P t / (1 - a (1 - t))`` with alpha ``a t / (1 - a (1 - t))``, so that *over*
    composites them to ``P`` exactly (for an opaque pixel the back holds it whole).  Behind
    an opaque pixel every farther slice within reach holds something at alpha 1: the pixel
    itself where the surface is continuous, or (``fill=True``) a push-pull fill of the
    slice's own colours across a depth edge (``c`` rising by more than
    ``2 tolerance`` within :data:`EDGE_WINDOW` px).  The reach of slice ``m`` is
    ``REACH_SUPPORT (|c_m| + max |c_j|, j nearer) + 2`` px: how far the nearer slices'
    blur and its own can reveal."""
    return slices_from_maps(host_maps(rgba, coc, slicing), coc, slicing, fill=fill, progress=progress)


def host_maps(rgba, coc, slicing: Slicing) -> PixelMaps:
    """The per-pixel maps of :func:`slice_layers` (:class:`PixelMaps`), on the host: one pass in
    bands of rows, on up to 4 threads."""
    rgba = np.asarray(rgba)
    H, W = coc.shape
    tol = slicing.tolerance
    n = len(slicing)
    # labels in one byte (two past 127 levels): the per-slice comparisons read less
    label = np.int8 if n < 2 ** 7 else np.int16 if n < 2 ** 15 else np.int64
    front, back = np.empty((H, W), label), np.empty((H, W), label)
    t32, gain32 = np.empty((H, W), np.float32), np.empty((H, W), np.float32)
    opaque, edge = np.empty((H, W), bool), np.empty((H, W), bool)
    # where each slice has pixels: per tile of TILE x TILE px, a bit per level present (up to
    # 64 levels; more fall back to the rows and columns whose level range holds it)
    tile_bits = np.empty((-(-H // TILE), -(-W // TILE)), np.uint64) if n <= 64 else None
    row_lo, row_hi = np.empty(H, label), np.empty(H, label)

    def per_pixel(a, b):
        """Rows ``a:b`` (a multiple of TILE from ``a``) of the per-pixel maps: every value is
        a function of the pixel (and, for ``edge``, of its EDGE_WINDOW neighbours), so bands of
        rows give what whole-frame passes give, with temporaries that stay in cache."""
        c = coc[a:b]
        f, bk, t = slicing.assign(c)
        alpha = rgba[a:b, :, 3].astype(np.float64)
        opaque[a:b] = alpha >= 1.0
        r = EDGE_WINDOW   # the window's rows, edges replicated at the frame's top and bottom
        near = coc[np.clip(np.arange(a - r, b + r), 0, H - 1)]
        edge[a:b] = (_max_box(np.pad(near, ((0, 0), (r, r)), mode="edge"), r)[r:-r, r:-r] - c) > 2 * tol
        with np.errstate(divide="ignore", invalid="ignore"):
            denom = 1.0 - alpha * (1.0 - t)
            back_alpha = np.where(denom > 0, alpha * t / np.where(denom > 0, denom, 1.0), 1.0)
            back_gain = np.where(alpha > 0, back_alpha / np.where(alpha > 0, alpha, 1.0), 0.0)
        np.copyto(t32[a:b], t, casting="same_kind")
        np.copyto(gain32[a:b], back_gain, casting="same_kind")
        front[a:b], back[a:b] = f, bk
        last = np.maximum(front[a:b], back[a:b])   # the farthest slice a pixel is in
        row_lo[a:b], row_hi[a:b] = front[a:b].min(axis=1), last.max(axis=1)
        if tile_bits is not None:
            tile_bits[a // TILE:-(-b // TILE)] = _tile_levels(front[a:b], back[a:b], n)
        return last.max(axis=0), front[a:b].min(axis=0)

    step = 4 * TILE
    bands = [(a, min(H, a + step)) for a in range(0, H, step)]
    if len(bands) > 1 and H * W >= _threads.MIN_ELEMENTS // 4:
        band_cols = list(_threads._executor().map(lambda ab: per_pixel(*ab), bands))
    else:
        band_cols = [per_pixel(a, b) for a, b in bands]
    col_hi = np.max([p[0] for p in band_cols], axis=0)
    col_lo = np.min([p[1] for p in band_cols], axis=0)
    # a source of another precision is converted once here, not once per slice below
    rgba32 = rgba if rgba.dtype == np.float32 else np.empty(rgba.shape, np.float32)
    if rgba32 is not rgba:
        _threads.map_bands(lambda a, b: np.copyto(rgba32[a:b], rgba[a:b], casting="same_kind"), H, rgba.size)
    ranges = None if tile_bits is not None else (row_lo, row_hi, col_lo, col_hi)
    return PixelMaps(rgba32, front, back, t32, gain32, opaque, edge, tile_bits, ranges)


def slices_from_maps(maps: PixelMaps, coc, slicing: Slicing, *, fill=True, progress=None, push_pull=None):
    """:func:`slice_layers` from its per-pixel maps: each slice's box, its runs, its
    continuation and fill (host or device maps alike; ``push_pull``: the fill's pyramid, see
    ``_rgbd_masks._fill``).  Uses up the maps: their ``opaque`` and ``edge`` planes, which
    the slices do not read, are released."""
    H, W = coc.shape
    tol = slicing.tolerance
    levels = slicing.levels
    n = len(levels)
    front, back, opaque, edge, tile_bits = maps.front, maps.back, maps.opaque, maps.edge, maps.tile_bits
    rgba32 = maps.rgba32
    if tile_bits is None:
        row_lo, row_hi, col_lo, col_hi = maps.ranges

    def one(m):
        if tile_bits is not None:
            here = (tile_bits >> np.uint64(m)) & np.uint64(1) == 1
            rows = np.nonzero(here.any(axis=1))[0]
            cols = np.nonzero(here.any(axis=0))[0]
            if rows.size == 0:
                return None
            rows = np.array([rows[0] * TILE, min(H, (rows[-1] + 1) * TILE) - 1])
            cols = np.array([cols[0] * TILE, min(W, (cols[-1] + 1) * TILE) - 1])
        else:
            rows = np.nonzero((row_lo <= m) & (row_hi >= m))[0]
            cols = np.nonzero((col_lo <= m) & (col_hi >= m))[0]
            if rows.size == 0 or cols.size == 0:
                return None
        L = float(levels[m])
        nearer_max = float(np.max(np.abs(levels[:m]))) if m else 0.0
        reach = int(math.ceil(REACH_SUPPORT * (abs(L) + nearer_max))) + 2 if m else 0
        # the box everything below reads: continuation and fill within reach of the slice's
        # pixels, and the depth edges within reach of those
        grow = 2 * reach + EDGE_WINDOW + 1 if reach else 0
        y0, y1 = max(0, int(rows[0]) - grow), min(H, int(rows[-1]) + 1 + grow)
        x0, x1 = max(0, int(cols[0]) - grow), min(W, int(cols[-1]) + 1 + grow)
        sl = (slice(y0, y1), slice(x0, x1))
        fr, bk = front[sl], back[sl]
        o_f = fr == m
        o_b = (bk == m) & ~o_f
        own_c = o_f | o_b
        if not own_c.any():
            return None
        runs = tile_runs(here if tile_bits is not None else None, (y0, y1, x0, x1), H, W)
        if maps.share_rows is not None:   # counted in the device's pass
            bit = np.uint64(1) << np.uint64(m)
            rows_any, cols_any = (maps.share_rows & bit) != 0, (maps.share_cols & bit) != 0
        else:
            rows_any, cols_any = np.zeros(H, bool), np.zeros(W, bool)
            for (a, b), (c0, c1) in runs:   # where the slice's own share is non-zero, in cache-sized bands
                for a2 in range(a, b, 4 * TILE):
                    b2 = min(b, a2 + 4 * TILE)
                    nz = _any_channel(maps.share(m, (a2, b2, c0, c1)))
                    rows_any[a2:b2] |= nz.any(axis=1)
                    cols_any[c0:c1] |= nz.any(axis=0)
        patch = None
        if m and reach:
            nearer = (fr < m) & (bk < m) & opaque[sl]   # in nearer slices only
            if nearer.any():
                # everything below happens within reach of a nearer pixel: on that box only
                h, w = nearer.shape
                ny0, ny1, nx0, nx1 = _box_of(nearer, reach, (h, w))
                g = (slice(ny0, ny1), slice(nx0, nx1))
                gsl = (slice(y0 + ny0, y0 + ny1), slice(x0 + nx0, x0 + nx1))
                own_g, near_g, ec = own_c[g], nearer[g], edge[gsl]
                seeds = ec & near_g & _dilate(own_g, EDGE_WINDOW)
                behind = _dilate(seeds, reach) & near_g
                cont = _dilate(own_g, reach) & near_g & ~behind
                if ec.any() and cont.any():   # the occluder test, on the candidates' box only
                    # an occluder: a nearer pixel within reach of a depth edge at most 2 tol behind it
                    # is not this surface continued, even where no edge parts it from this slice
                    hh, ww = cont.shape
                    by0, by1, bx0, bx1 = _box_of(cont, 0, (hh, ww))
                    gy0, gy1, gx0, gx1 = max(0, by0 - reach), min(hh, by1 + reach), max(0, bx0 - reach), \
                        min(ww, bx1 + reach)
                    # the near side of each depth edge, with its radius
                    gc = coc[gsl]
                    edge_c = np.where(edge[gsl][gy0:gy1, gx0:gx1], gc[gy0:gy1, gx0:gx1].astype(np.float32),
                                      np.float32(-np.inf))
                    near_edge = _max_box(edge_c, reach)[by0 - gy0:by1 - gy0, bx0 - gx0:bx1 - gx0]
                    cont[by0:by1, bx0:bx1] &= \
                        near_edge < gc[by0:by1, bx0:bx1].astype(np.float32) - np.float32(2 * tol)
                filled = fill and behind.any()
                patch = []
                if cont.any():   # the continuation: the photo's own pixels, read where they lie
                    cy0, cy1, cx0, cx1 = _box_of(cont, 0, cont.shape)
                    cbox = (y0 + ny0 + cy0, y0 + ny0 + cy1, x0 + nx0 + cx0, x0 + nx0 + cx1)
                    cm = cont[cy0:cy1, cx0:cx1]
                    patch.append((cbox, None, cm))
                    nz = cm & _any_channel(rgba32[cbox[0]:cbox[1], cbox[2]:cbox[3]])
                    rows_any[cbox[0]:cbox[1]] |= nz.any(axis=1)
                    cols_any[cbox[2]:cbox[3]] |= nz.any(axis=0)
                if filled:
                    # the fill, on the box of the hidden pixels within reach (the push-pull's own box):
                    # the slice's pixels there (its own share, the continuation) are its sources
                    fy0, fy1, fx0, fx1 = _box_of(behind, reach, behind.shape)
                    fb = (slice(fy0, fy1), slice(fx0, fx1))
                    fbox = (y0 + ny0 + fy0, y0 + ny0 + fy1, x0 + nx0 + fx0, x0 + nx0 + fx1)
                    res_f = _region(maps, m, runs, None, fbox)
                    np.copyto(res_f, rgba32[fbox[0]:fbox[1], fbox[2]:fbox[3]], where=cont[fb][..., None])
                    args = (res_f, behind[fb], ((own_g & ~_dilate(seeds, 1)) | cont)[fb], (own_g | cont)[fb], reach)
                    _fill(*args) if push_pull is None else _fill(*args, push_pull=push_pull)
                    hy0, hy1, hx0, hx1 = _box_of(behind[fb], 0, res_f.shape[:2])
                    hbox = (fbox[0] + hy0, fbox[0] + hy1, fbox[2] + hx0, fbox[2] + hx1)
                    hm = behind[fb][hy0:hy1, hx0:hx1]
                    hv = np.ascontiguousarray(res_f[hy0:hy1, hx0:hx1])
                    patch.append((hbox, hv, hm))
                    nz = hm & _any_channel(hv)
                    rows_any[hbox[0]:hbox[1]] |= nz.any(axis=1)
                    cols_any[hbox[2]:hbox[3]] |= nz.any(axis=0)
                patch = patch or None
        rows, cols = np.nonzero(rows_any)[0], np.nonzero(cols_any)[0]
        bbox = None if rows.size == 0 else Box(int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1)
        return L, Slice(maps, m, L, runs, patch, bbox)

    # slices are independent: NumPy releases the GIL, so they run on up to 4 threads
    done = [0]
    lock = threading.Lock()

    def counted(m):
        r = one(m)
        if progress is not None:
            with lock:
                done[0] += 1
                progress(done[0], n, f"slice {done[0]}/{n}")
        return r

    if n > 1 and H * W >= _threads.MIN_ELEMENTS // 4:
        results = list(_threads._executor().map(counted, range(n)))
    else:
        results = [counted(m) for m in range(n)]
    out = [r for r in results if r is not None]
    maps.opaque = maps.edge = None   # the slices read only the photo, the levels and the weights
    if progress is not None:
        progress(n, n, "sliced")
    return out


# ---------------------------------------------------------------------------
# highlights of 8-bit photographs
# ---------------------------------------------------------------------------
def recover_highlights(linear_rgb, encoded_max, *, threshold=HIGHLIGHT_THRESHOLD, gain=HIGHLIGHT_GAIN):
    """Scale up pixels near clipping (opt-in, for 8-bit photographs).

    ``encoded_max`` is each pixel's largest sRGB-encoded channel in ``[0, 1]``.  A pixel with
    ``m = encoded_max > threshold`` is multiplied by ``1 + (gain - 1) s**2`` with
    ``s = (m - threshold) / (1 - threshold)``: 1 at the threshold (continuous, no step),
    ``gain`` at a clipped 255.  A blurred clipped highlight then spreads as a bright disk
    rather than a grey one.  The curve is a guess at the light clipping removed; no photo
    keeps it."""
    thr = float(threshold)
    if not 0.0 < thr < 1.0:
        raise ValueError(f"highlight threshold must lie in (0, 1) (an sRGB-encoded level), got {threshold!r}")
    g = finite_positive("highlight gain", gain)
    if g < 1:
        raise ValueError(f"highlight gain must be >= 1, got {gain!r}")
    s = np.clip((np.asarray(encoded_max, np.float64) - thr) / (1.0 - thr), 0.0, 1.0)
    return linear_rgb * (1.0 + (g - 1.0) * s * s)[..., None]
