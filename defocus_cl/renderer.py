"""The renderer: the defocus models of docs/design.md §3, written once against the abstract
backend class (:class:`~defocus_cl.backends.base.Backend`).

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
  (:func:`defocus_cl.planner.classify.classify_pixels`).

:func:`render` plans (:mod:`defocus_cl.planner`) and runs :func:`execute`:
there is no other code path.  :mod:`defocus_cl.stream` runs the same
:func:`execute` into a file.
"""
from __future__ import annotations

import numpy as np

from ._arrays import all_finite, is_device_array
from .aperture import get_aperture
from .backends.registry import fall_back, get_backend
from .errors import KernelBuildError
from .geometry import Point
from .lens import window_terms
from .backends import fft_engine
from .options import BOUNDARIES, RAY_MODELS, resolve_engine
from .planner import plan as make_plan
from .planner.classify import AUTO_TILE, channel_footprints_for, footprint_for
from .planner.field import PixelKernel
from .planner.engine import choose as choose_engine, pixel_tolerance, source_of
from .scene import as_scene
from ._interrupt import check, guard
from ._validate import choice, finite_real

__all__ = ["render", "execute", "blur"]


def render(scene, *, model="coombs", aperture="disk", boundary="zero", backend="auto",
           samples=None, max_device_bytes=None, device_output=False, context=None, queue=None,
           progress=None, engine=None, out=None):
    """Render the defocused image of a layered scene.

    Parameters
    ----------
    scene : Scene
    model : {"convolve", "mcb", "coombs", "rpb", "auto"}
    aperture : {"disk", "gaussian", "polygon", "polygon:N"} or Aperture
    boundary : {"zero", "epc"}
        Zero padding at the frame, or energy-preserving normalisation
        (thesis eqs. 3.7-3.8).  For the ray model (``rpb`` and ``auto``'s ray
        tiles) ``"epc"`` means rays leaving the frame see its nearest edge
        pixel: the scene is taken to continue past the frame.
    backend : {"auto", "numpy", "opencl"} or a backend instance
        ``"auto"`` (the default) is OpenCL when a device exists (float32), else NumPy
        (float64) with a one-line notice on stderr; ``"numpy"`` is the float64 reference.
    samples : int, optional
        Aperture samples of ``rpb`` and of ``auto``'s ray tiles (default :func:`default_samples`).
    max_device_bytes : int, optional
        Device memory one pass may use; larger renders run tile by tile with
        halos (same image).  See :func:`defocus_cl.plan`.
    device_output : bool
        Return a ``pyopencl.array.Array`` left on the device (OpenCL only).
        Layers made from ``pyopencl.array.Array`` inputs are validated once
        on the host and then copied on the device, not uploaded again.
    context, queue : pyopencl objects, optional
        Run on this OpenCL context/queue.
    progress : callable, optional
        ``progress(done, total, what)``, called as the work advances (units: layer steps of
        the plan's passes; see :func:`execute`).
    engine : {"auto", "spatial", "fft"}, optional
        Convolution engine per layer: ``"auto"`` chooses from the radius, the size and the
        data (:mod:`defocus_cl.planner.engine`; the plan prints each choice and why); None
        (the default): ``$DEFOCUS_CL_ENGINE``, else ``"auto"``.
    out : ndarray, optional
        A writable host array of shape ``(H, W, 4)`` and the backend's dtype (float32 for
        OpenCL, float64 for NumPy) that receives the image and is returned; checked before
        the render (not with ``device_output``).

    Returns
    -------
    ndarray, shape (H, W, 4)
        Premultiplied RGBA; float64 from NumPy, float32 from OpenCL (``out`` when given).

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
    if out is not None and device_output:
        raise ValueError("out= is a host array: it does not go with device_output=True")

    def run(be):
        if out is not None:
            _check_out(out, as_scene(scene).shape + (4,), be.dtype)
        p = make_plan(scene, model=model, aperture=aperture, boundary=boundary, samples=samples,
                      max_device_bytes=max_device_bytes, backend=be, engine=engine)
        res = execute(p, scene, be, device_output=device_output, progress=progress)
        if out is None:
            return res
        np.copyto(out, res)
        return out
    return with_fallback(get_backend(backend, context=context, queue=queue), run)


def _check_out(out, shape, dtype):
    """``out`` when it is a writable host array of ``shape`` and ``dtype`` (what the result is),
    else a ``TypeError``/``ValueError`` naming what it is and what it must be."""
    if not isinstance(out, np.ndarray):
        raise TypeError(f"out must be a NumPy array of shape {tuple(shape)} and dtype {np.dtype(dtype)}, "
                        f"got {type(out).__name__}")
    if out.shape != tuple(shape) or out.dtype != np.dtype(dtype):
        raise ValueError(f"out must have shape {tuple(shape)} and dtype {np.dtype(dtype)} (the result's), "
                         f"got shape {out.shape} and dtype {out.dtype}")
    if not out.flags.writeable:
        raise ValueError(f"out (shape {out.shape}, dtype {out.dtype}) is read-only")
    return out


def with_fallback(be, run):
    """``run(be)``; where ``backend="auto"`` chose ``be`` and a kernel does not build on its
    device, ``run`` again on the next device or on NumPy (:func:`~defocus_cl.backends.registry.fall_back`)."""
    while True:
        try:
            return run(be)
        except KernelBuildError as exc:
            be = fall_back(be, exc)


def _ray_samples(cocs, ap, n):
    """The rays' aperture points and weights: ``(m,)`` weights, or a colour aperture's ``(m, 3)``
    (a column per channel, docs/design.md §7)."""
    colour = ap.channel_apertures is not None
    if all(c == 0 for c in cocs):
        return np.zeros((1, 2)), np.ones((1, 3) if colour else 1)
    return ap.channel_ray_samples(n) if colour else ap.ray_samples(n)


def execute(plan, scene, backend=None, *, device_output=False, sink=None, progress=None):
    """Run a :class:`~defocus_cl.planner.Plan` (from :func:`defocus_cl.plan`) and return the image
    (a ``pyopencl.array.Array`` when ``device_output`` is true).

    ``sink``: a callable ``sink(region, pixels)`` that receives each pass's output region
    ``(y0, y1, x0, x1)`` and its host pixels in plan order (row-major) instead of one
    assembled image (``execute`` then returns None): the frame is never held whole
    (:func:`render_to_file` streams it to a file).

    ``progress``: a callable ``progress(done, total, what)`` called before the first pass and
    after each pass is collected; the units are layer steps (a pass counts its layers), so
    ``done == total`` at the end (docs/design.md §4).  Ctrl-C stops the work between passes
    even where Python swallowed it (in a finalizer): see :mod:`defocus_cl._interrupt`."""
    with guard():
        return _execute(plan, scene, backend, device_output, sink, progress)


def _pass_steps(plan):
    """Layer steps of each pass of ``plan`` (at least 1 each): the units of ``progress``."""
    return [max(1, sum(op.window is not None for op in p.ops)) for p in plan.passes]


def _execute(plan, scene, backend, device_output, sink, progress):
    be = get_backend(plan.backend if backend is None else backend)
    if device_output and (not be.device_resident or sink is not None):
        raise ValueError(f"device_output=True needs a device backend (OpenCL) and no sink, got backend {be.name!r}"
                         + (" and a sink" if sink is not None else ""))
    sc = as_scene(scene)
    if plan.model == "convolve":
        sc = sc.flattened()
    H, W = plan.shape
    if sc.shape != (H, W):
        raise ValueError(f"the plan is for a {W}x{H} scene, got {sc.width}x{sc.height}")
    single = len(plan.passes) == 1 and plan.passes[0].region == (0, H, 0, W) and sink is None
    out = None if (single or sink is not None) else np.zeros((H, W, 4), dtype=be.dtype)
    if plan.budget is not None and be.scratch_bytes > plan.budget - plan.peak_device_bytes:
        be.release_scratch()  # scratch cached by earlier, larger renders must not eat the budget
    be.hold_within(plan.peak_device_bytes)  # buffers kept for reuse stay within the plan
    steps = _pass_steps(plan)
    total, n = sum(steps), len(plan.passes)
    done = [0, 0]  # layer steps, passes collected

    def report():
        if progress is not None:
            progress(done[0], total, f"{done[1]}/{n} passes")

    def place(region, pixels, k):
        check()  # an interrupt a finalizer swallowed stops the work here
        if sink is not None:
            sink(region, pixels)
        else:
            y0, y1, x0, x1 = region
            out[y0:y1, x0:x1] = pixels
        done[0] += steps[k]
        done[1] += 1
        report()

    report()
    # one pass behind: a pass's result is collected after the next pass is enqueued, so that
    # a backend with asynchronous transfers prepares the next pass while this one finishes
    behind = None
    for k, p in enumerate(plan.passes):
        check()
        res = _run_pass(be, sc, plan.aperture, plan, p)
        check()
        if single:
            if device_output:
                be.finish()  # the uploads have run: nothing host-side is still referenced
            else:
                res = be.download(res)
            done[0], done[1] = total, 1
            report()
            return res
        wait = be.download_async(res)
        del res  # before the next pass allocates
        if behind is not None:
            place(behind[0], behind[1](), behind[2])
        behind = (p.region, wait, k)
    if behind is not None:
        place(behind[0], behind[1](), behind[2])
    if sink is not None:
        return None
    if device_output:
        res = be.upload(out)
        be.finish()
        return res
    return out


def _run_pass(be, sc, ap, plan, p):
    """One pass of a plan: coombs / convolve / rpb / auto (mcb below)."""
    ry0, ry1, rx0, rx1 = p.region
    rshape = (ry1 - ry0, rx1 - rx0)
    live = [op for op in p.ops if op.window is not None]
    if plan.model == "mcb":
        return _run_mcb(be, sc, ap, plan, p, live, rshape)
    acc = be.zeros(rshape)
    uploaded = {}
    rays = plan.model in RAY_MODELS and len(p.rpb_tiles) > 0
    if plan.model == "rpb" and not rays:
        return acc  # nothing reaches this pass
    # auto: the front layer's convolution (and with two layers the back's), which the rays
    # then need not sample
    keep = plan.shortcut(p) if rays else 0
    convs = {}
    colour = ap.channel_apertures is not None
    # auto: the pixels whose convolution the rays do not overwrite (the per-pixel field kernel
    # computes only these)
    ray_mask = p.ray_mask if rays else None   # unpacked once: the rays and the field kernel both read it
    conv_need = (_convolution_need(p, rshape, ray_mask) if rays and plan.model == "auto" and plan.field is not None
                 else None)
    for op in reversed(live):  # back to front
        fft = op.engine == "fft" and plan.model != "rpb"
        # a layer the FFT convolves goes to the device only as its result (and for the rays)
        img = (_upload_layer(be, sc.layers[op.layer], op.window, in_place=not rays and op.tiling is None)
               if (rays or not fft) else None)
        if rays:
            uploaded[op.layer] = img  # the ray gather needs every layer afterwards
        if plan.model == "rpb":
            continue
        if colour:  # a kernel per colour channel, each composited with its own blurred alpha
            _colour_step(be, acc, sc, ap, plan, op, img, fft, p.region)
            del img
            continue
        if op.tiling is not None:  # the lens field: a kernel that varies over the frame
            oy0, oy1, ox0, ox1 = op.region
            need = None if conv_need is None else conv_need[oy0 - ry0:oy1 - ry0, ox0 - rx0:ox1 - rx0]
            hp = _field_convolved(be, img, op.window, op.region, op.tiling, plan.boundary, need)
            be.composite(acc, hp, None, at=Point(ox0 - rx0, oy0 - ry0), src_at=Point(0, 0),
                         size=(oy1 - oy0, ox1 - ox0))
            del img, hp
            continue
        fp = footprint_for(ap, plan.model, op.coc)
        wy0, wy1, wx0, wx1 = op.window
        beta = (be.beta((wy1 - wy0, wx1 - wx0), fp) if (plan.boundary == "epc" and fp.kind != "identity" and not fft)
                else None)  # the FFT engine divides by beta itself
        oy0, oy1, ox0, ox1 = op.region
        where = dict(at=Point(ox0 - rx0, oy0 - ry0), src_at=Point(ox0 - wx0, oy0 - wy0), size=(oy1 - oy0, ox1 - ox0))
        if fft:
            layer = sc.layers[op.layer]
            hp = _convolve_fft(be, layer.region(op.window), fp, img, plan.boundary, source=source_of(layer, op.window))
            be.composite(acc, hp, None, **where)
            if op in live[:keep]:
                convs[op.layer] = hp
            del hp
        elif fp.kind == "identity" or op in live[:keep]:  # the ray shortcut needs the convolved layer
            hp = img if fp.kind == "identity" else be.convolve(img, fp)
            be.composite(acc, hp, beta, **where)
            if op in live[:keep]:
                convs[op.layer] = hp
            del hp
        else:  # the convolved layer is never stored where the backend fuses the two
            be.convolve_composite(acc, img, fp, beta, **where)
        del img, beta  # one layer step on the device at a time
    if rays:
        # every live layer of a ray pass is uploaded over the pass window
        wy0, _, wx0, _ = p.window
        ks = sorted(uploaded)
        cocs = [plan.cocs[k] for k in ks]
        s, w = _ray_samples([plan.reach_cocs[k] for k in ks], ap, plan.samples)
        lens = None if plan.field is None else dict(field=window_terms(plan.field, (wx0, wy0)), support=ap.support,
                                                     ramps=[plan.ramps[k] for k in ks])
        tiles = p.rpb_tiles - np.array([rx0, ry0], dtype=np.int32)
        mask = ray_mask
        if keep == 2:
            mask = _estimators(mask, sc.layers[ks[0]].region(p.region)[..., 3])
        be.rpb([uploaded[k] for k in ks], cocs, s, w, out=acc, tiles=tiles, tile_size=AUTO_TILE,
               offset=Point(rx0 - wx0, ry0 - wy0), mask=mask, boundary=plan.boundary,
               front=convs.get(ks[0]) if keep else None, back=convs.get(ks[-1]) if keep == 2 else None,
               **(lens or {}))
    return acc


def _colour_step(be, acc, sc, ap, plan, op, img, fft, pass_region):
    """One layer's coombs step with a colour aperture (docs/design.md §7): for each channel
    ``ch`` with kernel ``h_ch``, ``C_ch <- h_ch * P_ch + (1 - h_ch * A) C_ch``; the alpha is the
    green's (``h_g * A`` composited).  ``img``: the layer over ``op.window`` (None where the FFT
    convolves it from the host)."""
    ry0, _, rx0, _ = pass_region
    oy0, oy1, ox0, ox1 = op.region
    wy0, wy1, wx0, wx1 = op.window
    at = Point(ox0 - rx0, oy0 - ry0)
    size = (oy1 - oy0, ox1 - ox0)
    where = dict(at=at, src_at=Point(ox0 - wx0, oy0 - wy0), size=size)
    tilings = op.tiling
    fps = channel_footprints_for(ap, plan.model, op.coc)
    layer = sc.layers[op.layer]
    for ch, fp in enumerate(fps):
        green = ch == 1
        if tilings is not None:  # the lens field: the channel's own varying kernel
            hp = _field_convolved(be, img, op.window, op.region, tilings[ch], plan.boundary)
            be.composite_channel(acc, hp, ch, None, at=at, src_at=Point(0, 0), size=size, alpha=green)
        elif fft:
            hp = _convolve_fft(be, layer.region(op.window), fp, img, plan.boundary, source=source_of(layer, op.window))
            be.composite_channel(acc, hp, ch, None, alpha=green, **where)
        elif fp.kind == "identity":
            be.composite_channel(acc, img, ch, None, alpha=green, **where)
        else:
            beta = be.beta((wy1 - wy0, wx1 - wx0), fp) if plan.boundary == "epc" else None
            be.convolve_composite_channel(acc, img, fp, ch, beta, alpha=green, **where)
            del beta


def _convolution_need(p, rshape, mask):
    """Region-shaped bool: the pixels of pass ``p`` outside its ray tiles' ray pixels (``mask``:
    its ``ray_mask``), what ``auto``'s convolutions must get right: the rays overwrite the rest."""
    ry0, _, rx0, _ = p.region
    need = np.ones(rshape, bool)
    t = np.asarray(p.rpb_tiles, np.int64).reshape(-1, 2)
    oy, ox = np.mgrid[:AUTO_TILE, :AUTO_TILE]
    Y, X = (t[:, 1:2] - ry0 + oy.ravel()).ravel(), (t[:, 0:1] - rx0 + ox.ravel()).ravel()
    ok = (Y >= 0) & (Y < rshape[0]) & (X >= 0) & (X < rshape[1])
    Y, X = Y[ok], X[ok]
    need[Y, X] = False if mask is None else ~mask[Y, X]
    return need


