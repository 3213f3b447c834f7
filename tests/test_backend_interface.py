"""The Backend interface as an outside backend sees it (defocus_cl.backends.base).

* ``Backend`` is an abstract base class: a backend lacking a primitive cannot be made, and
  the error names what is missing;
* a minimal outside backend (the primitives only, delegating to the NumPy reference),
  registered through ``dc.register_backend``, renders every model and boundary as NumPy does:
  the capabilities added later come from the defaults;
* the deprecated keywords (``composite``/``add``: ``dst=``/``src=`` as ``(y, x)``; ``rpb``:
  ``origin=`` as ``(y, x)`` and ``edges="zero"|"clamp"``) still work for callers, with a
  DeprecationWarning, and a backend written with them is called with them.
"""
from __future__ import annotations

import warnings

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl.backends.base import Backend
from defocus_cl.backends.numpy_backend import NumpyBackend
from defocus_cl.geometry import Point

PRIMITIVES = ("upload", "download", "zeros", "convolve", "beta", "composite", "epc_divide", "under", "add",
              "rpb", "describe")


class Delegating(Backend):
    """An outside backend: the primitives, each handed to the NumPy reference."""

    name = "outside"
    dtype = np.dtype(np.float64)

    def __init__(self):
        self.ref = NumpyBackend()
        self.calls = set()

    def _do(self, what, *args, **kw):
        self.calls.add(what)
        return getattr(self.ref, what)(*args, **kw)

    def upload(self, rgba):
        return self._do("upload", rgba)

    def download(self, img):
        return self._do("download", img)

    def zeros(self, shape):
        return self._do("zeros", shape)

    def convolve(self, img, footprint):
        return self._do("convolve", img, footprint)

    def beta(self, shape, footprint):
        return self._do("beta", shape, footprint)

    def composite(self, acc, hp, beta=None, *, at=Point(0, 0), src_at=Point(0, 0), size=None):
        return self._do("composite", acc, hp, beta, at=at, src_at=src_at, size=size)

    def epc_divide(self, hp, beta):
        return self._do("epc_divide", hp, beta)

    def under(self, acc, layer):
        return self._do("under", acc, layer)

    def add(self, a, b, *, at=Point(0, 0), src_at=Point(0, 0), size=None):
        return self._do("add", a, b, at=at, src_at=src_at, size=size)

    def rpb(self, layers, cocs, samples, weights, **kw):
        return self._do("rpb", layers, cocs, samples, weights, **kw)

    def describe(self):
        return "outside (NumPy inside)"


def _scene(rng, h=30, w=36):
    yy, xx = np.mgrid[:h, :w]
    fg = rng.random((h, w, 4))
    fg[..., 3] = (((xx - 14) ** 2 + (yy - 13) ** 2) < 9 ** 2).astype(float)
    fg[..., :3] *= fg[..., 3:]
    mid = rng.random((h, w, 4))
    mid[..., 3] = (xx > 20).astype(float) * 0.7
    mid[..., :3] *= mid[..., 3:]
    bg = rng.random((h, w, 4))
    bg[..., 3] = 1.0
    return dc.Scene([dc.Layer(fg, coc=-3.0), dc.Layer(mid, coc=0.0), dc.Layer(bg, coc=4.5)])


@pytest.fixture
def outside():
    be = Delegating()
    dc.register_backend("outside", lambda **kw: be)
    try:
        yield be
    finally:
        dc.unregister_backend("outside")


def test_backend_is_abstract_and_its_primitives_are_the_abstract_methods():
    assert set(Backend.__abstractmethods__) == set(PRIMITIVES)
    with pytest.raises(TypeError, match="abstract"):
        Backend()


@pytest.mark.parametrize("missing", PRIMITIVES)
def test_a_backend_without_a_primitive_fails_when_it_is_made(missing):
    body = {p: Delegating.__dict__[p] for p in PRIMITIVES if p != missing}
    Partial = type("Partial", (Backend,), dict(body, name="partial", dtype=np.dtype(np.float64)))
    with pytest.raises(TypeError, match=rf"abstract method.*\b{missing}\b"):
        Partial()
    dc.register_backend("partial", lambda **kw: Partial())
    try:
        with pytest.raises(TypeError, match=missing):
            dc.render(dc.Scene([dc.Layer(np.ones((4, 4, 4)), coc=1.0)]), backend="partial")
    finally:
        dc.unregister_backend("partial")


@pytest.mark.parametrize("model", dc.MODELS)
@pytest.mark.parametrize("boundary", dc.BOUNDARIES)
def test_an_outside_backend_renders_every_model_as_numpy_does(outside, rng, model, boundary):
    sc = _scene(rng)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)   # the renderer speaks the current keywords
        got = dc.render(sc, model=model, boundary=boundary, samples=24, backend="outside")
    ref = dc.render(sc, model=model, boundary=boundary, samples=24, backend="numpy")
    assert got.dtype == np.float64 and np.array_equal(got, ref), float(np.abs(got - ref).max())
    assert outside.calls >= {"upload", "download", "zeros"}
    if model in ("rpb", "auto"):
        assert "rpb" in outside.calls


def test_tiled_passes_on_an_outside_backend(outside, rng):
    """Passes with halos (``at``/``src_at``/``offset`` away from 0) on the defaults' host budget."""
    sc = _scene(rng, 60, 70)
    for model in ("coombs", "mcb", "auto"):
        p = dc.plan(sc, model=model, samples=16, backend="outside", max_pass=32)
        assert len(p.passes) > 1
        got = dc.execute(p, sc, "outside")
        ref = dc.execute(dc.plan(sc, model=model, samples=16, backend="numpy", max_pass=32), sc, "numpy")
        assert np.array_equal(got, ref), model


