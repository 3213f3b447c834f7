"""The defocus models of DESIGN §3, written once against the backend protocol.

``P_k`` premultiplied colour (+ alpha in channel 3), ``h_k`` the footprint of
radius ``|c_k|``, layers front (0) to back (n-1):

* ``convolve``  the flattened (all-in-focus) image blurred with one kernel,
  that of the plane covering most of the visible image: the naive baseline;
* ``mcb``       ``I = sum_k h_k * (T_k P_k)``, ``T_k = prod_{j<k} (1 - A_j)``;
* ``coombs``    ``C <- h_k * P_k + (1 - h_k * A_k) C`` from ``C = h_{n-1} * P_{n-1}``
  (thesis eqs. 3.4-3.5 without their division, §3.2.2 back to front);
  ``boundary="epc"`` divides every blurred layer by ``beta_k = h_k * 1``
  (eqs. 3.7-3.8, Appendix A);
* ``rpb``       the ray gather, the thin-lens ray-traced reference when
  ``samples`` is large;
* ``auto``      tile by tile: ``coombs`` (which is the plain convolution where
  one opaque plane covers the footprint) wherever it equals the ray model,
  ``rpb`` only in tiles where two defocused layers interact
  (:func:`classify_tiles`).
"""
from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np

from .aperture import Aperture, get_aperture
from .backends import base
from .errors import BackendUnavailableError
from .scene import Layer, Scene
from ._validate import choice, finite_real

__all__ = ["render", "blur", "available_backends", "get_backend", "MODELS", "BOUNDARIES",
           "DEFAULT_SAMPLES", "classify_tiles", "default_samples", "coombs_literal"]

MODELS = ("convolve", "mcb", "coombs", "rpb", "auto")
BOUNDARIES = ("zero", "epc")
BACKENDS = ("numpy", "opencl", "auto")
#: aperture samples of ``rpb`` when ``samples=None``: at least this many ...
DEFAULT_SAMPLES = 256

available_backends = base.available_backends

_default_instances: dict = {}
#: backends for injected queues/contexts: the few most recent, so programs are built once
#: per queue without keeping every context a program ever passed alive
_instances_by_queue: "OrderedDict[int, tuple]" = OrderedDict()
_QUEUE_CACHE_SIZE = 4


def get_backend(backend="numpy", *, context=None, queue=None, quiet=False):
    """Resolve ``backend`` (a name or an instance) to a backend instance.

    ``"auto"`` is OpenCL when a device exists, else NumPy with a one-line
    notice on stderr.  OpenCL instances are reused per context/queue, so
    programs are built once.
    """
    if not isinstance(backend, str):
        if isinstance(backend, base.Backend):
            return backend
        raise TypeError(f"backend must be one of {list(BACKENDS)} or a backend instance, got {backend!r}")
    choice("backend", backend, set(BACKENDS))
    base._ensure_registered()
    if backend == "auto":
        reason = base.unavailable_reason("opencl")
        if reason is None:
            backend = "opencl"
        else:
            if not quiet:
                import sys
                print(f"defocus_cl: no OpenCL device ({reason}); backend='auto' fell back to NumPy",
                      file=sys.stderr)
            backend = "numpy"
    if backend == "numpy":
        return _default_instances.setdefault("numpy", base._FACTORIES["numpy"][0]())
    reason = base.unavailable_reason("opencl")
    if reason is not None and context is None and queue is None:
        raise BackendUnavailableError(f"backend 'opencl' is not available: {reason}")
    factory = base._FACTORIES["opencl"][0]
    key = queue if queue is not None else context
    if key is None:
        inst = _default_instances.get("opencl")
        if inst is None:
            inst = _default_instances["opencl"] = factory()
        return inst
    hit = _instances_by_queue.get(id(key))
    if hit is not None and hit[0] is key:
        _instances_by_queue.move_to_end(id(key))
        return hit[1]
    inst = factory(context=context, queue=queue)
    _instances_by_queue[id(key)] = (key, inst)
    while len(_instances_by_queue) > _QUEUE_CACHE_SIZE:
        _instances_by_queue.popitem(last=False)
    return inst