def _field_convolved(be, img, window, region, tiling, boundary, need=None):
    """``img`` (over ``window``, frame coordinates) convolved over ``region`` with the lens
    field's varying kernel (docs/design.md §8): a :class:`PixelKernel` in one pass of the
    backend's per-pixel kernel (only the pixels ``need`` marks, when given); else each knot of
    ``tiling`` convolves the crop its tent reaches, and the results blend with the tents'
    weights, divided per knot by its beta with ``boundary="epc"``.  Pixels whose own kernel is
    the identity take ``img`` as it is."""
    wy0, wy1, wx0, wx1 = window
    oy0, oy1, ox0, ox1 = region
    if isinstance(tiling, PixelKernel):  # the kernel at every pixel: one pass
        return be.convolve_field(img, (oy0 - wy0, oy1 - wy0, ox0 - wx0, ox1 - wx0), tiling.spec(window, boundary),
                                 need)
    hp = be.zeros((oy1 - oy0, ox1 - ox0))
    ident = tiling.identity_mask(region)
    for key, (ya, yb, xa, xb), weights in tiling.cells(region):
        if ident is not None:
            m = ident[ya - oy0:yb - oy0, xa - ox0:xb - ox0]
            if m.all():
                continue
            if m.any():
                weights = np.outer(weights[1], weights[0]) * ~m
        fp = tiling.kernel(key)
        h = fp.half if fp.kind != "identity" else 0
        sy0, sy1, sx0, sx1 = max(ya - h, wy0), min(yb + h, wy1), max(xa - h, wx0), min(xb + h, wx1)
        crop = be.zeros((sy1 - sy0, sx1 - sx0))
        be.add(crop, img, src_at=Point(sx0 - wx0, sy0 - wy0), size=(sy1 - sy0, sx1 - sx0))
        k = _normalised(be, crop, fp, (sy1 - sy0, sx1 - sx0), boundary)
        be.add(hp, k, at=Point(xa - ox0, ya - oy0), src_at=Point(xa - sx0, ya - sy0), size=(yb - ya, xb - xa),
               weights=weights)
        del crop, k
    if ident is not None:
        be.add(hp, img, src_at=Point(ox0 - wx0, oy0 - wy0), size=(oy1 - oy0, ox1 - ox0),
               weights=ident.astype(np.float64))
    return hp


