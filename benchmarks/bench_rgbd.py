"""Photographs with depth maps (``Scene.from_depth``): truth, seams and cost, measured.

Run:  python benchmarks/bench_rgbd.py [--size 256] [--samples 2048] [--cost-size 4000x3000]

1. **Truth where it exists.**  A three-layer scene (a textured wall at coc +5 px, an orange
   card at 0, a blue card at -4, opaque, hard edges) is flattened to RGB + depth, sliced
   back and rendered with the same model as the layers.  Outside the bands where hidden
   content shows (within ``|c_front| + |c_back| + 2`` px of a depth edge) the two must agree
   to the float tolerance; inside them, PSNR with the fill and without it.
2. **Seams.**  A textured plane tilted through depth (coc from -10 px at the left edge to
   +20.75 px at the right) from its RGB-D image, against its exact thin-lens image
   (tests/_support/rgbd_truth.py: every aperture ray solved against the plane; sunflower disk
   samples with R2 sensor offsets).  PSNR over the pixels whose rays all meet the plane
   inside the frame (elsewhere the truth needs texture the image does not hold), and over
   the whole frame; with the default tolerance (0.5 px) and against naive binary slicing
   (each pixel whole in its nearest level, no sharing, no continuation, no fill).
4. **Depth edges** of ray-traced photographs (section 4): the cases of
   benchmarks/bench_rgbd_edges.py, each slicing option.
3. **Cost.**  Slicing a 12-megapixel RGB-D image (a floor through depth with two
   occluders) against a ``coombs`` render of the slices on the OpenCL backend, one after
   the other in this run.
5. **Slicing on the device** (section 5): ``Scene.from_depth(..., backend=...)`` on the
   host and with its per-pixel pass on the OpenCL device the registry ranks first, host to
   host (the photo in, layers ready to render), median of ``--repeat`` runs taken in turn:
   the 12 MP image of section 3 into 16 levels in ms per megapixel, with where the time of
   each goes, and the README's motorcycle example (``examples/rgbd/``) sliced and rendered
   (``model="auto"``) end to end.

Writes the report to ``benchmarks/results/bench_rgbd.md`` (``--out``).
"""
from __future__ import annotations

import argparse
import datetime
import os
import pathlib
import platform
import sys
import time

import numpy as np
from defocus_cl.bench.report import cpu_name

TOP = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(TOP / "tests"))

import defocus_cl as dc  # noqa: E402
from _support import rgbd_truth as rt  # noqa: E402

CAM = dc.ThinLens(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=1e-5)


def depth_of(c, cam=CAM):
    return 1.0 / (1.0 / cam.focus_distance - np.asarray(c, float) / cam.coc_scale)


def naive_scene(img, c, slicing, camera):
    idx = np.abs(c[..., None] - slicing.levels).argmin(axis=2)
    rgba = np.concatenate([img, np.ones(img.shape[:2] + (1,))], axis=2)
    return dc.Scene([dc.Layer(rgba * (idx == k)[..., None], coc=float(L)) for k, L in enumerate(slicing.levels)
                     if (idx == k).any()], camera=camera)


def dilate(mask, r):
    out = mask.copy()
    for _ in range(r):
        m = out.copy()
        m[1:] |= out[:-1]
        m[:-1] |= out[1:]
        m[:, 1:] |= out[:, :-1]
        m[:, :-1] |= out[:, 1:]
        out = m
    return out


BACKEND = "numpy"


def render(scene, **opts):
    return dc.render(scene, backend=BACKEND, **opts)


