"""Speed against error: every model, every aperture, both backends, one run.

``defocus-cl bench`` (or ``python benchmarks/speed_vs_error.py``) renders a
fixed scene suite built from photographs that ship with scikit-image (no
downloads) in every focus case of the thesis, with every model, aperture and
backend, and reports for each result its time *and* its error against the
converged ray model:

* scenes: the thesis' step edges (eqs. 2.8 and 2.15), a real silhouette over
  a textured photograph, 3- and 5-layer scenes of real silhouettes, and an
  HDR scene (stars of the Hubble deep field boosted to values far above 1
  behind an occluder edge);
* focus cases: ``d_o = d_f``, ``d_f < d_o < d_b``, ``d_o = d_b``,
  ``d_o < d_f``, ``d_o > d_b`` (front plane at 1.5 m, back plane at 4 m);
* models: ``convolve`` of the flattened image (the naive baseline), ``mcb``,
  ``coombs`` with zero and EPC borders, ``rpb`` at several sample counts,
  ``auto``; plus the peer baseline a user would write by hand: Coombs' model
  composed from ``cv2.filter2D`` and NumPy, timed in the same run;
* truth: ``rpb`` with N and 2N aperture samples; every PSNR is against 2N and
  the change when the reference goes from N to 2N is reported (converged:
  < 0.1 dB);
* time: ``time.perf_counter`` around ``dc.render``, median of ``repeats``
  runs after one warm-up run (whose image is the one scored).  ``render``
  downloads its result, which waits for the device queue, so OpenCL times
  include all device work;
* scaling: time against resolution, blur radius and number of layers, with
  fitted exponents.

Outputs: ``BENCHMARKS.md`` (tables, machine, device, versions), PNG plots and
one comparison sheet per focus case under the output folder, and a CSV of
every measurement.  ``--quick`` runs the whole pipeline on tiny inputs in
well under a minute (for CI); its numbers are not benchmarks and it writes
to a temporary folder unless ``-o`` is given.

Needs the ``bench`` extra: ``pip install 'defocus_cl[bench]'``.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime
import importlib.util
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import defocus_cl as dc

__all__ = ["main", "Config", "FULL", "QUICK", "build_suite", "missing_dependencies", "INSTALL_HINT"]

REQUIRED = ("skimage", "cv2", "matplotlib", "scipy")
INSTALL_HINT = "pip install 'defocus_cl[bench]'"

FRONT_DEPTH, BACK_DEPTH = 1.5, 4.0
#: (label, slug, focus distance in metres)
CASES = [
    ("d_o = d_f", "focus_front", FRONT_DEPTH),
    ("d_f < d_o < d_b", "focus_between", 2.2),
    ("d_o = d_b", "focus_back", BACK_DEPTH),
    ("d_o < d_f", "focus_nearer", 1.0),
    ("d_o > d_b", "focus_farther", 10.0),
]
EXACT_CAP = 100.0  # dB at which "exact" (infinite PSNR) is drawn in plots


@dataclasses.dataclass(frozen=True)
class Config:
    """What one run measures (``FULL`` and ``QUICK`` below)."""

    size: int = 192
    ref_samples: int = 4096
    repeats: int = 3
    apertures: tuple = ("disk", "gaussian", "polygon:6")
    #: focus cases (indices into CASES) run for apertures other than the first
    extra_cases: tuple = (0, 1)
    rpb_samples: tuple = (("numpy", (16, 64)), ("opencl", (16, 64, 256, 1024)))
    auto_samples: tuple = (("numpy", (64,)), ("opencl", (64, 256, 1024)))
    res_sizes: tuple = (512, 1024, 2048, 4096)
    #: above this side only the OpenCL coombs/auto and the cv2 peer are timed (NumPy, rpb, mcb: <= it)
    res_numpy_max: int = 2048
    radii: tuple = (1, 2, 4, 8, 16, 32, 64, 128)
    radius_size: int = 512
    radius_fit_from: float = 8
    layer_counts: tuple = (2, 4, 8, 16)
    layers_size: int = 512
    sheet_scenes: tuple = ("step_2_15", "silhouette")
    quick: bool = False

    def samples_for(self, table, backend):
        return dict(getattr(self, table)).get(backend, ())


FULL = Config()
QUICK = Config(size=48, ref_samples=256, repeats=1, rpb_samples=(("numpy", (4, 16)), ("opencl", (4, 16))),
               auto_samples=(("numpy", (16,)), ("opencl", (16,))), res_sizes=(32, 64, 96), res_numpy_max=64,
               radii=(1, 2, 4), radius_size=48, radius_fit_from=1, layer_counts=(2, 3), layers_size=48,
               quick=True)


def missing_dependencies() -> list[str]:
    """Modules of the ``bench`` extra that are not installed."""
    return [m for m in REQUIRED if importlib.util.find_spec(m) is None]


# ---------------------------------------------------------------------------
# the scene suite (photographs shipped inside scikit-image)
# ---------------------------------------------------------------------------
def srgb_to_linear(img) -> np.ndarray:
    x = np.asarray(img, np.float64)
    if x.dtype != np.float64 or x.max() > 1.0:
        x = x / 255.0
    x = np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)
    if x.ndim == 2:
        x = np.repeat(x[..., None], 3, axis=2)
    return x[..., :3]


def _resize(img, shape):
    """Area-average when shrinking, bilinear when enlarging (OpenCV: fast at 4096^2)."""
    import cv2
    img = np.asarray(img, np.float32)
    down = shape[0] < img.shape[0] or shape[1] < img.shape[1]
    out = cv2.resize(img, (int(shape[1]), int(shape[0])), interpolation=cv2.INTER_AREA if down else cv2.INTER_LINEAR)
    return out.reshape(tuple(shape) + img.shape[2:]).astype(np.float64)


def _square(img, n):
    """Centre-crop to a square and resize to n x n."""
    h, w = img.shape[:2]
    s = min(h, w)
    y0, x0 = (h - s) // 2, (w - s) // 2
    return _resize(img[y0:y0 + s, x0:x0 + s], (n, n))


def _placed(mask, n, scale, cy, cx):
    """Resize a silhouette (bool/float, 1 = inside) to ``scale * n`` on its long side and
    paste it centred at (cy, cx) (fractions of n) into an n x n alpha map (antialiased)."""
    m = np.asarray(mask, np.float64)
    h, w = m.shape
    long = max(1, int(round(scale * n)))
    hh, ww = max(1, round(long * h / max(h, w))), max(1, round(long * w / max(h, w)))
    small = np.clip(_resize(m, (hh, ww)), 0.0, 1.0)
    out = np.zeros((n, n))
    y0, x0 = int(round(cy * n - hh / 2)), int(round(cx * n - ww / 2))
    ys, xs = slice(max(y0, 0), min(y0 + hh, n)), slice(max(x0, 0), min(x0 + ww, n))
    out[ys, xs] = small[ys.start - y0:ys.stop - y0, xs.start - x0:xs.stop - x0]
    return out


def _rgba(colour, alpha=None):
    colour = np.asarray(colour, np.float64)
    if alpha is None:
        alpha = np.ones(colour.shape[:2])
    return np.concatenate([colour * alpha[..., None], alpha[..., None]], axis=2)


def _silhouettes():
    from skimage import data, filters
    horse = ~data.horse()                           # True on the horse
    coins = data.coins()
    coins = coins > filters.threshold_otsu(coins)
    camera = data.camera() < 40                     # the cameraman's coat, hair and tripod
    text = data.text() < 100                        # the letters
    return {"horse": horse, "coins": coins, "cameraman": camera, "text": text}


def _textures(n):
    from skimage import data
    return {"chelsea": _square(srgb_to_linear(data.chelsea()), n),
            "coffee": _square(srgb_to_linear(data.coffee()), n),
            "astronaut": _square(srgb_to_linear(data.astronaut()), n),
            "rocket": _square(srgb_to_linear(data.rocket()), n),
            "brick": _square(srgb_to_linear(data.brick()), n),
            "coins": _square(srgb_to_linear(data.coins()), n),
            "colorwheel": _square(srgb_to_linear(data.colorwheel()), n),
            "hubble": _square(srgb_to_linear(data.hubble_deep_field()), n)}


@dataclasses.dataclass
class SceneSpec:
    name: str
    title: str
    description: str
    layers: list          # premultiplied RGBA, front to back
    depths: list          # metres, front to back
    profile_row: int

    def scene(self, camera):
        return dc.Scene([dc.Layer(l, depth=d, name=f"{self.name}{k}")
                         for k, (l, d) in enumerate(zip(self.layers, self.depths))], camera=camera)


def build_suite(n: int) -> list[SceneSpec]:
    """The fixed scene suite at n x n pixels (front plane at 1.5 m, back plane at 4 m)."""
    sil = _silhouettes()
    tex = _textures(n)
    half = np.zeros((n, n))
    half[:, : n // 2] = 1.0                          # x <= 0 of eq. 2.8: the left half
    grey = lambda v: np.full((n, n, 3), float(v))  # noqa: E731
    suite = []
    # thesis eq. 2.8: o_f = 0.75 for x <= 0 (else transparent), o_b = 0.25
    suite.append(SceneSpec("step_2_8", "step edge (eq. 2.8)",
                           "o_f = 0.75 on the left half, transparent on the right; o_b = 0.25 everywhere",
                           [_rgba(grey(0.75), half), _rgba(grey(0.25))], [FRONT_DEPTH, BACK_DEPTH], n // 2))
    # thesis eq. 2.15: o_b = 1 behind the occluder, 0.25 elsewhere
    bg = grey(0.25)
    bg[:, : n // 2] = 1.0
    suite.append(SceneSpec("step_2_15", "step edge, bright occluded background (eq. 2.15)",
                           "o_f as eq. 2.8; o_b = 1 on the (occluded) left half, 0.25 on the right",
                           [_rgba(grey(0.75), half), _rgba(bg)], [FRONT_DEPTH, BACK_DEPTH], n // 2))
    horse = _placed(sil["horse"], n, 0.9, 0.5, 0.5)
    suite.append(SceneSpec("silhouette", "real silhouette over a photograph",
                           "`horse()` silhouette filled with `chelsea()` (fur) over `coffee()`",
                           [_rgba(tex["chelsea"], horse), _rgba(tex["coffee"])], [FRONT_DEPTH, BACK_DEPTH],
                           int(0.45 * n)))
    cam_a = _placed(sil["cameraman"], n, 0.8, 0.45, 0.3)
    horse3 = _placed(sil["horse"], n, 0.6, 0.6, 0.62)
    suite.append(SceneSpec("layers3", "3 layers",
                           "cameraman silhouette (`camera()` < 40) filled with `brick()` at 1.5 m, horse "
                           "filled with `chelsea()` at 2.4 m, `coffee()` at 4 m",
                           [_rgba(tex["brick"], cam_a), _rgba(tex["chelsea"], horse3), _rgba(tex["coffee"])],
                           [FRONT_DEPTH, 2.4, BACK_DEPTH], int(0.55 * n)))
    text_a = _placed(sil["text"], n, 1.0, 0.82, 0.5)
    coins_a = _placed(sil["coins"], n, 0.55, 0.3, 0.72)
    horse5 = _placed(sil["horse"], n, 0.55, 0.55, 0.4)
    cam5 = _placed(sil["cameraman"], n, 0.7, 0.4, 0.75)
    suite.append(SceneSpec("layers5", "5 layers",
                           "text (`text()` < 100) filled with `colorwheel()` at 1.5 m, coins (Otsu) at 1.9 m, "
                           "horse/`chelsea()` at 2.4 m, cameraman/`rocket()` at 3.0 m, `astronaut()` at 4 m",
                           [_rgba(tex["colorwheel"], text_a), _rgba(tex["coins"], coins_a),
                            _rgba(tex["chelsea"], horse5), _rgba(tex["rocket"], cam5), _rgba(tex["astronaut"])],
                           [FRONT_DEPTH, 1.9, 2.4, 3.0, BACK_DEPTH], int(0.5 * n)))
    # HDR: Hubble deep field with its bright sources boosted up to 100x, behind an occluder edge
    hub = tex["hubble"]
    lum = hub @ np.array([0.2126, 0.7152, 0.0722])
    gain = 1.0 + 99.0 * np.clip((lum - 0.05) / 0.3, 0.0, 1.0)
    occl = np.zeros((n, n))
    occl[:, : int(0.55 * n)] = 1.0
    star_row = int(np.argmax((lum * gain)[:, int(0.45 * n):int(0.65 * n)].max(axis=1)))
    suite.append(SceneSpec("hdr", "HDR points behind an occluder edge",
                           "`hubble_deep_field()` with its bright sources boosted (x1 to x100, peaks "
                           f"{float((hub * gain[..., None]).max()):.0f}) at 4 m behind an opaque `brick()` "
                           "half-plane at 1.5 m",
                           [_rgba(tex["brick"], occl), _rgba(hub * gain[..., None])], [FRONT_DEPTH, BACK_DEPTH],
                           star_row))
    return suite


def camera_for(n, focus):
    return dc.ThinLens.from_sensor_width(focal_length=0.05, f_number=2.8, focus_distance=focus,
                                         sensor_width=0.0054, image_width=n)


# ---------------------------------------------------------------------------
# measuring
# ---------------------------------------------------------------------------
def timed(fn, repeats):
    """``(first result, median time of `repeats` runs after it, time of the first run)``."""
    t0 = time.perf_counter()
    out = fn()
    first = time.perf_counter() - t0
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return out, (statistics.median(ts) if ts else first), first


def peer_coombs(scene, aperture="disk", boundary="zero"):
    """Coombs' model composed by hand from ``cv2.filter2D`` and NumPy (float32), as a user would.

    Same math as ``dc.render(model="coombs")``: ``C <- h_k * P_k + (1 - h_k * A_k) C``, back to
    front, zero padding; ``cv2.filter2D`` correlates, which is the gather form of the kernel.
    """
    import cv2
    ap = dc.get_aperture(aperture)
    C = None
    for lay, c in zip(reversed(scene.layers), reversed(scene.cocs)):
        P = np.ascontiguousarray(lay.rgba, dtype=np.float32)
        if c != 0:
            k = ap.footprint(c).weights.astype(np.float32)
            P = cv2.filter2D(P, -1, k, borderType=cv2.BORDER_CONSTANT)
        C = P if C is None else P + (1.0 - P[..., 3:4]) * C
    return C


def psnr_of(d):
    if d.size == 0:
        return math.nan
    mse = float(np.mean(d * d))
    return math.inf if mse == 0 else 10.0 * math.log10(1.0 / mse)


def masks(scene, aperture):
    """Interior (the frame band of the largest reach + 1 px left out) and edge band
    (interior pixels within that reach of any occluder's alpha edge)."""
    from scipy import ndimage
    ap = dc.get_aperture(aperture)
    H, W = scene.shape
    reach = int(math.ceil(max(abs(c) for c in scene.cocs) * ap.support)) + 1
    interior = np.zeros((H, W), bool)
    if 2 * reach < min(H, W):
        interior[reach:H - reach, reach:W - reach] = True
    edge = np.zeros((H, W), bool)
    for lay in scene.layers[:-1]:
        a = lay.rgba[..., 3]
        edge |= ndimage.maximum_filter(a, 3, mode="nearest") != ndimage.minimum_filter(a, 3, mode="nearest")
    if edge.any():
        band = ndimage.distance_transform_edt(~edge) <= reach
    else:
        band = np.zeros_like(edge)
    return interior, band & interior, reach


def metrics(out, ref, interior, band):
    d = np.asarray(out, np.float64)[..., :3] - np.asarray(ref, np.float64)[..., :3]
    di = d[interior]
    return dict(psnr=psnr_of(di), psnr_edge=psnr_of(d[band]),
                maxerr=float(np.abs(di).max()) if di.size else math.nan)


def model_list(cfg: Config, backend: str, reduced=False):
    """``(label, family, samples, render kwargs)`` per model setting on ``backend``
    (``reduced``: the NumPy backend with the other apertures runs the ray model at its fewest samples only)."""
    out = [("convolve", "convolve", 0, dict(model="convolve")),
           ("mcb", "mcb", 0, dict(model="mcb")),
           ("coombs", "coombs", 0, dict(model="coombs")),
           ("coombs+epc", "coombs+epc", 0, dict(model="coombs", boundary="epc"))]
    rs, aus = cfg.samples_for("rpb_samples", backend), cfg.samples_for("auto_samples", backend)
    if reduced:
        rs, aus = rs[:1], ()
    out += [(f"rpb {s}", "rpb", s, dict(model="rpb", samples=s)) for s in rs]
    out += [(f"auto {s}", "auto", s, dict(model="auto", samples=s)) for s in aus]
    return out


def _log(msg):
    print(msg, flush=True)


#: the truth's sample spiral is turned by this angle (radians) against the models' spirals, so
#: its residual sampling error is independent of theirs (sharing the spiral correlates them)
REFERENCE_SAMPLE_ROTATION = 1.0


def reference_aperture(name):
    """The aperture ``name`` with the truth's own (turned) sample spiral; same footprint."""
    ap = dc.get_aperture(name)
    if isinstance(ap, dc.Polygon):
        return dc.Polygon(ap.blades, ap.rotation, sample_rotation=REFERENCE_SAMPLE_ROTATION)
    return type(ap)(sample_rotation=REFERENCE_SAMPLE_ROTATION)


def run_suite(cfg: Config, backends, ref_backend, log=_log):
    """Every scene x focus case x aperture x backend x model. Returns (rows, refs, sheets)."""
    suite = build_suite(cfg.size)
    rows, refs, sheets = [], [], {}
    N, N2 = cfg.ref_samples, 2 * cfg.ref_samples
    for ai, aperture in enumerate(cfg.apertures):
        cases = list(range(len(CASES))) if ai == 0 else list(cfg.extra_cases)
        for spec in suite:
            for ci in cases:
                label, slug, d_o = CASES[ci]
                sc = spec.scene(camera_for(cfg.size, d_o))
                interior, band, reach = masks(sc, aperture)
                t0 = time.perf_counter()
                ref = dc.render(sc, model="rpb", aperture=reference_aperture(aperture), samples=N,
                                backend=ref_backend)
                t_ref = time.perf_counter() - t0
                t0 = time.perf_counter()
                ref2 = dc.render(sc, model="rpb", aperture=reference_aperture(aperture), samples=N2,
                                 backend=ref_backend)
                t_ref2 = time.perf_counter() - t0
                auto_plan = dc.plan(sc, model="auto", aperture=aperture)
                counts = auto_plan.model_counts
                ntiles = sum(counts.values())
                key = dict(scene=spec.name, case=label, aperture=aperture, layers=len(sc.layers),
                           cocs=" ".join(f"{c:+.2f}" for c in sc.cocs))
                refs.append(dict(key, N=N, N2=N2, self_psnr=metrics(ref, ref2, interior, band)["psnr"],
                                 self_psnr_edge=metrics(ref, ref2, interior, band)["psnr_edge"],
                                 t_ref=t_ref, t_ref2=t_ref2, ref_backend=ref_backend,
                                 auto_rpb_tiles=counts.get("rpb", 0), auto_tiles=ntiles,
                                 edge_px=int(band.sum()), interior_px=int(interior.sum())))
                outputs = {}
                for be in backends:
                    entries = list(model_list(cfg, be, reduced=(ai > 0 and be == "numpy")))
                    for name, family, s, kw in entries:
                        out, t, first = timed(lambda: dc.render(sc, aperture=aperture, backend=be, **kw),
                                              cfg.repeats)
                        outputs[(be, name)] = out
                        rows.append(_row(key, be, name, family, s, t, first, out, ref, ref2, interior, band))
                # the peer baseline: Coombs' model by hand from cv2.filter2D + NumPy, same data, same run
                out, t, first = timed(lambda: peer_coombs(sc, aperture), cfg.repeats)
                outputs[("cv2", "coombs by hand")] = out
                rows.append(_row(key, "cv2+numpy", "coombs by hand (cv2)", "peer", 0, t, first, out, ref, ref2,
                                 interior, band))
                # backend agreement on identical work
                agree = [metrics(outputs[("opencl", n)], outputs[("numpy", n)], interior, band)["psnr"]
                         for (b, n) in outputs if b == "numpy" and ("opencl", n) in outputs]
                refs[-1]["backend_agreement_psnr"] = min(agree) if agree else math.nan
                if ai == 0 and spec.name in cfg.sheet_scenes:
                    best = "opencl" if "opencl" in backends else backends[0]
                    panels = [("in focus", sc.composite())]
                    for n in ("convolve", "mcb", "coombs", "coombs+epc"):
                        panels.append((n, outputs[(best, n)]))
                    autos = [n for (b, n) in outputs if b == best and n.startswith("auto")]
                    rpbs = [n for (b, n) in outputs if b == best and n.startswith("rpb")]
                    panels.append((autos[-1], outputs[(best, autos[-1])]))
                    panels.append((rpbs[1] if len(rpbs) > 1 else rpbs[0], outputs[(best, rpbs[1] if len(rpbs) > 1 else rpbs[0])]))
                    panels.append((f"truth: rpb {N2}", ref2))
                    sheets.setdefault(slug, []).append((spec, label, sc, panels))
                r = [x for x in rows if x["scene"] == spec.name and x["case"] == label and x["aperture"] == aperture]
                summary = "  ".join(f"{x['model']}={_fmt_db(x['psnr'])}" for x in r if x["backend"] == "opencl")
                log(f"[{aperture:>9}] {spec.name:<10} {label:<16} cocs {key['cocs']:<34} ref N/2N "
                    f"{_fmt_db(refs[-1]['self_psnr'])} dB ({t_ref:.1f}+{t_ref2:.1f} s)  {summary}")
    return rows, refs, sheets, suite


def _row(key, be, name, family, s, t, first, out, ref, ref2, interior, band):
    m1 = metrics(out, ref, interior, band)
    m2 = metrics(out, ref2, interior, band)
    drift = abs(m2["psnr"] - m1["psnr"]) if (math.isfinite(m1["psnr"]) and math.isfinite(m2["psnr"])) else 0.0
    return dict(key, backend=be, model=name, family=family, samples=s, time_s=t, first_s=first,
                psnr=m2["psnr"], psnr_edge=m2["psnr_edge"], maxerr=m2["maxerr"], drift=drift)


# ---------------------------------------------------------------------------
# scaling
# ---------------------------------------------------------------------------
def _two_layer(n, c_front, c_back):
    from skimage import data
    horse = _placed(~data.horse(), n, 0.9, 0.5, 0.5)
    fg = _rgba(_square(srgb_to_linear(data.chelsea()), n), horse)
    bg = _rgba(_square(srgb_to_linear(data.coffee()), n))
    return dc.Scene([dc.Layer(fg, coc=c_front), dc.Layer(bg, coc=c_back)])


def _many_layers(n, count, spread=6.0):
    sil = list(_silhouettes().values())
    tex = list(_textures(n).values())
    cocs = np.linspace(-spread, spread, count)
    cocs = [c if c != 0 else 0.5 for c in cocs]
    layers = []
    for k in range(count - 1):
        cy, cx = 0.2 + 0.6 * ((k * 0.618) % 1.0), 0.2 + 0.6 * ((k * 0.382 + 0.3) % 1.0)
        a = _placed(sil[k % len(sil)], n, 0.45, cy, cx)
        layers.append(dc.Layer(_rgba(tex[k % len(tex)], a), coc=float(cocs[k])))
    layers.append(dc.Layer(_rgba(tex[1]), coc=float(cocs[-1])))
    return dc.Scene(layers)


def _scale_models(cfg, backends, *, numpy_ok=True, rpb_samples=16, auto_samples=64, apertures=("disk",),
                  default_samples=False, big=False):
    if big:  # the largest images: few models, OpenCL and the peer only
        return [("coombs (opencl)", "opencl", dict(model="coombs")),
                (f"auto {auto_samples} (opencl)", "opencl", dict(model="auto", samples=auto_samples)),
                ("coombs by hand (cv2)", "peer", None)][0 if "opencl" in backends else 2:]
    out = []
    for ap in apertures:
        tag = "" if ap == "disk" else f" [{ap}]"
        if "opencl" in backends:
            out.append((f"coombs{tag} (opencl)", "opencl", dict(model="coombs", aperture=ap)))
            if ap == "disk":
                out.append(("mcb (opencl)", "opencl", dict(model="mcb")))
                s = None if default_samples else rpb_samples
                out.append((f"rpb {'default' if s is None else s} (opencl)", "opencl", dict(model="rpb", samples=s)))
                s = None if default_samples else auto_samples
                out.append((f"auto {'default' if s is None else s} (opencl)", "opencl", dict(model="auto", samples=s)))
        if ap == "disk" and numpy_ok and "numpy" in backends:
            out.append(("coombs (numpy)", "numpy", dict(model="coombs")))
        if ap == "disk":
            out.append(("coombs by hand (cv2)", "peer", None))
    return out


def run_scaling(cfg: Config, backends, log=_log):
    rows = []

    def measure(kind, x, sc, models):
        for name, be, kw in models:
            if kw is None:
                _, t, first = timed(lambda: peer_coombs(sc), cfg.repeats)
            else:
                _, t, first = timed(lambda: dc.render(sc, backend=be, **kw), cfg.repeats)
            rows.append(dict(kind=kind, x=x, model=name, time_s=t, first_s=first,
                             pixels=sc.shape[0] * sc.shape[1], layers=len(sc.layers),
                             radius=max(abs(c) for c in sc.cocs)))
            log(f"  scaling {kind:<10} {x:>6} {name:<28} {t * 1e3:10.1f} ms")

    for n in cfg.res_sizes:
        sc = _two_layer(n, -4.0, 8.0)
        measure("resolution", n, sc, _scale_models(cfg, backends, big=n > cfg.res_numpy_max))
        del sc
    for r in cfg.radii:
        sc = _two_layer(cfg.radius_size, -float(r), float(r))
        measure("radius", r, sc, _scale_models(cfg, backends, apertures=("disk", "gaussian", "polygon:6"),
                                               default_samples=True))
    for k in cfg.layer_counts:
        sc = _many_layers(cfg.layers_size, k)
        measure("layers", k, sc, _scale_models(cfg, backends, rpb_samples=64))
    return rows


def fit_exponent(xs, ts):
    xs, ts = np.asarray(xs, float), np.asarray(ts, float)
    ok = (xs > 0) & (ts > 0)
    if ok.sum() < 2:
        return math.nan
    return float(np.polyfit(np.log(xs[ok]), np.log(ts[ok]), 1)[0])


def scaling_fits(cfg, srows):
    fits = {}
    for kind in ("resolution", "radius", "layers"):
        for model in dict.fromkeys(r["model"] for r in srows if r["kind"] == kind):
            pts = [r for r in srows if r["kind"] == kind and r["model"] == model]
            if kind == "resolution":
                xs = [r["pixels"] for r in pts]
            elif kind == "radius":
                pts = [r for r in pts if r["x"] >= cfg.radius_fit_from]
                xs = [r["x"] for r in pts]
            else:
                xs = [r["x"] for r in pts]
            fits[(kind, model)] = fit_exponent(xs, [r["time_s"] for r in pts])
    return fits


# ---------------------------------------------------------------------------
# machine limits
# ---------------------------------------------------------------------------
def copy_bandwidth(nbytes=256 * 2**20):
    """Measured single-thread NumPy copy bandwidth (read + write) in GB/s."""
    a = np.ones(nbytes // 4, np.float32)
    b = np.empty_like(a)
    np.copyto(b, a)
    ts = []
    for _ in range(5):
        t0 = time.perf_counter()
        np.copyto(b, a)
        ts.append(time.perf_counter() - t0)
    return 2 * a.nbytes / min(ts) / 1e9


def kernel_costs(cfg, srows, bandwidth):
    """Achieved rates of the largest resolution points against a simple traffic/flop model."""
    out = []
    big = max(cfg.res_sizes)
    ap = dc.get_aperture("disk")
    pts = {r["model"]: r for r in srows if r["kind"] == "resolution" and r["x"] == big}
    px = big * big
    # coombs: per layer upload (16 B) + prefix layout (read 16, write 32: double-single hi/lo) +
    # spans (read 32, write 16) + composite (read 32, write 16); download 16 B per pixel
    fp_f, fp_b = ap.footprint(-4.0), ap.footprint(8.0)
    bytes_coombs = px * (2 * (16 + 48 + 48 + 48) + 16)
    flops_conv = sum(4 * 2 * (2 * len(fp.rows) * 2 + fp.n_fractional_taps) for fp in (fp_f, fp_b)) * px
    if "coombs (opencl)" in pts:
        t = pts["coombs (opencl)"]["time_s"]
        out.append(dict(kernel=f"coombs (2 layers, r 4 and 8, spans, {big}^2)", pixels=px, time_s=t,
                        gbytes=bytes_coombs / 1e9, gflops=flops_conv / 1e9,
                        gbs=bytes_coombs / t / 1e9, gflops_s=flops_conv / t / 1e9))
    for name in ("rpb",):
        cand = [r for r in srows if r["kind"] == "resolution" and r["model"].startswith(name) and "opencl" in r["model"]]
        if not cand:
            continue
        r = max(cand, key=lambda r: r["x"])
        px = r["pixels"]
        s = int(r["model"].split()[1])
        if name == "rpb":
            # per pixel, sample and layer: 4 bilinear float4 taps (4 x 8 flops) + weights and
            # transmittance (~16 flops); the layers (2 x 16 B/px) stay in cache per tile
            fl = px * s * 2 * 48
            by = px * (2 * 16 * 2 + 16)
            out.append(dict(kernel=f"rpb gather ({s} samples, 2 layers, {r['x']}^2)", pixels=px, time_s=r["time_s"],
                            gbytes=by / 1e9, gflops=fl / 1e9, gbs=by / r["time_s"] / 1e9,
                            gflops_s=fl / r["time_s"] / 1e9))
    return out


# ---------------------------------------------------------------------------
# outputs
# ---------------------------------------------------------------------------
def _fmt_db(p):
    if p is None or (isinstance(p, float) and math.isnan(p)):
        return "-"
    return "exact" if math.isinf(p) else f"{p:.1f}"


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
    from . import _sheet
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
    out = {"python": platform.python_version(), "numpy": np.__version__, "defocus_cl": dc.__version__}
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
                        f"{_fmt_db(mcb['psnr_edge'])} < {_fmt_db(coombs['psnr_edge'])}",
                        mcb["psnr_edge"] < coombs["psnr_edge"]))
        if mcb and best_rpb:
            out.append((f"MCB worse than {best_rpb['model']} near edges", scene, case, ap,
                        f"{_fmt_db(mcb['psnr_edge'])} < {_fmt_db(best_rpb['psnr_edge'])}",
                        mcb["psnr_edge"] < best_rpb["psnr_edge"]))
        in_focus = nl == 2 and case in ("d_o = d_f", "d_o = d_b")
        if coombs and in_focus and scene != "hdr":
            out.append(("coombs = rpb with a plane in focus, 2 layers (PSNR >= 60 dB)", scene, case, ap,
                        _fmt_db(coombs["psnr"]), coombs["psnr"] >= 60))
        r256 = get(rs, be, "rpb 256") or (rpbs[len(rpbs) // 2] if rpbs else None)
        if coombs and in_focus and r256 and ap == "disk":
            out.append((f"coombs at least as accurate as {r256['model']} with a plane in focus, 2 layers "
                        "(within 1 dB, HDR included; disk)", scene, case, ap,
                        f"{_fmt_db(coombs['psnr'])} vs {_fmt_db(r256['psnr'])}",
                        coombs["psnr"] >= min(r256["psnr"], EXACT_CAP) - 1))
        conv = get(rs, be, "convolve")
        if coombs and mcb and conv and not in_focus and case not in ("d_o = d_f", "d_o = d_b"):
            out.append(("both planes defocused: coombs at least as good as mcb and convolve (interior PSNR)",
                        scene, case, ap, f"{_fmt_db(coombs['psnr'])} vs {_fmt_db(mcb['psnr'])}, "
                        f"{_fmt_db(conv['psnr'])}", coombs["psnr"] >= max(mcb["psnr"], conv["psnr"]) - 0.05))
    # convergence: doubling N moves every PSNR that is not limited by the reference itself
    for ref in refs:
        rs = by[(ref["scene"], ref["case"], ref["aperture"])]
        # a PSNR within ~20 dB of the truth's own N-vs-2N agreement measures the truth's noise as much as
        # the model's error (10 dB below it, the truth still adds 10 % to the MSE: ~0.4 dB)
        limited = [x for x in rs if x["psnr"] < ref["self_psnr"] - 20]
        d = max((x["drift"] for x in limited), default=0.0)
        out.append(("reference converged: doubling its samples moves every PSNR >= 20 dB below its own N-vs-2N "
                    "agreement by < 0.1 dB", ref["scene"], ref["case"],
                    ref["aperture"], f"{d:.3f} dB (N vs 2N: {_fmt_db(ref['self_psnr'])} dB)", d < 0.1))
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


def write_report(doc, out_dir, cfg, rows, refs, srows, fits, costs, bandwidth, plots, sheets, wall, argv,
                 backends, ref_backend, suite, chk, autopos):
    rel = lambda p: os.path.relpath(p, doc.parent).replace(os.sep, "/")  # noqa: E731
    v = versions()
    head, dirty = git_state()
    be_desc = {}
    for b in backends:
        try:
            be_desc[b] = dc.get_backend(b).describe()
        except Exception as exc:  # noqa: BLE001
            be_desc[b] = f"unavailable ({exc})"
    L = []
    A = L.append
    A("# Speed against error" + (" (QUICK MODE: tiny inputs, numbers are not benchmarks)" if cfg.quick else ""))
    A("")
    A(f"Generated by one run of `{argv}` (`defocus_cl/bench.py`; `benchmarks/speed_vs_error.py` is the "
      f"same) on {datetime.date.today().isoformat()} in {wall / 60:.1f} min; commit `{head or 'unknown'}`"
      + (f" with uncommitted changes to {', '.join(f'`{d}`' for d in dirty)}" if dirty else "") + ".")
    A("")
    A(f"- Machine: {cpu_name()}, {os.cpu_count()} cores, {platform.system()} {platform.release()}; measured "
      f"single-thread copy bandwidth {bandwidth:.1f} GB/s (read + write).")
    for b in backends:
        A(f"- Backend `{b}`: {be_desc[b]}.")
    A("- Versions: " + ", ".join(f"{k} {val}" for k, val in v.items()) + ".")
    A(f"- Timing: `time.perf_counter` around one `dc.render` call, median of {cfg.repeats} runs after one "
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

    disk = [r for r in rows if r["aperture"] == cfg.apertures[0]]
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
        line = (f"| {model} | {be} | {_fmt_t(t)} | {_fmt_db(_median(ps))} ({_fmt_db(min(ps))}) | "
                f"{_fmt_db(_median(pe))} ({_fmt_db(min(pe))}) | {_median([r['maxerr'] for r in rs]):.3g} |")
        A(line)
        headline.append(line)
    A("")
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
            cells.append("-" if x is None else f"{_fmt_db(x['psnr'])} ({_fmt_db(x['psnr_edge'])})")
        A(f"| {ref['scene']} | {ref['case']} | {ref['cocs']} | " + " | ".join(cells)
          + f" | {_fmt_db(ref['self_psnr'])} | {_fmt_db(ref.get('backend_agreement_psnr', math.nan))} | "
          f"{ref['auto_rpb_tiles']}/{ref['auto_tiles']} |")
    A("")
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
    A("## Time against PSNR (Pareto fronts)")
    A("")
    for p in plots["pareto"]:
        A(f"![{p.stem}]({rel(p)})")
        A("")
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
              f"{_fmt_db(_median(ps))} ({_fmt_db(min(ps))}) | {_fmt_db(_median(pe))} ({_fmt_db(min(pe))}) |")
    A("")
    A("## Comparison sheets (one per focus case)")
    A("")
    A("Images and the luminance of one row (yellow line), OpenCL backend, disk aperture; the truth (rpb 2N) "
      "is dashed in every profile — the thesis' Figs. 4.2–4.6.")
    A("")
    for p in plots["sheets"]:
        A(f"![{p.stem}]({rel(p)})")
        A("")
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
    A("## Conclusions")
    A("")
    for line in conclusions(rows, refs, autopos, costs, bandwidth, fits, cfg, backends):
        A(line)
    A("")
    A("## Files")
    A("")
    A(f"- Every measurement: [`{rel(out_dir / 'speed_vs_error.csv')}`]({rel(out_dir / 'speed_vs_error.csv')}), "
      f"references: [`{rel(out_dir / 'references.csv')}`]({rel(out_dir / 'references.csv')}), scaling: "
      f"[`{rel(out_dir / 'scaling.csv')}`]({rel(out_dir / 'scaling.csv')}).")
    A("- Reproduce: `defocus-cl bench` from the repository root (writes this file and `benchmarks/results/`); "
      "`defocus-cl bench --quick -o DIR` runs the same pipeline on tiny inputs in under a minute (CI).")
    A("")
    doc.write_text("\n".join(L))
    return headline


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


# ---------------------------------------------------------------------------
# main
# ---------------------------------------------------------------------------
def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="defocus-cl bench", description=__doc__.split("\n")[0])
    add_arguments(p)
    return p.parse_args(argv)


def add_arguments(p):
    p.add_argument("--quick", action="store_true",
                   help="tiny inputs, one timed run each (CI; < 1 min); writes to a temporary folder unless -o")
    p.add_argument("-o", "--output-dir", type=Path, default=None,
                   help="plots, sheets and CSVs (default: benchmarks/results; --quick: a new temporary folder)")
    p.add_argument("--doc", type=Path, default=None,
                   help="the report (default: BENCHMARKS.md; with -o or --quick: OUTPUT_DIR/BENCHMARKS.md)")
    p.add_argument("--size", type=int, default=None, help="scene suite size in pixels (default 192; quick 48)")
    p.add_argument("--ref-samples", type=int, default=None, help="truth: rpb with N and 2N samples (default 4096)")
    p.add_argument("--repeats", type=int, default=None, help="timed runs after the warm-up (default 3)")
    p.add_argument("--backends", default=None, help="comma-separated subset of numpy,opencl (default: both)")
    p.add_argument("--no-scaling", action="store_true", help="skip the scaling runs")
    return p


def command_line(args) -> str:
    """The options of this run, as one would type them."""
    parts = ["defocus-cl bench"]
    if args.quick:
        parts.append("--quick")
    for flag, name in (("-o", "output_dir"), ("--doc", "doc"), ("--size", "size"), ("--ref-samples", "ref_samples"),
                       ("--repeats", "repeats"), ("--backends", "backends")):
        v = getattr(args, name, None)
        if v is not None:
            parts.append(f"{flag} {v}")
    if args.no_scaling:
        parts.append("--no-scaling")
    return " ".join(parts)


def main(argv=None) -> int:
    return run(parse_args(argv))


def run(args) -> int:
    """Run the benchmark for parsed arguments (:func:`add_arguments`)."""
    missing = missing_dependencies()
    if missing:
        raise RuntimeError(f"the benchmark needs {', '.join(missing)}: {INSTALL_HINT}")
    import matplotlib
    matplotlib.use("Agg")
    cfg = QUICK if args.quick else FULL
    over = {k: v for k, v in (("size", args.size), ("ref_samples", args.ref_samples),
                              ("repeats", args.repeats)) if v is not None}
    if over:
        cfg = dataclasses.replace(cfg, **over)
    if args.output_dir is not None:
        out_dir = args.output_dir
    elif args.quick:
        out_dir = Path(tempfile.mkdtemp(prefix="defocus_bench_quick_"))
    else:
        out_dir = Path("benchmarks") / "results"
    if args.doc is not None:
        doc = args.doc
    elif args.quick or args.output_dir is not None:
        doc = out_dir / "BENCHMARKS.md"
    else:
        doc = Path("BENCHMARKS.md")
    out_dir.mkdir(parents=True, exist_ok=True)
    doc.parent.mkdir(parents=True, exist_ok=True)
    avail = dc.available_backends()
    want = ["numpy", "opencl"] if args.backends is None else [b.strip() for b in args.backends.split(",") if b.strip()]
    for b in want:
        if b not in ("numpy", "opencl"):
            raise ValueError(f"--backends: unknown backend {b!r}; choose from numpy, opencl")
    backends = [b for b in want if b in avail]
    if not backends:
        raise RuntimeError(f"none of the backends {want} is available (available: {avail})")
    if len(backends) < len(want):
        _log(f"bench: backend(s) {sorted(set(want) - set(backends))} unavailable; measuring {backends}")
    ref_backend = "opencl" if "opencl" in backends else "numpy"

    t_start = time.perf_counter()
    _log(f"bench: {'QUICK ' if cfg.quick else ''}suite {cfg.size}^2, truth rpb {cfg.ref_samples}/"
         f"{2 * cfg.ref_samples} on {ref_backend}, backends {backends}, output {out_dir}")
    rows, refs, sheets, suite = run_suite(cfg, backends, ref_backend)
    srows = [] if args.no_scaling else run_scaling(cfg, backends)
    fits = scaling_fits(cfg, srows)
    bandwidth = copy_bandwidth(16 * 2**20 if cfg.quick else 256 * 2**20)
    costs = kernel_costs(cfg, srows, bandwidth) if srows else []

    write_csv(out_dir / "speed_vs_error.csv", rows)
    write_csv(out_dir / "references.csv", refs)
    write_csv(out_dir / "scaling.csv", srows)
    plots = {"pareto": plot_pareto(out_dir, rows, suite, cfg.apertures[0]), "sheets": write_sheets(out_dir, sheets),
             "scaling": []}
    if srows:
        plots["scaling"] = [
            plot_scaling(out_dir, srows, fits, "resolution", "image side (px)", "scaling_resolution.png"),
            plot_scaling(out_dir, srows, fits, "radius", "blur radius r (px)", "scaling_radius.png"),
            plot_scaling(out_dir, srows, fits, "layers", "number of layers", "scaling_layers.png")]
    chk = checks(rows, refs)
    autopos = auto_position(rows)
    wall = time.perf_counter() - t_start
    headline = write_report(doc, out_dir, cfg, rows, refs, srows, fits, costs, bandwidth, plots, sheets, wall,
                            command_line(args), backends, ref_backend, suite, chk, autopos)
    _log("\n".join(headline))
    failed = [c for c in chk if not c[5]]
    _log(f"bench: {len(rows)} measurements, {len(srows)} scaling points, {len(chk) - len(failed)}/{len(chk)} "
         f"claims met, {wall:.0f} s; wrote {doc} and {out_dir}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
