"""Ray-traced RGB-D cases with occlusion: a pinhole image, its exact depth, and thin-lens truth.

The renderer is Mitsuba 3, which the project does not contain and does not depend on::

    . .venv/bin/activate && pip install mitsuba      # CPU variant scalar_rgb is used
    python benchmarks/rgbd_cases.py                   # renders only what is missing
    python benchmarks/rgbd_cases.py --force           # renders everything again

A file is missing when it, or its entry in its ``case.json``, is absent: delete one to render
it again; delete ``camera_check/check.json`` to redo the camera check.  On 2 shared cores the
whole set takes about 15 minutes (each thin-lens truth 50 to 85 s).

Without ``mitsuba`` installed, :func:`load_case` still reads the cached renders under
``benchmarks/data/rgbd_occlusion/``, so neither CI nor the benchmark renders.

Each case is a textured background plane at ``Z_BG`` partly hidden by a foreground at
``Z_FG`` (both fronto-parallel, so the depth is exact everywhere but the anti-aliased
edge pixels): its edge is straight (``straight``), curved (``disk``) or thin, hair-like
(``hair``: curved strands 1 to 2 px wide).  The foreground is a colour the background
does not have (magenta, green), so a fill that takes it shows.  Every surface is an
emitter with a black BSDF and the integrator counts only directly visible emission
(``path``, ``max_depth=1``): the radiance is the texture colour, so the pinhole render is
exactly the layered model's input.  Reconstruction is a box filter in every render, the
same pixel integral the models assume.

Files per case (``<case>/``): ``pinhole.exr`` (linear RGB, half), ``depth.exr`` (Z along
the optical axis in metres, float: the foreground's depth where it covers at least half of
the pixel, else the background's), ``coverage.exr`` (the foreground's share of each
pixel), ``truth_<focus>.exr`` for focus ``fg``, ``bg`` and ``between`` (thin lens, the
mean of two renders with independent seeds) and ``case.json`` (camera, depths, sample
counts, the two seeds' PSNR over the frame and over :func:`regions`' band and away).
Colour is stored as half floats (rounding: about 79 dB PSNR, below the truth's noise, 60 to
70 dB), depth as float.  ``camera_check/`` holds a single textured plane, pinhole and
thin lens, that shows :func:`camera` is Mitsuba's lens (bench_rgbd_edges.py measures it).

The camera.  Mitsuba's thin lens sends each ray from a point ``a`` of the aperture disk
(radius ``APERTURE``) through the point its pixel sees on the plane ``Z = D`` in focus;
a point at depth ``Z`` lands ``a (1/D - 1/Z)`` (in units of the image plane at distance 1)
from its pinhole position, so its blur radius in pixels is
``APERTURE * (W/2) / tan(fov/2) * |1/D - 1/Z|``.  The project's ``ThinLens`` blurs by
``K (1/d_o - 1/Z)`` with ``K = R_A d_i / p``: the same when ``R_A = APERTURE`` (``f_number
= f / (2 APERTURE)``) and ``d_i / p = (W/2) / tan(fov/2)`` (``pixel_pitch = d_i tan(fov/2) /
(W/2)``, ``d_i = f D / (D - f)``), for any focal length ``f``.  Mitsuba's field of view does
not breathe with focus, so each focus setting has its own pixel pitch.
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import tempfile
import time

import numpy as np

TOP = pathlib.Path(__file__).resolve().parents[1]
DATA = TOP / "benchmarks" / "data" / "rgbd_occlusion"

SIZE = 256                       # pixels, square
FOV = 40.0                       # degrees, horizontal (Mitsuba's fov_axis "x")
Z_FG = 1.0                       # metres along the optical axis
Z_BG = 2.0
K_PX = 20.0                      # blur radius in px per dioptre: radii 10, 10 and 5 px
FOCAL_LENGTH = 0.2               # metres; any value gives the same blur (see above)
FOCUS = {"fg": Z_FG, "bg": Z_BG, "between": 2.0 / (1.0 / Z_FG + 1.0 / Z_BG)}
CASES = ("straight", "disk", "hair")
FG_COLOUR = {"straight": (0.85, 0.04, 0.75), "disk": (0.85, 0.04, 0.75), "hair": (0.08, 0.80, 0.10)}
TRUTH_SPP = 1024                 # per seed (ldsampler: a square power of two); the truth is the mean of two seeds
PINHOLE_SPP = 256
COVERAGE_SPP = 256
SEEDS = (1, 2)
BAND_PX = 12                     # the band near a depth edge, Euclidean px
BORDER_PX = 12                   # the frame border left out: the largest blur radius (10 px) + 2
VARIANT = "scalar_rgb"           # llvm_ad_rgb's JIT aborts on this machine's CPU


def focal_px(size=SIZE, fov=FOV):
    """``(W/2) / tan(fov/2)``: the pinhole's focal length in pixels."""
    return 0.5 * size / math.tan(math.radians(fov) / 2.0)


