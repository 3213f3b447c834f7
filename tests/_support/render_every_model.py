"""Render every model x aperture kind x boundary x device profile on one OpenCL device and
compare each with the NumPy float64 reference; print one line per case and exit 1 if any
differs by more than 1e-6 relative L2 (or is not finite), 0 otherwise.

    python tests/_support/render_every_model.py [DEVICE]

``DEVICE`` as ``--device`` takes it (default: ``$DEFOCUS_CL_DEVICE``, else auto's choice).
Used by tests/test_cpu_targets.py in fresh processes (so that the second run reads PoCL's
kernel cache), and by hand to check a new OpenCL implementation.
"""
from __future__ import annotations

import sys
import time

import numpy as np

import defocus_cl as dc

TOL = 1e-6


def scene():
    rng = np.random.default_rng(11)
    h, w = 40, 56
    yy, xx = np.mgrid[:h, :w]
    fg = np.zeros((h, w, 4))
    fg[(xx - 20) ** 2 + (yy - 18) ** 2 < 150] = [0.6, 0.3, 0.2, 1.0]
    mid = rng.random((h, w, 4)) * 0.4
    mid[..., 3] = (np.sin(xx / 3.0) > 0.2).astype(float)
    mid[..., :3] *= mid[..., 3:]
    bg = rng.random((h, w, 4))
    bg[..., 3] = 1.0
    return dc.Scene([dc.Layer(fg, coc=-3.0), dc.Layer(mid, coc=0.0), dc.Layer(bg, coc=5.0)])


def apertures():
    img = np.zeros((15, 15))
    yy, xx = np.mgrid[:15, :15]
    img[(xx - 7) ** 2 + (yy - 7) ** 2 <= 36] = 1.0
    img[7, 7] = 0.5
    return {"disk": "disk", "polygon": "polygon:6", "gaussian": "gaussian", "image": dc.ImageAperture(img)}


def main(argv):
    device = argv[1] if len(argv) > 1 else None
    sc = scene()
    failures, n = [], 0
    t0 = time.perf_counter()
    for profile in ("device", "gpu"):
        be = dc.get_backend("opencl", device=device) if profile == "device" else \
            _gpu_backend(device)
        for ap_name, ap in apertures().items():
            for model in dc.MODELS:
                for boundary in dc.BOUNDARIES:
                    samples = 64 if model in ("rpb", "auto") else None
                    ref = dc.render(sc, model=model, aperture=ap, boundary=boundary, samples=samples,
                                    backend="numpy")
                    out = dc.render(sc, model=model, aperture=ap, boundary=boundary, samples=samples, backend=be)
                    den = np.sqrt(np.sum(ref ** 2))
                    err = float(np.sqrt(np.sum((out.astype(np.float64) - ref) ** 2)) / den)
                    ok = bool(np.all(np.isfinite(out))) and err <= TOL
                    n += 1
                    line = f"{profile:6s} {ap_name:8s} {model:8s} {boundary:4s} rel L2 {err:.2e}"
                    print(line + ("" if ok else "  FAIL"), flush=True)
                    if not ok:
                        failures.append(line)
    print(f"{n - len(failures)} passed, {len(failures)} failed in {time.perf_counter() - t0:.1f} s on "
          f"{be.describe()}")
    return 1 if failures else 0


def _gpu_backend(device):
    from defocus_cl.backends.opencl_backend import OpenCLBackend
    spec = None if device is None else dc.get_backend("opencl", device=device).rt.info.spec
    return OpenCLBackend(profile="gpu", device=spec)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
