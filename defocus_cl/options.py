"""The render options, listed and checked in one place.

The models, boundaries and backends a render accepts, the options a scene file's
``[defaults]`` and the command line may set, and the default number of aperture samples.
The renderer, the planner, scene files and the CLI all read these; none keeps its own list.
Lists a lower module must read itself are defined there once and handed on from here
(``DEPTH_KINDS`` from ``rgbd``).

>>> from defocus_cl import options
>>> options.MODELS
('convolve', 'mcb', 'coombs', 'rpb', 'auto')
>>> options.RENDER_DEFAULTS["model"], options.RENDER_DEFAULTS["boundary"]
('coombs', 'zero')
"""
from __future__ import annotations

import math

from .aperture import Aperture, get_aperture
from .rgbd import DEPTH_KINDS
from ._validate import choice, positive_int

__all__ = ["MODELS", "BOUNDARIES", "BACKENDS", "ENGINES", "ENGINE_ENV", "resolve_engine", "RAY_MODELS", "NONFINITE", "DEPTH_KINDS", "DEFAULT_SAMPLES",
           "RENDER_KEYS", "APERTURE_OPTIONS", "RENDER_DEFAULTS", "default_samples", "check_samples", "check_model_options"]

MODELS = ("convolve", "mcb", "coombs", "rpb", "auto")
#: models that trace rays and so take ``samples``
RAY_MODELS = ("rpb", "auto")
BOUNDARIES = ("zero", "epc")
BACKENDS = ("auto", "opencl", "numpy")
#: the convolution engines a render may use (:mod:`defocus_cl.planner.engine`)
ENGINES = ("auto", "spatial", "fft")
#: the environment variable that gives ``engine=None`` its value (else ``"auto"``)
ENGINE_ENV = "DEFOCUS_CL_ENGINE"
#: what a layer does with NaN/Inf pixels: refuse them, or read them as transparent black
NONFINITE = ("raise", "zero")
# DEPTH_KINDS (how a depth map's values are read) is defined by ``rgbd``, which interprets
# them, and handed on here so the CLI and scene files take every choice list from one module.
#: aperture samples of the ray models when ``samples=None``: at least this many
DEFAULT_SAMPLES = 256
#: the options that say *which* image a render makes (scene-file ``[defaults]``, CLI flags)
RENDER_KEYS = ("model", "aperture", "boundary", "samples")
#: options of the aperture itself that a scene file's ``[defaults]`` and the command line may give
#: beside ``aperture`` (``squeeze``: the disk's, polygon's or image's anamorphic squeeze; None or
#: absent, the aperture's own)
APERTURE_OPTIONS = ("squeeze",)
#: their defaults in :func:`defocus_cl.render`
RENDER_DEFAULTS = {"model": "coombs", "aperture": "disk", "boundary": "zero", "samples": None}


def default_samples(cocs, aperture: Aperture) -> int:
    """Aperture samples used by the ray models when ``samples=None``.

    ``max(DEFAULT_SAMPLES, 4 * pi * r)`` for the largest radius ``r``: the
    sample spacing on the blur disk stays below about half a pixel.

    >>> from defocus_cl.aperture import Disk
    >>> default_samples([-2.0, 3.0], Disk()), default_samples([100.0], Disk())
    (256, 1257)
    """
    r = max((abs(c) for c in cocs), default=0.0) * aperture.support
    return int(max(DEFAULT_SAMPLES, math.ceil(4.0 * math.pi * r)))


def resolve_engine(engine):
    """``engine`` checked; None means ``$DEFOCUS_CL_ENGINE``, else ``"auto"``."""
    import os
    if engine is None:
        engine = os.environ.get(ENGINE_ENV) or "auto"
        if engine not in ENGINES:
            raise ValueError(f"${ENGINE_ENV} must be one of {list(ENGINES)}, got {engine!r}")
        return engine
    return choice("engine", engine, set(ENGINES))


def check_samples(samples):
    """``samples`` as an int >= 1, or None (the default)."""
    return None if samples is None else positive_int("samples", samples, what="a positive integer or None")


def check_model_options(model, aperture, boundary, samples):
    """Validate a render's model options at the boundary: returns ``(aperture, samples)``."""
    choice("model", model, set(MODELS))
    choice("boundary", boundary, set(BOUNDARIES))
    return get_aperture(aperture), check_samples(samples)