def aperture_radius(size=SIZE, fov=FOV, k_px=K_PX):
    """Mitsuba's aperture radius (m) that blurs by ``k_px`` pixels per dioptre."""
    return k_px / focal_px(size, fov)


def camera_fields(focus_distance, size=SIZE, fov=FOV, aperture=None, focal_length=FOCAL_LENGTH):
    """The four ``dc.ThinLens`` fields that match Mitsuba's thin lens (module docstring)."""
    a = aperture_radius(size, fov) if aperture is None else aperture
    d = float(focus_distance)
    d_i = focal_length * d / (d - focal_length)
    return {"focal_length": focal_length, "f_number": focal_length / (2.0 * a),
            "focus_distance": d, "pixel_pitch": d_i / focal_px(size, fov)}


def camera(focus_distance, **kw):
    """The ``dc.ThinLens`` whose circle of confusion is Mitsuba's lens at this focus."""
    import defocus_cl as dc
    return dc.ThinLens(**camera_fields(focus_distance, **kw))


# -- scene content -------------------------------------------------------------------------
def background_texture(u, v):
    """Linear RGB of the background at image-pixel coordinates ``(u, v)`` (measured on the
    background plane, 0 at the frame's centre): a hue gradient from orange to blue, a
    vertical brightness gradient, a checker of 16 px squares, dark lines at 30 degrees and a
    bright ring; every edge soft over about 2 px, so the integrals the renders estimate are
    continuous inside the surface.  No magenta and no saturated green."""
    def soft(x, width=1.0):                            # 0 -> 1 across x = 0
        return 0.5 * (1.0 + np.tanh(x / width))
    t = np.clip(0.5 + u / 300.0, 0.0, 1.0)[..., None]
    orange = np.array([0.85, 0.45, 0.12])
    blue = np.array([0.12, 0.35, 0.80])
    base = (1.0 - t) * orange + t * blue
    bright = 0.6 + 0.4 * np.clip(0.5 - v / 300.0, 0.0, 1.0)
    cu = np.sin(np.pi * u / 16.0)
    cv = np.sin(np.pi * v / 16.0)
    checker = soft(cu * cv * 16.0 / np.pi)           # about +-1 per pixel near an edge
    shade = bright * (0.55 + 0.45 * checker)
    s = (u * math.cos(math.radians(30)) + v * math.sin(math.radians(30))) % 40.0
    line = soft(s - 18.0) * soft(20.0 - s)             # 2 px lines every 40 px
    r = np.hypot(u - 40.0, v + 30.0)
    ring = soft(r - 50.0) * soft(53.0 - r)
    rgb = base * shade[..., None] * (1.0 - 0.7 * line[..., None])
    rgb = rgb + ring[..., None] * (np.array([0.95, 0.85, 0.55]) - rgb)
    return rgb


def hair_strands(size=SIZE):
    """Curved strands as polylines in image pixels ``(u, v)`` from the centre, with widths."""
    s = np.linspace(-1.0, 1.0, 400)
    h = size / 2.0 + 20.0                              # past the frame's edge
    strands = []
    for k, (x0, bend, tilt, width) in enumerate([(-70, 30, 0.25, 1.0), (-35, -25, -0.1, 1.5),
                                                 (-5, 40, 0.05, 2.0), (30, -35, 0.2, 1.2),
                                                 (65, 20, -0.3, 1.8)]):
        v = s * h
        u = x0 + tilt * v + bend * (1.0 - s ** 2)
        strands.append((np.stack([u, v], axis=1), width))
    # one across the others
    u = s * h
    v = 60.0 + 0.15 * u - 30.0 * (1.0 - s ** 2)
    strands.append((np.stack([u, v], axis=1), 1.5))
    return strands


