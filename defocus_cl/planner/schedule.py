"""The scheduler: plan what a render needs, then run exactly that plan.

:func:`plan` inspects a scene and returns a :class:`Plan` -- plain data that
prints readably -- listing per pass (a region of the frame that fits the
device), per layer and per tile which operation runs where, the buffers it
needs and their bytes (:mod:`~defocus_cl.planner.memory`), and an estimated cost.
:func:`defocus_cl.renderer.execute` runs a plan on a backend; :func:`defocus_cl.render`
is ``execute(plan(...))`` with no other code path.

What the planner skips (each is exact, and tested):

* radius 0: no convolution, the layer is composited as it is;
* layers of equal depth: merged in focus by :class:`~defocus_cl.Scene`;
* a layer hidden behind an opaque layer in front over the whole reach of its
  rays (including through that layer's defocused edge): culled;
* every layer's work cropped to its content's bounding box dilated by its
  blur radius;
* transparent tiles (no layer content within reach): no rays.

``model="auto"`` classifies pixels by how the layers interact within the
rays' reach (:func:`~defocus_cl.planner.classify.classify_pixels`, gathered
into :data:`~defocus_cl.planner.classify.AUTO_TILE`-px tiles); only pixels where two defocused layers interact across an alpha
edge run the ray model, and there the rays take the front layer's colour
(with two layers, the back's too) from the convolutions already computed:
the same expectation with less sampling error and fewer taps
(:attr:`Plan.ray_front`).

A render whose buffers exceed the device budget -- the smaller of
``max_device_bytes``, half the device's global memory, and (per buffer) its
``max_mem_alloc_size`` -- is split into passes over square regions with a
halo of the largest reach; the result equals the untiled render.  With the
ray models, frames larger than :data:`DEFAULT_MAX_PASS` are split the same way
even when they fit (``plan(max_pass=...)`` overrides), which measured faster;
the convolution models run a frame that fits in one pass (also measured
faster: no window copies, and the result is returned without one).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..aperture import Aperture, Footprint
from ..backends.registry import get_backend
from ..errors import DeviceMemoryError
from ..geometry import Box  # (y0, y1, x0, x1), half-open, frame coordinates
from ..options import RAY_MODELS, check_model_options, default_samples, resolve_engine
from .engine import choose as choose_engine, source_of
from .field import PixelKernel, tiling as field_tiling
from ..scene import Scene, as_scene
from . import memory
from .classify import (AUTO_TILE, COOMBS, CONVOLVE, EMPTY, MCB, NAMES, RPB, channel_footprints_for, classify_pixels,
                       footprint_for, reached_pixels, tile_codes)

__all__ = ["Plan", "Pass", "LayerOp", "plan", "DEFAULT_MAX_PASS"]
#: largest pass edge (pixels) of the ray models by default: bigger frames run in passes even when
#: they fit, which was measured faster (4096^2 auto: 8.0 s in one pass, 1.4 s in 1024^2 passes;
#: each pass skips the layers and rays nothing in it needs, and its working set stays in cache).
#: The convolution models are not capped: a four-layer coombs render measured 370 -> 318 ms at
#: 2048^2 and 2038 -> 1497 ms at 4096^2 in one pass against 1024^2 passes (PoCL, 2 cores), as
#: each pass copied its layers' windows and its result into the frame.  Streaming to a file
#: (:func:`defocus_cl.render_to_file`) keeps this cap for every model: it bounds host memory.
DEFAULT_MAX_PASS = 1024
#: a pass's window holds fewer pixels than this: kernels take pixel counts as 32-bit ``int``
#: (their buffer offsets are ``size_t``), so no buffer of one layer reaches 2^31 elements
MAX_PASS_PIXELS = 2**31 - 1




def _dilate(box: Box, r: int, limit: Box) -> Box:
    y0, y1, x0, x1 = box
    ly0, ly1, lx0, lx1 = limit
    return Box(max(y0 - r, ly0), min(y1 + r, ly1), max(x0 - r, lx0), min(x1 + r, lx1))


def _intersect(a: Box, b: Box) -> Box | None:
    y0, y1, x0, x1 = max(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), min(a[3], b[3])
    return Box(y0, y1, x0, x1) if (y0 < y1 and x0 < x1) else None


_area = memory.area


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
    #: the convolution engine (:mod:`~defocus_cl.planner.engine`): "spatial" or "fft", and why
    engine: str = "spatial"
    why: str = ""
    #: under a lens field, the knot grid of its varying kernel (:class:`~defocus_cl.planner.field.Tiling`)
    tiling: object = None

    def __str__(self):
        where = "-" if self.region is None else f"out y{self.region[0]}:{self.region[1]} x{self.region[2]}:{self.region[3]}"
        line = (f"  layer {self.layer} {self.name!r:<12} coc {self.coc:+8.3f}  {self.op:<9} {self.path:<9} "
                f"{where:<28} {self.bytes / 2**20:8.2f} MiB  cost {self.cost:.3g}")
        if self.op == "convolve":
            line += f"\n      engine {self.engine}: {self.why}"
        if self.tiling is not None:
            line += f"\n      {self.tiling.describe()}"
        return line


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
        return NAMES[self.tile_codes].astype("<U8")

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
    #: the lens field (tilt, vignetting: :class:`~defocus_cl.lens.LensField`), or None
    field: object = None
    #: per layer, the signed ``c(x)`` of largest magnitude over its work (``cocs`` without a field)
    reach_cocs: list = None
    #: per layer, 1.0 where the field's tilt ramp is added to its ``c``, 0.0 where its ``c``
    #: holds it already (an RGB-D slice of a tilted camera) or there is no tilt
    ramps: list = None

    def __post_init__(self):
        if self.reach_cocs is None:
            self.reach_cocs = list(self.cocs)
        if self.ramps is None:
            self.ramps = [0.0] * len(self.cocs)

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
                    counts[str(NAMES[code])] = counts.get(str(NAMES[code]), 0) + k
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
        if self.field is not None:
            lines.append(f"  lens field: {self.field.describe()}")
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
        need = _dilate(box, ap.reach(cocs[k]) + ap.reach(cocs[j]), (-10**9, 10**9, -10**9, 10**9))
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
    rays; the front is the front-most layer with content (not culled), and must be defocused.
    Not for a colour aperture: the front's convolution would be three kernels' and its coverage
    ratio three channels' (``Backend.rpb`` takes one ``front``)."""
    if model != "auto" or boundary != "zero" or not ap.ray_footprint_exact or ap.channel_apertures is not None:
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


