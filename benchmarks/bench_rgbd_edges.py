"""Depth edges of ray-traced RGB-D cases: ``Scene.from_depth`` against the thin-lens truth.

Run:  python benchmarks/bench_rgbd_edges.py [--fill VALUE ...] [--samples 256] [--out PATH]

The cases are benchmarks/rgbd_cases.py's (Mitsuba 3 renders, cached under
benchmarks/data/rgbd_occlusion/; this script never renders): a textured background plane
at 2 m behind a foreground at 1 m whose edge is straight, curved (a disk) or hair-like,
each with the foreground in focus (``fg``: the background blurred by 10 px), the background
in focus (``bg``: the foreground by 10 px) and the focus between (5 px each).  The input is
the pinhole image and its exact depth (Z along the axis; an anti-aliased edge pixel has
the depth of the surface covering most of it), the truth the thin-lens render.

For each case, focus and fill: ``dc.Scene.from_depth(pinhole, depth, camera=cam,
fill=...)`` rendered with ``auto`` and with ``rpb`` at ``--samples`` aperture samples.
PSNR is over linear RGB with peak 1 (the images' own peak is 0.95), in two regions:

* **band**: pixels within 12 px (Euclidean) of a depth edge of the exact depth map;
* **away**: the rest;

both leaving out a frame border of 12 px (the largest blur radius, 10 px, plus 2): near the
frame's edge the truth sees content the pinhole image does not hold.  Times are wall
seconds of ``from_depth`` (slicing) and of ``dc.render`` on the default backend.

``--fill`` names a fill value to measure, repeatable (``true``, ``false`` or any other word,
passed as a string), when ``Scene.from_depth`` has a ``fill`` parameter; the default
measures ``True`` (today's fill) and ``False``.

The camera check: a single textured plane (c = +10 px and c = -10 px), its Mitsuba pinhole
image as one ``dc.Layer(coc=cam.coc(z))`` rendered with ``rpb``, against Mitsuba's thin
lens, with the camera benchmarks/rgbd_cases.py derives: it agrees to within the truth's
noise when the camera is Mitsuba's.
"""
from __future__ import annotations

import argparse
import datetime
import inspect
import math
import pathlib
import platform
import sys
import time

import numpy as np

TOP = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(TOP / "benchmarks"))

import defocus_cl as dc  # noqa: E402
from defocus_cl.bench.report import cpu_name  # noqa: E402
import rgbd_cases as rc  # noqa: E402

BAND_PX = rc.BAND_PX
BORDER_PX = rc.BORDER_PX
regions = rc.regions


def psnr(a, b):
    return rc.psnr(a, b, peak=1.0)


def parse_fill(word):
    w = word.strip().lower()
    return {"true": True, "false": False}.get(w, word)


def fill_values(requested):
    """The slicing options measured: ``from_depth`` keywords, with a label.  By default the
    default slicing (fill and split edge pixels), the fill with edge pixels left whole (the
    slicing before the split), and neither."""
    params = inspect.signature(dc.Scene.from_depth).parameters
    if "fill" not in params:
        return [("default", {})]
    if requested:
        return [(f"fill={parse_fill(w)}", {"fill": parse_fill(w)}) for w in requested]
    if "split_edges" not in params:
        return [("fill", {"fill": True}), ("no fill", {"fill": False})]
    return [("fill, split edges", {"fill": True, "split_edges": True}),
            ("fill, whole edge pixels", {"fill": True, "split_edges": False}),
            ("no fill, whole edge pixels", {"fill": False, "split_edges": False})]


def timed(fn, *a, **kw):
    t0 = time.perf_counter()
    out = fn(*a, **kw)
    return out, time.perf_counter() - t0


def render_rgb(scene, model, samples):
    opts = {"samples": samples} if model == "rpb" else {}
    out, t = timed(dc.render, scene, model=model, **opts)
    return np.asarray(out, np.float64)[..., :3], t


