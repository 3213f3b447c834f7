"""Thesis Table 4.2, redone on our own ray-traced reference.

Two-layer scenes built from real photographs (scikit-image's data images):
the foreground is ``chelsea`` (a cat's fur) cut out by the silhouette of
``horse()``, the background ``coffee``; both linearised from sRGB and
premultiplied.  A thin lens (50 mm, f/2.8, 192 px across a 5.4 mm sensor)
sees the foreground at 1.5 m and the background at 4 m, focused so as to give
the thesis' five cases (d_o = d_f; d_f < d_o < d_b; d_o = d_b; d_o < d_f;
d_o > d_b), radii 2-12 px.

Every model renders on the NumPy float64 backend and is scored by *interior*
PSNR (RGB, linear, peak 1; a band of the largest radius + 1 px at the frame is
left out, since the ray model treats the outside of the frame as empty while
EPC does not) against converged ``rpb``.  Convergence is shown, not assumed:
each PSNR is computed against rpb at N and at 2N samples, and the table gives
the largest change.

    .venv/bin/python benchmarks/thesis_table.py            # ~3 min on 2 cores
    .venv/bin/python benchmarks/thesis_table.py --size 128 --samples 2048   # quick look

Writes ``benchmarks/results/thesis_table.md``.
"""
from __future__ import annotations

import argparse
import datetime
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

import defocus_cl as dc
from defocus_cl.options import default_samples

HERE = Path(__file__).resolve().parent
FG_DEPTH, BG_DEPTH = 1.5, 4.0
CASES = [  # (label, focus distance in metres)
    ("d_o = d_f (foreground in focus)", FG_DEPTH),
    ("d_f < d_o < d_b (focus between)", 2.2),
    ("d_o = d_b (background in focus)", BG_DEPTH),
    ("d_o < d_f (focus in front)", 1.0),
    ("d_o > d_b (focus behind)", 10.0),
]
MODELS = [  # (column, render kwargs)
    ("convolve", dict(model="convolve")),
    ("mcb", dict(model="mcb")),
    ("coombs", dict(model="coombs", boundary="zero")),
    ("coombs+epc", dict(model="coombs", boundary="epc")),
    ("rpb (default)", dict(model="rpb")),
]


def srgb_to_linear(u8: np.ndarray) -> np.ndarray:
    x = u8.astype(np.float64) / 255.0
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def square(img: np.ndarray, n: int, *, fill=None) -> np.ndarray:
    """Centre-crop (or pad with ``fill``) to a square, then area-resize to n x n."""
    from skimage.transform import resize
    h, w = img.shape[:2]
    if fill is None:
        s = min(h, w)
        y0, x0 = (h - s) // 2, (w - s) // 2
        img = img[y0:y0 + s, x0:x0 + s]
    else:
        s = max(h, w)
        pad = np.full((s, s) + img.shape[2:], fill, dtype=np.float64)
        y0, x0 = (s - h) // 2, (s - w) // 2
        pad[y0:y0 + h, x0:x0 + w] = img
        img = pad
    return resize(img.astype(np.float64), (n, n) + img.shape[2:], order=1, anti_aliasing=True)


def build_layers(n: int):
    from skimage import data
    fg_col = square(srgb_to_linear(data.chelsea()), n)
    alpha = 1.0 - square(data.horse().astype(np.float64), n, fill=1.0)      # horse() is True off the horse
    alpha = np.clip(alpha, 0.0, 1.0)
    bg_col = square(srgb_to_linear(data.coffee()), n)
    fg = np.concatenate([fg_col * alpha[..., None], alpha[..., None]], axis=2)
    bg = np.concatenate([bg_col, np.ones((n, n, 1))], axis=2)
    return fg, bg


