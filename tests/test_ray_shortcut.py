"""auto's ray shortcut: the rays take the front (and back) layer's colour term from the
convolutions (``Backend.rpb(front=, back=)``).  Same expectation as the plain ray gather,
less sampling error, the same estimator in tiled and untiled renders, on both backends."""
from __future__ import annotations

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl.aperture import Disk
from defocus_cl.renderer import _estimators

from conftest import REL_L2, rel_l2

C_FRONT, C_BACK = -3.2, 4.5


def _scene(h=40, w=48):
    yy, xx = np.mgrid[:h, :w].astype(float)
    front = np.empty((h, w, 4))
    front[..., 0] = 0.5 + 0.4 * np.sin(xx / 5.0)
    front[..., 1] = 0.5 + 0.4 * np.cos(yy / 6.0)
    front[..., 2] = 0.6
    # an alpha edge with a soft rim (fractional alpha) and a hole
    r = np.hypot(xx - 22, yy - 19)
    front[..., 3] = np.clip(13.5 - r, 0.0, 1.0) * (np.hypot(xx - 26, yy - 16) > 3.5)
    front[..., :3] *= front[..., 3:]
    back = np.ones((h, w, 4))
    back[..., 0] = 0.5 + 0.4 * np.cos((xx + yy) / 7.0)
    back[..., 1] = 0.3 + 0.2 * np.sin(yy / 4.0)
    back[..., 2] = 0.5 + 0.3 * np.sin(xx / 9.0)
    return dc.Scene([dc.Layer(front, coc=C_FRONT), dc.Layer(back, coc=C_BACK)])


def _gathers(be, sc, n, forms=None):
    """The plain ray gather and its shortcut forms (all, or those named in ``forms``), at ``n``
    samples."""
    ap = Disk()
    layers = [be.upload(l.rgba) for l in sc.layers]
    cocs = sc.cocs
    s, w = ap.samples(n)
    front = be.convolve(layers[0], ap.ray_footprint(cocs[0]))
    back = be.convolve(layers[1], ap.ray_footprint(cocs[1]))
    h, wd = sc.shape
    ones = np.ones((h, wd), np.uint8)
    chosen = _estimators(np.ones((h, wd), bool), sc.layers[0].rgba[..., 3])
    calls = {"plain": lambda: be.rpb(layers, cocs, s, w),
             "front": lambda: be.rpb(layers, cocs, s, w, front=front),
             "pair 1": lambda: be.rpb(layers, cocs, s, w, front=front, back=back, mask=ones),
             "pair 2": lambda: be.rpb(layers, cocs, s, w, front=front, back=back, mask=2 * ones),
             "pair chosen": lambda: be.rpb(layers, cocs, s, w, front=front, back=back, mask=chosen)}
    return {k: np.asarray(be.download(f()), np.float64) for k, f in calls.items() if forms is None or k in forms}


def _interior(img, m=8):
    return img[m:-m, m:-m]


def test_every_shortcut_form_converges_to_the_plain_ray_gather(backend):
    be = dc.get_backend(backend)
    sc = _scene()
    g = _gathers(be, sc, 4096)
    ref2 = np.asarray(be.download(be.rpb([be.upload(l.rgba) for l in sc.layers], sc.cocs,
                                         *Disk().samples(2048))), np.float64)
    sampling = np.abs(_interior(g["plain"] - ref2)).max()   # the plain gather's own sampling error
    assert sampling > 0
    for name, img in g.items():
        d = np.abs(_interior(img - g["plain"])).max()
        assert d <= 3 * sampling + 1e-6, (name, d, sampling)
        # the back layer is opaque: every ray bundle ends on it, so coverage is 1 in every form
        assert np.abs(_interior(img)[..., 3] - 1.0).max() <= 2 * REL_L2[backend], name