def truth_section(size, samples):
    W = size
    H = size * 3 // 4
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    bg = np.concatenate([rt.texture(xx, yy, box=True), np.ones((H, W, 1))], axis=2)
    mid = np.zeros((H, W, 4))
    mid[H // 6:H * 5 // 6, W // 2:W * 7 // 8] = (0.9, 0.3, 0.1, 1.0)
    fg = np.zeros((H, W, 4))
    fg[H // 4:H * 3 // 4, W // 6:W * 2 // 5] = (0.1, 0.2, 0.9, 1.0)
    fg[H // 3:H // 2, W * 2 // 5:W * 3 // 5] = (0.1, 0.2, 0.9, 1.0)   # overlaps the orange card
    cocs = (-4.0, 0.0, 5.0)
    scene = dc.Scene([dc.Layer(fg, coc=cocs[0]), dc.Layer(mid, coc=cocs[1]), dc.Layer(bg, coc=cocs[2])], camera=CAM)
    flat = scene.composite()
    c = np.where(fg[..., 3] > 0, cocs[0], np.where(mid[..., 3] > 0, cocs[1], cocs[2]))
    jump = np.zeros_like(c, bool)
    jump[:, 1:] |= c[:, 1:] != c[:, :-1]
    jump[:, :-1] |= c[:, 1:] != c[:, :-1]
    jump[1:] |= c[1:] != c[:-1]
    jump[:-1] |= c[1:] != c[:-1]
    band = dilate(jump, 4 + 5 + 2)
    rows = []
    for model in ("coombs", "rpb"):
        opts = {"samples": samples} if model == "rpb" else {}
        ref = render(scene, model=model, **opts)
        filled = render(dc.Scene.from_depth(flat[..., :3], depth_of(c), camera=CAM), model=model, **opts)
        empty = render(dc.Scene.from_depth(flat[..., :3], depth_of(c), camera=CAM, fill=False), model=model,
                       **opts)
        differs = band & (np.abs(filled - ref).max(axis=2) > 1e-9)
        rows.append((model, float(np.abs(filled - ref)[~band].max()), int(differs.sum()),
                     rt.psnr(filled[differs], ref[differs]), rt.psnr(empty[differs], ref[differs])))
    return (W, H), rows


def seam_section(size, samples):
    W = size
    H = size * 3 // 4
    a, b = rt.plane(H, W)
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    c = rt.coc_map(H, W, a, b)
    z = depth_of(c)
    rows = []
    t0 = time.perf_counter()
    truth = {k: rt.truth(H, W, a, b, samples=samples, kind=k) for k in ("smooth", "fine")}
    t_truth = time.perf_counter() - t0
    for kind in ("smooth", "fine"):
        img = rt.texture(xx, yy, kind, box=True)
        tr = truth[kind]
        seen = tr[..., 3] == 1.0
        ours = dc.Scene.from_depth(img, z, camera=CAM)
        naive = naive_scene(img, c, ours.slicing, CAM)
        for model in ("rpb", "auto", "coombs", "mcb"):
            opts = {"samples": samples} if model in ("rpb", "auto") else {}
            for label, scene in (("from_depth", ours), ("naive binary", naive)):
                out = render(scene, model=model, **opts)
                rows.append((kind, model, label, len(scene), rt.psnr(out[seen], tr[seen]), rt.psnr(out, tr),
                             float(out[seen][:, 3].min())))
    fine = []
    img = rt.texture(xx, yy, "smooth", box=True)
    seen = truth["smooth"][..., 3] == 1.0
    for tol in (1.0, 0.5, 0.25):
        s = dc.Scene.from_depth(img, z, camera=CAM, coc_tolerance=tol)
        for model in ("rpb", "coombs"):
            opts = {"samples": samples} if model == "rpb" else {}
            out = render(s, model=model, **opts)
            fine.append((tol, len(s), model, rt.psnr(out[seen], truth["smooth"][seen])))
    return (W, H, float(c.min()), float(c.max()), float(seen.mean()), t_truth), rows, fine


def cost_inputs(w, h):
    """Section 3's photo and depth: a floor from -6 px (top) to +8 px (bottom), occluders at -8
    and +1.5 px (K = 64 px m: the floor's +8 px stays nearer than infinity at any size)."""
    yy = np.arange(h, dtype=np.float64)[:, None] * np.ones((1, w))
    c = -6.0 + 14.0 * yy / (h - 1)
    c[int(h * .3):int(h * .6), int(w * .2):int(w * .45)] = -8.0
    c[int(h * .5):int(h * .8), int(w * .6):int(w * .8)] = 1.5
    return np.random.default_rng(0).random((h, w, 3), dtype=np.float32), depth_of(c, CAM)


def cost_section(w, h, repeat):
    cam = CAM
    img, z = cost_inputs(w, h)
    be = dc.get_backend("opencl")
    slice_t, render_t, whole_t = [], [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        s = dc.Scene.from_depth(img, z, camera=cam, split_edges=False)   # what the split adds
        whole_t.append(time.perf_counter() - t0)
        del s
        t0 = time.perf_counter()
        s = dc.Scene.from_depth(img, z, camera=cam)
        slice_t.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        out = dc.render(s, model="coombs", backend=be)
        render_t.append(time.perf_counter() - t0)
        n = len(s)
        del s, out
    return n, min(slice_t), min(render_t), be.describe(), min(whole_t)


STAGES = (("inverse depth", "rgbd", "inverse_depth"), ("levels", "rgbd_device", "coc_slices"),
          ("edge split", "_matte", "split_edges"), ("edge split", "rgbd_device", "device_split"),
          ("per-pixel maps", "rgbd_device", "frame_maps"), ("per-pixel maps", "rgbd", "host_maps"),
          ("slices (continuation, fill)", "rgbd", "slices_from_maps"),
          ("slices (continuation, fill)", "rgbd_device", "device_slices"))


def timed_stages():
    """Wrap the stages of ``Scene.from_depth`` (module attributes it looks up when called);
    returns ``(seconds by stage, restore)``."""
    import importlib
    spent, saved = {}, []
    for label, mod, name in STAGES:
        m = importlib.import_module(f"defocus_cl.{mod}")
        f = getattr(m, name)

        def wrap(*a, _f=f, _label=label, **k):
            t0 = time.perf_counter()
            try:
                return _f(*a, **k)
            finally:
                spent[_label] = spent.get(_label, 0.0) + time.perf_counter() - t0
        saved.append((m, name, f))
        setattr(m, name, wrap)

    def restore():
        for m, name, f in saved:
            setattr(m, name, f)
    return spent, restore


def motorcycle(backend):
    """The README's example, as examples/rgbd/scene.toml gives it: its slices and its camera."""
    from defocus_cl import io
    here = TOP / "examples" / "rgbd"
    cam = dc.ThinLens(focal_length=0.1, f_number=1.2, focus_distance=2.0, pixel_pitch=0.1 / 994.978)
    return dc.Scene.from_depth(here / "photo.png", io.read_depth(here / "disparity.exr"), camera=cam,
                               kind="disparity", baseline=0.193001, focal_px=994.978, disparity_offset=31.086,
                               focus_at=(330, 250), backend=backend)


def device_section(w, h, repeat):
    """Section 5: host and device slicing in turn, medians; the 12 MP image and the motorcycle."""
    be = dc.get_backend("opencl")
    img, z = cost_inputs(w, h)
    mp = w * h / 1e6
    runs = {None: [], be: []}
    stages = {None: [], be: []}
    same = None
    for r in range(repeat + 1):                      # the first round builds the kernels, not counted
        for bk in (None, be):
            spent, restore = timed_stages()
            try:
                t0 = time.perf_counter()
                s = dc.Scene.from_depth(img, z, camera=CAM, backend=bk)
                t = time.perf_counter() - t0
            finally:
                restore()
            if r:
                runs[bk].append(t)
                stages[bk].append(dict(spent, other=t - sum(spent.values())))
            if same is None:
                same = s.cocs
            else:
                same = same if same == s.cocs else False
            del s
    moto = {None: [], be: []}
    for r in range(repeat + 1):
        for bk in (None, be):
            t0 = time.perf_counter()
            s = motorcycle(bk)
            t1 = time.perf_counter()
            dc.render(s, model="auto", backend=be)
            t2 = time.perf_counter()
            if r:
                moto[bk].append((t1 - t0, t2 - t1, t2 - t0, len(s)))
    labels = ["inverse depth", "levels", "edge split", "per-pixel maps", "slices (continuation, fill)", "other"]
    rows = [(name, float(np.median(runs[bk])), {k: float(np.median([d.get(k, 0.0) for d in stages[bk]]))
                                                for k in labels}, np.median(np.array(moto[bk]), axis=0))
            for name, bk in (("host (NumPy)", None), ("device (OpenCL)", be))]
    return dict(device=be.describe(), mp=mp, rows=rows, labels=labels, same=same is not False,
                n=len(same) if same else 0)


def device_lines(d, w, h, repeat):
    mp = d["mp"]
    L = ["## 5. Slicing on the device", "",
         f"`Scene.from_depth(..., backend=None)` (the host) beside `backend=dc.get_backend('opencl')` ({d['device']}: "
         "the levels, the edge split, the per-pixel maps, each slice's continuation and fill masks, their boxes, "
         "the fill's sources and its push-pull pyramid as kernels; per slice its tile runs and the reductions of its "
         "boxes, a few hundred values, on the host), host to host: the photo in, the layers ready to render. "
         f"Median of {repeat} runs each, taken in turn after one that builds the kernels; the machine is shared, so "
         "the load average above matters. *levels*: `coc_slices`; *edge split*: `_matte.split_edges` (host), "
         "`rgbd_device.device_split` (device); *per-pixel maps*: assignment, share weights, "
         "opaque and edge pixels, tile and row/column level bits (with their transfers, on the device path; there "
         "also the float32 copy of the photo the split pixels are written into); "
         "*other*: decoding and checking the photo, the radii, the layer objects.", "",
         f"{w} x {h} px ({mp:.1f} MP), section 3's floor and occluders, {d['n']} levels (both paths: "
         f"{'the same' if d['same'] else 'DIFFERENT'} levels):", "",
         "| slicing | total | per megapixel | " + " | ".join(d["labels"]) + " |",
         "|---|---|---|" + "---|" * len(d["labels"])]
    for name, t, stg, _ in d["rows"]:
        L.append(f"| {name} | {t:.2f} s | {1e3 * t / mp:.0f} ms | " +
                 " | ".join(f"{stg[k]:.2f} s" for k in d["labels"]) + " |")
    L += ["", "The motorcycle (`examples/rgbd/`, 741 x 500 px, disparity, focused at pixel (330, 250); "
          f"{int(d['rows'][0][3][3])} slices), sliced and rendered with `model='auto'` on the OpenCL backend:", "",
          "| slicing | slicing | render | end to end |", "|---|---|---|---|"]
    for name, _, _, m in d["rows"]:
        L.append(f"| {name} | {m[0]:.2f} s | {m[1]:.2f} s | {m[2]:.2f} s |")
    return L + [""]


def edges_section():
    """Section 4: the ray-traced occlusion cases of benchmarks/rgbd_cases.py (cached Mitsuba
    renders), each slicing option, ``auto``: PSNR near the depth edges and away, and the time."""
    sys.path.insert(0, str(TOP / "benchmarks"))
    import bench_rgbd_edges as be
    warm = be.rc.load_case(be.rc.CASES[0])          # kernels built before anything is timed
    be.render_rgb(dc.Scene.from_depth(warm["image"], warm["depth"], camera=warm["camera"]["fg"]), "auto", 0)
    L = ["## 4. Depth edges of ray-traced photographs", "",
         "`benchmarks/bench_rgbd_edges.py`'s cases (Mitsuba 3 renders, cached): a textured background at 2 m behind "
         "a foreground at 1 m with a straight, a curved and a hair-thin edge, at three focus settings; the truth is "
         "the thin-lens render. PSNR (peak 1) in the band within 12 px of a depth edge and away from it, `auto`; "
         "details and `rpb` in [bench_rgbd_edges.md](bench_rgbd_edges.md).", "",
         "| slicing | band: lowest | band: median | away: lowest | slicing, 9 renders | render, 9 renders |",
         "|---|---|---|---|---|---|"]
    for label, kw in be.fill_values([]):
        rows = [r for case in be.rc.CASES for r in be.measure_case(case, (label, kw), 0, models=("auto",))]
        band, away = [r[4] for r in rows], [r[5] for r in rows]
        L.append(f"| {label} | {min(band):.1f} dB | {float(np.median(band)):.1f} dB | {min(away):.1f} dB | "
                 f"{sum(r[6] for r in rows):.2f} s | {sum(r[7] for r in rows):.2f} s |")
    return L + [""]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=256, help="width of the truth and seam scenes (height 3/4)")
    ap.add_argument("--samples", type=int, default=2048, help="aperture samples of the truth and of rpb/auto")
    ap.add_argument("--cost-size", default="4000x3000", help="WxH of the cost image (12 MP)")
    ap.add_argument("--repeat", type=int, default=2, help="cost runs (the fastest is reported)")
    ap.add_argument("--backend", default="numpy", help="backend of sections 1 and 2 (3 is always opencl)")
    ap.add_argument("--device-repeat", type=int, default=5, help="runs of each path in section 5 (medians)")
    ap.add_argument("--out", default=str(TOP / "benchmarks" / "results" / "bench_rgbd.md"))
    args = ap.parse_args(argv)
    global BACKEND
    BACKEND = args.backend
    load = os.getloadavg()
    started = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    (tw, th), truth_rows = truth_section(args.size, args.samples)
    (sw, sh, cmin, cmax, seen_frac, t_truth), seam_rows, fine_rows = seam_section(args.size, args.samples)
    cw, ch = (int(v) for v in args.cost_size.split("x"))
    n, t_slice, t_render, device, t_whole = cost_section(cw, ch, args.repeat)
    dev = device_section(cw, ch, args.device_repeat)
    load_after = os.getloadavg()
    cpu = cpu_name()
    L = ["# RGB-D input: truth, seams and cost (`benchmarks/bench_rgbd.py`)", "",
         f"Run {started} on {cpu} ({os.cpu_count()} logical cores, shared), Python {platform.python_version()}, "
         f"numpy {np.__version__}; load average {load[0]:.2f} before, {load_after[0]:.2f} after "
         f"(`python benchmarks/bench_rgbd.py --size {args.size} --samples {args.samples} "
         f"--cost-size {args.cost_size} --backend {args.backend} --device-repeat {args.device_repeat}`). "
         "Figures from one run; sections 1 and 2 on the "
         f"{args.backend} backend.", "",
         "## 1. A flattened layered scene sliced back", "",
         f"{tw} x {th} px; blue card at coc -4 px over an orange card at 0 and a textured wall at +5 (hard edges); "
         "flattened to RGB + depth, sliced with the defaults, rendered with the model the layers are rendered with. "
         "The band: within |c_front| + |c_back| + 2 = 11 px of a depth edge, where content hidden in the photo "
         "shows through the blur.", "",
         "| model | largest difference outside the band | band pixels that differ | PSNR there, with fill | "
         "without fill |", "|---|---|---|---|---|"]
    for model, out_diff, nband, p_fill, p_empty in truth_rows:
        L.append(f"| {model} | {out_diff:.2e} | {nband} | {p_fill:.1f} dB | {p_empty:.1f} dB |")
    L += ["", "Outside the band the sliced scene renders as its layers to float32 rounding (the slices are "
          "float32); inside it, what the photo never showed is guessed by the fill.", "",
          "## 2. A tilted textured plane against its exact thin-lens image", "",
          f"{sw} x {sh} px, coc {cmin:.2f} px (left) to {cmax:.2f} px (right), a disk aperture; truth with "
          f"{args.samples} aperture rays per pixel ({t_truth:.0f} s for both textures); rpb and auto with "
          f"{args.samples} samples. *seen*: the {100 * seen_frac:.0f} % of pixels whose rays all meet the plane "
          "inside the frame; *frame*: every pixel (near the frame's edge the truth depends on where the plane "
          "ends, which the RGB-D image cannot tell). Texture *smooth*: sinusoids of 9 to 37 px; *fine*: plus 5 "
          "and 6.5 px.", "",
          "| texture | model | slicing | slices | PSNR seen | PSNR frame | lowest alpha (seen) |",
          "|---|---|---|---|---|---|---|"]
    for kind, model, label, ns, p_seen, p_frame, amin in seam_rows:
        L.append(f"| {kind} | {model} | {label} | {ns} | {p_seen:.1f} dB | {p_frame:.1f} dB | {amin:.3f} |")
    L += ["", "The tolerance, texture *smooth*, PSNR seen:", "", "| coc_tolerance | slices | model | PSNR |",
          "|---|---|---|---|"]
    for tol, ns, model, p in fine_rows:
        L.append(f"| {tol:g} | {ns} | {model} | {p:.1f} dB |")
    L += ["", "## 3. Cost at 12 megapixels", "",
          f"{cw} x {ch} px ({cw * ch / 1e6:.1f} MP), a floor from coc -6 to +8 px with occluders at -8 and +1.5 "
          f"px: {n} slices. Fastest of {args.repeat} runs, one after the other. Render: `dc.render(model='coombs', "
          f"backend='opencl')` on {device}.", "",
          "| slicing (`Scene.from_depth`) | coombs render | slicing / render | slicing, edge pixels whole |",
          "|---|---|---|---|",
          f"| {t_slice:.2f} s | {t_render:.2f} s | {100 * t_slice / t_render:.0f} % | {t_whole:.2f} s |", ""]
    L += edges_section()
    L += device_lines(dev, cw, ch, args.device_repeat)
    text = "\n".join(L)
    pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    pathlib.Path(args.out).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