def default_samples(cocs, aperture: Aperture) -> int:
    """Aperture samples used by ``rpb`` when ``samples=None``.

    ``max(DEFAULT_SAMPLES, 4 * pi * r)`` for the largest radius ``r``: the
    sample spacing on the blur disk stays below about half a pixel.
    """
    r = max((abs(c) for c in cocs), default=0.0) * aperture.support
    return int(max(DEFAULT_SAMPLES, math.ceil(4.0 * math.pi * r)))


def _dominant_coc(scene: Scene) -> float:
    """The coc of the layer with the largest visible coverage (in focus)."""
    T = np.ones(scene.shape)
    best, best_cov = scene.cocs[-1], -1.0
    for lay, c in zip(scene.layers, scene.cocs):
        a = lay.rgba[..., 3]
        cov = float((T * a).sum())
        if cov > best_cov:
            best, best_cov = c, cov
        T = T * (1.0 - a)
    return best


def _as_scene(scene) -> Scene:
    if isinstance(scene, Scene):
        return scene
    if isinstance(scene, Layer):
        return Scene([scene])
    if isinstance(scene, (list, tuple)) and scene and all(isinstance(l, Layer) for l in scene):
        return Scene(list(scene))
    raise TypeError(f"scene must be a defocus_cl.Scene (or a list of Layer), got {type(scene).__name__}")


def _check_samples(samples):
    if samples is None:
        return None
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise ValueError(f"samples must be a positive integer or None, got {samples!r}")
    return int(samples)


def render(scene, *, model="coombs", aperture="disk", boundary="zero", backend="numpy",
           samples=None, context=None, queue=None):
    """Render the defocused image of a layered scene.

    Parameters
    ----------
    scene : Scene
    model : {"convolve", "mcb", "coombs", "rpb", "auto"}
    aperture : {"disk", "gaussian", "polygon", "polygon:N"} or Aperture
    boundary : {"zero", "epc"}
        Zero padding at the frame, or energy-preserving normalisation
        (thesis eqs. 3.7-3.8).  ``rpb`` supports ``"zero"`` only.
    backend : {"numpy", "opencl", "auto"} or a backend instance
    samples : int, optional
        Aperture samples of ``rpb`` (default :func:`default_samples`).
    context, queue : pyopencl objects, optional
        Run on this OpenCL context/queue.

    Returns
    -------
    ndarray, shape (H, W, 4)
        Premultiplied RGBA; float64 from NumPy, float32 from OpenCL.

    Examples
    --------
    >>> import numpy as np, defocus_cl as dc
    >>> fg = np.zeros((8, 8, 4)); fg[:, :4] = [0.75, 0.75, 0.75, 1.0]
    >>> bg = np.full((8, 8, 4), 0.5); bg[..., 3] = 1.0
    >>> scene = dc.Scene([dc.Layer(fg, coc=0.0), dc.Layer(bg, coc=2.0)])
    >>> out = dc.render(scene, model="coombs")
    >>> bool(np.array_equal(out[:, :4], fg[:, :4]))   # the in-focus occluder is exact
    True
    """
    sc = _as_scene(scene)
    choice("model", model, set(MODELS))
    choice("boundary", boundary, set(BOUNDARIES))
    ap = get_aperture(aperture)
    samples = _check_samples(samples)
    be = get_backend(backend, context=context, queue=queue)
    if model in ("rpb", "auto") and boundary != "zero":
        raise ValueError(f"boundary='epc' is defined for the convolution models; model={model!r} traces rays "
                         "and treats the outside of the frame as empty: use boundary='zero'")
    fn = {"convolve": _convolve, "mcb": _mcb, "coombs": _coombs, "rpb": _rpb, "auto": _auto}[model]
    return fn(be, sc, ap, boundary, samples)