def psnr(a, b, border):
    d = (np.asarray(a, np.float64) - np.asarray(b, np.float64))[border:-border, border:-border, :3]
    mse = float(np.mean(d * d))
    return math.inf if mse == 0 else 10.0 * math.log10(1.0 / mse)


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", type=int, default=192)
    ap.add_argument("--samples", type=int, default=4096, help="reference rpb samples N (also run at 2N)")
    ap.add_argument("--out", type=Path, default=HERE / "results" / "thesis_table.md")
    args = ap.parse_args(argv)

    n = args.size
    fg, bg = build_layers(n)
    cam0 = dc.ThinLens.from_sensor_width(focal_length=0.05, f_number=2.8, focus_distance=2.0,
                                         sensor_width=0.0054, image_width=n)
    layers = [dc.Layer(fg, depth=FG_DEPTH, name="fg"), dc.Layer(bg, depth=BG_DEPTH, name="bg")]
    N, N2 = args.samples, 2 * args.samples

    rows, notes = [], []
    t_all = time.perf_counter()
    for label, d_o in CASES:
        sc = dc.Scene(layers, camera=cam0.with_focus(d_o))
        c_f, c_b = sc.cocs
        border = int(math.ceil(max(abs(c_f), abs(c_b)))) + 1
        ref, t_ref = timed(lambda: dc.render(sc, model="rpb", samples=N, backend="numpy"))
        ref2, t_ref2 = timed(lambda: dc.render(sc, model="rpb", samples=N2, backend="numpy"))
        row = dict(case=label, d_o=d_o, c_f=c_f, c_b=c_b, border=border, t_ref=t_ref, t_ref2=t_ref2,
                   self=psnr(ref, ref2, border), scores={}, times={}, drift=0.0)
        for name, kw in MODELS:
            out, t = timed(lambda: dc.render(sc, backend="numpy", **kw))  # the float64 reference, as committed
            p1, p2 = psnr(out, ref, border), psnr(out, ref2, border)
            row["scores"][name] = p2
            row["times"][name] = t
            if math.isfinite(p1) and math.isfinite(p2):
                row["drift"] = max(row["drift"], abs(p2 - p1))
        if "default" not in notes:
            notes.append("default")
        row["rpb_default_samples"] = default_samples(sc.cocs, dc.get_aperture("disk"))
        rows.append(row)
        print(f"{label:34s} c_f={c_f:+6.2f} c_b={c_b:+6.2f}  " +
              "  ".join(f"{k}={v:6.1f}" for k, v in row["scores"].items()) +
              f"  | ref N vs 2N {row['self']:.1f} dB, max PSNR drift {row['drift']:.3f} dB  "
              f"(rpb {N}: {t_ref:.1f}s, {N2}: {t_ref2:.1f}s)", flush=True)
    t_all = time.perf_counter() - t_all

    # the issue's targets
    checks = []
    for r in rows:
        s = r["scores"]
        if r["c_f"] == 0 or r["c_b"] == 0:
            checks.append((f"coombs >= 55 dB, {r['case']}", s["coombs"], s["coombs"] >= 55))
        if r["c_f"] == 0:
            checks.append((f"mcb >= 20 dB worse than coombs, {r['case']}", s["coombs"] - s["mcb"],
                           s["coombs"] - s["mcb"] >= 20))
        checks.append((f"default-sample rpb >= 40 dB, {r['case']}", s["rpb (default)"], s["rpb (default)"] >= 40))
        checks.append((f"reference converged: doubling N moves PSNR < 0.1 dB, {r['case']}", r["drift"],
                       r["drift"] < 0.1))

    write_markdown(args.out, rows, checks, n=n, N=N, N2=N2, cam=cam0, t_all=t_all)
    print(f"wrote {args.out}")
    failed = [c for c in checks if not c[2]]
    for c in failed:
        print(f"TARGET MISSED: {c[0]}: {c[1]:.2f}", file=sys.stderr)
    return 1 if failed else 0


def fmt(p):
    return "exact" if math.isinf(p) else f"{p:.1f}"


def versions():
    import scipy
    import skimage
    out = [f"Python {platform.python_version()}", f"NumPy {np.__version__}", f"SciPy {scipy.__version__}",
           f"scikit-image {skimage.__version__}", f"defocus_cl {dc.__version__}"]
    return ", ".join(out)


