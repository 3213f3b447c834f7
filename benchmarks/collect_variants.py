"""Every OpenCL program variant the package builds: (kernel file, build options, profile).

Run:  python benchmarks/collect_variants.py [--out benchmarks/results/kernel_variants.json]

Wraps ``CLRuntime.program`` and ``CLRuntime.kernel`` (here, not in the package) and records
each ``(file, options)`` they are asked for, with the device profile that asked
(``"gpu"``: ``DEFOCUS_CL_PROFILE=gpu``, or a real GPU; ``"cpu"``: the default on a CPU device)
and the scenario it was asked in, while it renders small scenes (64x48, layers at circles of
confusion 0, negative, small, middling and large) through

* every model (``defocus_cl.MODELS``) x aperture kind (disk, polygon, gaussian, image, and a
  colour image: ``rgbimage``, a kernel per channel) x boundary (``defocus_cl.BOUNDARIES``), with
  the default sample count;
* a lens field (tilt and vignetting) through every model, with a monochrome and a colour
  aperture (``rpb_gather_field``, its ``-DCOLOUR_WEIGHTS=1`` build, ``add_weighted``, the
  per-pixel disk kernel ``convolve_field.cl``), vignetting alone (``-DFIELD_FLAT=1``), and a tilt
  about both axes alone (the level blend, ``-DDC_LEVEL_BLEND=1``);
* ``rpb`` with enough samples that the ray tables leave constant memory
  (``-DSAMPLES_IN_CONSTANT=0``; the count needed depends on the device's constant memory);
* ``dc.blur`` (1, 3 and 4 channels, ``mode="full"``, radii 0 to 40, every aperture and
  boundary) and ``dc.blur`` of a ``pyopencl.array.Array`` (the non-finite count);
* tiled renders (``max_device_bytes``), ``render_to_file`` (passes, streaming), ``dc.fit``,
  ``Scene.from_depth`` (rgbd), device input and ``device_output=True``;

once per profile.  ``distributed`` runs the same renderer on Dask workers (other processes,
not recorded here) and ``deep`` builds ordinary scenes, so they add no programs.

Writes a sorted JSON list of ``{"file", "options", "profile", "kernels", "seen_in"}``
(``kernels``: the ``__kernel`` functions launched from that build; ``seen_in``: the
scenarios that built it), stable from run to run, and prints a summary.  The GPU-profile
entries are what ``benchmarks/gpu_compile.py`` compiles offline.  Which OpenCL device runs it
is ``PYOPENCL_CTX``'s choice (GPU-profile variants are the same on any device with at least a
GPU profile's limits; the CPU-profile ``SAMPLES_IN_CONSTANT`` switch follows the device's
constant memory).
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import pathlib
import sys
import tempfile
import time
import warnings

import numpy as np

TOP = pathlib.Path(__file__).resolve().parents[1]
DEFAULT_OUT = TOP / "benchmarks" / "results" / "kernel_variants.json"
APERTURES = ("disk", "polygon", "gaussian", "image", "rgbimage")
PROFILES = ("cpu", "gpu")  # "cpu": DEFOCUS_CL_PROFILE unset (the device's own limits)

_seen: dict = {}          # (file, options, profile) -> {"kernels": set, "seen_in": set}
_where = ["import"]       # the scenario being run


def _install_recorder():
    """Wrap CLRuntime.program / .kernel so every request is recorded (idempotent)."""
    from defocus_cl.backends import cl_runtime
    rt_cls = cl_runtime.CLRuntime
    if getattr(rt_cls, "_variants_recorder", False):
        return
    program, kernel = rt_cls.program, rt_cls.kernel

    def note(rt, filename, options, name=None):
        key = (filename, tuple(options), "cpu" if rt.is_cpu else "gpu")
        entry = _seen.setdefault(key, {"kernels": set(), "seen_in": set()})
        entry["seen_in"].add(_where[0])
        if name is not None:
            entry["kernels"].add(name)

    def program_rec(self, filename, options=()):
        note(self, filename, options)
        return program(self, filename, options)

    def kernel_rec(self, filename, name, options=()):
        note(self, filename, options, name)
        return kernel(self, filename, name, options)

    rt_cls.program, rt_cls.kernel = program_rec, kernel_rec
    rt_cls._variants_recorder = True


@contextlib.contextmanager
def scenario(label):
    _where[0] = label
    try:
        yield
    finally:
        _where[0] = "unlabelled"


def _backend(profile):
    """A fresh OpenCL backend under ``profile`` (through the environment, as a user sets it)."""
    from defocus_cl.backends.cl_runtime import PROFILE_ENV
    from defocus_cl.backends.opencl_backend import OpenCLBackend
    old = os.environ.pop(PROFILE_ENV, None)
    try:
        if profile == "gpu":
            os.environ[PROFILE_ENV] = "gpu"
        be = OpenCLBackend()
        be.rt.limits  # read the profile now
    finally:
        os.environ.pop(PROFILE_ENV, None)
        if old is not None:
            os.environ[PROFILE_ENV] = old
    return be


def _aperture(kind):
    import defocus_cl as dc
    if kind not in ("image", "rgbimage"):
        return dc.get_aperture(kind)
    # an asymmetric two-level shape (a rounded triangle): mirrored for negative radii
    yy, xx = np.mgrid[-8:9, -8:9].astype(float)
    img = ((yy < 6) & (yy > 1.6 * np.abs(xx) - 7)).astype(float)
    if kind == "rgbimage":  # a colour aperture: red the triangle, green and blue smaller disks
        rr = np.hypot(xx, yy)
        return dc.ImageAperture(np.stack([img, (rr < 6).astype(float), (rr < 4).astype(float)], -1), channels="rgb")
    return dc.ImageAperture(img)


def _layers(h=48, w=64, cocs=(-3.5, 0.0, 1.2, 9.0, 40.0)):
    """Premultiplied RGBA layers front to back: partial alpha edges so that layers interact."""
    import defocus_cl as dc
    yy, xx = np.mgrid[:h, :w].astype(float)
    out = []
    for i, c in enumerate(cocs):
        rgb = 0.5 + 0.4 * np.stack([np.sin(xx / (3 + i)), np.cos(yy / (4 + i)), np.sin((xx + yy) / 7)], -1)
        if i == len(cocs) - 1:
            a = np.ones((h, w))
        else:
            cx, cy = w * (0.25 + 0.15 * i), h * (0.3 + 0.1 * i)
            a = np.clip(1.5 - np.hypot(xx - cx, yy - cy) / (6 + 2 * i), 0, 1)
        out.append(dc.Layer(np.concatenate([rgb * a[..., None], a[..., None]], -1), coc=float(c)))
    return out


def run_scenarios(be, profile, models, apertures, boundaries, extras=True, log=print):
    import defocus_cl as dc
    scene = dc.Scene(_layers())
    aps = {k: _aperture(k) for k in apertures}
    t0 = time.perf_counter()
    for model in models:
        for kind, ap in aps.items():
            for boundary in boundaries:
                with scenario(f"render:{model}:{kind}:{boundary}"):
                    dc.render(scene, model=model, aperture=ap, boundary=boundary, backend=be)
    log(f"  [{profile}] {len(models) * len(aps) * len(boundaries)} renders: {time.perf_counter() - t0:.1f} s")
    if not extras:
        return
    # the lens field: per-pixel rays and the convolutions' blended tiles, monochrome and colour
    cam = dc.ThinLens(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=2e-5, focus_tilt=(3.0, 5.0),
                      vignetting=0.5)
    field = dc.Scene([dc.Layer(np.ascontiguousarray(l.rgba), depth=cam.depth_at_coc(l.coc))  # a tilt needs depths
                      for l in _layers(24, 32, cocs=(-2.0, 0.0, 3.0))], camera=cam)
    for kind in ("disk", "rgbimage"):
        ap = aps[kind] if kind in aps else _aperture(kind)
        for model in models:
            for boundary in boundaries:
                with scenario(f"lens-field:{model}:{kind}:{boundary}"):
                    dc.render(field, model=model, aperture=ap, boundary=boundary, backend=be)
    # vignetting alone: the rays' shared taps (-DFIELD_FLAT=1) and the per-pixel disk kernel
    flat = dc.Scene(_layers(24, 32, cocs=(-2.0, 0.0, 3.0)),
                    camera=dc.ThinLens(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=2e-5,
                                       vignetting=0.5))
    for model in models:
        for boundary in boundaries:
            with scenario(f"lens-vignetting:{model}:disk:{boundary}"):
                dc.render(flat, model=model, boundary=boundary, backend=be)
    # a tilt about both axes alone: the disk's kernel blended in |c| (-DDC_LEVEL_BLEND=1)
    both = cam.with_lens(vignetting=0.0)
    tilted = dc.Scene([dc.Layer(np.ascontiguousarray(l.rgba), depth=both.depth_at_coc(l.coc))
                       for l in _layers(24, 32, cocs=(-2.0, 0.0, 3.0))], camera=both)
    for model in models:
        for boundary in boundaries:
            with scenario(f"lens-two-axis-tilt:{model}:disk:{boundary}"):
                dc.render(tilted, model=model, boundary=boundary, backend=be)
    t0 = time.perf_counter()
    # ray tables too big for constant memory: S * L * 16 + S * 4 bytes above half of it (L >= 2)
    lim = be.rt.limits.max_constant_buffer_size
    small = dc.Scene(_layers(24, 32, cocs=(-2.0, 0.0, 5.0)))
    samples = lim // 2 // (2 * 16 + 4) + 64
    pair = dc.Scene(_layers(24, 32, cocs=(-2.0, 5.0)))  # auto's two-layer estimator (rpb_gather_pair)
    for boundary in boundaries:
        with scenario(f"rpb-samples-beyond-constant:{boundary}"):
            dc.render(small, model="rpb", boundary=boundary, samples=samples, backend=be)
        with scenario(f"auto-samples-beyond-constant:{boundary}"):
            dc.render(small, model="auto", boundary=boundary, samples=samples, backend=be)
            dc.render(pair, model="auto", boundary=boundary, samples=samples, backend=be)
    # dc.blur: channels 1/3/4, full mode, all path kinds (identity, direct, spans, separable)
    img = np.random.default_rng(1).random((48, 64, 4))
    for kind, ap in aps.items():
        for boundary in boundaries:
            with scenario(f"blur:{kind}:{boundary}"):
                for r in (0.0, 1.5, 6.0, 40.0):
                    for a in (img[..., 0], img[..., :3], img):
                        dc.blur(a, r, aperture=ap, boundary=boundary, backend=be)
                dc.blur(img, 6.0, aperture=ap, boundary=boundary, backend=be)
        with scenario(f"blur-full:{kind}"):
            dc.blur(img[..., :2], 6.0, aperture=ap, mode="full", backend=be)
    import pyopencl.array as cla
    dev = cla.to_device(be.queue, img.astype(np.float32))
    for boundary in boundaries:
        with scenario(f"blur-device-array:{boundary}"):
            dc.blur(dev, 6.0, boundary=boundary, backend=be).get()
    # device layers in, device image out
    with scenario("render-device-io"):
        layers = [dc.Layer(cla.to_device(be.queue, np.ascontiguousarray(l.rgba, np.float32)), coc=l.coc)
                  for l in _layers()]
        dc.render(dc.Scene(layers), model="auto", backend=be, device_output=True).get()
    # tiled: a device budget under the whole frame's splits it into passes with halos
    mid = dc.Scene(_layers(cocs=(-3.5, 0.0, 1.2, 9.0)))
    for model in models:
        for boundary in boundaries:
            with scenario(f"tiled:{model}:{boundary}"):
                _tiled(dc, mid, model, boundary, be)
    # streaming into a file, pass by pass
    with tempfile.TemporaryDirectory() as tmp:
        for model in ("coombs", "auto"):
            for boundary in boundaries:
                with scenario(f"render_to_file:{model}:{boundary}"):
                    dc.render_to_file(scene, os.path.join(tmp, f"{model}_{boundary}.exr"), model=model,
                                      boundary=boundary, backend=be, max_pass=32)
    # fitting: radii of a two-layer scene to a photograph of it (a render per evaluation)
    two = dc.Scene(_layers(32, 32, cocs=(0.0, 3.0)))
    with scenario("fit:photograph"):
        photo = dc.render(two, model="auto", backend=be)
    for model in ("auto", "coombs"):
        with scenario(f"fit:{model}"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                dc.fit(dc.Scene(_layers(32, 32, cocs=(0.0, 2.0))), photo, model=model, backend=be,
                       tol=0.25, sweeps=1, max_radius=6)
    # a photograph with a depth map, sliced in circle-of-confusion space
    cam = dc.ThinLens(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=2e-5)
    yy, xx = np.mgrid[:48, :64]
    depth = np.where(xx < 30, 1.6, 3.5) + 0.002 * yy
    with warnings.catch_warnings(), scenario("rgbd:slicing"):
        warnings.simplefilter("ignore")
        rgbd = dc.Scene.from_depth(img[..., :3], depth, camera=cam)
    with warnings.catch_warnings(), scenario("rgbd:slicing on the device"):
        warnings.simplefilter("ignore")
        dc.Scene.from_depth(img[..., :3], depth, camera=cam, backend=be).layers[0].region((0, 48, 0, 64))
        # a float32 photo (as files give): the photo's kernels built without RGBD_PIX_DOUBLE
        dc.Scene.from_depth(img[..., :3].astype(np.float32), depth, camera=cam, backend=be)
    for model in ("auto", "coombs"):
        with scenario(f"rgbd:{model}"):
            dc.render(rgbd, model=model, backend=be)
    log(f"  [{profile}] extra paths: {time.perf_counter() - t0:.1f} s")


def _tiled(dc, scene, model, boundary, be):
    """Render with the smallest of a few budgets under the untiled peak that plans (>1 pass)."""
    peak = dc.plan(scene, model=model, boundary=boundary, backend=be).peak_device_bytes
    for frac in (0.3, 0.5, 0.7, 0.9):
        try:
            p = dc.plan(scene, model=model, boundary=boundary, backend=be, max_device_bytes=int(peak * frac))
        except dc.DeviceMemoryError:
            continue
        if len(p.passes) > 1:
            return dc.render(scene, model=model, boundary=boundary, backend=be, max_device_bytes=int(peak * frac))
    raise RuntimeError(f"no budget under {peak} bytes tiles the {model} render")


def collect(profiles=PROFILES, models=None, apertures=APERTURES, boundaries=None, extras=True, log=print):
    """Run the scenarios and return the sorted variant list."""
    import defocus_cl as dc
    _install_recorder()
    _seen.clear()
    models = tuple(dc.MODELS if models is None else models)
    boundaries = tuple(dc.BOUNDARIES if boundaries is None else boundaries)
    for profile in profiles:
        be = _backend(profile)
        log(f"profile {profile}: {be.describe()}")
        run_scenarios(be, profile, models, apertures, boundaries, extras=extras, log=log)
        be.finish()
    return as_list(_seen)


def as_list(seen):
    out = [{"file": f, "options": list(o), "profile": p, "kernels": sorted(v["kernels"]),
            "seen_in": sorted(v["seen_in"])} for (f, o, p), v in seen.items()]
    return sorted(out, key=lambda e: (e["file"], e["profile"], e["options"]))


def variant_keys(entries, profile=None):
    return {(e["file"], tuple(e["options"]), e["profile"]) for e in entries
            if profile is None or e["profile"] == profile}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="JSON file to write (default %(default)s)")
    ap.add_argument("--profiles", default=",".join(PROFILES))
    ap.add_argument("--models", default=None, help="comma-separated subset of defocus_cl.MODELS")
    ap.add_argument("--apertures", default=",".join(APERTURES))
    ap.add_argument("--no-extras", action="store_true", help="only the model x aperture x boundary renders")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    entries = collect(profiles=a.profiles.split(","), models=a.models.split(",") if a.models else None,
                      apertures=a.apertures.split(","), extras=not a.no_extras)
    out = pathlib.Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(entries, indent=1) + "\n")
    from defocus_cl.backends.cl_runtime import kernel_files
    missing = sorted(set(kernel_files()) - {e["file"] for e in entries})
    for p in sorted({e["profile"] for e in entries}):
        sub = [e for e in entries if e["profile"] == p]
        print(f"{p}: {len(sub)} programs")
        for e in sub:
            print(f"  {e['file']:22s} {' '.join(e['options']) or '(defaults)':90s} {','.join(e['kernels'])}")
    print(f"{len(entries)} variants ({time.perf_counter() - t0:.1f} s) -> {out}")
    if missing:
        print(f"kernel files never built: {missing}", file=sys.stderr)
        full = not (a.models or a.no_extras) and set(a.apertures.split(",")) == set(APERTURES)
        return 1 if full else 0  # a subset of the scenarios need not reach every file
    return 0


if __name__ == "__main__":
    sys.exit(main())