def _normalised(be, img, fp, shape, boundary):
    """``h * img``, divided by ``beta = h * 1`` when ``boundary == "epc"``."""
    h = be.convolve(img, fp)
    if boundary == "epc" and fp.kind != "identity":
        return be.epc_divide(h, be.beta(shape, fp))
    return h


def _convolve(be, sc, ap, boundary, samples):
    fp = ap.footprint(_dominant_coc(sc))
    img = be.upload(sc.composite())
    return be.download(_normalised(be, img, fp, sc.shape, boundary))


def _mcb(be, sc, ap, boundary, samples):
    acc = be.zeros(sc.shape)
    out = None
    for lay, c in zip(sc.layers, sc.cocs):
        q = be.under(acc, be.upload(lay.rgba))
        h = _normalised(be, q, ap.footprint(c), sc.shape, boundary)
        out = h if out is None else be.add(out, h)
    return be.download(out)


def _coombs_on(be, sc, ap, boundary, layers):
    acc = None
    for img, c in zip(reversed(layers), reversed(sc.cocs)):
        fp = ap.footprint(c)
        hp = be.convolve(img, fp)
        beta = be.beta(sc.shape, fp) if (boundary == "epc" and fp.kind != "identity") else None
        acc = be.composite(acc, hp, beta)
    return acc


def _coombs(be, sc, ap, boundary, samples):
    return be.download(_coombs_on(be, sc, ap, boundary, [be.upload(l.rgba) for l in sc.layers]))


def _ray_samples(sc, ap, samples):
    if all(c == 0 for c in sc.cocs):
        return np.zeros((1, 2)), np.ones(1)
    return ap.samples(samples if samples is not None else default_samples(sc.cocs, ap))


def _rpb(be, sc, ap, boundary, samples):
    s, w = _ray_samples(sc, ap, samples)
    layers = [be.upload(l.rgba) for l in sc.layers]
    return be.download(be.rpb(layers, sc.cocs, s, w))


def _auto(be, sc, ap, boundary, samples):
    labels = classify_tiles(sc, ap)
    layers = [be.upload(l.rgba) for l in sc.layers]
    out = _coombs_on(be, sc, ap, boundary, layers)
    ty, tx = np.nonzero(labels == "rpb")
    if ty.size:
        s, w = _ray_samples(sc, ap, samples)
        tiles = [(int(x) * AUTO_TILE, int(y) * AUTO_TILE) for y, x in zip(ty, tx)]
        out = be.rpb(layers, sc.cocs, s, w, out=out, tiles=tiles, tile_size=AUTO_TILE)
    return be.download(out)


#: tile edge (pixels) of the ``auto`` model's classification
AUTO_TILE = 16