from defocus_cl.bench.report import cpu_name  # noqa: E402  (one definition, shared by the benchmarks)


def write_markdown(path: Path, rows, checks, *, n, N, N2, cam, t_all):
    path.parent.mkdir(parents=True, exist_ok=True)
    names = [m for m, _ in MODELS]
    L = []
    L.append("# Thesis Table 4.2 on a ray-traced reference (NumPy float64 backend)")
    L.append("")
    L.append(f"Generated by `benchmarks/thesis_table.py` on {datetime.date.today().isoformat()}; "
             f"machine: {cpu_name()}, {os.cpu_count()} cores, {platform.system()} {platform.release()}; {versions()}.")
    L.append("")
    L.append(f"Scene ({n}x{n} px): foreground `skimage.data.chelsea()` cut out by the silhouette of "
             f"`skimage.data.horse()` (area-resized, so its edge is antialiased) at {FG_DEPTH} m; background "
             f"`skimage.data.coffee()` at {BG_DEPTH} m; both sRGB-decoded to linear and premultiplied. "
             f"Camera: {cam.focal_length * 1e3:.0f} mm f/{cam.f_number:g}, pixel pitch "
             f"{cam.pixel_pitch * 1e6:.2f} um ({n} px across 5.4 mm), refocused per case.")
    L.append("")
    L.append(f"PSNR in dB (RGB, linear, peak 1) over the interior (a band of max radius + 1 px at the frame "
             f"excluded) against `rpb` with {N2} aperture samples. \"N vs 2N\" is the reference's own "
             f"agreement ({N} vs {N2} samples); \"drift\" is the largest change of any model's PSNR when the "
             f"reference goes from {N} to {N2} samples (convergence: < 0.1 dB).")
    L.append("")
    L.append("| case | d_o (m) | c_f (px) | c_b (px) | " + " | ".join(names) + " | N vs 2N | drift |")
    L.append("|---|---|---|---|" + "---|" * len(names) + "---|---|")
    for r in rows:
        L.append(f"| {r['case']} | {r['d_o']:g} | {r['c_f']:+.2f} | {r['c_b']:+.2f} | "
                 + " | ".join(fmt(r["scores"][m]) for m in names)
                 + f" | {fmt(r['self'])} | {r['drift']:.3f} |")
    L.append("")
    L.append("Render times (s, this machine, NumPy backend): " + "; ".join(
        f"{r['case'].split(' (')[0]}: " + ", ".join(f"{m} {r['times'][m]:.2f}" for m in names)
        + f", rpb {N} {r['t_ref']:.1f}, rpb {N2} {r['t_ref2']:.1f}" for r in rows) + ".")
    L.append("")
    L.append("`rpb (default)` uses `default_samples` = "
             + ", ".join(str(r["rpb_default_samples"]) for r in rows) + " samples in the five cases.")
    L.append("")
    L.append("## Issue targets")
    L.append("")
    L.append("| target | measured | met |")
    L.append("|---|---|---|")
    for name, v, ok in checks:
        L.append(f"| {name} | {v:.2f} | {'yes' if ok else '**no**'} |")
    L.append("")
    L.append("## Reading the table")
    L.append("")
    L.append("- With a plane in focus, `coombs` and the ray model differ only by how each integrates the "
             "defocused plane's disk: the area-coverage kernel against the ray model's bilinear taps (the "
             "disk convolved with a bilinear tent). That residual, not a modelling error, sets the "
             "in-focus `coombs` scores.")
    L.append("- `mcb` cannot reach the in-focus truth even where it is trivial (thesis Fig. 2.3): its "
             "background is cut before it is blurred, so it bleeds across the occluder's edge.")
    L.append("- `coombs` and `coombs+epc` agree in the interior by construction; EPC only changes the "
             "border band, which is excluded here (see `tests/test_models.py::test_epc_beats_zero_padding_at_the_border`).")
    L.append(f"- Whole run: {t_all:.0f} s.")
    L.append("")
    path.write_text("\n".join(L))


if __name__ == "__main__":
    sys.exit(main())