def measure_case(case, option, samples, models=("auto", "rpb")):
    """Rows ``(case, focus, fill, model, band dB, away dB, slicing s, render s, slices, truth
    noise band dB, truth noise away dB)``."""
    data = rc.load_case(case)
    band, away = regions(data["depth"])
    rows = []
    fill, kw = option
    for focus in rc.FOCUS:
        cam = data["camera"][focus]
        scene, t_slice = timed(dc.Scene.from_depth, data["image"], data["depth"], camera=cam, **kw)
        truth = data["truth"][focus]
        noise = data["meta"]["files"][f"truth_{focus}.exr"]
        for model in models:
            out, t = render_rgb(scene, model, samples)
            rows.append((case, focus, fill, model, psnr(out[band], truth[band]), psnr(out[away], truth[away]),
                         t_slice, t, len(scene), noise.get("psnr_mean_est_band", math.nan),
                         noise.get("psnr_mean_est_away", math.nan)))
    return rows


def camera_check(samples=1024, scales=(1.0, 0.99, 1.01)):
    """Rows ``(plane, coc scale, coc, rpb dB, convolve dB, truth noise dB, seed vs seed dB)``
    over the frame less a 12 px border; ``scales`` != 1 show how sharply a wrong radius is seen."""
    rows = []
    b = BORDER_PX
    inner = (slice(b, -b), slice(b, -b))
    for name, p in rc.load_camera_check().items():
        cam, img = p["camera"], p["image"]
        rgba = np.concatenate([img, np.ones(img.shape[:2] + (1,))], axis=2)
        for s in scales:
            scene = dc.Scene([dc.Layer(rgba, coc=s * cam.coc(p["z"]))], camera=cam)
            ray = np.asarray(dc.render(scene, model="rpb", samples=samples), np.float64)[..., :3]
            conv = np.asarray(dc.render(scene, model="convolve"), np.float64)[..., :3]
            rows.append((name, s, s * cam.coc(p["z"]), psnr(ray[inner], p["truth"][inner]),
                         psnr(conv[inner], p["truth"][inner]), p["meta"]["truth"]["psnr_mean_est"],
                         p["meta"]["truth"]["psnr_seed_vs_seed"]))
    return rows


def noise_rows():
    out = []
    for case in rc.CASES:
        meta = rc.load_case(case)["meta"]
        for focus in rc.FOCUS:
            n = meta["files"][f"truth_{focus}.exr"]
            out.append((case, focus, n["spp"], n["psnr_seed_vs_seed"], n["psnr_mean_est"]))
        p = meta["files"]["pinhole.exr"]
        out.append((case, "pinhole", p["spp"], p["psnr_seed_vs_seed"], p["psnr_mean_est"]))
    return out


# -- the alternatives docs/rgbd.md weighs against the default slicing ------------------------
def _neighbour_min(z):
    h, w = z.shape
    p = np.pad(z, 1, mode="edge")
    return np.min([p[dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3)], axis=0)


def _to_nearer(img, z):
    """Every pixel with a nearer 3 x 3 neighbour (5 % in depth) takes that neighbour's depth."""
    near = _neighbour_min(z)
    return img, np.where(near * 1.05 < z, near, z)


def _decontaminated(img, z):
    """The far side's mixed pixels take the colour of the nearest pixel of that surface that
    is on no edge (scipy's Euclidean distance transform)."""
    from scipy.ndimage import distance_transform_edt
    mixed = _neighbour_min(z) * 1.05 < z
    near_side = -_neighbour_min(-z) > z * 1.05
    _, (iy, ix) = distance_transform_edt(mixed | near_side, return_indices=True)
    out = img.copy()
    out[mixed] = img[iy[mixed], ix[mixed]]
    return out, z