def _world(u, v, z, size=SIZE):
    """World point seen at image-pixel offset ``(u, v)`` from the frame's centre (u right,
    v down) on the plane at depth ``z``: the camera looks along +Z from the origin with
    +Y up, and Mitsuba's image shows world +X on its left."""
    f = focal_px(size)
    return np.stack([-np.asarray(u) * z / f, -np.asarray(v) * z / f, np.full(np.shape(u), z)], axis=-1)


def _ribbon_obj(path, strands, z, size=SIZE):
    """Write the strands as flat ribbons at depth ``z`` (triangles facing the camera)."""
    lines, base = [], 1
    faces = []
    for pts, width in strands:
        d = np.gradient(pts, axis=0)
        n = np.stack([-d[:, 1], d[:, 0]], axis=1)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        left = _world(*(pts + 0.5 * width * n).T, z, size)
        right = _world(*(pts - 0.5 * width * n).T, z, size)
        for p in np.concatenate([left, right]):
            lines.append("v %.9f %.9f %.9f" % tuple(p))
        m = len(pts)
        for i in range(m - 1):
            a, b, c, e = base + i, base + i + 1, base + m + i, base + m + i + 1
            for tri in ((a, b, c), (b, e, c)):
                p0, p1, p2 = (np.array(lines[j - 1].split()[1:], float) for j in tri)
                if np.cross(p1 - p0, p2 - p0)[2] > 0:   # normal must face the camera (-Z)
                    tri = (tri[0], tri[2], tri[1])
                faces.append("f %d %d %d" % tri)
        base += 2 * m
    pathlib.Path(path).write_text("\n".join(lines + faces) + "\n")


# -- Mitsuba scenes --------------------------------------------------------------------------
def _mi():
    try:
        import mitsuba as mi
    except ImportError as exc:   # pragma: no cover - only where renders are missing
        raise SystemExit("rendering the RGB-D cases needs Mitsuba 3: "
                         "'. .venv/bin/activate && pip install mitsuba' (not a project dependency)") from exc
    mi.set_variant(VARIANT)
    return mi


def _emitter(mi, radiance):
    return {"bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.0}},
            "emitter": {"type": "area", "radiance": radiance}}


def _rgb(value):
    return {"type": "rgb", "value": [float(x) for x in value]}


def _background(mi, z, size, texels_per_px=4, half_px=None, mask=False):
    """The background rectangle at depth ``z``, reaching ``half_px`` pixels from the centre."""
    half_px = size / 2.0 + 40.0 if half_px is None else half_px
    n = int(round(2 * half_px * texels_per_px))
    g = (np.arange(n) + 0.5) / n * 2.0 * half_px - half_px
    # the rectangle faces the camera (its normal flipped to -Z); whether the texture shows
    # mirrored changes no measurement, pinhole and thin lens see the same plane
    uu, vv = np.meshgrid(g, g)
    tex = np.zeros((n, n, 3)) if mask else background_texture(uu, vv)
    T = mi.ScalarTransform4f
    half_m = half_px * z / focal_px(size)
    shape = {"type": "rectangle",
             "to_world": T().translate([0.0, 0.0, z]).scale([half_m, half_m, 1.0]).rotate([0, 0, 1], 180)
             .rotate([1, 0, 0], 180)}
    bitmap = mi.Bitmap(np.ascontiguousarray(tex, np.float32))    # a copy: Mitsuba keeps no view of tex
    shape.update(_emitter(mi, {"type": "bitmap", "bitmap": bitmap, "raw": True,
                               "filter_type": "bilinear", "wrap_mode": "clamp"}))
    return shape