def test_deprecated_keywords_warn_and_mean_what_they_meant(rng):
    be = NumpyBackend()
    acc = rng.random((10, 12, 4))
    hp = rng.random((8, 9, 4))
    new = be.composite(acc.copy(), hp, at=Point(3, 1), src_at=Point(2, 4), size=(3, 5))
    with pytest.warns(DeprecationWarning, match=r"composite\((dst=\) is deprecated: pass at|src=\) is deprecated: pass src_at)="):
        old = be.composite(acc.copy(), hp, dst=(1, 3), src=(4, 2), size=(3, 5))
    assert np.array_equal(new, old)
    with pytest.warns(DeprecationWarning, match=r"add\(src=\)"):
        old = be.add(acc.copy(), hp, src=(4, 2), size=(3, 5))
    assert np.array_equal(old, be.add(acc.copy(), hp, src_at=Point(2, 4), size=(3, 5)))
    with pytest.raises(TypeError, match="both dst="):
        be.composite(acc, hp, dst=(0, 0), at=Point(0, 0))
    sc = _scene(rng, 20, 24)
    layers = [l.rgba for l in sc.layers]
    s, w = dc.get_aperture("disk").ray_samples(16)
    kw = dict(out=np.zeros((12, 16, 4)), tiles=[(0, 0), (8, 8)], tile_size=8)
    new = be.rpb(layers, sc.cocs, s, w, offset=Point(5, 3), boundary="epc", **dict(kw, out=np.zeros((12, 16, 4))))
    with pytest.warns(DeprecationWarning) as rec:
        old = be.rpb(layers, sc.cocs, s, w, origin=(3, 5), edges="clamp", **kw)
    assert {str(r.message).split(")")[0] for r in rec} == {"rpb(origin=", "rpb(edges="}
    assert np.array_equal(new, old) and np.abs(new).sum() > 0
    with pytest.raises(ValueError, match="edges must be one of"), pytest.warns(DeprecationWarning):
        be.rpb(layers, sc.cocs, s, w, edges="wrap")
    with pytest.raises(ValueError, match="boundary must be one of"):
        be.rpb(layers, sc.cocs, s, w, boundary="clamp")


def test_a_backend_written_with_the_deprecated_keywords_keeps_working(rng):
    """An outside backend of the former signature is warned once, when its class is made, and
    the renderer's points reach it as the (y, x) pairs and edge names it expects."""
    seen = []
    with pytest.warns(DeprecationWarning, match=r"Former\.(composite|add|rpb) implements the deprecated keyword"):
        class Former(Delegating):
            name = "former"

            def composite(self, acc, hp, beta=None, *, dst=(0, 0), src=(0, 0), size=None):
                seen.append(("composite", dst, src))
                return self.ref.composite(acc, hp, beta, at=Point(dst[1], dst[0]), src_at=Point(src[1], src[0]),
                                          size=size)

            def add(self, a, b, *, dst=(0, 0), src=(0, 0), size=None):
                seen.append(("add", dst, src))
                return self.ref.add(a, b, at=Point(dst[1], dst[0]), src_at=Point(src[1], src[0]), size=size)

            def rpb(self, layers, cocs, samples, weights, *, out=None, tiles=None, tile_size=16, origin=(0, 0),
                    mask=None, edges="zero", front=None, back=None):
                seen.append(("rpb", origin, edges))
                return self.ref.rpb(layers, cocs, samples, weights, out=out, tiles=tiles, tile_size=tile_size,
                                    offset=Point(origin[1], origin[0]), mask=mask,
                                    boundary={"zero": "zero", "clamp": "epc"}[edges], front=front, back=back)
    be = Former()
    sc = _scene(rng, 60, 70)
    for model in ("coombs", "mcb", "rpb", "auto"):
        for boundary in dc.BOUNDARIES:
            p = dc.plan(sc, model=model, boundary=boundary, samples=16, backend=be, max_pass=32)
            with warnings.catch_warnings():
                warnings.simplefilter("error", DeprecationWarning)
                got = dc.execute(p, sc, be)
            ref = dc.execute(dc.plan(sc, model=model, boundary=boundary, samples=16, backend="numpy", max_pass=32),
                             sc, "numpy")
            assert np.array_equal(got, ref), (model, boundary)
    kinds = {k for k, *_ in seen}
    assert kinds == {"composite", "add", "rpb"}
    assert any(k != "add" and a != (0, 0) for k, a, _ in seen)          # halos: real offsets went through
    assert {e for k, _, e in seen if k == "rpb"} == {"zero", "clamp"}


def test_a_proxy_that_forwards_to_a_backend_is_still_a_backend(rng):
    """An object with every member of Backend (here a ``__getattr__`` proxy) is taken as one, as
    when Backend was a Protocol; one with fewer is refused."""
    class Proxy:
        def __init__(self, inner):
            self.inner = inner

        def __getattr__(self, item):
            return getattr(self.inner, item)
    sc = _scene(rng)
    for model in ("coombs", "auto"):
        got = dc.render(sc, model=model, samples=16, backend=Proxy(NumpyBackend()))
        assert np.array_equal(got, dc.render(sc, model=model, samples=16, backend="numpy")), model
    with pytest.raises(TypeError, match="or a backend instance"):
        dc.render(sc, backend=Proxy(object()))