def _convolve_fft(be, pixels, fp, img=None, boundary="zero", source=None):
    """``fp * pixels`` (divided by beta for ``boundary="epc"``) by the host FFT engine as an
    image of ``be`` (pixels at risk from the spatial path: of ``img``, the same pixels on
    ``be``, when it is there already)."""
    def spatial():
        return be.download(_normalised(be, img, fp, pixels.shape[:2], boundary))
    be.finish()  # the device's work enqueued so far done: the transforms then have the cores
    return be.convolve_fft(pixels, fp, rel_tol=pixel_tolerance(be.dtype), boundary=boundary,
                           spatial=spatial if img is not None else None, source=source)


def _estimators(mask, front_alpha):
    """``rpb``'s per-pixel estimator for two defocused layers: 2 (``back - E[A_0 P_1]``) where
    the front is mostly transparent, so that rays through it need no back tap; else 1.  The
    choice is made per run of 4 output columns (the OpenCL kernel's unit) from the front's
    in-focus alpha, the same on every backend."""
    h, w = mask.shape
    n = -(-w // 4) * 4
    a = np.pad(front_alpha, ((0, 0), (0, n - w)), mode="edge").reshape(h, n // 4, 4).mean(axis=2)
    comp = np.repeat(a < 0.5, 4, axis=1)[:, :w]
    return np.where(mask, np.where(comp, 2, 1), 0).astype(np.uint8)


def _upload_layer(be, layer, window, in_place=False):
    """The layer's pixels inside ``window`` on the backend: a device-to-device copy when the
    layer came from a device array of this backend and the window is the whole frame.
    ``in_place``: the image only goes to ``convolve_composite``/``composite``, so a layer held
    whole in host memory gives its window where it lies (:meth:`Backend.upload_window`)."""
    H, W = layer.shape
    if layer.device_rgba is not None and tuple(window) == (0, H, 0, W):
        img = be.from_device(layer.device_rgba)
        if img is not None:
            return img
    if in_place and isinstance(vars(layer).get("rgba"), np.ndarray):  # held whole (a lazy layer reads)
        return be.upload_window(layer.rgba, window)
    return be.upload(layer.region(window))


def _run_mcb(be, sc, ap, plan, p, live, rshape):
    ry0, ry1, rx0, rx1 = p.region
    wy0, wy1, wx0, wx1 = p.window
    wshape = (wy1 - wy0, wx1 - wx0)
    focus = be.zeros(wshape)  # in-focus accumulation: focus.a = 1 - T_k
    out = be.zeros(rshape)
    colour = ap.channel_apertures is not None
    for op in live:  # front to back
        q = be.under(focus, _upload_layer(be, sc.layers[op.layer], p.window))
        if op.region is None:  # only attenuates the layers behind in this pass
            continue
        if colour:  # I_ch = sum_k h_ch,k * (T_k P_k,ch); the alpha the green kernel's
            src = Point(rx0 - wx0, ry0 - wy0)
            for ch, fp in enumerate(ap.channel_footprints(op.coc)):
                green = ch == 1
                if op.tiling is not None:
                    h = _field_convolved(be, q, p.window, p.region, op.tiling[ch], plan.boundary)
                    be.composite_channel(out, h, ch, None, size=rshape, alpha=green, add=True)
                elif op.engine == "fft":
                    h = _normalised(be, q, fp, wshape, plan.boundary, op.engine)
                    be.composite_channel(out, h, ch, None, src_at=src, size=rshape, alpha=green, add=True)
                else:
                    beta = be.beta(wshape, fp) if plan.boundary == "epc" and fp.kind != "identity" else None
                    be.convolve_composite_channel(out, q, fp, ch, beta, src_at=src, size=rshape, alpha=green, add=True)
                    h = beta = None
                del h
            del q
            continue
        if op.tiling is not None:  # the lens field
            h = _field_convolved(be, q, p.window, p.region, op.tiling, plan.boundary)
            be.add(out, h, size=rshape)
        else:
            fp = ap.footprint(op.coc)
            h = _normalised(be, q, fp, wshape, plan.boundary, op.engine)
            be.add(out, h, at=Point(0, 0), src_at=Point(rx0 - wx0, ry0 - wy0), size=rshape)
        del q, h  # one layer step on the device at a time
    return out


def _normalised(be, img, fp, shape, boundary, engine="spatial"):
    """``h * img`` (by ``engine``), divided by ``beta = h * 1`` when ``boundary == "epc"``."""
    if fp.kind == "identity":
        return img
    if engine == "fft":
        return _convolve_fft(be, be.download(img), fp, img, boundary)
    h = be.convolve(img, fp)
    if boundary == "epc":
        return be.epc_divide(h, be.beta(shape, fp))
    return h


def blur(image, radius, *, aperture="disk", boundary="zero", backend="auto", mode="same",
         context=None, queue=None, engine=None, out=None):
    """Blur one plane with the aperture's kernel at ``radius`` pixels.

    ``image`` is ``(H, W)`` or ``(H, W, C)`` with ``C <= 4``; every channel is
    convolved with the same kernel (zero padding; ``boundary="epc"``
    renormalises at the frame).  ``mode="full"`` returns the ``(H + 2h, W + 2h)``
    result, which conserves the image's sum.  Returns float64 (NumPy) or
    float32 (OpenCL) with the input's channel layout; ``out``, a writable host array of that
    shape and dtype, receives it and is returned (host images only).  ``engine``: ``"auto"``
    (the spatial kernels or the host FFT, whichever :mod:`defocus_cl.planner.engine` predicts
    faster where it keeps the accuracy), ``"spatial"`` or ``"fft"``; None:
    ``$DEFOCUS_CL_ENGINE``, else ``"auto"``.

    Examples
    --------
    >>> import numpy as np, defocus_cl as dc
    >>> img = np.zeros((9, 9)); img[4, 4] = 1.0
    >>> out = dc.blur(img, 2.0, mode="full", backend="numpy")    # float64: the sum to 1e-12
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
    engine = resolve_engine(engine)
    if mode == "full" and boundary == "epc":
        raise ValueError("mode='full' with boundary='epc' is undefined: the EPC normaliser is zero outside the frame")
    ap = get_aperture(aperture)
    if is_device_array(image):
        if out is not None:
            raise ValueError("out= is a host array: a pyopencl image is blurred into a new device array")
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
    if not all_finite(a):
        n = int(np.count_nonzero(~np.isfinite(a).all(axis=2)))
        raise ValueError(f"image has {n} pixel(s) with non-finite (NaN/Inf) values")
    fp = ap.footprint(r)

    def run(be, a=a):
        H, W, C = a.shape
        if out is not None:
            grow = 2 * fp.half if mode == "full" else 0
            _check_out(out, (H + grow, W + grow) + ((C,) if not squeeze else ()), be.dtype)
        if mode == "full":
            h = fp.half
            full = np.zeros((H + 2 * h, W + 2 * h, C), dtype=be.dtype)
            full[h:h + H, h:h + W] = a
            a = full
            H, W = a.shape[:2]
        how, _ = choose_engine(be, fp, (H, W), lambda: a, engine)
        if how == "fft":
            return fft_engine.convolve(a, fp, rel_tol=pixel_tolerance(be.dtype), dtype=be.dtype, boundary=boundary,
                                       spatial=lambda: be.download_channels(
                                           _normalised(be, be.upload_channels(a), fp, (H, W), boundary), C))
        # the image goes to the backend as it is (converted at most once, its channels expanded
        # there), and comes back with its own channels
        return be.download_channels(_normalised(be, be.upload_channels(a), fp, (H, W), boundary), C)
    res = with_fallback(get_backend(backend, context=context, queue=queue), run)
    res = res[..., 0] if squeeze else res
    if out is None:
        return res
    np.copyto(out, res)
    return out


def _blur_device(image, fp, boundary, mode, backend, context, queue):
    """``dc.blur`` of a ``pyopencl.array.Array``: stays on the device, returns one."""
    be = get_backend("opencl" if backend == "auto" else backend, context=context,
                     queue=queue if queue is not None else image.queue)
    if not be.device_resident:
        raise ValueError(f"a pyopencl array needs backend='opencl', got backend={backend!r}")
    if mode != "same":
        raise ValueError("device arrays support mode='same' only")
    if image.ndim != 3 or image.shape[2] != 4 or image.dtype != np.float32:
        raise ValueError(f"a device image must be (H, W, 4) float32, got shape {image.shape} dtype {image.dtype}")
    img = be.upload(image)
    bad = be.count_nonfinite(img)  # the NaN/Inf policy holds on the device too
    if bad:
        raise ValueError(f"image has {bad} pixel(s) with non-finite (NaN/Inf) values")
    return _normalised(be, img, fp, image.shape[:2], boundary)


