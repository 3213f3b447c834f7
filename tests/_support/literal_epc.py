"""Test-only: the literal form of thesis eq. 3.5 (EPC division, then times alpha), which the
shipped models never use (they cancel the division, docs/design.md §3)."""
from __future__ import annotations

import numpy as np

from defocus_cl.aperture import get_aperture
from defocus_cl.backends.numpy_backend import convolve as spatial
from defocus_cl.scene import Scene, as_scene


def coombs_literal(scene: Scene, *, aperture="disk", conv="spatial", guard=False):
    """Thesis eq. 3.5 as written, for tests: ``EPC = (h_f * P_f) / alpha``,
    ``C <- alpha EPC + (1 - alpha) C`` with ``alpha = h_f * A_f``, float64.

    ``conv="fft"`` convolves with an FFT (its ~1e-17 noise makes tiny
    normalisers); ``guard=False`` divides unguarded, so ``alpha = 0`` gives
    NaN.  Returns ``(image, epc_maps)``, the EPC image of each front layer.
    The shipped models never divide by alpha.
    """
    ap = get_aperture(aperture)
    sc = as_scene(scene)

    def conv_fn(img, fp):
        if conv == "spatial":
            return spatial(img, fp)
        h = fp.half
        H, W, C = img.shape
        sh = (H + 2 * h, W + 2 * h)
        k = fp.weights[::-1, ::-1]
        F = np.fft.rfft2(img, s=sh, axes=(0, 1)) * np.fft.rfft2(k, s=sh)[..., None]
        full = np.fft.irfft2(F, s=sh, axes=(0, 1))
        return full[h:h + H, h:h + W]

    C = conv_fn(sc.layers[-1].rgba, ap.footprint(sc.cocs[-1]))
    epcs = []
    for lay, c in zip(reversed(sc.layers[:-1]), reversed(sc.cocs[:-1])):
        hp = conv_fn(lay.rgba, ap.footprint(c))
        alpha = hp[..., 3:4]
        with np.errstate(divide="ignore", invalid="ignore"):
            if guard:
                epc = np.where(alpha > 0, hp / np.where(alpha > 0, alpha, 1.0), 0.0)
            else:
                epc = hp / alpha
        epcs.append(epc)
        C = alpha * epc + (1.0 - alpha) * C
    return C, epcs[::-1]
