"""The scheduler: plan what a render needs, then run exactly that plan.

:func:`plan` inspects a scene and returns a :class:`Plan` -- plain data that
prints readably -- listing per pass (a region of the frame that fits the
device), per layer and per tile which operation runs where, the buffers it
needs and their bytes, and an estimated cost.  :func:`execute` runs a plan on
a backend; :func:`defocus_cl.render` is ``execute(plan(...))`` with no other
code path.

What the planner skips (each is exact, and tested):

* radius 0: no convolution, the layer is composited as it is;
* layers of equal depth: merged in focus by :class:`~defocus_cl.Scene`;
* a layer hidden behind an opaque layer in front over the whole reach of its
  rays (including through that layer's defocused edge): culled;
* every layer's work cropped to its content's bounding box dilated by its
  blur radius;
* transparent tiles (no layer content within reach): no rays.

``model="auto"`` classifies pixels by how the layers interact within the
rays' reach (:func:`classify_pixels`, gathered into :data:`AUTO_TILE`-px
tiles); only pixels where two defocused layers interact across an alpha
edge run the ray model, and there the rays take the front layer's colour
(with two layers, the back's too) from the convolutions already computed:
the same expectation with less sampling error and fewer taps
(:attr:`Plan.ray_front`).

A render whose buffers exceed the device budget -- the smaller of
``max_device_bytes``, half the device's global memory, and (per buffer) its
``max_mem_alloc_size`` -- is split into passes over square regions with a
halo of the largest reach; the result equals the untiled render.  Frames
larger than :data:`DEFAULT_MAX_PASS` are split the same way even when they
fit (``plan(max_pass=...)`` overrides), which measured faster.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .aperture import Aperture, Footprint, get_aperture
from .scene import Scene

__all__ = ["Plan", "Pass", "LayerOp", "plan", "classify_tiles", "classify_pixels", "AUTO_TILE"]

#: tile edge (pixels) of the ``auto`` classification and of the ray gather's tile list
AUTO_TILE = 8
PIXEL_BYTES = 16  # float4 float32 on the device (the NumPy backend uses twice that)
#: largest pass edge (pixels) by default: bigger frames run in passes even when they fit, which
#: was measured faster (4096^2 auto: 8.0 s in one pass, 1.4 s in 1024^2 passes; each pass skips
#: the layers and rays nothing in it needs, and its working set stays in cache)
DEFAULT_MAX_PASS = 1024


Box = tuple  # (y0, y1, x0, x1), half-open, frame coordinates


def _dilate(box: Box, r: int, limit: Box) -> Box:
    y0, y1, x0, x1 = box
    ly0, ly1, lx0, lx1 = limit
    return (max(y0 - r, ly0), min(y1 + r, ly1), max(x0 - r, lx0), min(x1 + r, lx1))


def _intersect(a: Box, b: Box) -> Box | None:
    y0, y1, x0, x1 = max(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), min(a[3], b[3])
    return (y0, y1, x0, x1) if (y0 < y1 and x0 < x1) else None


def _area(b: Box | None) -> int:
    return 0 if b is None else (b[1] - b[0]) * (b[3] - b[2])


@dataclasses.dataclass
class LayerOp:
    """What happens to one layer in one pass."""

    layer: int
    name: str
    coc: float
    op: str          # "convolve", "composite" (radius 0), "cull" (hidden), "empty" (no content here)
    path: str        # footprint kind: "identity", "spans", "separable"; "-" when nothing runs
    radius: float
    reach: int       # pixels a ray or kernel reaches from its centre
    window: Box | None   # input crop uploaded (frame coordinates)
    region: Box | None   # output pixels it changes (frame coordinates)
    bytes: int
    cost: float

    def __str__(self):
        where = "-" if self.region is None else f"out y{self.region[0]}:{self.region[1]} x{self.region[2]}:{self.region[3]}"
        return (f"  layer {self.layer} {self.name!r:<12} coc {self.coc:+8.3f}  {self.op:<9} {self.path:<9} "
                f"{where:<28} {self.bytes / 2**20:8.2f} MiB  cost {self.cost:.3g}")


@dataclasses.dataclass
class Pass:
    """One device-resident unit of work: an output region and its input window."""

    region: Box
    window: Box
    ops: list
    tile_codes: np.ndarray   # int8 class (EMPTY, CONVOLVE, ...) of the AUTO_TILE tiles covering `region`
    rpb_tiles: np.ndarray    # (n, 2) int32: (x, y) origins (frame coordinates) of tiles run by rays
    ray_bits: np.ndarray | None  # bit-packed, region-shaped: the pixels of those tiles that need rays
    bytes: int                   # (None: all); a plan for a huge frame stays ~1 bit per pixel
    cost: float

    @property
    def tiles(self) -> np.ndarray:
        """Labels (``"convolve"``, ``"coombs"``, ``"rpb"``, ``"mcb"``, ``"empty"``) of the tiles."""
        return _NAMES[self.tile_codes].astype("<U8")

    @property
    def ray_mask(self) -> np.ndarray | None:
        """Region-shaped bool: the pixels of the ray tiles that need rays (None: all of them)."""
        if self.ray_bits is None:
            return None
        h, w = self.region[1] - self.region[0], self.region[3] - self.region[2]
        return np.unpackbits(self.ray_bits, count=h * w).reshape(h, w).astype(bool)


@dataclasses.dataclass
class Plan:
    """Plain-data description of a render (see the module docs)."""

    shape: tuple
    model: str
    aperture: Aperture
    boundary: str
    samples: int
    backend: str
    passes: list
    budget: int | None
    cocs: list
    names: list
    #: ``auto``: the layer whose colour term its rays take from its convolution (-1: none), and
    #: whether the back layer's is taken too (two defocused layers; see ``Backend.rpb``)
    ray_front: int = -1
    ray_pair: bool = False

    def shortcut(self, p: "Pass") -> int:
        """Convolutions the rays of pass ``p`` use: 0, 1 (the front's) or 2 (front and back).

        Decided for the whole scene, not per pass, so that a tiled render takes the same
        estimator at every pixel as the untiled one (a layer without content in a pass adds
        nothing to its rays either way)."""
        return _pass_shortcut(self.ray_front, self.ray_pair, [o for o in p.ops if o.window is not None])

    @property
    def model_counts(self) -> dict:
        """Tiles per model: ``{"convolve": n, "coombs": n, "rpb": n}`` (``mcb`` when it runs)."""
        counts = {}
        for p in self.passes:
            codes, n = np.unique(p.tile_codes, return_counts=True)
            for code, k in zip(codes.tolist(), n.tolist()):
                if code != EMPTY:
                    counts[str(_NAMES[code])] = counts.get(str(_NAMES[code]), 0) + k
        for key in ("convolve", "coombs", "rpb"):
            counts.setdefault(key, 0)
        return counts

    @property
    def peak_device_bytes(self) -> int:
        return max(p.bytes for p in self.passes)

    @property
    def estimated_cost(self) -> float:
        return float(sum(p.cost for p in self.passes))

    @property
    def ops(self):
        return [op for p in self.passes for op in p.ops]

    def __str__(self):
        H, W = self.shape
        lines = [f"Plan: {self.model} on {W}x{H}, {len(self.cocs)} layer(s), aperture {self.aperture!r}, "
                 f"boundary {self.boundary}, backend {self.backend}"
                 + (f", {self.samples} ray samples" if self.samples else ""),
                 f"  passes {len(self.passes)}, peak device memory {self.peak_device_bytes / 2**20:.2f} MiB"
                 + (f" (budget {self.budget / 2**20:.2f} MiB)" if self.budget else "")
                 + f", estimated cost {self.estimated_cost:.3g} tap-pixels",
                 f"  tiles ({AUTO_TILE} px): " + ", ".join(f"{k} {v}" for k, v in sorted(self.model_counts.items()))]
        if self.ray_front >= 0:
            lines.append(f"  rays take layer {self.ray_front}'s colour"
                         + (" and the back layer's" if self.ray_pair else "") + " from the convolution")
        for i, p in enumerate(self.passes):
            r = p.region
            lines.append(f" pass {i}: out y{r[0]}:{r[1]} x{r[2]}:{r[3]}, {len(p.rpb_tiles)} ray tiles, "
                         f"{p.bytes / 2**20:.2f} MiB")
            lines.extend(str(op) for op in p.ops)
        return "\n".join(lines)


# ---------------------------------------------------------------------------
# tile classification for ``auto``
# ---------------------------------------------------------------------------
def _reach(c: float, ap: Aperture) -> int:
    return 0 if c == 0 else int(math.ceil(abs(c) * ap.support)) + 1


#: pixel classes of :func:`classify_pixels`
EMPTY, CONVOLVE, COOMBS, RPB = 0, 1, 2, 3
_MCB = 4  # a tile label only (mcb runs everywhere)
_NAMES = np.array(["empty", "convolve", "coombs", "rpb", "mcb"])


def classify_pixels(scene: Scene, aperture="disk", window: Box | None = None) -> np.ndarray:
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
    touch (:func:`_disk_rows`), and the frame edge is not an occlusion edge
    (alpha is edge-replicated).  ``window`` (``(y0, y1, x0, x1)``) classifies that part of
    the frame only, from the layers' pixels inside it: its pixels farther than the largest
    reach from its edges inside the frame come out as in the whole frame (the planner
    classifies each pass over its window, so that layers are read a window at a time).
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
        content = _bool_reach_disk(lay.content(window, px), r)
        notfull = _bool_reach_disk(px[..., 3] < 1.0, r)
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
    labels[~reached] = EMPTY
    return labels


def _disk_rows(radius: float) -> list:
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


def _bool_reach_disk(mask: np.ndarray, radius: float) -> np.ndarray:
    """Pixels with some ``True`` of ``mask`` among the offsets of :func:`_disk_rows`
    (edge-replicated): the rays' reach of an aperture point within ``radius``, ~25% smaller
    than its bounding square.  Horizontal runs come from a doubling table (each width is the
    OR of two table entries), then one OR per row of the disk."""
    if radius <= 0 or not mask.any() or mask.all():
        return mask
    rows = _disk_rows(radius)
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
        reached |= _bool_reach_disk(lay.content(window), abs(c) * ap.support)
    return reached


def _tile_codes(pixels: np.ndarray, tile: int) -> np.ndarray:
    """A tile needs rays if any pixel does; it is empty / convolve only if all its pixels are."""
    H, W = pixels.shape
    ny, nx = -(-H // tile), -(-W // tile)
    p = np.pad(pixels, ((0, ny * tile - H), (0, nx * tile - W)), mode="edge").reshape(ny, tile, nx, tile)
    hi = p.max(axis=(1, 3))
    lo = p.min(axis=(1, 3))
    return np.where(hi == RPB, RPB, np.where(hi == lo, hi, np.maximum(hi, COOMBS))).astype(np.int8)


def _tile_labels(pixels: np.ndarray, tile: int) -> np.ndarray:
    return _NAMES[_tile_codes(pixels, tile)].astype("<U8")


def classify_tiles(scene: Scene, aperture="disk", tile: int = AUTO_TILE) -> np.ndarray:
    """Per ``tile``-square block, what ``auto`` runs there: ``"convolve"``, ``"coombs"``,
    ``"rpb"`` or ``"empty"`` (from :func:`classify_pixels`: rays where any pixel needs them)."""
    return _tile_labels(classify_pixels(scene, aperture), tile)


# ---------------------------------------------------------------------------
# planning
# ---------------------------------------------------------------------------
def _conv_cost(fp: Footprint, pixels: int) -> float:
    if fp.kind == "identity":
        return float(pixels)
    if fp.kind == "separable":
        return float(pixels * 2 * fp.w1d.size)
    return float(pixels * (len(fp.rows) + fp.n_fractional_taps))


def _culled(k: int, bboxes, cocs, scene: Scene, ap: Aperture) -> bool:
    """Layer k is hidden if one layer in front is opaque over every point its rays can reach."""
    box = bboxes[k]
    if box is None:
        return True
    H, W = scene.shape
    for j in range(k):
        need = _dilate(box, _reach(cocs[k], ap) + _reach(cocs[j], ap), (-10**9, 10**9, -10**9, 10**9))
        if need[0] < 0 or need[2] < 0 or need[1] > H or need[3] > W:
            continue  # rays leave the frame there: nothing in front covers them
        if _opaque(scene.layers[j], need):
            return True
    return False


def _opaque(layer, box, band=64) -> bool:
    """Alpha is 1 over all of ``box`` (read in bands of rows; stops at the first gap)."""
    y0, y1, x0, x1 = box
    if y1 <= y0 or x1 <= x0:
        return False
    for y in range(y0, y1, band):
        if not np.all(layer.region((y, min(y + band, y1), x0, x1))[..., 3] == 1.0):
            return False
    return True


def _ray_shortcut(model, boundary, ap, cocs, bboxes, culled):
    """``auto``'s ray shortcut for the scene: ``(front, pair)`` (see :attr:`Plan.ray_front`).

    The convolution must be the ray model's own converged kernel and zero-padded like the
    rays; the front is the front-most layer with content (not culled), and must be defocused."""
    if model != "auto" or boundary != "zero" or not ap.ray_footprint_exact:
        return -1, False
    ks = [k for k in range(len(cocs)) if bboxes[k] is not None and not culled[k]]
    blurred = [ap.ray_footprint(cocs[k]).kind != "identity" for k in ks]
    if not ks or not blurred[0]:
        return -1, False
    return ks[0], len(ks) == 2 and blurred[1]


def _pass_shortcut(front, pair, live) -> int:
    if front < 0 or not live or live[0].layer != front:
        return 0
    return 2 if pair and len(live) == 2 else 1


def _pass_ops(scene, ap, model, boundary, region, pass_win, bboxes, culled, pixel_bytes, shortcut=(-1, False)):
    """The layer operations of the pass over ``region`` (``pass_win``: it dilated by the largest
    reach), their device bytes and cost."""
    H, W = scene.shape
    frame = (0, H, 0, W)
    ops, need_bytes, cost = [], 0, 0.0
    cocs = scene.cocs
    for k, (lay, c) in enumerate(zip(scene.layers, cocs)):
        fp = _footprint_for(ap, model, c)
        r = _reach(c, ap)
        name = lay.name or str(k)
        if culled[k]:
            ops.append(LayerOp(k, name, c, "cull", "-", abs(c), r, None, None, 0, 0.0))
            continue
        box = bboxes[k]
        out = None if box is None else _intersect(_dilate(box, r, frame), region)
        if out is None:
            if model == "mcb" and box is not None and _intersect(box, pass_win) is not None:
                # its in-focus alpha still attenuates the layers behind inside the window
                ops.append(LayerOp(k, name, c, "attenuate", "-", abs(c), r, pass_win, None,
                                   _area(pass_win) * pixel_bytes, float(_area(pass_win))))
            else:
                ops.append(LayerOp(k, name, c, "empty", "-", abs(c), r, None, None, 0, 0.0))
            continue
        if model in ("rpb", "auto", "mcb"):  # layers resident over the whole pass window
            win = pass_win
        else:
            win = _dilate(out, r, frame)
        px = _area(win)
        # transient bytes of this layer's step: its upload, the blurred copy, beta
        nbytes = px * pixel_bytes * (1 if fp.kind == "identity" else 2)
        if boundary == "epc" and fp.kind != "identity":
            nbytes += px * 4
        op = "composite" if fp.kind == "identity" else "convolve"
        if model == "rpb":
            op, nbytes = "rays", px * pixel_bytes * 2   # layer + its copy in the ray stack
        ops.append(LayerOp(k, name, c, op, fp.kind if model != "rpb" else "bilinear", abs(c), r, win, out,
                           nbytes, _conv_cost(fp, px) if model != "rpb" else 0.0))
        cost += ops[-1].cost
    live = [o for o in ops if o.window is not None]
    plane = lambda box: _area(box) * pixel_bytes  # noqa: E731
    region_bytes = plane(region)
    # the convolution engine keeps scratch planes sized for the largest window it saw, one set
    # per path (spans: layout + prefix pair; direct/separable: layout; separable: a temp plane)
    convs = [o for o in live if o.op == "convolve"] if pixel_bytes == PIXEL_BYTES else []
    scratch = sum(max([_scratch_bytes(o.window, _footprint_for(ap, model, o.coc), part) for o in convs],
                      default=0)
                  for part in ("spans", "layout", "separable"))
    if model == "rpb":
        need_bytes = sum(o.bytes for o in live)            # every layer + the ray stack
    elif model == "auto":
        # every layer stays resident for the rays, plus the ray stack (not for the pair kernel,
        # which reads the two layers themselves), plus one blurred copy
        keep = _pass_shortcut(*shortcut, live)
        need_bytes = (1 if keep == 2 else 2) * sum(plane(o.window) for o in live) + max(
            [o.bytes - plane(o.window) for o in live], default=0)
        if keep:
            # blurred copies the rays use stay resident, with the front's alpha plane
            need_bytes += sum(plane(o.window) for o in live[:keep]) + plane(live[0].window) // 4
    else:
        # coombs / convolve / mcb: one layer step at a time
        need_bytes = max([o.bytes for o in live], default=0)
    need_bytes += region_bytes + scratch                    # the accumulator
    if model == "mcb":                                       # in-focus accumulation over the window
        need_bytes += plane(pass_win)
    return ops, need_bytes, cost


def _label_pass(p: Pass, sc, ap, model, optimise, n_samples):
    """Fill in a pass's tile labels, ray tiles and ray mask, and the rays' cost."""
    reg, win = p.region, p.window
    inner = _crop_box((reg[0] - win[0], reg[1] - win[0], reg[2] - win[2], reg[3] - win[2]))
    mask = None
    if model == "auto":
        pixels = classify_pixels(sc, ap, win)[inner]
        mask = pixels == RPB  # inside the ray tiles, only these pixels need rays
    elif model == "rpb":
        pixels = np.where(reached_pixels(sc, ap, win)[inner], RPB, EMPTY).astype(np.int8)
    else:
        pixels = None
    if pixels is None:
        code = {"coombs": COOMBS, "convolve": CONVOLVE, "mcb": _MCB}[model]
        tl = np.full((-(-(reg[1] - reg[0]) // AUTO_TILE), -(-(reg[3] - reg[2]) // AUTO_TILE)), code, np.int8)
    else:
        tl = _tile_codes(pixels, AUTO_TILE)
    if not optimise:
        tl = np.where(tl == EMPTY, RPB if model == "rpb" else COOMBS, tl).astype(np.int8)
    ty, tx = np.nonzero(tl == RPB)
    p.tile_codes = tl
    p.rpb_tiles = np.stack([tx * AUTO_TILE + reg[2], ty * AUTO_TILE + reg[0]], axis=1).astype(np.int32)
    p.ray_bits = None if mask is None else np.packbits(mask, axis=None)
    if model in ("rpb", "auto"):
        npx = len(p.rpb_tiles) * AUTO_TILE * AUTO_TILE if mask is None else int(mask.sum())
        p.cost += npx * n_samples * len(sc.cocs) * 4.0


def _crop_box(box):
    return slice(box[0], box[1]), slice(box[2], box[3])


def _footprint_for(ap: Aperture, model: str, coc: float) -> Footprint:
    """The kernel a model convolves with: ``auto`` takes the ray model's own converged kernel
    (the aperture smoothed by the bilinear tent of the ray taps), so its convolution and ray
    regions agree; every other model the area-coverage kernel."""
    return ap.ray_footprint(coc) if model == "auto" else ap.footprint(coc)


def _scratch_bytes(window, fp, part) -> int:
    """Upper bound of one part of the OpenCL convolution engine's scratch for a window (it
    mirrors ConvolutionEngine._layout: quarter-interleaved float16 columns padded by the
    kernel's half-width on each side of every quarter, rows padded to 4 plus 2h)."""
    if fp.kind == "identity":
        return 0
    h = fp.half
    hh, ww = window[1] - window[0], window[3] - window[2]
    plane = (hh + 2 * h + 4) * (ww + 8 * h + 24) * PIXEL_BYTES
    if part == "spans":
        return 3 * plane if fp.kind == "spans" else 0
    if part == "layout":
        return plane
    return hh * ww * PIXEL_BYTES if fp.kind == "separable" else 0


def _device_budget(backend, max_device_bytes):
    budget, per_buffer = max_device_bytes, None
    dev = getattr(getattr(backend, "rt", None), "device", None)
    if dev is not None:
        g = int(dev.global_mem_size) // 2
        budget = g if budget is None else min(budget, g)
        per_buffer = int(dev.max_mem_alloc_size)
    return budget, per_buffer


def plan(scene, *, model="coombs", aperture="disk", boundary="zero", backend="numpy", samples=None,
         max_device_bytes=None, context=None, queue=None, optimise=True, max_pass=None,
         _backend_obj=None) -> Plan:
    """Plan a render; takes the same options as :func:`defocus_cl.render`.

    ``max_device_bytes`` caps the device memory one pass may use; bigger
    renders are split into passes; ``max_pass`` caps a pass's edge (default
    :data:`DEFAULT_MAX_PASS`).  ``optimise=False`` turns off culling,
    cropping and empty-tile skipping (every layer over the whole frame): the
    image is the same, which the tests check.  It also turns off ``auto``'s ray
    shortcut (:attr:`Plan.ray_front`), so there its ray pixels differ by the
    rays' sampling error.

    Examples
    --------
    >>> import numpy as np, defocus_cl as dc
    >>> fg = np.zeros((64, 64, 4)); fg[:, :32] = 1.0
    >>> bg = np.ones((64, 64, 4))
    >>> p = dc.plan(dc.Scene([dc.Layer(fg, coc=0.0), dc.Layer(bg, coc=5.0)]), model="auto")
    >>> p.model_counts["rpb"]          # the occluder is in focus: coombs is exact
    0
    """
    from . import models  # validation shared with render
    sc, ap, samples, be = models._validated(scene, model, aperture, boundary, backend, samples,
                                            context, queue, _backend_obj)
    H, W = sc.shape
    frame = (0, H, 0, W)
    cocs = sc.cocs
    if model == "convolve":
        sc = models._flattened(sc)
        cocs = sc.cocs
    pixel_bytes = 2 * PIXEL_BYTES if be.name == "numpy" else PIXEL_BYTES
    if optimise:
        bboxes = [l.content_bbox() for l in sc.layers]
        culled = [False] * len(cocs) if model == "mcb" else [_culled(k, bboxes, cocs, sc, ap) for k in range(len(cocs))]
    else:
        bboxes = [frame] * len(cocs)
        culled = [False] * len(cocs)
    if model == "rpb" or model == "auto":
        n = samples if samples is not None else models.default_samples(cocs, ap)
        n_samples = 1 if all(c == 0 for c in cocs) else n
    else:
        n_samples = 0
    shortcut = _ray_shortcut(model, boundary, ap, cocs, bboxes, culled) if optimise else (-1, False)
    budget, per_buffer = _device_budget(be, max_device_bytes)
    reach = max([_reach(c, ap) for c in cocs])
    max_pass = DEFAULT_MAX_PASS if max_pass is None else max(AUTO_TILE, (int(max_pass) // AUTO_TILE) * AUTO_TILE)
    # choose the largest square pass that fits (the whole frame when it does)
    size = min(max(H, W), max_pass)
    while True:
        regions = [(y, min(y + size, H), x, min(x + size, W)) for y in range(0, H, size) for x in range(0, W, size)]
        passes = []
        for reg in regions:
            win = _dilate(reg, reach, frame)
            ops, nbytes, cost = _pass_ops(sc, ap, model, boundary, reg, win, bboxes, culled, pixel_bytes, shortcut)
            if model in ("rpb", "auto"):  # the ray tables (every tile listed at most) and pixel mask
                ntiles = -(-(reg[1] - reg[0]) // AUTO_TILE) * -(-(reg[3] - reg[2]) // AUTO_TILE)
                nbytes += n_samples * (len(cocs) * 16 + 4) + ntiles * 8 + _area(reg)
            passes.append(Pass(reg, win, ops, None, None, None, nbytes, cost))
        biggest = max(p.bytes for p in passes)
        biggest_buf = max([o.bytes // 2 for p in passes for o in p.ops] + [0])
        fits = (budget is None or biggest <= budget) and (per_buffer is None or biggest_buf <= per_buffer)
        if fits:
            break
        if size <= AUTO_TILE:
            from .errors import DeviceMemoryError
            raise DeviceMemoryError(
                f"a {AUTO_TILE}x{AUTO_TILE} pass still needs {biggest} bytes of device memory; "
                f"the budget is {budget} bytes (max_device_bytes={max_device_bytes!r})")
        size = max(AUTO_TILE, (size // 2 // AUTO_TILE) * AUTO_TILE or AUTO_TILE)
    # what runs where, per pass, from the layers' pixels inside its window
    for p in passes:
        _label_pass(p, sc, ap, model, optimise, n_samples)
    return Plan((H, W), model, ap, boundary, n_samples, be.name, passes,
                budget, list(cocs), [l.name for l in sc.layers], *shortcut)