def _fill_with(method):
    """A replacement of ``rgbd._fill`` (same arguments: the patch, the hidden pixels, the
    sources, the fallback sources, the reach) that fills the hidden pixels by ``method``."""
    from defocus_cl import rgbd

    def fill(res, hidden, src, fallback, reach):
        if not src.any():
            src = fallback
        y0, y1, x0, x1 = rgbd._box_of(hidden, reach, hidden.shape)
        r, h, s = res[y0:y1, x0:x1], hidden[y0:y1, x0:x1], src[y0:y1, x0:x1]
        if not s.any():
            s = s | fallback[y0:y1, x0:x1]
        a = r[..., 3]
        straight = np.stack([np.where(a > 0, r[..., k] / np.where(a > 0, a, 1.0), 0.0) for k in range(3)],
                            axis=2).astype(np.float32)
        if method == "nearest source":
            from scipy.ndimage import distance_transform_edt
            _, (iy, ix) = distance_transform_edt(~s, return_indices=True)
            out = straight[iy, ix]
        elif method == "biharmonic (scikit-image)":
            from skimage.restoration import inpaint_biharmonic
            out = inpaint_biharmonic(straight, ~s, channel_axis=-1)
        else:
            import cv2
            flag = cv2.INPAINT_NS if method.startswith("Navier") else cv2.INPAINT_TELEA
            out = np.stack([cv2.inpaint(np.ascontiguousarray(straight[..., k]), (~s).astype(np.uint8), 3, flag)
                            for k in range(3)], axis=2)
        for k in range(3):
            np.copyto(r[..., k], out[..., k], where=h)
        r[..., 3][h] = 1.0
    return fill


def _oracle_scene(data, focus):
    """The scene as it was made: the foreground with its true coverage as alpha over the whole
    background (its texture, 4 x 4 samples a pixel): what no slicing can beat."""
    z = data["depth"]
    H, W = z.shape
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    o = (np.arange(4) + 0.5) / 4
    bg = np.mean([rc.background_texture(xs + ox - W / 2, -(ys + oy - H / 2)) for oy in o for ox in o], axis=0)
    cov = data["coverage"]
    fg = np.clip(data["image"] - (1.0 - cov)[..., None] * bg, 0.0, None)
    return dc.Scene([dc.Layer(np.dstack([fg, cov]), depth=rc.Z_FG),
                     dc.Layer(np.dstack([bg, np.ones((H, W))]), depth=rc.Z_BG)], camera=data["camera"][focus])


#: ``(label, prepare(image, depth) -> (image, depth), from_depth keywords, fill method)``
ALTERNATIVES = (
    ("default: fill, split edges", None, {}, None),
    ("edge pixels whole", None, {"split_edges": False}, None),
    ("edge pixels to the nearer surface", _to_nearer, {"split_edges": False}, None),
    ("far side's edge pixels decontaminated", _decontaminated, {"split_edges": False}, None),
    ("split, fill by nearest source", None, {}, "nearest source"),
    ("split, fill by cv2.inpaint Navier-Stokes", None, {}, "Navier-Stokes (cv2)"),
    ("split, fill by cv2.inpaint Telea", None, {}, "Telea (cv2)"),
    ("split, fill by biharmonic inpainting", None, {}, "biharmonic (scikit-image)"),
)


def alternatives():
    """Rows ``(label, band dB per case x focus, slicing s over the nine)``, ``auto``; the last
    row is the scene as it was made (true coverage, true hidden background)."""
    from defocus_cl import rgbd
    data = {case: rc.load_case(case) for case in rc.CASES}
    rows = []
    for label, prepare, kw, method in ALTERNATIVES:
        saved = rgbd._fill
        if method is not None:
            rgbd._fill = _fill_with(method)
        try:
            bands, t_slice = [], 0.0
            for case, d in data.items():
                band, _ = regions(d["depth"])
                img, z = (d["image"], d["depth"]) if prepare is None else prepare(d["image"], d["depth"])
                for focus in rc.FOCUS:
                    scene, t = timed(dc.Scene.from_depth, img, z, camera=d["camera"][focus], **kw)
                    t_slice += t
                    bands.append(psnr(render_rgb(scene, "auto", 0)[0][band], d["truth"][focus][band]))
        finally:
            rgbd._fill = saved
        rows.append((label, bands, t_slice))
    bands = []
    for case, d in data.items():
        band, _ = regions(d["depth"])
        for focus in rc.FOCUS:
            bands.append(psnr(render_rgb(_oracle_scene(d, focus), "auto", 0)[0][band], d["truth"][focus][band]))
    rows.append(("the scene as made (true coverage and background)", bands, math.nan))
    return rows


