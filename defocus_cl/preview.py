"""Looking before rendering: the focus map and the aperture preview (docs/design.md §4).

* :func:`coc_map`: the signed circle of confusion ``c`` (pixels) of what each pixel of the
  frame shows, plus the lens field's ramp when the camera has a tilted plane of focus
  (:meth:`defocus_cl.ThinLens.field`);
* :func:`focus_map`: that map drawn over a dimmed grey of the in-focus image: green where
  ``|c| <= 1/2`` (:data:`IN_FOCUS_COC`), warm (yellow to red) in front of the focus, cool (light
  cyan to blue) behind it, saturating at ``saturate`` pixels;
* :func:`preview_kernels` / :func:`aperture_preview`: the aperture's kernel at nine places of
  the frame (corners, edge midpoints, centre), tilt ramp and vignetting included, drawn as a
  3 x 3 contact sheet.

Which layer a pixel shows (:func:`coc_map`): the front-most layer whose alpha there is at
least 1/2; where none is, the layer of largest visible share ``T_k a_k`` (``T_k`` the
transmittance of the layers in front of layer ``k``); where every alpha is 0, the front-most
layer holding any light (an additive glow); where no layer holds anything, ``NaN``.  A scene
sliced from a depth map (:meth:`defocus_cl.Scene.from_depth`) takes each pixel's own depth
instead of its slice's level; a deep file's scene (:func:`defocus_cl.load_deep`) applies the
rule to each pixel's samples, in depth order, a volume sample at its front depth.

Images come back as linear RGB floats in ``[0, 1]`` (what :func:`defocus_cl.io.write_image`
takes): a PNG of them shows the display colours named here.  Neither this module nor a call of
it needs pyopencl; drawing text uses the contact sheet's bitmap font (``_sheet``).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from ._validate import finite_real

__all__ = ["coc_map", "focus_map", "default_saturation", "focus_colours", "preview_positions", "preview_kernels",
           "aperture_preview", "representative_coc", "PreviewKernel", "IN_FOCUS_COC"]

#: pixels of blur radius up to which :func:`focus_map` marks a pixel in focus
IN_FOCUS_COC = 0.5
#: display (sRGB) colours of the focus map: in focus, near (from just outside focus to the
#: saturation), far (likewise)
FOCUS_GREEN = (0.15, 0.95, 0.25)
NEAR_COLOURS = ((1.0, 0.8, 0.25), (0.85, 0.05, 0.1))
FAR_COLOURS = ((0.45, 0.85, 1.0), (0.15, 0.2, 0.95))
#: how much of the in-focus image's display grey the focus map keeps under its colours
FOCUS_DIM = 0.6
#: rows of the image read at a time (file layers stream through)
BAND_ROWS = 256


# ---------------------------------------------------------------------------
# the c map
# ---------------------------------------------------------------------------
def _frame_pass(scene, want_coc, band=BAND_ROWS):
    """``(c, luminance)`` over the frame, read in bands of rows: ``c`` by the rule of the
    module docs (None unless ``want_coc``), ``luminance`` the linear luminance of the layers
    composited front over back (the in-focus image, :meth:`Scene.composite`)."""
    from ._sheet import LUMA
    H, W = scene.shape
    lum = np.zeros((H, W))
    c = np.full((H, W), np.nan) if want_coc else None
    cocs = np.asarray(scene.cocs, np.float64)
    for y0 in range(0, H, band):
        box = (y0, min(y0 + band, H), 0, W)
        h = box[1] - y0
        T = np.ones((h, W))
        rgb = np.zeros((h, W, 3))
        opaque = np.full((h, W), -1)
        share_k, share = np.full((h, W), -1), np.zeros((h, W))
        glow = np.full((h, W), -1)
        for k, lay in enumerate(scene.layers):
            px = np.asarray(lay.region(box), np.float64)
            a = np.clip(px[..., 3], 0.0, 1.0)
            rgb += T[..., None] * px[..., :3]
            if want_coc:
                s = T * a
                opaque[(opaque < 0) & (a >= 0.5)] = k
                better = s > share
                share_k[better], share[better] = k, s[better]
                glow[(glow < 0) & np.any(px != 0, axis=2)] = k
            T *= 1.0 - a
        lum[y0:box[1]] = rgb @ LUMA
        if want_coc:
            k = np.where(opaque >= 0, opaque, np.where(share_k >= 0, share_k, glow))
            c[y0:box[1]] = np.where(k >= 0, cocs[np.maximum(k, 0)], np.nan)
    return c, lum


def _deep_coc(scene):
    """The rule of the module docs over a deep scene's samples, per pixel in depth order."""
    deep, cam = scene.deep, scene.camera
    H, W = scene.shape
    out = np.full(H * W, np.nan)
    if deep.z.size == 0:
        return out.reshape(H, W)
    pix = deep.pixel
    order = np.lexsort((deep.z, pix))
    p, rgba = pix[order], np.asarray(deep.rgba, np.float64)[order]
    a = np.clip(rgba[:, 3], 0.0, 1.0)
    c = cam.coc(deep.z[order])
    lg = np.log(np.maximum(1.0 - a, 1e-300))
    before = np.cumsum(lg) - lg                       # log transmittance before each sample, whole list
    first = np.searchsorted(p, p, side="left")        # each pixel's first sample
    share = np.exp(before - before[first]) * a

    def front(sel):
        """Per pixel, the first (front-most) of the samples ``sel`` holds."""
        idx = np.nonzero(sel)[0]
        px_, at = np.unique(p[idx], return_index=True)
        return px_, idx[at]

    q, i = front(np.any(rgba != 0, axis=1))
    out[q] = c[i]
    by_share = np.lexsort((-share, p))
    q, at = np.unique(p[by_share], return_index=True)
    i = by_share[at]
    keep = share[i] > 0
    out[q[keep]] = c[i[keep]]
    q, i = front(a >= 0.5)
    out[q] = c[i]
    return out.reshape(H, W)