def _foreground(mi, case, z, size, workdir, mask=False):
    T = mi.ScalarTransform4f
    colour = _rgb((1.0, 1.0, 1.0) if mask else FG_COLOUR[case])
    f = focal_px(size)
    if case == "straight":
        # a card over the left of the frame, its right edge tilted 8 degrees from the vertical
        h = (size / 2.0 + 60.0) * z / f
        x = _world(-12.0, 0.0, z, size)[0]
        shape = {"type": "rectangle",
                 "to_world": T().translate([0.0, 0.0, z]).rotate([0, 0, 1], 8.0).translate([x + h, 0.0, 0.0])
                 .scale([h, 2 * h, 1.0]).rotate([1, 0, 0], 180)}
    elif case == "disk":
        c = _world(10.0, -6.0, z, size)
        r = 62.0 * z / f
        shape = {"type": "disk", "to_world": T().translate(c.tolist()).scale([r, r, 1.0]).rotate([1, 0, 0], 180)}
    elif case == "hair":
        obj = pathlib.Path(workdir) / "hair.obj"
        _ribbon_obj(obj, hair_strands(size), z, size)
        shape = {"type": "obj", "filename": str(obj), "face_normals": True}
    else:
        raise ValueError(case)
    shape.update(_emitter(mi, colour))
    return shape


def _sensor(mi, size, spp, focus=None, aperture=None, fov=FOV):
    T = mi.ScalarTransform4f
    s = {"type": "perspective" if focus is None else "thinlens", "fov": fov, "fov_axis": "x",
         "to_world": T().look_at(origin=[0, 0, 0], target=[0, 0, 1], up=[0, 1, 0]),
         "film": {"type": "hdrfilm", "width": size, "height": size, "rfilter": {"type": "box"},
                  "pixel_format": "rgb", "component_format": "float32"},
         "sampler": {"type": "ldsampler", "sample_count": spp}}
    if focus is not None:
        s.update({"aperture_radius": float(aperture), "focus_distance": float(focus)})
    return s


def _render(mi, shapes, sensor, spp, seed, aovs=None):
    integ = {"type": "path", "max_depth": 1}
    if aovs:
        integ = {"type": "aov", "aovs": aovs, "img": integ}
    scene = {"type": "scene", "integrator": integ, "sensor": sensor}
    scene.update(shapes)
    return np.asarray(mi.render(mi.load_dict(scene), spp=spp, seed=seed), dtype=np.float64)


def psnr(a, b, peak=1.0):
    mse = float(np.mean((np.asarray(a, float) - np.asarray(b, float)) ** 2))
    return math.inf if mse == 0 else 10.0 * math.log10(peak * peak / mse)


def edge_mask(depth):
    """Pixels whose depth differs from a 4-neighbour's."""
    e = np.zeros(depth.shape, bool)
    dx = depth[:, 1:] != depth[:, :-1]
    dy = depth[1:] != depth[:-1]
    e[:, 1:] |= dx
    e[:, :-1] |= dx
    e[1:] |= dy
    e[:-1] |= dy
    return e


def regions(depth, band_px=BAND_PX, border_px=BORDER_PX):
    """``(band, away)`` boolean masks: pixels within ``band_px`` (Euclidean) of a depth edge,
    and the rest, both without a frame border ``border_px`` wide (near the frame's edge the
    truth sees content the pinhole image does not hold)."""
    from scipy import ndimage
    dist = ndimage.distance_transform_edt(~edge_mask(depth))
    inner = np.zeros(depth.shape, bool)
    inner[border_px:-border_px, border_px:-border_px] = True
    band = (dist <= band_px) & inner
    return band, inner & ~band


def _two_seeds(mi, shapes, sensor, spp, masks=None):
    """Mean of two renders with independent seeds, and the PSNR of one against the other
    and of the mean against the limit (the mean's error has a quarter of the difference's
    variance: +6.02 dB), over the frame and over each of ``masks`` ({name: bool mask})."""
    a = _render(mi, shapes, sensor, spp, SEEDS[0])
    b = _render(mi, shapes, sensor, spp, SEEDS[1])
    gain = 10.0 * math.log10(4.0)
    halves = psnr(a, b)
    noise = {"spp": 2 * spp, "seeds": list(SEEDS), "psnr_seed_vs_seed": halves, "psnr_mean_est": halves + gain}
    for name, m in (masks or {}).items():
        noise[f"psnr_mean_est_{name}"] = psnr(a[m], b[m]) + gain
    return 0.5 * (a + b), noise


