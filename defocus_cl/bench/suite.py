"""The benchmark's scenes, focus cases, models and measurements (no reporting).

Scenes are built from photographs that ship with scikit-image; every render goes through
the public functions, timed as a user waits for them (see :mod:`defocus_cl.bench`).
"""
from __future__ import annotations

import dataclasses
import math
import statistics
import time

import numpy as np

from ..aperture import Polygon, get_aperture
from ..camera import ThinLens
from ..io import srgb_to_linear as _srgb_decode
from ..planner import plan
from ..renderer import render
from ..scene import Layer, Scene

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


# ---------------------------------------------------------------------------
# the scene suite (photographs shipped inside scikit-image)
# ---------------------------------------------------------------------------
def photo_to_linear(img) -> np.ndarray:
    """A scikit-image photograph (8-bit sRGB, grey or colour) as linear RGB in float64."""
    x = np.asarray(img)
    x = x / 255.0 if np.issubdtype(x.dtype, np.integer) else np.asarray(x, np.float64)
    x = _srgb_decode(x)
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
    return {"chelsea": _square(photo_to_linear(data.chelsea()), n),
            "coffee": _square(photo_to_linear(data.coffee()), n),
            "astronaut": _square(photo_to_linear(data.astronaut()), n),
            "rocket": _square(photo_to_linear(data.rocket()), n),
            "brick": _square(photo_to_linear(data.brick()), n),
            "coins": _square(photo_to_linear(data.coins()), n),
            "colorwheel": _square(photo_to_linear(data.colorwheel()), n),
            "hubble": _square(photo_to_linear(data.hubble_deep_field()), n)}


@dataclasses.dataclass
class SceneSpec:
    name: str
    title: str
    description: str
    layers: list          # premultiplied RGBA, front to back
    depths: list          # metres, front to back
    profile_row: int

    def scene(self, camera):
        return Scene([Layer(l, depth=d, name=f"{self.name}{k}")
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
    return ThinLens.from_sensor_width(focal_length=0.05, f_number=2.8, focus_distance=focus,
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

    Same math as ``render(model="coombs")``: ``C <- h_k * P_k + (1 - h_k * A_k) C``, back to
    front, zero padding; ``cv2.filter2D`` correlates, which is the gather form of the kernel.
    """
    import cv2
    ap = get_aperture(aperture)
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
    ap = get_aperture(aperture)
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


def log(msg):
    print(msg, flush=True)


def fmt_db(p):
    if p is None or (isinstance(p, float) and math.isnan(p)):
        return "-"
    return "exact" if math.isinf(p) else f"{p:.1f}"


#: the truth's sample spiral is turned by this angle (radians) against the models' spirals, so
#: its residual sampling error is independent of theirs (sharing the spiral correlates them)
REFERENCE_SAMPLE_ROTATION = 1.0


def reference_aperture(name):
    """The aperture ``name`` with the truth's own (turned) sample spiral; same footprint."""
    ap = get_aperture(name)
    if isinstance(ap, Polygon):
        return Polygon(ap.blades, ap.rotation, sample_rotation=REFERENCE_SAMPLE_ROTATION)
    return type(ap)(sample_rotation=REFERENCE_SAMPLE_ROTATION)


def run_suite(cfg: Config, backends, ref_backend, log=log):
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
                ref = render(sc, model="rpb", aperture=reference_aperture(aperture), samples=N,
                                backend=ref_backend)
                t_ref = time.perf_counter() - t0
                t0 = time.perf_counter()
                ref2 = render(sc, model="rpb", aperture=reference_aperture(aperture), samples=N2,
                                 backend=ref_backend)
                t_ref2 = time.perf_counter() - t0
                auto_plan = plan(sc, model="auto", aperture=aperture)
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
                        out, t, first = timed(lambda: render(sc, aperture=aperture, backend=be, **kw),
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
                summary = "  ".join(f"{x['model']}={fmt_db(x['psnr'])}" for x in r if x["backend"] == "opencl")
                log(f"[{aperture:>9}] {spec.name:<10} {label:<16} cocs {key['cocs']:<34} ref N/2N "
                    f"{fmt_db(refs[-1]['self_psnr'])} dB ({t_ref:.1f}+{t_ref2:.1f} s)  {summary}")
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
    fg = _rgba(_square(photo_to_linear(data.chelsea()), n), horse)
    bg = _rgba(_square(photo_to_linear(data.coffee()), n))
    return Scene([Layer(fg, coc=c_front), Layer(bg, coc=c_back)])


def _many_layers(n, count, spread=6.0):
    sil = list(_silhouettes().values())
    tex = list(_textures(n).values())
    cocs = np.linspace(-spread, spread, count)
    cocs = [c if c != 0 else 0.5 for c in cocs]
    layers = []
    for k in range(count - 1):
        cy, cx = 0.2 + 0.6 * ((k * 0.618) % 1.0), 0.2 + 0.6 * ((k * 0.382 + 0.3) % 1.0)
        a = _placed(sil[k % len(sil)], n, 0.45, cy, cx)
        layers.append(Layer(_rgba(tex[k % len(tex)], a), coc=float(cocs[k])))
    layers.append(Layer(_rgba(tex[1]), coc=float(cocs[-1])))
    return Scene(layers)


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


def run_scaling(cfg: Config, backends, log=log):
    rows = []

    def measure(kind, x, sc, models):
        for name, be, kw in models:
            if kw is None:
                _, t, first = timed(lambda: peer_coombs(sc), cfg.repeats)
            else:
                _, t, first = timed(lambda: render(sc, backend=be, **kw), cfg.repeats)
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
    ap = get_aperture("disk")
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