def _pass_ops(scene, ap, model, boundary, region, pass_win, bboxes, culled, backend, shortcut=(-1, False),
              base=None):
    """The layer operations of the pass over ``region`` (``pass_win``: it dilated by the largest
    reach), their device bytes and cost.  ``scene.cocs`` place the reach; ``base``: the layers'
    own radii the ops carry, where a lens field makes those differ."""
    H, W = scene.shape
    frame = (0, H, 0, W)
    ops, cost = [], 0.0
    cocs = scene.cocs
    base = cocs if base is None else base
    pixel_bytes = backend.pixel_bytes
    colour = ap.channel_apertures is not None
    for k, (lay, c) in enumerate(zip(scene.layers, cocs)):
        fp = footprint_for(ap, model, c)
        fps = channel_footprints_for(ap, model, c) if colour else (fp,)
        if colour and fp.kind == "identity" and any(f.kind != "identity" for f in fps):
            fp = next(f for f in fps if f.kind != "identity")  # a channel's kernel blurs: the layer convolves
        r = ap.reach(c)
        name = lay.name or str(k)
        if culled[k]:
            ops.append(LayerOp(k, name, base[k], "cull", "-", abs(c), r, None, None, 0, 0.0))
            continue
        box = bboxes[k]
        out = None if box is None else _intersect(_dilate(box, r, frame), region)
        if out is None:
            if model == "mcb" and box is not None and _intersect(box, pass_win) is not None:
                # its in-focus alpha still attenuates the layers behind inside the window
                ops.append(LayerOp(k, name, base[k], "attenuate", "-", abs(c), r, pass_win, None,
                                   _area(pass_win) * pixel_bytes, float(_area(pass_win))))
            else:
                ops.append(LayerOp(k, name, base[k], "empty", "-", abs(c), r, None, None, 0, 0.0))
            continue
        if model in ("rpb", "auto", "mcb"):  # layers resident over the whole pass window
            win = pass_win
        else:
            win = _dilate(out, r, frame)
        px = _area(win)
        nbytes = memory.layer_step_bytes(win, pixel_bytes, identity=fp.kind == "identity",
                                         epc=boundary == "epc", rays=model == "rpb", colour=colour)
        op = "rays" if model == "rpb" else ("composite" if fp.kind == "identity" else "convolve")
        ops.append(LayerOp(k, name, base[k], op, fp.kind if model != "rpb" else "bilinear", abs(c), r, win, out,
                           nbytes, sum(_conv_cost(f, px) for f in fps) if model != "rpb" else 0.0))
        cost += ops[-1].cost
    live = [o for o in ops if o.window is not None]
    scratch = memory.scratch_bytes(backend, [(o.window, f) for o in live if o.op == "convolve"
                                             for f in (channel_footprints_for(ap, model, cocs[o.layer]) if colour
                                                       else (footprint_for(ap, model, cocs[o.layer]),))])
    need_bytes = memory.pass_bytes(model, live, region, pass_win, pixel_bytes,
                                   keep=_pass_shortcut(*shortcut, live) if model == "auto" else 0,
                                   scratch=scratch)
    return ops, need_bytes, cost