def _write(path, image, half=True):
    import defocus_cl as dc
    path.parent.mkdir(parents=True, exist_ok=True)
    dc.io.write_image(path, np.asarray(image, np.float32), half=half)


def render_case(case, *, force=False, size=SIZE, log=print):
    """Render what is missing of one case into ``DATA / case``."""
    out = DATA / case
    out.mkdir(parents=True, exist_ok=True)
    meta_path = out / "case.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() and not force else {}
    mi = None
    a = aperture_radius(size)

    def need(name):
        return force or not (out / name).exists() or name not in meta.get("files", {})

    files = meta.setdefault("files", {})
    todo = [n for n in ["pinhole.exr", "coverage.exr", "depth.exr"] + [f"truth_{k}.exr" for k in FOCUS] if need(n)]
    if not todo:
        return meta
    mi = _mi()
    work = tempfile.TemporaryDirectory()               # the strands' mesh file, not kept
    shapes = {"bg": _background(mi, Z_BG, size), "fg": _foreground(mi, case, Z_FG, size, work.name)}
    if need("pinhole.exr"):
        t0 = time.perf_counter()
        img, noise = _two_seeds(mi, shapes, _sensor(mi, size, PINHOLE_SPP), PINHOLE_SPP)
        _write(out / "pinhole.exr", img)
        files["pinhole.exr"] = dict(noise, seconds=time.perf_counter() - t0)
        log(f"{case}: pinhole {files['pinhole.exr']}")
    if need("coverage.exr") or need("depth.exr"):
        t0 = time.perf_counter()
        mask = {"bg": _background(mi, Z_BG, size, texels_per_px=1, mask=True),
                "fg": _foreground(mi, case, Z_FG, size, work.name, mask=True)}
        m = _render(mi, mask, _sensor(mi, size, COVERAGE_SPP), COVERAGE_SPP, SEEDS[0], aovs="pp:position")
        cov = m[..., 0]
        z = np.where(cov >= 0.5, Z_FG, Z_BG)
        pure = (cov == 0.0) | (cov == 1.0)
        _write(out / "coverage.exr", cov)
        _write(out / "depth.exr", z, half=False)
        files["coverage.exr"] = {"spp": COVERAGE_SPP, "seconds": time.perf_counter() - t0}
        files["depth.exr"] = {"rule": "Z_FG where coverage >= 0.5, else Z_BG",
                              "mitsuba_position_z_max_abs_diff_on_pure_pixels":
                                  float(np.abs(m[..., 5][pure] - z[pure]).max()),
                              "mixed_pixels": int((~pure).sum())}
        log(f"{case}: depth {files['depth.exr']}")
    else:
        import defocus_cl as dc
        z = np.asarray(dc.io.read_depth(out / "depth.exr"), np.float64)
    band, away = regions(z)
    for k, d in FOCUS.items():
        name = f"truth_{k}.exr"
        if need(name):
            t0 = time.perf_counter()
            img, noise = _two_seeds(mi, shapes, _sensor(mi, size, TRUTH_SPP, focus=d, aperture=a), TRUTH_SPP,
                                    {"band": band, "away": away})
            _write(out / name, img)
            files[name] = dict(noise, seconds=time.perf_counter() - t0)
            log(f"{case}: {name} {files[name]}")
            _save_meta(meta_path, case, meta, size)
    _save_meta(meta_path, case, meta, size)
    return meta


def _save_meta(path, case, meta, size):
    a = aperture_radius(size)
    meta.update({
        "case": case, "renderer": f"Mitsuba 3 ({VARIANT}), path max_depth=1, ldsampler, box filter",
        "size": [size, size], "fov_deg": FOV, "fov_axis": "x", "aperture_radius": a, "z_fg": Z_FG, "z_bg": Z_BG,
        "foreground_colour": list(FG_COLOUR[case]),
        "depth": "Z along the optical axis, metres",
        "focus": {k: {"thin_lens": camera_fields(d, size), "coc_fg": K_PX * (1 / d - 1 / Z_FG),
                      "coc_bg": K_PX * (1 / d - 1 / Z_BG)} for k, d in FOCUS.items()},
    })
    path.write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")


