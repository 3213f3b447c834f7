"""Which pixels of a scene need what, for ``model="auto"`` (and the ray model's reach).

A ray through pixel x meets layer j within ``reach_j = |c_j| * support`` of x.
:func:`classify_pixels` labels each pixel ``EMPTY`` (no layer reaches it),
``CONVOLVE`` (the front-most visible layer is opaque over its whole reach: every
model is that plane's convolution), ``COOMBS`` (Coombs' model equals the ray model
there) or ``RPB`` (two defocused layers interact across an alpha edge: rays needed);
:func:`tile_codes` gathers them into :data:`AUTO_TILE`-px tiles.  The planner
(:mod:`defocus_cl.planner.schedule`) classifies each pass over its own window.
"""
from __future__ import annotations

import math

import numpy as np

from ..aperture import Aperture, Footprint, get_aperture
from ..geometry import Box  # (y0, y1, x0, x1), half-open, frame coordinates
from ..scene import Scene

__all__ = ["AUTO_TILE", "EMPTY", "CONVOLVE", "COOMBS", "RPB", "MCB", "NAMES", "classify_pixels",
           "classify_tiles", "frame_band", "reached_pixels", "tile_codes", "disk_rows", "bool_reach_disk", "footprint_for",
           "channel_footprints_for"]

#: tile edge (pixels) of the ``auto`` classification and of the ray gather's tile list
AUTO_TILE = 8





#: pixel classes of :func:`classify_pixels`
EMPTY, CONVOLVE, COOMBS, RPB = 0, 1, 2, 3
MCB = 4  # a tile label only (mcb runs everywhere)
NAMES = np.array(["empty", "convolve", "coombs", "rpb", "mcb"])


def classify_pixels(scene: Scene, aperture="disk", window: Box | None = None, *, boundary="zero") -> np.ndarray:
    """Per pixel, what ``auto`` needs there (``EMPTY``, ``CONVOLVE``, ``COOMBS``, ``RPB``).

    A ray through pixel x meets layer j within ``reach_j = |c_j| * support``
    of x.  Coombs' model equals the ray model exactly unless some defocused
    layer j has non-uniform alpha within that reach *and* a defocused layer
    lies behind it (thesis §4.1: an occluder or a background in focus makes
    it exact); "non-uniform" is tested as "some content and some pixel not
    opaque within reach", a superset that only ever adds rays.  Such pixels need rays; where the front-most visible layer is
    opaque over its whole reach every model is that plane's convolution;
    where no layer reaches there is nothing to do.  A reach is the set of
    pixels the bilinear taps of aperture points within ``|c_j| * support`` can
    touch (:func:`disk_rows`), and the frame edge is not an occlusion edge
    (alpha is edge-replicated).  ``window`` (``(y0, y1, x0, x1)``) classifies that part of
    the frame only, from the layers' pixels inside it: its pixels farther than the largest
    reach from its edges inside the frame come out as in the whole frame (the planner
    classifies each pass over its window, so that layers are read a window at a time).

    ``boundary="epc"``: the ray model sees the scene continue past the frame (a ray leaving
    it meets the edge pixel) while a convolution divides by ``beta``; the two differ wherever
    a kernel crosses the frame, so every reached pixel within the largest reach of the frame
    edge needs rays (:func:`frame_band`), and the convolution pixels left are those where
    ``beta`` is exactly 1.
    """
    ap = get_aperture(aperture)
    cocs = scene.cocs
    n = len(cocs)
    if window is None:
        window = (0, scene.shape[0], 0, scene.shape[1])
    H, W = window[1] - window[0], window[3] - window[2]
    labels = np.full((H, W), COOMBS, dtype=np.int8)
    undecided = np.ones((H, W), dtype=bool)
    first_visible = np.ones((H, W), dtype=bool)
    reached = np.zeros((H, W), dtype=bool)
    for j, (lay, c) in enumerate(zip(scene.layers, cocs)):
        r = abs(c) * ap.support if c != 0 else 0.0
        # Two boolean running filters per layer: "some content within reach" and "some
        # pixel not opaque within reach".  Both together mean the alpha is not uniform
        # (a superset: a uniformly half-transparent region also counts, which only costs
        # rays, never accuracy); emissive colour under alpha 0 counts as content.
        px = lay.region(window)  # read once: a file layer's region costs a read
        content = bool_reach_disk(lay.content(window, px), r)
        notfull = bool_reach_disk(px[..., 3] < 1.0, r)
        reached |= content
        visible = undecided & content
        if c != 0 and any(cocs[k] != 0 for k in range(j + 1, n)):
            interact = visible & notfull
            labels[interact] = RPB
            undecided &= ~interact
            visible &= ~interact
        opaque = visible & ~notfull
        labels[opaque & first_visible] = CONVOLVE
        undecided &= ~opaque
        first_visible &= ~visible
    if boundary == "epc":
        labels[frame_band(scene, ap, window) & reached] = RPB
    labels[~reached] = EMPTY
    return labels


def frame_band(scene: Scene, aperture, window: Box) -> np.ndarray:
    """Pixels of ``window`` within the largest reach (of a ray or of ``auto``'s kernel) of a
    defocused layer from the frame edge: where rays leave the frame or ``beta < 1``."""
    ap = get_aperture(aperture)
    H, W = scene.shape
    r = max([max(ap.reach(c), *(fp.half for fp in channel_footprints_for(ap, "auto", c))) for c in scene.cocs if c != 0],
            default=0)
    ys = np.arange(window[0], window[1])
    xs = np.arange(window[2], window[3])
    return ((ys < r) | (ys >= H - r))[:, None] | ((xs < r) | (xs >= W - r))[None, :]