def test_shortcut_has_less_sampling_error_than_the_plain_gather(backend):
    be = dc.get_backend(backend)
    sc = _scene()
    truth = _gathers(be, sc, 8192, forms=("pair chosen",))["pair chosen"]
    few = _gathers(be, sc, 64)
    # only pixels whose rays cross the alpha edge carry sampling error at all
    edge = np.abs(_interior(few["plain"] - truth)).max(axis=2) > 1e-7
    assert edge.sum() > 100
    rms = {k: float(np.sqrt(np.mean((_interior(v - truth)[edge]) ** 2))) for k, v in few.items()}
    assert rms["front"] < rms["plain"], rms
    assert rms["pair chosen"] < rms["plain"], rms


def test_auto_pair_shortcut_is_the_same_tiled_and_untiled(backend):
    be = dc.get_backend(backend)
    sc = _scene(72, 80)
    p = dc.plan(sc, model="auto", samples=64, backend=backend)
    assert p.ray_front == 0 and p.ray_pair and p.model_counts["rpb"] > 0
    assert "from the convolution" in str(p)
    untiled = dc.execute(p, sc, be)
    small = dc.plan(sc, model="auto", samples=64, backend=backend, max_device_bytes=p.peak_device_bytes // 3)
    assert len(small.passes) > 1
    tiled = dc.execute(small, sc, be)
    assert rel_l2(tiled, untiled) <= (1e-6 if backend == "opencl" else 1e-12)


def test_shortcut_applies_only_where_its_convolution_is_the_rays_kernel(backend):
    sc = _scene()
    assert dc.plan(sc, model="auto", backend=backend).ray_front == 0
    # EPC boundary: the convolution is normalised, the rays clamp -> no shortcut
    assert dc.plan(sc, model="auto", boundary="epc", backend=backend).ray_front == -1
    # the polygon's ray kernel is not known in closed form -> no shortcut
    assert dc.plan(sc, model="auto", aperture="polygon:6", backend=backend).ray_front == -1
    # an in-focus front is exact already
    focus = dc.Scene([dc.Layer(sc.layers[0].rgba, coc=0.0), dc.Layer(sc.layers[1].rgba, coc=C_BACK)])
    assert dc.plan(focus, model="auto", backend=backend).ray_front == -1
    assert dc.plan(sc, model="rpb", backend=backend).ray_front == -1


def test_bad_shortcut_arguments_name_the_problem(backend):
    be = dc.get_backend(backend)
    sc = _scene(12, 16)
    layers = [be.upload(l.rgba) for l in sc.layers]
    s, w = Disk().samples(8)
    f = be.convolve(layers[0], Disk().ray_footprint(C_FRONT))
    with pytest.raises(ValueError, match="boundary='zero'"):
        be.rpb(layers, sc.cocs, s, w, front=f, boundary="epc")
    with pytest.raises(ValueError, match="defocused front"):
        be.rpb(layers, [0.0, C_BACK], s, w, front=f)
    with pytest.raises(ValueError, match="needs front="):
        be.rpb(layers, sc.cocs, s, w, back=f, mask=np.ones((12, 16), np.uint8))
    with pytest.raises(ValueError, match="mask"):
        be.rpb(layers, sc.cocs, s, w, front=f, back=f)
    with pytest.raises(ValueError, match="front shape"):
        be.rpb(layers, sc.cocs, s, w, front=be.zeros((5, 5)))


def test_measured_device_peak_of_the_pair_shortcut_stays_under_the_plan():
    from conftest import require_opencl
    require_opencl()
    import gc
    from defocus_cl.backends.opencl_backend import OpenCLBackend
    be = OpenCLBackend()
    sc = _scene(72, 80)
    for budget in (None, 900_000):
        p = dc.plan(sc, model="auto", samples=16, backend=be, max_device_bytes=budget)
        assert p.ray_pair
        be.release_scratch()
        gc.collect()
        be.reset_peak()
        dc.execute(p, sc, be)
        assert be.peak_bytes <= p.peak_device_bytes, (budget, be.peak_bytes, p.peak_device_bytes)
        assert budget is None or len(p.passes) > 1