CHECK_SIZE = 128


def render_camera_check(*, force=False, log=print):
    """A single textured plane at ``Z_BG`` (focus ``Z_FG``: c = +10 px) and at ``Z_FG`` (focus
    ``Z_BG``: c = -10 px), pinhole and thin lens, at ``CHECK_SIZE`` px (blur 20 px/dioptre)."""
    out = DATA / "camera_check"
    meta_path = out / "check.json"
    if meta_path.exists() and not force:
        return json.loads(meta_path.read_text())
    mi = _mi()
    a = aperture_radius(CHECK_SIZE)
    meta = {"size": [CHECK_SIZE, CHECK_SIZE], "fov_deg": FOV, "aperture_radius": a, "planes": {}}
    for name, z, d in (("far", Z_BG, Z_FG), ("near", Z_FG, Z_BG)):
        shapes = {"bg": _background(mi, z, CHECK_SIZE, half_px=CHECK_SIZE / 2.0 + 30.0)}
        pin, pn = _two_seeds(mi, shapes, _sensor(mi, CHECK_SIZE, PINHOLE_SPP), PINHOLE_SPP)
        b = BORDER_PX
        inner = np.zeros((CHECK_SIZE, CHECK_SIZE), bool)
        inner[b:-b, b:-b] = True
        thin, tn = _two_seeds(mi, shapes, _sensor(mi, CHECK_SIZE, TRUTH_SPP, focus=d, aperture=a), TRUTH_SPP,
                              {"inner": inner})
        _write(out / f"{name}_pinhole.exr", pin)
        _write(out / f"{name}_truth.exr", thin)
        meta["planes"][name] = {"z": z, "thin_lens": camera_fields(d, CHECK_SIZE),
                                "coc": K_PX * (1 / d - 1 / z), "pinhole": pn, "truth": tn}
        log(f"camera check {name}: {meta['planes'][name]}")
    meta_path.write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
    return meta


# -- reading the cache ------------------------------------------------------------------------
def load_case(case):
    """A cached case: ``{"image", "depth", "coverage", "truth": {focus: rgb}, "camera": {focus:
    ThinLens}, "meta"}`` (float64 arrays, RGB without alpha).  Needs no renderer."""
    import defocus_cl as dc
    out = DATA / case
    meta = json.loads((out / "case.json").read_text())
    rgb = lambda p: np.asarray(dc.io.read_image(out / p), np.float64)[..., :3]   # noqa: E731
    return {"image": rgb("pinhole.exr"), "depth": np.asarray(dc.io.read_depth(out / "depth.exr"), np.float64),
            "coverage": np.asarray(dc.io.read_image(out / "coverage.exr"), np.float64)[..., 0],
            "truth": {k: rgb(f"truth_{k}.exr") for k in FOCUS},
            "camera": {k: dc.ThinLens(**meta["focus"][k]["thin_lens"]) for k in FOCUS}, "meta": meta}


def load_camera_check():
    import defocus_cl as dc
    out = DATA / "camera_check"
    meta = json.loads((out / "check.json").read_text())
    rgb = lambda p: np.asarray(dc.io.read_image(out / p), np.float64)[..., :3]   # noqa: E731
    return {name: {"image": rgb(f"{name}_pinhole.exr"), "truth": rgb(f"{name}_truth.exr"),
                   "camera": dc.ThinLens(**p["thin_lens"]), "z": p["z"], "meta": p}
            for name, p in meta["planes"].items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--force", action="store_true", help="render everything again")
    ap.add_argument("--case", action="append", choices=CASES, help="only this case (repeatable)")
    ap.add_argument("--no-check", action="store_true", help="skip the camera check")
    args = ap.parse_args(argv)
    if not args.no_check:
        render_camera_check(force=args.force)
    for case in args.case or CASES:
        render_case(case, force=args.force)
    total = sum(p.stat().st_size for p in DATA.rglob("*") if p.is_file())
    print(f"{DATA.relative_to(TOP)}: {total / 1e6:.2f} MB")


if __name__ == "__main__":
    sys.exit(main())