def _label_pass(p: Pass, sc, ap, model, boundary, optimise, n_samples):
    """Fill in a pass's tile labels, ray tiles and ray mask, and the rays' cost."""
    reg, win = p.region, p.window
    inner = _crop_box((reg[0] - win[0], reg[1] - win[0], reg[2] - win[2], reg[3] - win[2]))
    mask = None
    if model == "auto":
        pixels = classify_pixels(sc, ap, win, boundary=boundary)[inner]
        mask = pixels == RPB  # inside the ray tiles, only these pixels need rays
    elif model == "rpb":
        pixels = np.where(reached_pixels(sc, ap, win)[inner], RPB, EMPTY).astype(np.int8)
    else:
        pixels = None
    if pixels is None:
        code = {"coombs": COOMBS, "convolve": CONVOLVE, "mcb": MCB}[model]
        tl = np.full((-(-(reg[1] - reg[0]) // AUTO_TILE), -(-(reg[3] - reg[2]) // AUTO_TILE)), code, np.int8)
    else:
        tl = tile_codes(pixels, AUTO_TILE)
    if not optimise:
        tl = np.where(tl == EMPTY, RPB if model == "rpb" else COOMBS, tl).astype(np.int8)
    ty, tx = np.nonzero(tl == RPB)
    p.tile_codes = tl
    p.rpb_tiles = np.stack([tx * AUTO_TILE + reg[2], ty * AUTO_TILE + reg[0]], axis=1).astype(np.int32)
    p.ray_bits = None if mask is None else np.packbits(mask, axis=None)
    if model in RAY_MODELS:
        npx = len(p.rpb_tiles) * AUTO_TILE * AUTO_TILE if mask is None else int(mask.sum())
        p.cost += npx * n_samples * len(sc.cocs) * 4.0


def _choose_engines(p: Pass, sc, ap, model, be, engine, shortcut=(-1, False)):
    """Each convolution's engine and its reason (:func:`~defocus_cl.planner.engine.choose`); the
    convolutions ``auto``'s rays take (:attr:`Plan.ray_front`) stay spatial: on PoCL the rays'
    pair estimator disagreed by up to 1.4e-2 in a few pixels when they came from the FFT."""
    front, pair = shortcut
    for op in p.ops:
        if op.op != "convolve":
            continue
        if op.tiling is not None:
            op.engine, op.why = "spatial", ("the lens field varies the kernel over the frame ("
                                            + (("a blend of levels of |c| at every pixel)" if op.tiling.radius_levels
                                                else "its own at every pixel)") if isinstance(op.tiling, PixelKernel)
                                               else "tiles of constant kernel)"))
            continue
        if front >= 0 and (pair or op.layer == front):
            op.engine, op.why = "spatial", "the rays take this layer's convolution (the ray shortcut)"
            continue
        fp = footprint_for(ap, model, op.coc)
        wy0, wy1, wx0, wx1 = op.window
        layer = sc.layers[op.layer]
        shape = (wy1 - wy0, wx1 - wx0)
        if ap.channel_apertures is not None:
            op.engine, op.why = _choose_channels(be, channel_footprints_for(ap, model, op.coc), shape,
                                                 lambda: layer.region(op.window), engine, source_of(layer, op.window))
            continue
        op.engine, op.why = choose_engine(be, fp, shape, lambda: layer.region(op.window), engine,
                                          source_of(layer, op.window))


def _choose_channels(be, fps, shape, pixels, engine, source):
    """A colour aperture's layer: the FFT only where each channel's kernel would take it, the
    spatial side costed as it runs (the channel and the alpha, folded to about half the width:
    ``Backend.convolve_composite_channel``), the FFT's as a whole image per channel."""
    h, w = shape
    picks = [choose_engine(be, f, shape, pixels, engine, source,
                           spatial_shape=(h, min(w, (w + 1) // 2 + f.half))) for f in fps]
    for (how, why), ch in zip(picks, "RGB"):
        if how != "fft":
            return "spatial", f"{ch}: {why}"
    return "fft", "; ".join(f"{ch}: {why}" for (_, why), ch in zip(picks, "RGB"))


def _crop_box(box):
    return slice(box[0], box[1]), slice(box[2], box[3])


def plan(scene, *, model="coombs", aperture="disk", boundary="zero", backend="auto", samples=None,
         max_device_bytes=None, context=None, queue=None, optimise=True, max_pass=None, engine=None) -> Plan:
    """Plan a render; takes the same options as :func:`defocus_cl.render`.

    ``max_device_bytes`` caps the device memory one pass may use; bigger
    renders are split into passes; ``max_pass`` caps a pass's edge (default
    :data:`DEFAULT_MAX_PASS` for ``rpb`` and ``auto``, none for the convolution models).  ``optimise=False`` turns off culling,
    cropping and empty-tile skipping (every layer over the whole frame): the
    image is the same, which the tests check.  It also turns off ``auto``'s ray
    shortcut (:attr:`Plan.ray_front`), so there its ray pixels differ by the
    rays' sampling error.  ``engine``: the convolution engine of each layer, ``"auto"``
    (chosen from the radius, the size and the data), ``"spatial"`` or ``"fft"``
    (:mod:`defocus_cl.planner.engine`; each layer's choice and its reason are in the plan);
    None (the default): ``$DEFOCUS_CL_ENGINE``, else ``"auto"``.

    Examples
    --------
    >>> import numpy as np, defocus_cl as dc
    >>> fg = np.zeros((64, 64, 4)); fg[:, :32] = 1.0
    >>> bg = np.ones((64, 64, 4))
    >>> p = dc.plan(dc.Scene([dc.Layer(fg, coc=0.0), dc.Layer(bg, coc=5.0)]), model="auto")
    >>> p.model_counts["rpb"]          # the occluder is in focus: coombs is exact
    0
    """
    sc = as_scene(scene)
    ap, samples = check_model_options(model, aperture, boundary, samples)
    engine = resolve_engine(engine)
    be = get_backend(backend, context=context, queue=queue)
    H, W = sc.shape
    frame = (0, H, 0, W)
    field = sc.camera.field(sc.shape) if sc.camera is not None else None
    if field is not None and field.vignetting:
        refuse_empty_apertures(ap, field.vignetting)
    cocs = sc.cocs
    fields = [None if field is None else field.for_layer(l) for l in sc.layers]
    if model == "convolve":
        fields = [fields[0] if all(f == fields[0] for f in fields) else field]
        sc = sc.flattened()
        cocs = sc.cocs
    if all(f is None for f in fields):
        field = None  # every layer's c holds the tilt already (an RGB-D photo's slices): a plain render
    base = list(cocs)
    bboxes = [l.content_bbox() for l in sc.layers] if optimise else [frame] * len(cocs)
    if field is not None:  # plan by the c(x) that reaches farthest over each layer's work
        cocs = [c if f is None else _envelope(f, ap, c, b if b is not None else frame, frame)
                for c, b, f in zip(base, bboxes, fields)]
        sc = _Envelope(sc, cocs)
    if optimise:
        culled = [False] * len(cocs) if model == "mcb" else [_culled(k, bboxes, cocs, sc, ap) for k in range(len(cocs))]
    else:
        culled = [False] * len(cocs)
    if model in RAY_MODELS:
        n = samples if samples is not None else default_samples(cocs, ap)
        n_samples = 1 if all(c == 0 for c in cocs) else n
    else:
        n_samples = 0
    shortcut = (_ray_shortcut(model, boundary, ap, cocs, bboxes, culled) if optimise and field is None
                else (-1, False))  # under a lens field no one kernel is the rays' limit
    budget, per_buffer = memory.device_budget(be, max_device_bytes)
    halo = max([ap.reach(c) for c in cocs])
    if max_pass is None:
        max_pass = DEFAULT_MAX_PASS if model in RAY_MODELS else max(H, W)
    else:
        max_pass = max(AUTO_TILE, (int(max_pass) // AUTO_TILE) * AUTO_TILE)
    # choose the largest square pass that fits (the whole frame when it does)
    size = min(max(H, W), max_pass)
    while True:
        regions = [(y, min(y + size, H), x, min(x + size, W)) for y in range(0, H, size) for x in range(0, W, size)]
        passes = []
        for reg in regions:
            win = _dilate(reg, halo, frame)
            ops, nbytes, cost = _pass_ops(sc, ap, model, boundary, reg, win, bboxes, culled, be, shortcut, base)
            if model in RAY_MODELS:
                nbytes += memory.ray_table_bytes(n_samples, len(cocs), reg, AUTO_TILE,
                                                 colour=ap.channel_apertures is not None)
            passes.append(Pass(Box(*reg), Box(*win), ops, None, None, None, nbytes, cost))
        biggest = max(p.bytes for p in passes)
        biggest_buf = max([o.bytes // 2 for p in passes for o in p.ops] + [0])
        fits = ((budget is None or biggest <= budget) and (per_buffer is None or biggest_buf <= per_buffer)
                and max(_area(p.window) for p in passes) <= MAX_PASS_PIXELS)
        if fits:
            break
        if size <= AUTO_TILE:
            raise DeviceMemoryError(
                f"a {AUTO_TILE}x{AUTO_TILE} pass still needs {biggest} bytes of device memory; "
                f"the budget is {budget} bytes (max_device_bytes={max_device_bytes!r})")
        size = max(AUTO_TILE, (size // 2 // AUTO_TILE) * AUTO_TILE or AUTO_TILE)
    # what runs where, per pass, from the layers' pixels inside its window
    tilings = {}
    for p in passes:
        if field is not None and model != "rpb":
            for op in p.ops:
                if op.op in ("convolve", "composite") or (model == "mcb" and op.region is not None):
                    if fields[op.layer] is None:
                        continue
                    if op.layer not in tilings:  # one grid per layer, whatever the pass
                        box = bboxes[op.layer] if bboxes[op.layer] is not None else frame
                        tilings[op.layer] = _layer_tiling(fields[op.layer], ap, model, base[op.layer],
                                                          _dilate(box, op.reach, frame))
                    if op.op == "composite" and _identity_everywhere(tilings[op.layer]):
                        continue  # within half a pixel of focus over all its work: exact as it is
                    op.tiling = tilings[op.layer]
                    if op.op == "composite":
                        op.op = "convolve"
        _label_pass(p, sc, ap, model, boundary, optimise, n_samples)
        _choose_engines(p, sc, ap, model, be, engine, shortcut)
    return Plan((H, W), model, ap, boundary, n_samples, be.name, passes,
                budget, base, [l.name for l in sc.layers], *shortcut, field=field, reach_cocs=list(cocs),
                ramps=[float(f is not None and f.tilted) for f in fields])


class _Envelope:
    """A scene as the planner sees it under a lens field: its layers, with ``cocs`` the
    largest-reaching ``c(x)`` of each (so every reach, crop and cull holds at every pixel)."""

    def __init__(self, scene, cocs):
        self.layers, self.shape, self.camera = scene.layers, scene.shape, scene.camera
        self.cocs = list(cocs)


def _envelope(field, ap, c, box, frame):
    """The signed ``c(x)`` of largest magnitude over ``box`` grown by the reach it gives."""
    env = field.envelope(c, box)
    for _ in range(3):
        grown = _dilate(box, ap.reach(env), frame)
        nxt = field.envelope(c, grown)
        if nxt == env:
            break
        env = nxt
    return env


def refuse_empty_apertures(ap, v):
    """A squeeze ``s < 1`` leaves the aperture ``s`` high and the vignetting disk ``R = 1``
    wide: past ``v = 1 + s`` the disk can miss the aperture altogether above and below the
    frame's centre, and those pixels would see no light.  Refused with the values."""
    s = float(ap.squeeze)
    if s < 1.0 and v >= 1.0 + s:
        raise ValueError(f"vignetting {v!r} with the aperture's squeeze {s!r}: past vignetting 1 + squeeze "
                         f"= {1.0 + s:g} the vignetting disk misses the squeezed aperture at some pixels, which "
                         "would then see no light; use vignetting below that or a squeeze of at least 1")


def _identity_everywhere(t) -> bool:
    if isinstance(t, ChannelTilings):
        return all(_identity_everywhere(c) for c in t)
    if isinstance(t, PixelKernel):
        return t.identity
    keys = range(t.levels.size) if t.levels is not None else [(i, j) for i in range(t.xs.size)
                                                                for j in range(t.ys.size)]
    return all(t.kernel(k).kind == "identity" for k in keys)


class ChannelTilings(tuple):
    """A colour aperture's knot grids under a lens field: one :class:`~defocus_cl.planner.field.Tiling`
    per colour channel (red, green, blue), each of that channel's aperture."""

    def describe(self) -> str:
        return "; ".join(f"{ch}: {t.describe()}" for ch, t in zip("rgb", self))


def _layer_tiling(field, ap, model, c, box):
    """The layer's knot grid (:func:`~defocus_cl.planner.field.tiling`); a colour aperture's
    channels each their own (:class:`ChannelTilings`)."""
    if ap.channel_apertures is None:
        return field_tiling(field, ap, model, c, box)
    return ChannelTilings(field_tiling(field, a, model, c, box) for a in ap.channel_apertures)