def _ramp(scene):
    """The lens field's ramp over the frame (None: no camera, or no tilt)."""
    if scene.camera is None:
        return None
    field = scene.camera.field(scene.shape)
    if field is None or not field.tilted:
        return None
    H, W = scene.shape
    return field.ramp(np.arange(W)[None, :], np.arange(H)[:, None])


def coc_map(scene) -> np.ndarray:
    """The signed circle of confusion ``c`` (pixels, float64, shape ``(H, W)``) of what each
    pixel of ``scene`` shows: the layer the module docs' rule picks (a depth-map scene: the
    pixel's own depth; a deep scene: its samples), plus the ramp of the camera's tilted plane
    of focus where it has one (:meth:`defocus_cl.lens.LensField.ramp`).  ``NaN`` where nothing
    is (no layer holds anything).  Layers given by ``coc=`` keep their ``c`` (a scene without a
    camera has no ramp).

    Examples
    --------
    >>> import numpy as np, defocus_cl as dc
    >>> fg = np.zeros((2, 4, 4)); fg[:, :2] = 1.0
    >>> s = dc.Scene([dc.Layer(fg, coc=-3.0), dc.Layer(np.ones((2, 4, 4)), coc=2.0)])
    >>> dc.coc_map(s)[0].tolist()
    [-3.0, -3.0, 2.0, 2.0]
    """
    from .scene import as_scene
    scene = as_scene(scene)
    if scene.rgbd is not None:
        c = scene.camera.coc_of_inverse_depth(scene.rgbd.inverse_depth)
        c[np.abs(c) <= 1e-9] = 0.0   # as the slicing does (a focus through depth_at is off in its last bit)
    elif scene.camera is not None and _deep_samples(scene):
        c = _deep_coc(scene)
    else:
        c = _frame_pass(scene, True)[0]
    ramp = _ramp(scene)
    return c if ramp is None else c + ramp


def _deep_samples(scene) -> bool:
    from .deep import DeepScene
    return isinstance(scene, DeepScene)


# ---------------------------------------------------------------------------
# the focus map
# ---------------------------------------------------------------------------
def default_saturation(c) -> float:
    """The ``|c|`` (pixels) where :func:`focus_map`'s colours saturate by default: the largest
    ``|c|`` of the map ``c``, at least 1 px."""
    c = np.asarray(c, np.float64)
    finite = c[np.isfinite(c)]
    return max(float(np.abs(finite).max()) if finite.size else 0.0, 1.0)


def _saturation(saturate, c):
    if saturate is None:
        return default_saturation(c)
    s = finite_real("saturate", saturate)
    if not s > IN_FOCUS_COC:
        raise ValueError(f"saturate must exceed {IN_FOCUS_COC:g} px (the in-focus band), got {saturate!r}")
    return s