def disk_rows(radius: float) -> list:
    """Rows ``(dy, w)`` of the pixel offsets a ray's bilinear taps can reach when its
    aperture point lies within ``radius`` pixels: offset ``(dx, dy)`` is reached iff the
    2x2 square of sample positions whose taps include it, ``[dx-1, dx+1] x [dy-1, dy+1]``,
    meets the disk, i.e. ``max(0, |dx|-1)^2 + max(0, |dy|-1)^2 <= radius^2``; row ``dy``
    holds ``|dx| <= w``."""
    r2 = (radius * (1.0 + 1e-12)) ** 2 + 1e-12  # rounding of c * s must not lose a tap
    n = int(math.floor(radius)) + 1
    rows = []
    for dy in range(-n, n + 1):
        e = max(0, abs(dy) - 1) ** 2
        if e <= r2:
            rows.append((dy, 1 + int(math.floor(math.sqrt(r2 - e)))))
    return rows


def bool_reach_disk(mask: np.ndarray, radius: float) -> np.ndarray:
    """Pixels with some ``True`` of ``mask`` among the offsets of :func:`disk_rows`
    (edge-replicated): the rays' reach of an aperture point within ``radius``, ~25% smaller
    than its bounding square.  Horizontal runs come from a doubling table (each width is the
    OR of two table entries), then one OR per row of the disk."""
    if radius <= 0 or not mask.any() or mask.all():
        return mask
    rows = disk_rows(radius)
    n = max(abs(dy) for dy, _ in rows)
    wmax = max(w for _, w in rows)
    H, W = mask.shape
    m = np.pad(mask, ((n, n), (wmax, wmax)), mode="edge")
    # table[k][:, x] = OR of m[:, x .. x + 2^k - 1]
    table = [m]
    while 2 ** len(table) <= 2 * wmax + 1:
        prev, h = table[-1], 2 ** (len(table) - 1)
        table.append(prev[:, :prev.shape[1] - h] | prev[:, h:])
    runs = {}
    for w in sorted({w for _, w in rows}):
        width = 2 * w + 1
        k = width.bit_length() - 1
        t = table[k]
        a = wmax - w                        # first column of the run for output column 0
        runs[w] = t[:, a:a + W] | t[:, a + width - 2 ** k:a + width - 2 ** k + W]
    out = np.zeros((H, W), dtype=bool)
    for dy, w in rows:
        out |= runs[w][n + dy:n + dy + H]
    return out


def reached_pixels(scene: Scene, aperture="disk", window: Box | None = None) -> np.ndarray:
    """Pixels within reach of some layer's content (the rest of the image is exactly 0);
    ``window`` as in :func:`classify_pixels`."""
    ap = get_aperture(aperture)
    if window is None:
        window = (0, scene.shape[0], 0, scene.shape[1])
    reached = np.zeros((window[1] - window[0], window[3] - window[2]), dtype=bool)
    for lay, c in zip(scene.layers, scene.cocs):
        reached |= bool_reach_disk(lay.content(window), abs(c) * ap.support)
    return reached


def tile_codes(pixels: np.ndarray, tile: int) -> np.ndarray:
    """A tile needs rays if any pixel does; it is empty / convolve only if all its pixels are."""
    H, W = pixels.shape
    ny, nx = -(-H // tile), -(-W // tile)
    p = np.pad(pixels, ((0, ny * tile - H), (0, nx * tile - W)), mode="edge").reshape(ny, tile, nx, tile)
    hi = p.max(axis=(1, 3))
    lo = p.min(axis=(1, 3))
    return np.where(hi == RPB, RPB, np.where(hi == lo, hi, np.maximum(hi, COOMBS))).astype(np.int8)


def tile_labels(pixels: np.ndarray, tile: int) -> np.ndarray:
    return NAMES[tile_codes(pixels, tile)].astype("<U8")


def classify_tiles(scene: Scene, aperture="disk", tile: int = AUTO_TILE, *, boundary="zero") -> np.ndarray:
    """Per ``tile``-square block, what ``auto`` runs there: ``"convolve"``, ``"coombs"``,
    ``"rpb"`` or ``"empty"`` (from :func:`classify_pixels`: rays where any pixel needs them)."""
    return tile_labels(classify_pixels(scene, aperture, boundary=boundary), tile)



def footprint_for(ap: Aperture, model: str, coc: float) -> Footprint:
    """The kernel a model convolves with: ``auto`` takes the ray model's own converged kernel
    (the aperture smoothed by the bilinear tent of the ray taps), so its convolution and ray
    regions agree; every other model the area-coverage kernel."""
    return ap.ray_footprint(coc) if model == "auto" else ap.footprint(coc)


def channel_footprints_for(ap: Aperture, model: str, coc: float) -> tuple:
    """:func:`footprint_for` per colour channel (red, green, blue): a colour aperture's three
    kernels (docs/design.md §7), a monochrome one's one kernel three times."""
    return ap.channel_ray_footprints(coc) if model == "auto" else ap.channel_footprints(coc)