def alternatives_section(rows):
    base = np.asarray(rows[0][1])
    lines = ["", "## Alternatives", "",
             "The choices docs/rgbd.md weighs, `auto`, band PSNR over the nine case x focus pairs: the lowest and "
             "the highest, and the change against the default, pair by pair.  *nearer*: every pixel with a 5 % "
             "nearer 3 x 3 neighbour takes its depth; *decontaminated*: the far side's edge pixels take the "
             "nearest clean far colour; the fills replace push-pull where the slicing fills (the same pixels).",
             "", "| slicing | band: lowest | band: highest | change: least | change: most | slicing, 9 (s) |",
             "|---|---:|---:|---:|---:|---:|"]
    for label, bands, t in rows:
        d = np.asarray(bands) - base
        lines.append(f"| {label} | {min(bands):.2f} | {max(bands):.2f} | {d.min():+.2f} | {d.max():+.2f} | "
                     + ("-" if math.isnan(t) else f"{t:.2f}") + " |")
    return lines


def report(rows, check, noise, samples, backend, alts=()):
    inner_noise = {name: p["meta"]["truth"].get("psnr_mean_est_inner", math.nan)
                   for name, p in rc.load_camera_check().items()}
    lines = [
        "# Depth edges of ray-traced RGB-D cases",
        "",
        f"Machine: {cpu_name()} ({platform.machine()}), {datetime.date.today().isoformat()}; "
        f"`dc.render` backend: {backend}.  Generated by `python benchmarks/bench_rgbd_edges.py`; "
        "the cases by `python benchmarks/rgbd_cases.py` (Mitsuba 3, see its docstring).",
        "",
        f"{rc.SIZE}x{rc.SIZE} px, fov {rc.FOV:g} deg, background at {rc.Z_BG:g} m, foreground at "
        f"{rc.Z_FG:g} m, {rc.K_PX:g} px of blur radius per dioptre: focus `fg` blurs the background "
        "by +10 px, `bg` the foreground by -10 px, `between` each by 5 px.  PSNR over linear RGB, "
        f"peak 1; **band**: within {BAND_PX} px of a depth edge of the exact depth map; **away**: the "
        f"rest; both without a {BORDER_PX} px frame border.  `rpb` at {samples} aperture samples.  "
        "Times: wall seconds, slicing (`from_depth`) and render.",
        "",
        "## Camera check",
        "",
        "One textured plane, its Mitsuba pinhole image as one `dc.Layer(coc=cam.coc(z))`, `rpb`, "
        "against Mitsuba's thin lens with the camera `rgbd_cases.camera` derives "
        f"({rc.CHECK_SIZE}x{rc.CHECK_SIZE} px, frame less a {BORDER_PX} px border).",
        "",
        "The rows with the radius scaled by 0.99 and 1.01 show that a camera 1 % off would be seen.",
        "",
        "| plane | radius scale | coc (px) | rpb, 1024 samples (dB) | convolve (dB) "
        "| truth noise: mean of 2 seeds (dB) | seed vs seed (dB) |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, sc, c, p, pc, nm, ns in check:
        lines.append(f"| {name} | {sc:g} | {c:+.2f} | {p:.2f} | {pc:.2f} | {nm:.2f} | {ns:.2f} |")
    lines += ["", "Truth noise, mean of 2 seeds, over the same region as the PSNR: "
              + ", ".join(f"{name} {nm:.2f} dB" for name, nm in inner_noise.items()) + "."]
    lines += ["", "## Edges", "",
              "The last two columns are the truth's own noise in the same regions (mean of two seeds, "
              "estimated from their difference): a PSNR near it is limited by the truth, not the render.",
              "",
              "| case | focus | slicing | model | band (dB) | away (dB) | slicing (s) | render (s) | slices "
              "| truth noise band (dB) | truth noise away (dB) |",
              "|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for case, focus, fill, model, b, a, ts, tr, n, nb, na in rows:
        lines.append(f"| {case} | {focus} | {fill} | {model} | {b:.2f} | {a:.2f} | {ts:.2f} | {tr:.2f} | {n} "
                     f"| {nb:.1f} | {na:.1f} |")
    if alts:
        lines += alternatives_section(alts)
    lines += ["", "## Truth noise", "",
              "Each render is the mean of two with independent seeds (Mitsuba `ldsampler`); the mean's "
              "error is estimated as the seed-vs-seed difference less 6.02 dB (a quarter of its variance), "
              "over the whole frame.", "",
              "| case | render | spp (total) | seed vs seed (dB) | mean, estimated (dB) |",
              "|---|---|---:|---:|---:|"]
    for case, what, spp, ss, mm in noise:
        lines.append(f"| {case} | {what} | {spp} | {ss:.2f} | {mm:.2f} |")
    return "\n".join(lines) + "\n"


def figure(path, case="hair", focus="bg", gain=8.0):
    """The hardest case side by side: the truth, the fill with edge pixels left whole, the fill
    with split edge pixels (top row); each one's error against the truth times ``gain``
    (bottom row; the truth's own noise under it).  Written as an 8-bit sRGB PNG."""
    data = rc.load_case(case)
    truth = data["truth"][focus]
    cam = data["camera"][focus]
    panels = [truth]
    for split in (False, True):
        scene = dc.Scene.from_depth(data["image"], data["depth"], camera=cam, split_edges=split)
        panels.append(render_rgb(scene, "auto", 0)[0])
    top = np.concatenate(panels, axis=1)
    errs = [np.zeros_like(truth)] + [np.clip(np.abs(p - truth) * gain, 0, 1) for p in panels[1:]]
    bottom = np.concatenate(errs, axis=1)
    img = np.clip(np.concatenate([top, bottom], axis=0), 0, 1)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    dc.io.write_image(path, img, bits=8)
    return path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fill", action="append", default=[],
                    help="a fill value for Scene.from_depth (repeatable; default: true and false)")
    ap.add_argument("--samples", type=int, default=256, help="rpb's aperture samples")
    ap.add_argument("--case", action="append", choices=rc.CASES)
    ap.add_argument("--out", default=str(TOP / "benchmarks" / "results" / "bench_rgbd_edges.md"))
    ap.add_argument("--figure", default=str(TOP / "docs" / "images" / "rgbd_edges_hair_bg.png"),
                    help="the side-by-side figure of the hardest case (docs/rgbd.md)")
    args = ap.parse_args(argv)
    be = dc.get_backend("auto", quiet=True)
    backend = f"auto: {type(be).__name__}, {be.describe()}"
    warm = rc.load_case(rc.CASES[0])                   # compile the kernels before anything is timed
    scene = dc.Scene.from_depth(warm["image"], warm["depth"], camera=warm["camera"]["between"])
    for model in ("auto", "rpb"):
        render_rgb(scene, model, args.samples)
    check = camera_check()
    for r in check:
        print("camera check", r, flush=True)
    rows = []
    for fill in fill_values(args.fill):
        for case in args.case or rc.CASES:
            for r in measure_case(case, fill, args.samples):
                print(r, flush=True)
                rows.append(r)
    print("wrote", figure(args.figure), flush=True)
    alts = alternatives()
    for label, bands, t in alts:
        print("alternative", label, [round(b, 2) for b in bands], flush=True)
    text = report(rows, check, noise_rows(), args.samples, backend, alts)
    pathlib.Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    sys.exit(main())