def focus_colours(c, grey, saturate):
    """The focus map's display (sRGB) colour of signed radii ``c`` over display greys
    ``grey`` (same shape): ``|c| <= 1/2``: 65 % :data:`FOCUS_GREEN`; beyond, with ``t`` going
    from 0 just outside the in-focus band to 1 at ``|c| = saturate``, a colour from the first to
    the second of :data:`NEAR_COLOURS` (``c < 0``) or :data:`FAR_COLOURS` (``c > 0``), laid over
    the grey at ``35 + 40 t`` %; ``NaN``: the grey.  Shape ``c.shape + (3,)``."""
    c = np.asarray(c, np.float64)
    g = np.asarray(grey, np.float64)[..., None] * np.ones(3)
    mag = np.abs(c)
    t = np.clip((mag - IN_FOCUS_COC) / (saturate - IN_FOCUS_COC), 0.0, 1.0)[..., None]
    near = np.asarray(NEAR_COLOURS[0]) + t * (np.subtract(NEAR_COLOURS[1], NEAR_COLOURS[0]))
    far = np.asarray(FAR_COLOURS[0]) + t * (np.subtract(FAR_COLOURS[1], FAR_COLOURS[0]))
    tint = np.where((c < 0)[..., None], near, far)
    op = 0.35 + 0.4 * t
    infocus = (mag <= IN_FOCUS_COC)[..., None]
    tint = np.where(infocus, np.asarray(FOCUS_GREEN), tint)
    op = np.where(infocus, 0.65, op)
    out = (1.0 - op) * g + op * tint
    return np.where(np.isnan(c)[..., None], g, out)


def focus_map(scene, *, saturate=None, legend=False, coc=None) -> np.ndarray:
    """The focus map of ``scene``: linear RGB floats in ``[0, 1]``, shape ``(H, W, 3)``
    (``legend=True``: with a legend strip under the frame, ``(H + L, W, 3)``).

    Each pixel is :func:`focus_colours` of its :func:`coc_map` value over ``FOCUS_DIM`` times the
    display grey of the in-focus image's luminance (a depth-map scene: its photograph; else the
    layers composited front over back, :meth:`Scene.flattened`'s pixels): green where
    ``|c| <= 1/2`` px, warm in front of the focus, cool behind, saturating at ``saturate`` px
    (default :func:`default_saturation` of the map, its largest ``|c|``).  The legend shows the
    scale from ``-saturate`` to ``+saturate`` with its numbers.  ``coc``: the map from
    :func:`coc_map` when the caller has it already.
    """
    from .io.colour import linear_to_srgb, srgb_to_linear
    from .scene import as_scene
    scene = as_scene(scene)
    if coc is None:
        coc = coc_map(scene)
    elif np.shape(coc) != tuple(scene.shape):
        raise ValueError(f"coc must be the scene's coc_map, shape {tuple(scene.shape)}, got {np.shape(coc)}")
    s = _saturation(saturate, coc)
    if scene.rgbd is not None:
        from ._sheet import LUMA
        rgba = np.asarray(scene.rgbd.rgba, np.float64)
        lum = rgba[..., :3] @ LUMA
    else:
        lum = _frame_pass(scene, False)[1]
    H, W = scene.shape
    strip = _legend(W, s) if legend else np.zeros((0, W, 3))
    img = np.empty((H + strip.shape[0], W, 3))
    for y0 in range(0, H, BAND_ROWS):   # in bands: the colours' temporaries stay small
        y1 = min(y0 + BAND_ROWS, H)
        grey = FOCUS_DIM * linear_to_srgb(np.clip(np.nan_to_num(lum[y0:y1]), 0.0, 1.0))
        img[y0:y1] = srgb_to_linear(np.clip(focus_colours(coc[y0:y1], grey, s), 0.0, 1.0))
    img[H:] = srgb_to_linear(np.clip(strip, 0.0, 1.0))
    return img


