"""The benchmark's report: CSVs, plots, comparison sheets, the claims checked and the
markdown of ``BENCHMARKS.md`` (see :mod:`defocus_cl.bench`)."""
from __future__ import annotations

import csv
import dataclasses
import datetime
import math
import os
import platform
import subprocess
from pathlib import Path

import numpy as np

from ..backends.registry import get_backend
from .._version import __version__
from .suite import CASES, EXACT_CAP, fmt_db

# ---------------------------------------------------------------------------
# outputs
# ---------------------------------------------------------------------------
def _fmt_t(t):
    if t < 1e-3:
        return f"{t * 1e6:.0f} us"
    if t < 1:
        return f"{t * 1e3:.1f} ms"
    return f"{t:.2f} s"


def _median(v):
    v = [x for x in v if not (isinstance(x, float) and math.isnan(x))]
    if not v:
        return math.nan
    fin = sorted(v)
    return fin[len(fin) // 2] if len(fin) % 2 else 0.5 * (fin[len(fin) // 2 - 1] + fin[len(fin) // 2])


def write_csv(path, rows):
    if not rows:
        return
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def pareto(points):
    """Indices of points not dominated (less time and more PSNR)."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], -points[i][1]))
    front, best = [], -math.inf
    for i in order:
        if points[i][1] > best:
            front.append(i)
            best = points[i][1]
    return front


FAMILY_STYLE = {"convolve": ("C7", "s"), "mcb": ("C3", "v"), "coombs": ("C0", "o"), "coombs+epc": ("C9", "D"),
                "rpb": ("C2", "^"), "auto": ("C1", "*"), "peer": ("k", "X")}


def _save(fig, path, dpi=80):
    fig.savefig(path, dpi=dpi)
    _shrink_png(path)


def _shrink_png(path, limit=300_000):
    """Re-save a PNG with an adaptive palette if it is over ``limit`` bytes."""
    if os.path.getsize(path) <= limit:
        return
    from PIL import Image
    im = Image.open(path).convert("RGB")
    im.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(path, optimize=True)
    while os.path.getsize(path) > limit:
        im = im.resize((int(im.width * 0.85), int(im.height * 0.85)), Image.LANCZOS)
        im.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(path, optimize=True)


def plot_pareto(out_dir, rows, suite, aperture="disk"):
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullFormatter
    paths = []
    for spec in suite:
        fig = Figure(figsize=(17, 3.9))
        axes = fig.subplots(1, len(CASES), sharey=False)
        for ax, (label, slug, _) in zip(np.atleast_1d(axes), CASES):
            r = [x for x in rows if x["scene"] == spec.name and x["case"] == label and x["aperture"] == aperture]
            if not r:
                ax.set_visible(False)
                continue
            pts = [(x["time_s"], min(x["psnr"], EXACT_CAP)) for x in r]
            for x, (t, p) in zip(r, pts):
                col, mk = FAMILY_STYLE[x["family"]]
                face = col if x["backend"] != "numpy" else "none"
                ax.scatter([t], [p], marker=mk, s=60 if x["family"] == "auto" else 30, facecolors=face,
                           edgecolors=col, linewidths=1.0, zorder=3)
            front = pareto(pts)
            fx = [pts[i][0] for i in front]
            fy = [pts[i][1] for i in front]
            ax.step(fx, fy, where="post", color="0.5", lw=0.8, zorder=1)
            for i in front:
                if r[i]["family"] in ("auto", "coombs", "rpb", "peer"):
                    ax.annotate(r[i]["model"].replace("coombs by hand (cv2)", "cv2"), pts[i], fontsize=6,
                                xytext=(3, -8), textcoords="offset points")
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.set_title(f"{label}  (c = {r[0]['cocs']})", fontsize=8)
            ax.set_xlabel("time per render (s)", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(True, which="both", lw=0.3, alpha=0.5)
        np.atleast_1d(axes)[0].set_ylabel("PSNR vs converged rpb (dB)", fontsize=8)
        handles = [_legend_handle(f, FAMILY_STYLE[f]) for f in FAMILY_STYLE]
        handles.append(_legend_handle("numpy (hollow)", ("0.3", "o"), hollow=True))
        fig.legend(handles=handles, loc="upper center", ncol=len(handles), fontsize=7, frameon=False)
        fig.suptitle(f"{spec.title}: time against PSNR, {aperture} aperture (filled: OpenCL; hollow: NumPy; "
                     f"grey line: Pareto front; exact drawn at {EXACT_CAP:g} dB)", fontsize=9, y=0.91)
        fig.subplots_adjust(left=0.04, right=0.995, bottom=0.13, top=0.8, wspace=0.25)
        p = out_dir / f"pareto_{spec.name}.png"
        _save(fig, p)
        paths.append(p)
    return paths


def _legend_handle(label, style, hollow=False):
    from matplotlib.lines import Line2D
    col, mk = style
    return Line2D([], [], ls="", marker=mk, color=col, markerfacecolor="none" if hollow else col, label=label)


def plot_scaling(out_dir, srows, fits, kind, xlabel, fname):
    from matplotlib.figure import Figure
    fig = Figure(figsize=(7.5, 4.6))
    ax = fig.subplots()
    for k, model in enumerate(dict.fromkeys(r["model"] for r in srows if r["kind"] == kind)):
        pts = sorted((r["x"] if kind != "resolution" else r["x"], r["time_s"]) for r in srows
                     if r["kind"] == kind and r["model"] == model)
        e = fits.get((kind, model), math.nan)
        unit = " (vs pixels)" if kind == "resolution" else ""
        ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", ms=3, lw=1,
                label=f"{model}: exponent {e:.2f}{unit}", color=f"C{k % 10}")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("time per render (s)")
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    ax.legend(fontsize=7)
    fig.tight_layout()
    p = out_dir / fname
    _save(fig, p, dpi=90)
    return p


def write_sheets(out_dir, sheets):
    from PIL import Image
    from .. import _sheet
    paths = []
    for label, slug, _ in CASES:
        if slug not in sheets:
            continue
        imgs = []
        for spec, case, sc, panels in sheets[slug]:
            title = f"{spec.title}, {case}: c = " + ", ".join(f"{c:+.1f}" for c in sc.cocs) + " px"
            imgs.append(_sheet.draw(panels, spec.profile_row, title=title, reference=len(panels) - 1,
                                    use_matplotlib=True))
        w = max(i.shape[1] for i in imgs)
        imgs = [np.pad(i, ((0, 0), (0, w - i.shape[1]), (0, 0)), constant_values=1.0) for i in imgs]
        sheet = np.concatenate(imgs, axis=0)
        p = out_dir / f"sheet_{slug}.png"
        Image.fromarray(np.clip(sheet * 255 + 0.5, 0, 255).astype(np.uint8)).save(p, optimize=True)
        _shrink_png(p)
        paths.append(p)
    return paths


def versions():
    out = {"python": platform.python_version(), "numpy": np.__version__, "defocus_cl": __version__}
    for mod, attr in (("scipy", "__version__"), ("skimage", "__version__"), ("cv2", "__version__"),
                      ("matplotlib", "__version__"), ("pyopencl", "VERSION_TEXT")):
        try:
            out[mod] = getattr(__import__(mod), attr)
        except Exception:  # noqa: BLE001 - report what is there
            out[mod] = "not installed"
    return out


def cpu_name():
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def git_state():
    here = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "-C", str(here), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.split("\n")
        dirty = [d[3:] for d in dirty if d.strip()]
        return head or None, dirty
    except (OSError, subprocess.SubprocessError):
        return None, []


# ---------------------------------------------------------------------------
# the report
# ---------------------------------------------------------------------------
def checks(rows, refs):
    """The thesis' ordering and our convergence claim, as measured (name, value, met)."""
    out = []
    by = {}
    for r in rows:
        by.setdefault((r["scene"], r["case"], r["aperture"]), []).append(r)

    def get(rs, be, model):
        return next((x for x in rs if x["backend"] == be and x["model"] == model), None)

    be = "opencl" if any(r["backend"] == "opencl" for r in rows) else "numpy"
    for (scene, case, ap), rs in by.items():
        rpbs = sorted((x for x in rs if x["backend"] == be and x["family"] == "rpb"), key=lambda x: x["samples"])
        best_rpb = rpbs[-1] if rpbs else None
        mcb, coombs = get(rs, be, "mcb"), get(rs, be, "coombs")
        ref = next(x for x in refs if (x["scene"], x["case"], x["aperture"]) == (scene, case, ap))
        nl = ref["layers"]
        if mcb and coombs:
            out.append(("MCB worse than coombs near edges (edge-band PSNR)", scene, case, ap,
                        f"{fmt_db(mcb['psnr_edge'])} < {fmt_db(coombs['psnr_edge'])}",
                        mcb["psnr_edge"] < coombs["psnr_edge"]))
        if mcb and best_rpb:
            out.append((f"MCB worse than {best_rpb['model']} near edges", scene, case, ap,
                        f"{fmt_db(mcb['psnr_edge'])} < {fmt_db(best_rpb['psnr_edge'])}",
                        mcb["psnr_edge"] < best_rpb["psnr_edge"]))
        in_focus = nl == 2 and case in ("d_o = d_f", "d_o = d_b")
        if coombs and in_focus and scene != "hdr":
            out.append(("coombs = rpb with a plane in focus, 2 layers (PSNR >= 60 dB)", scene, case, ap,
                        fmt_db(coombs["psnr"]), coombs["psnr"] >= 60))
        r256 = get(rs, be, "rpb 256") or (rpbs[len(rpbs) // 2] if rpbs else None)
        if coombs and in_focus and r256 and ap == "disk":
            out.append((f"coombs at least as accurate as {r256['model']} with a plane in focus, 2 layers "
                        "(within 1 dB, HDR included; disk)", scene, case, ap,
                        f"{fmt_db(coombs['psnr'])} vs {fmt_db(r256['psnr'])}",
                        coombs["psnr"] >= min(r256["psnr"], EXACT_CAP) - 1))
        conv = get(rs, be, "convolve")
        if coombs and mcb and conv and not in_focus and case not in ("d_o = d_f", "d_o = d_b"):
            out.append(("both planes defocused: coombs at least as good as mcb and convolve (interior PSNR)",
                        scene, case, ap, f"{fmt_db(coombs['psnr'])} vs {fmt_db(mcb['psnr'])}, "
                        f"{fmt_db(conv['psnr'])}", coombs["psnr"] >= max(mcb["psnr"], conv["psnr"]) - 0.05))
    # convergence: doubling N moves every PSNR that is not limited by the reference itself
    for ref in refs:
        rs = by[(ref["scene"], ref["case"], ref["aperture"])]
        # a PSNR within ~20 dB of the truth's own N-vs-2N agreement measures the truth's noise as much as
        # the model's error (10 dB below it, the truth still adds 10 % to the MSE: ~0.4 dB)
        limited = [x for x in rs if x["psnr"] < ref["self_psnr"] - 20]
        d = max((x["drift"] for x in limited), default=0.0)
        out.append(("reference converged: doubling its samples moves every PSNR >= 20 dB below its own N-vs-2N "
                    "agreement by < 0.1 dB", ref["scene"], ref["case"],
                    ref["aperture"], f"{d:.3f} dB (N vs 2N: {fmt_db(ref['self_psnr'])} dB)", d < 0.1))
    return out


def auto_position(rows):
    """Per (scene, case, aperture): is the best auto point on the Pareto front of its backend?"""
    res = []
    by = {}
    for r in rows:
        if r["backend"] in ("opencl", "numpy"):
            by.setdefault((r["scene"], r["case"], r["aperture"], r["backend"]), []).append(r)
    for key, rs in by.items():
        pts = [(x["time_s"], min(x["psnr"], EXACT_CAP)) for x in rs]
        front = set(pareto(pts))
        autos = [i for i, x in enumerate(rs) if x["family"] == "auto"]
        if not autos:
            continue
        on = [i for i in autos if i in front]
        coombs = next(x for x in rs if x["model"] == "coombs")
        a = max((rs[i] for i in autos), key=lambda x: x["psnr"])
        # the cheapest rpb at least as accurate as this auto
        rp = [x for x in rs if x["family"] == "rpb" and x["psnr"] >= a["psnr"] - 0.5]
        cheapest_rpb = min(rp, key=lambda x: x["time_s"]) if rp else None
        res.append(dict(scene=key[0], case=key[1], aperture=key[2], backend=key[3], on_front=bool(on),
                        auto=a, coombs=coombs, rpb_equal=cheapest_rpb))
    return res


def _header(run: ReportRun) -> list:
    """The title and how the run was made: machine, backends, versions, timing, truth, error."""
    cfg, bandwidth, wall, argv, backends = run.cfg, run.bandwidth, run.wall, run.argv, run.backends
    ref_backend = run.ref_backend
    v = versions()
    head, dirty = git_state()
    be_desc = {}
    for b in backends:
        try:
            be_desc[b] = get_backend(b).describe()
        except Exception as exc:  # noqa: BLE001
            be_desc[b] = f"unavailable ({exc})"
    L = []
    A = L.append
    A("# Speed against error" + (" (QUICK MODE: tiny inputs, numbers are not benchmarks)" if cfg.quick else ""))
    A("")
    A(f"Generated by one run of `{argv}` (`defocus_cl/bench/`; `benchmarks/speed_vs_error.py` is the "
      f"same) on {datetime.date.today().isoformat()} in {wall / 60:.1f} min; commit `{head or 'unknown'}`"
      + (f" with uncommitted changes to {', '.join(f'`{d}`' for d in dirty)}" if dirty else "") + ".")
    A("")
    A(f"- Machine: {cpu_name()}, {os.cpu_count()} cores, {platform.system()} {platform.release()}; measured "
      f"single-thread copy bandwidth {bandwidth:.1f} GB/s (read + write).")
    for b in backends:
        A(f"- Backend `{b}`: {be_desc[b]}.")
    A("- Versions: " + ", ".join(f"{k} {val}" for k, val in v.items()) + ".")
    A(f"- Timing: `time.perf_counter` around one `render` call, median of {cfg.repeats} runs after one "
      "warm-up run (the warm-up's image is the one scored). `render` returns a host array, and downloading it "
      "waits for the OpenCL queue, so every OpenCL time includes all device work (no separate `finish()` is "
      "needed); times include the host-side planning and the uploads.")
    A(f"- Truth: `rpb` (the thin-lens ray gather) with N = {cfg.ref_samples} and 2N = {2 * cfg.ref_samples} "
      f"aperture samples on the `{ref_backend}` backend. Every PSNR is against 2N; *drift* is how much any "
      "PSNR changes when the truth goes from N to 2N samples. The OpenCL ray gather sums in compensated "
      "float32; its agreement with the float64 NumPy backend on the same work is in the scene table "
      "(\"np vs cl\").")
    A("- Error: PSNR in dB of linear RGB with peak 1 over the *interior* (a band of the largest blur reach "
      "+ 1 px at the frame is left out: the ray model treats the outside of the frame as empty, EPC does "
      "not); *edge* is the same PSNR over interior pixels within that reach of an occluder's alpha edge; "
      "*max err* is the largest absolute linear error in the interior. HDR values are not rescaled, so an "
      "error of 1 next to a star of 100 costs as much as anywhere else.")
    A("")
    return L


def _scenes(run: ReportRun) -> list:
    """The scenes and the camera."""
    cfg, suite = run.cfg, run.suite
    L = []
    A = L.append
    A(f"## Scenes ({cfg.size} x {cfg.size} px, photographs from scikit-image)")
    A("")
    A("Camera: 50 mm f/2.8, 5.4 mm sensor across the image; the front plane at 1.5 m, the back plane at 4 m, "
      "refocused for the thesis' five cases: d_o = d_f (1.5 m), d_f < d_o < d_b (2.2 m), d_o = d_b (4 m), "
      "d_o < d_f (1 m), d_o > d_b (10 m). All images are sRGB-decoded to linear and premultiplied; "
      "silhouettes are area-resized, so their edges are antialiased.")
    A("")
    for spec in suite:
        A(f"- `{spec.name}` — {spec.title}: {spec.description}; depths "
          + ", ".join(f"{d:g}" for d in spec.depths) + " m.")
    A("")

    return L


def _headline(run: ReportRun) -> list:
    """Every model on the disk aperture, median and worst over all cases."""
    suite, disk = run.suite, run.disk
    L = []
    A = L.append
    A("## Headline: every model, disk aperture, over all scenes and focus cases")
    A("")
    A(f"Median over the {len(suite) * len(CASES)} scene/focus cases (and the minimum, the worst case). "
      "Times are per render of one scene; `auto`'s rays run only on its interacting tiles.")
    A("")
    A("| model | backend | time (median) | PSNR median (min) | edge PSNR median (min) | max err median |")
    A("|---|---|---|---|---|---|")
    keys = list(dict.fromkeys((r["backend"], r["model"]) for r in disk))
    keys.sort(key=lambda k: (["opencl", "numpy", "cv2+numpy"].index(k[0]) if k[0] in ("opencl", "numpy", "cv2+numpy") else 9))
    headline = []
    for be, model in keys:
        rs = [r for r in disk if r["backend"] == be and r["model"] == model]
        t = _median([r["time_s"] for r in rs])
        ps = [r["psnr"] for r in rs]
        pe = [r["psnr_edge"] for r in rs]
        line = (f"| {model} | {be} | {_fmt_t(t)} | {fmt_db(_median(ps))} ({fmt_db(min(ps))}) | "
                f"{fmt_db(_median(pe))} ({fmt_db(min(pe))}) | {_median([r['maxerr'] for r in rs]):.3g} |")
        A(line)
        headline.append(line)
    A("")
    run.headline = headline
    return L


def _thesis_ordering(run: ReportRun) -> list:
    """PSNR per scene and focus case, as the thesis orders the models."""
    cfg, refs, backends, disk = run.cfg, run.refs, run.backends, run.disk
    L = []
    A = L.append
    A("### Thesis ordering, as measured")
    A("")
    A("PSNR (dB) against the converged ray model per scene and focus case, OpenCL backend, disk aperture; "
      "in brackets the edge band. N vs 2N is the truth's own agreement.")
    A("")
    shown = ["convolve", "mcb", "coombs", "coombs+epc"]
    be0 = "opencl" if "opencl" in backends else backends[0]
    rp = [n for n in dict.fromkeys(r["model"] for r in disk if r["backend"] == be0 and r["family"] == "rpb")]
    au = [n for n in dict.fromkeys(r["model"] for r in disk if r["backend"] == be0 and r["family"] == "auto")]
    shown += rp[1:2] + au[-2:-1] + ["coombs by hand (cv2)"]
    A("| scene | case | c (px) | " + " | ".join(shown) + " | N vs 2N | np vs cl | auto ray tiles |")
    A("|---|---|---|" + "---|" * len(shown) + "---|---|---|")
    for ref in [x for x in refs if x["aperture"] == cfg.apertures[0]]:
        rs = [r for r in disk if r["scene"] == ref["scene"] and r["case"] == ref["case"]]
        cells = []
        for m in shown:
            x = next((r for r in rs if r["model"] == m and r["backend"] in (be0, "cv2+numpy")), None)
            cells.append("-" if x is None else f"{fmt_db(x['psnr'])} ({fmt_db(x['psnr_edge'])})")
        A(f"| {ref['scene']} | {ref['case']} | {ref['cocs']} | " + " | ".join(cells)
          + f" | {fmt_db(ref['self_psnr'])} | {fmt_db(ref.get('backend_agreement_psnr', math.nan))} | "
          f"{ref['auto_rpb_tiles']}/{ref['auto_tiles']} |")
    A("")
    return L


def _claims(run: ReportRun) -> list:
    """The claims :func:`checks` tested, with their failures."""
    chk = run.chk
    L = []
    A = L.append
    A("### Claims checked in this run")
    A("")
    groups = {}
    for name, scene, case, ap, val, ok in chk:
        groups.setdefault(name, []).append((scene, case, ap, val, ok))
    A("| claim | cases met | failures (scene, case, aperture: value) |")
    A("|---|---|---|")
    for name, items in groups.items():
        fails = [f"{s}, {c}, {a}: {v}" for s, c, a, v, ok in items if not ok]
        A(f"| {name} | {sum(ok for *_, ok in items)}/{len(items)} | " + ("; ".join(fails) if fails else "none") + " |")
    A("")
    return L


def _pareto(run: ReportRun) -> list:
    """The time-against-PSNR plots."""
    plots, rel = run.plots, run.rel
    L = []
    A = L.append
    A("## Time against PSNR (Pareto fronts)")
    A("")
    for p in plots["pareto"]:
        A(f"![{p.stem}]({rel(p)})")
        A("")
    return L


def _other_apertures(run: ReportRun) -> list:
    """The models on the other apertures."""
    cfg, rows = run.cfg, run.rows
    L = []
    A = L.append
    A("## Other apertures")
    A("")
    A("Focus cases " + ", ".join(CASES[i][0] for i in cfg.extra_cases) + " of every scene; truth: rpb with the "
      "same aperture. Median over scenes and cases (minimum in brackets).")
    A("")
    A("| aperture | model | backend | time (median) | PSNR | edge PSNR |")
    A("|---|---|---|---|---|---|")
    for ap in cfg.apertures:
        rs_ap = [r for r in rows if r["aperture"] == ap and r["case"] in [CASES[i][0] for i in cfg.extra_cases]]
        for be, model in dict.fromkeys((r["backend"], r["model"]) for r in rs_ap):
            if be == "numpy" and model not in ("coombs", "mcb", "rpb 64"):
                continue
            rs = [r for r in rs_ap if r["backend"] == be and r["model"] == model]
            ps, pe = [r["psnr"] for r in rs], [r["psnr_edge"] for r in rs]
            A(f"| {ap} | {model} | {be} | {_fmt_t(_median([r['time_s'] for r in rs]))} | "
              f"{fmt_db(_median(ps))} ({fmt_db(min(ps))}) | {fmt_db(_median(pe))} ({fmt_db(min(pe))}) |")
    A("")
    return L


def _sheets(run: ReportRun) -> list:
    """The comparison sheets."""
    plots, rel = run.plots, run.rel
    L = []
    A = L.append
    A("## Comparison sheets (one per focus case)")
    A("")
    A("Images and the luminance of one row (yellow line), OpenCL backend, disk aperture; the truth (rpb 2N) "
      "is dashed in every profile — the thesis' Figs. 4.2–4.6.")
    A("")
    for p in plots["sheets"]:
        A(f"![{p.stem}]({rel(p)})")
        A("")
    return L


def _scaling(run: ReportRun) -> list:
    """Time against resolution, radius and layer count, with the fitted exponents."""
    cfg, srows, fits, plots, rel = run.cfg, run.srows, run.fits, run.plots, run.rel
    L = []
    A = L.append
    A("## Scaling")
    A("")
    A("Fitted exponent `a` of `time ~ x^a` (log-log least squares). Resolution: x = pixels (2 layers, "
      f"c = -4, +8 px); radius: x = r with both layers at -r and +r on {cfg.radius_size}^2 (fit over r >= "
      f"{cfg.radius_fit_from:g}; `rpb`/`auto` use the default samples, max(256, 4 pi r)); layers: x = number "
      f"of layers on {cfg.layers_size}^2, cocs spread over -6..+6 px.")
    A("")
    for kind, label, unit in (("resolution", "resolution", "px"), ("radius", "radius", "px"),
                              ("layers", "layers", "")):
        xs = sorted(dict.fromkeys(r["x"] for r in srows if r["kind"] == kind))
        models = list(dict.fromkeys(r["model"] for r in srows if r["kind"] == kind))
        hdr = [f"{x}^2" if kind == "resolution" else str(x) for x in xs]
        A(f"| {label}: model | " + " | ".join(hdr) + " | exponent |")
        A("|---|" + "---|" * len(xs) + "---|")
        for m in models:
            cells = []
            for x in xs:
                r = next((r for r in srows if r["kind"] == kind and r["model"] == m and r["x"] == x), None)
                cells.append("-" if r is None else _fmt_t(r["time_s"]))
            A(f"| {m} | " + " | ".join(cells) + f" | {fits.get((kind, m), math.nan):.2f} |")
        A("")
    for p in plots["scaling"]:
        A(f"![{p.stem}]({rel(p)})")
        A("")
    return L


def _conclusions(run: ReportRun) -> list:
    """The conclusions drawn from the numbers, and the fitting results."""
    cfg, rows, refs, fits, costs = run.cfg, run.rows, run.refs, run.fits, run.costs
    bandwidth, backends, autopos, rel = run.bandwidth, run.backends, run.autopos, run.rel
    L = []
    A = L.append
    A("## Conclusions")
    A("")
    for line in conclusions(rows, refs, autopos, costs, bandwidth, fits, cfg, backends):
        A(line)
    A("")
    for line in fit_section(rel):
        A(line)
    return L


def _files(run: ReportRun) -> list:
    """Where the raw numbers are, and how to reproduce them."""
    out_dir, rel = run.out_dir, run.rel
    L = []
    A = L.append
    A("## Files")
    A("")
    A(f"- Every measurement: [`{rel(out_dir / 'speed_vs_error.csv')}`]({rel(out_dir / 'speed_vs_error.csv')}), "
      f"references: [`{rel(out_dir / 'references.csv')}`]({rel(out_dir / 'references.csv')}), scaling: "
      f"[`{rel(out_dir / 'scaling.csv')}`]({rel(out_dir / 'scaling.csv')}).")
    A("- Reproduce: `defocus-cl bench` from the repository root (writes this file and `benchmarks/results/`); "
      "`defocus-cl bench --quick -o DIR` runs the same pipeline on tiny inputs in under a minute (CI).")
    A("")
    return L


@dataclasses.dataclass
class ReportRun:
    """What one benchmark run measured, handed to every section of :func:`write_report`."""
    doc: Path
    out_dir: Path
    cfg: object
    rows: list
    refs: list
    srows: list
    fits: dict
    costs: dict
    bandwidth: float
    plots: dict
    wall: float
    argv: str
    backends: list
    ref_backend: str
    suite: list
    chk: list
    autopos: object
    headline: list = dataclasses.field(default_factory=list)

    @property
    def disk(self) -> list:
        """The rows of the first aperture (the disk): the headline's and the thesis table's."""
        return [r for r in self.rows if r["aperture"] == self.cfg.apertures[0]]

    def rel(self, path) -> str:
        """``path`` relative to the report, with forward slashes (markdown links)."""
        return os.path.relpath(path, self.doc.parent).replace(os.sep, "/")


#: the report's sections, in order: each a function of the run that returns its markdown lines
SECTIONS = (_header, _scenes, _headline, _thesis_ordering, _claims, _pareto, _other_apertures, _sheets, _scaling,
            _conclusions, _files)


def write_report(run: ReportRun) -> list:
    """Write ``BENCHMARKS.md`` (``run.doc``) section by section; returns the headline rows."""
    lines = []
    for section in SECTIONS:
        lines += section(run)
    run.doc.write_text("\n".join(lines))
    return run.headline

#: the committed output of benchmarks/bench_fit.py (a run of its own: fits take minutes)
FIT_RESULTS = Path(__file__).resolve().parents[2] / "benchmarks" / "results" / "bench_fit.md"


def fit_section(rel, path=None):
    """BENCHMARKS.md's section on fitting the blur to a photograph (the thesis' §4.1): the
    §4.1 table of ``benchmarks/results/bench_fit.md``, copied, with its date and a link."""
    path = FIT_RESULTS if path is None else Path(path)
    L = ["## Fitting the blur to a photograph (thesis §4.1)", ""]
    if not path.exists():
        return L + ["`benchmarks/results/bench_fit.md` is missing: run `python benchmarks/bench_fit.py`.", ""]
    lines = path.read_text().splitlines()
    date = next((ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("- **date**")), "unknown")
    start = next((i for i, ln in enumerate(lines) if ln.startswith("## 1.")), None)
    if start is None:
        return L + [f"[`{rel(path)}`]({rel(path)}) has no §4.1 section: rerun `python benchmarks/bench_fit.py`.", ""]
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
    L.append(f"From [`{rel(path)}`]({rel(path)}) (`python benchmarks/bench_fit.py`, run {date}; copied here "
             "when this file is generated), which also has the area-coverage bias, image apertures against the "
             "built-in ones, their convolution cost and the time to fit two radii on each backend. "
             + lines[start][3:].strip().partition(". ")[2] + ":")
    L += lines[start + 1:end]
    if L[-1].strip():
        L.append("")
    return L


def conclusions(rows, refs, autopos, costs, bandwidth, fits, cfg, backends):
    L = []
    be = "opencl" if "opencl" in backends else backends[0]
    ap0 = cfg.apertures[0]
    mine = [a for a in autopos if a["backend"] == be and a["aperture"] == ap0]
    on = sum(a["on_front"] for a in mine)
    speed = [a["rpb_equal"]["time_s"] / a["auto"]["time_s"] for a in mine if a["rpb_equal"] is not None]
    cost = [a["auto"]["time_s"] / a["coombs"]["time_s"] for a in mine]
    gain = [a["auto"]["psnr"] - a["coombs"]["psnr"] for a in mine
            if math.isfinite(a["auto"]["psnr"]) and math.isfinite(a["coombs"]["psnr"])]
    L.append("### Where `auto` sits")
    L.append("")
    L.append(f"- On the {be} backend (disk aperture) an `auto` setting is on the time/PSNR Pareto front in {on} of "
             f"{len(mine)} scene/focus cases. Its most accurate setting costs a median {_median(cost):.1f}x the "
             f"time of `coombs` and gains a median {_median(gain):.1f} dB over it; `rpb` needs a median "
             f"{_median(speed):.1f}x `auto`'s time to match its PSNR (where any `rpb` setting does).")
    off = [a for a in mine if not a["on_front"]]
    if off:
        L.append("- Where it is off the front: " + "; ".join(
            f"{a['scene']} {a['case']}" for a in off[:12]) + (" ..." if len(off) > 12 else "")
            + ". There `coombs` is already exact (a plane in focus: `auto` runs no rays but pays its tile "
              "classification) or a cheaper `rpb`/`coombs` setting reaches the same PSNR.")
    L.append("")
    L.append("### Which model to choose")
    L.append("")
    # coombs against mcb / convolve in the edge band, case by case (measured, not assumed)
    by_case = {}
    for r in rows:
        if r["backend"] == be and r["aperture"] == ap0 and r["model"] in ("coombs", "mcb", "convolve"):
            by_case.setdefault((r["scene"], r["case"]), {})[r["model"]] = r["psnr_edge"]
    edge = {m: [c["coombs"] - c[m] for c in by_case.values() if m in c and "coombs" in c
                and math.isfinite(c["coombs"]) and math.isfinite(c[m])] for m in ("mcb", "convolve")}
    vs = "; ".join(f"than `{m}` in {sum(d > 0 for d in ds)} of {len(ds)} cases (median {_median(ds):+.1f} dB, "
                   f"least {min(ds):+.1f} dB)" for m, ds in edge.items() if ds)
    L.append("Use `coombs` (with `boundary=\"epc\"` when the frame edge matters) whenever one plane is in focus or "
             "speed decides: it matches the ray-traced truth there to the kernels' discretisation, costs a few "
             f"convolutions per layer, and in the edge band it scores better {vs}. "
             "When several defocused layers overlap (see-through occluders, HDR highlights behind an edge) use "
             "`auto`, which adds rays only on the interacting tiles and reaches `rpb`'s accuracy for a fraction "
             "of its time; `rpb` with a few thousand samples is the reference, not a production setting.")
    L.append("")
    L.append("### What limits speed")
    L.append("")
    L.append(f"The machine's memory bandwidth, measured as a single-thread copy: {bandwidth:.1f} GB/s (no flop "
             "peak is measured). Achieved rates against a simple traffic and flop model of each kernel, from "
             "the resolution scaling runs:")
    L.append("")
    L.append("| kernel | time | traffic model | flop model | achieved GB/s | achieved GFLOP/s |")
    L.append("|---|---|---|---|---|---|")
    for c in costs:
        L.append(f"| {c['kernel']} | {_fmt_t(c['time_s'])} | {c['gbytes']:.2f} GB | {c['gflops']:.2f} GFLOP | "
                 f"{c['gbs']:.1f} | {c['gflops_s']:.1f} |")
    L.append("")
    fr = fits.get(("resolution", "coombs (opencl)"), math.nan)
    frad = fits.get(("radius", "coombs (opencl)"), math.nan)
    fpeer = fits.get(("radius", "coombs by hand (cv2)"), math.nan)
    fl = fits.get(("layers", "coombs (opencl)"), math.nan)
    cc = next((c for c in costs if c["kernel"].startswith("coombs")), None)
    rate = (f"it reaches {cc['gbs']:.1f} of the measured {bandwidth:.1f} GB/s and {cc['gflops_s']:.1f} GFLOP/s "
            "of its model: the compensated (double-single) prefix sums cost several times the modelled adds, "
            "and host work (planning, float64 -> float32 conversion) runs serially beside it; "
            if cc else "")
    L.append(f"- **Convolution (`coombs`, `mcb`, `convolve`)** streams each layer through a prefix pass and a "
             f"span pass and composites it into the accumulator: a handful of float4 reads and writes per pixel "
             f"per layer, plus per kernel row two prefix reads and O(1) fractional taps, so O(r) per pixel. "
             f"{rate}time ~ pixels^{fr:.2f}; its radius exponent "
             f"{frad:.2f} (r >= {cfg.radius_fit_from:g}) shows the O(r) span cost taking over from the per-pixel "
             f"passes; time grows as layers^{fl:.2f} (below 1: per-render costs are shared and content boxes "
             f"are cropped). The `cv2.filter2D` peer switches to a DFT for "
             f"large kernels (radius exponent {fpeer:.2f}).")
    ep = {}
    for r in rows:
        if r["aperture"] == ap0 and r["model"] in ("coombs", "coombs+epc"):
            ep.setdefault(r["backend"], {}).setdefault(r["model"], []).append(r["time_s"])
    extra = "; ".join(f"{b}: {(_median(m['coombs+epc']) / _median(m['coombs']) - 1) * 100:+.0f}% median time"
                      for b, m in ep.items() if m.get("coombs") and m.get("coombs+epc"))
    L.append("- **EPC** adds one beta convolution of a one-channel image per layer and a division"
             + (f" ({extra})." if extra else "."))
    L.append("- **Ray gather (`rpb`, `auto`'s tiles)** is compute bound: per pixel, sample and layer it takes four "
             "bilinear float4 taps from layers that stay in cache per ray tile, so its time is samples x "
             "layers x pixels x ~48 flops, far from the bandwidth limit. `auto` pays that only on its ray "
             "tiles.")
    L.append("- Host side: planning (tile classification in NumPy), the float64 -> float32 conversion and upload "
             "of each layer, and the download are part of every time above; they dominate at small images "
             "(the flat left end of the resolution plot).")
    return L