def _block_minmax(a: np.ndarray, tile: int):
    """Min and max of ``a`` over each ``tile`` block (edge-replicated to whole blocks)."""
    H, W = a.shape
    ny, nx = -(-H // tile), -(-W // tile)
    p = np.pad(a, ((0, ny * tile - H), (0, nx * tile - W)), mode="edge").reshape(ny, tile, nx, tile)
    return p.min(axis=(1, 3)), p.max(axis=(1, 3))


def _dilate_blocks(m: np.ndarray, nb: int, fn):
    """Running ``fn`` (np.minimum / np.maximum) over a (2 nb + 1)^2 block neighbourhood."""
    if nb == 0:
        return m
    ny, nx = m.shape
    pad = np.pad(m, nb, mode="edge")
    out = m.copy()
    for dy in range(-nb, nb + 1):
        for dx in range(-nb, nb + 1):
            out = fn(out, pad[nb + dy:nb + dy + ny, nb + dx:nb + dx + nx])
    return out


def classify_tiles(scene: Scene, aperture="disk", tile: int = AUTO_TILE) -> np.ndarray:
    """Per ``tile``-square block, the model ``auto`` runs there: an array of
    ``"convolve"``, ``"coombs"`` or ``"rpb"``.

    A ray through pixel x meets layer j within ``|c_j|`` (times the
    aperture's support) of x.  Coombs' model equals the ray model exactly
    unless some defocused layer j has non-uniform alpha within that reach
    *and* a defocused layer lies behind it (thesis §4.1: an occluder or a
    background in focus makes it exact).  Such tiles are ``rpb``; a tile
    whose front-most visible layer is opaque over its whole reach is
    ``convolve`` (every model is that plane's convolution there); the rest
    are ``coombs``.  The frame edge is not treated as an occlusion edge
    (alpha is edge-replicated for the classification).
    """
    sc = _as_scene(scene)
    ap = get_aperture(aperture)
    cocs = sc.cocs
    mins, maxs = [], []
    for lay, c in zip(sc.layers, cocs):
        lo, hi = _block_minmax(lay.rgba[..., 3], tile)
        nb = -(-(int(math.ceil(abs(c) * ap.support)) + 1) // tile) if c != 0 else 0
        mins.append(_dilate_blocks(lo, nb, np.minimum))
        maxs.append(_dilate_blocks(hi, nb, np.maximum))
    ny, nx = mins[0].shape
    labels = np.full((ny, nx), "coombs", dtype="<U8")
    n = len(cocs)
    undecided = np.ones((ny, nx), dtype=bool)
    first_visible = np.ones((ny, nx), dtype=bool)
    for j in range(n):
        lo, hi = mins[j], maxs[j]
        visible = undecided & (hi > 0)
        if cocs[j] != 0 and any(cocs[k] != 0 for k in range(j + 1, n)):
            interact = visible & (lo < hi)
            labels[interact] = "rpb"
            undecided &= ~interact
            visible &= ~interact
        opaque = visible & (lo == 1)
        labels[opaque & first_visible] = "convolve"
        undecided &= ~opaque
        first_visible &= ~visible
    return labels


def blur(image, radius, *, aperture="disk", boundary="zero", backend="numpy", mode="same",
         context=None, queue=None):
    """Blur one plane with the aperture's kernel at ``radius`` pixels.

    ``image`` is ``(H, W)`` or ``(H, W, C)`` with ``C <= 4``; every channel is
    convolved with the same kernel (zero padding; ``boundary="epc"``
    renormalises at the frame).  ``mode="full"`` returns the ``(H + 2h, W + 2h)``
    result, which conserves the image's sum.  Returns float64 (NumPy) or
    float32 (OpenCL) with the input's channel layout.

    Examples
    --------
    >>> import numpy as np, defocus_cl as dc
    >>> img = np.zeros((9, 9)); img[4, 4] = 1.0
    >>> out = dc.blur(img, 2.0, mode="full")
    >>> out.shape, round(float(out.sum()), 12)
    ((13, 13), 1.0)
    >>> bool(np.array_equal(dc.blur(img, 0.0), img))
    True
    """
    r = finite_real("radius", radius)
    if r < 0:
        raise ValueError(f"radius must be >= 0 pixels, got {radius!r}")
    choice("boundary", boundary, set(BOUNDARIES))
    choice("mode", mode, {"same", "full"})
    if mode == "full" and boundary == "epc":
        raise ValueError("mode='full' with boundary='epc' is undefined: the EPC normaliser is zero outside the frame")
    ap = get_aperture(aperture)
    if _is_device_array(image):
        return _blur_device(image, ap.footprint(r), boundary, mode, backend, context, queue)
    a = np.asarray(image)
    if a.dtype == np.bool_ or not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise TypeError(f"image has unsupported dtype {a.dtype}; use a float array")
    if np.issubdtype(a.dtype, np.integer):
        raise TypeError(f"image has integer dtype {a.dtype}; convert to linear float first")
    squeeze = a.ndim == 2
    if squeeze:
        a = a[..., None]
    if a.ndim != 3 or a.shape[2] not in (1, 2, 3, 4) or a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"image must have shape (H, W) or (H, W, C) with 1 <= C <= 4, got {np.shape(image)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"image has {int(np.count_nonzero(~np.isfinite(a)))} non-finite value(s)")
    fp = ap.footprint(r)
    H, W, C = a.shape
    if mode == "full":
        h = fp.half
        full = np.zeros((H + 2 * h, W + 2 * h, C))
        full[h:h + H, h:h + W] = a
        a = full
        H, W = a.shape[:2]
    x = np.zeros((H, W, 4))
    x[..., :C] = a
    be = get_backend(backend, context=context, queue=queue)
    out = be.download(_normalised(be, be.upload(x), fp, (H, W), boundary))
    out = out[..., :C]
    return out[..., 0] if squeeze else out


def _is_device_array(x) -> bool:
    return type(x).__module__.startswith("pyopencl")


def _blur_device(image, fp, boundary, mode, backend, context, queue):
    """``dc.blur`` of a ``pyopencl.array.Array``: stays on the device, returns one."""
    if backend not in ("opencl", "auto") and not (hasattr(backend, "name") and backend.name == "opencl"):
        raise ValueError(f"a pyopencl array needs backend='opencl', got backend={backend!r}")
    if mode != "same":
        raise ValueError("device arrays support mode='same' only")
    if image.ndim != 3 or image.shape[2] != 4 or image.dtype != np.float32:
        raise ValueError(f"a device image must be (H, W, 4) float32, got shape {image.shape} dtype {image.dtype}")
    be = get_backend("opencl" if isinstance(backend, str) else backend, context=context,
                     queue=queue if queue is not None else image.queue)
    return _normalised(be, be.upload(image), fp, image.shape[:2], boundary)


# ---------------------------------------------------------------------------
# Test-only: the literal form of thesis eq. 3.5 (EPC division, then times alpha)
# ---------------------------------------------------------------------------
def coombs_literal(scene: Scene, *, aperture="disk", conv="spatial", guard=False):
    """Thesis eq. 3.5 as written, for tests: ``EPC = (h_f * P_f) / alpha``,
    ``C <- alpha EPC + (1 - alpha) C`` with ``alpha = h_f * A_f``, float64.

    ``conv="fft"`` convolves with an FFT (its ~1e-17 noise makes tiny
    normalisers); ``guard=False`` divides unguarded, so ``alpha = 0`` gives
    NaN.  Returns ``(image, epc_maps)``, the EPC image of each front layer.
    The shipped models never divide by alpha.
    """
    from .backends.numpy_backend import convolve as spatial
    ap = get_aperture(aperture)
    sc = _as_scene(scene)

    def conv_fn(img, fp):
        if conv == "spatial":
            return spatial(img, fp)
        h = fp.half
        H, W, C = img.shape
        sh = (H + 2 * h, W + 2 * h)
        k = fp.weights[::-1, ::-1]
        F = np.fft.rfft2(img, s=sh, axes=(0, 1)) * np.fft.rfft2(k, s=sh)[..., None]
        full = np.fft.irfft2(F, s=sh, axes=(0, 1))
        return full[h:h + H, h:h + W]

    C = conv_fn(sc.layers[-1].rgba, ap.footprint(sc.cocs[-1]))
    epcs = []
    for lay, c in zip(reversed(sc.layers[:-1]), reversed(sc.cocs[:-1])):
        hp = conv_fn(lay.rgba, ap.footprint(c))
        alpha = hp[..., 3:4]
        with np.errstate(divide="ignore", invalid="ignore"):
            if guard:
                epc = np.where(alpha > 0, hp / np.where(alpha > 0, alpha, 1.0), 0.0)
            else:
                epc = hp / alpha
        epcs.append(epc)
        C = alpha * epc + (1.0 - alpha) * C
    return C, epcs[::-1]