def _legend(width, saturate):
    """The legend strip (display values): the colour scale from ``-saturate`` to ``+saturate``
    over a mid grey, and its labels (as many as fit the width)."""
    from ._sheet import _put_text, text_mask
    labels = (f"NEAR {-saturate:.3g} PX", "IN FOCUS", f"FAR +{saturate:.3g} PX")
    scale = 2 if width >= 320 and sum(text_mask(t, 2).shape[1] for t in labels) + 32 <= width else 1
    pad, bar, text = 3 * scale, 8 * scale, 7 * scale
    out = np.full((pad + bar + pad + text + pad, width, 3), 0.1)
    x = (np.arange(width) + 0.5) / width * 2.0 - 1.0
    out[pad:pad + bar] = focus_colours(x * saturate, np.full(width, 0.3), saturate)[None]
    fg, y = np.full(3, 0.92), pad + bar + pad
    wl, wm, wr = (text_mask(t, scale).shape[1] for t in labels)
    _put_text(out, labels[0], y, 1, fg, scale, width - 1)
    if wl + wm + wr + 8 * scale <= width:
        _put_text(out, labels[1], y, (width - wm) // 2, fg, scale)
    if wl + wr + 4 * scale <= width:
        _put_text(out, labels[2], y, width - wr - 1, fg, scale)
    return out


# ---------------------------------------------------------------------------
# the aperture preview
# ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class PreviewKernel:
    """One cell of :func:`aperture_preview`: the kernel at frame position ``(x, y)``.

    ``coc`` is the signed radius there (the representative one plus the tilt ramp), ``shift``
    the vignetting disk's centre in units of the aperture's support (:meth:`LensField.shift`),
    ``passed`` the share of the aperture the vignetting lets through (1 without), and
    ``footprint`` the normalised kernel the convolutions use there (a disk's: the exact
    intersection with the vignetting disk, :mod:`defocus_cl.lens_kernel`; other apertures':
    :func:`defocus_cl.lens.vignette_footprint` of :meth:`Aperture.footprint`)."""

    x: float
    y: float
    coc: float
    shift: tuple
    passed: float
    footprint: object


def preview_positions(shape):
    """The nine frame positions ``(x, y)`` of the preview of an ``(H, W)`` frame, row by row:
    the corners, the edge midpoints and the centre ``((W - 1) / 2, (H - 1) / 2)``."""
    H, W = (int(v) for v in shape)
    xs, ys = (0.0, (W - 1) / 2.0, W - 1.0), (0.0, (H - 1) / 2.0, H - 1.0)
    return [(x, y) for y in ys for x in xs]


def representative_coc(scene) -> float:
    """The preview's default ``c``: that of the scene's layer of largest ``|c|`` (the front-most
    of equals)."""
    cocs = list(scene.cocs)
    return float(max(cocs, key=lambda v: (abs(v), -cocs.index(v))))


def preview_kernels(scene, *, aperture="disk", coc=None):
    """The nine :class:`PreviewKernel` of :func:`preview_positions` for ``scene`` (its shape
    and camera) and ``aperture`` (a name or an :class:`Aperture`) at signed radius ``coc``
    (default :func:`representative_coc`)."""
    from . import lens_kernel
    from .aperture import Disk, Footprint, get_aperture
    from .lens import vignette_footprint
    from .scene import as_scene
    scene = as_scene(scene)
    ap = get_aperture(aperture)
    c0 = representative_coc(scene) if coc is None else finite_real("coc", coc)
    field = None if scene.camera is None else scene.camera.field(scene.shape)
    out = []
    for X, Y in preview_positions(scene.shape):
        c, shift = (c0, (0.0, 0.0)) if field is None else field.at(c0, X, Y)
        fp = ap.footprint(c)
        passed = 1.0
        if shift != (0.0, 0.0) and fp.kind != "identity":
            if type(ap) is Disk:  # the convolutions' kernel: the two regions' exact intersection
                m = lens_kernel.reference_subrows(c, shift, ap.support, ap.squeeze, True)
                w = lens_kernel.weights(c, shift, ap.support, ap.squeeze, m=m)
                passed = float(w.sum() / lens_kernel.weights(c, shift, ap.support, ap.squeeze, m=m,
                                                             vignetting=False).sum())
                h, H = fp.half, w.shape[0] // 2   # the lens lies inside the disk: the disk's taps hold it
                w = w[H - h:H + h + 1, H - h:H + h + 1] if H > h else w
                fp = Footprint(w / w.sum(), "spans", None, c, fp.aperture + "+vignetting")
            else:
                passed = float(vignette_footprint(fp, c, shift, ap.support, raw=True).sum())
                fp = vignette_footprint(fp, c, shift, ap.support)
        out.append(PreviewKernel(X, Y, c, shift, passed, fp))
    return out


#: cell sides of the preview sheet, pixels: a small kernel is zoomed to at least the first, a
#: large one sampled down to the second
PREVIEW_CELL = (72, 385)


def aperture_preview(scene, *, aperture="disk", coc=None) -> np.ndarray:
    """The aperture preview of ``scene`` as a 3 x 3 contact sheet (linear RGB floats in
    ``[0, 1]``, ``(h, w, 3)``): the :func:`preview_kernels`, laid out as their positions lie
    in the frame.  Each cell holds one kernel on a common tap grid, its centre tap at the cell's
    centre (a faint cross marks it) and brightness scaled to its own largest weight, with
    the circle of the unvignetted kernel's reach (``|c| support``) faint blue around it;
    labelled with the position, its ``c`` and the share the vignetting passes.  A title names
    the aperture, the ``c`` and the camera's tilt and vignetting."""
    from ._sheet import _put_text, text_mask
    from .aperture import get_aperture
    from .io.colour import srgb_to_linear
    from .scene import as_scene
    scene = as_scene(scene)
    ap = get_aperture(aperture)
    kernels = preview_kernels(scene, aperture=ap, coc=coc)
    side = max(k.footprint.weights.shape[0] for k in kernels)
    lo, hi = PREVIEW_CELL
    cell = side * max(1, math.ceil(lo / side)) if side <= hi else hi
    scale = 1 if cell < 150 else 2
    line_h, gap = 9 * scale, 8
    W = 3 * cell + 4 * gap
    cam = scene.camera
    words = [f"APERTURE {ap.name}", f"C {kernels[4].coc:+.4g} PX"]
    if cam is not None and cam.vignetting:
        words.append(f"VIGNETTING {cam.vignetting:g}")
    if cam is not None and cam.tilted:
        words.append(f"TILT TX {cam.focus_tilt[0]:g} TY {cam.focus_tilt[1]:g} DEG")
    title = [words[0]]
    for w in words[1:]:   # as many words a line as fit the sheet's width
        if text_mask(title[-1] + "  " + w, scale).shape[1] <= W - 2 * gap:
            title[-1] += "  " + w
        else:
            title.append(w)
    title_h = len(title) * line_h + 2 * gap
    label_h = 3 * line_h + 4
    H = title_h + 3 * (cell + label_h) + 3 * gap
    sheet = np.full((H, W, 3), 0.13)
    fg = np.full(3, 0.92)
    for i, t in enumerate(title):
        _put_text(sheet, t, gap + i * line_h, gap, fg, scale, W - 2 * gap)
    for n, k in enumerate(kernels):
        r, q = divmod(n, 3)
        y0 = title_h + r * (cell + label_h + gap)
        x0 = gap + q * (cell + gap)
        sheet[y0:y0 + cell, x0:x0 + cell] = _cell(k, ap.support, side, cell)
        lines = (f"X {k.x:g}", f"Y {k.y:g}", f"C {k.coc:+.3g}" + (f" {100 * k.passed:.0f}%" if k.passed < 1.0 else ""))
        for i, t in enumerate(lines):
            _put_text(sheet, t, y0 + cell + 3 + i * line_h, x0, fg, scale, cell)
    return srgb_to_linear(np.clip(sheet, 0.0, 1.0))


def _cell(kernel, support, side, cell):
    """One cell's display pixels: the kernel's weights on the common ``side``-tap grid,
    sampled (nearest) onto ``cell`` pixels."""
    w = kernel.footprint.weights
    pad = (side - w.shape[0]) // 2
    grid = np.zeros((side, side))
    grid[pad:pad + w.shape[0], pad:pad + w.shape[0]] = w
    top = grid.max()
    grid = grid / top if top > 0 else grid
    u = (np.arange(cell) + 0.5) * side / cell            # tap-grid coordinates of the pixel centres
    idx = np.minimum(u.astype(int), side - 1)
    v = grid[np.ix_(idx, idx)]
    d = u - side / 2.0
    X, Y = np.meshgrid(d, d)
    px = 1.0 * side / cell                               # one cell pixel, in taps
    out = np.zeros((cell, cell, 3))
    out[np.abs(X) < px / 2] = 0.22
    out[np.abs(Y) < px / 2] = 0.22
    ring = np.abs(np.hypot(X, Y) - abs(kernel.coc) * support) < 0.6 * max(px, 1e-9)
    out[ring] = (0.2, 0.35, 0.65)
    lit = v > 0
    out[lit] = v[lit][:, None] * np.array([1.0, 0.93, 0.78])
    return out
