"""defocus_cl: optical defocus of layered depth scenes.

Every model of Coombs (2007) — convolution, multicomponent blur, Coombs'
alpha/EPC model with its border correction, reversed projection blur —
plus a ray-traced thin-lens reference, on hand-written OpenCL kernels with
a NumPy float64 reference backend.  Importing this package imports neither
pyopencl nor OpenImageIO.

>>> import defocus_cl as dc
>>> cam = dc.ThinLens(focal_length=0.05, f_number=2, focus_distance=2.0, pixel_pitch=5e-6)
>>> round(cam.coc(4.0), 2)
32.05
"""
from ._version import __version__
from .aperture import Aperture, Disk, Gaussian, ImageAperture, Polygon, get_aperture
from .backends.base import Backend
from .backends.registry import available_backends, get_backend, register_backend, unregister_backend
from .camera import ThinLens
from .fitting import FitResult, fit
from .geometry import Box, Point
from .errors import BackendUnavailableError, DefocusError, DeviceMemoryError, KernelBuildError
from .options import BOUNDARIES, MODELS
from .planner import Plan, plan
from .preview import coc_map, focus_map
from .renderer import blur, execute, render
from .scene import FileLayer, LazyLayer, Layer, Scene
from .stream import render_to_file

__all__ = ["ThinLens", "Layer", "LazyLayer", "FileLayer", "Scene", "render", "render_to_file", "blur", "plan", "Plan", "execute",
           "Backend", "available_backends", "get_backend", "register_backend", "unregister_backend", "Box", "Point",
           "fit", "FitResult", "focus_map", "coc_map", "Aperture", "Disk", "Gaussian", "Polygon", "ImageAperture", "get_aperture", "MODELS", "BOUNDARIES",
           "DefocusError", "BackendUnavailableError", "KernelBuildError", "DeviceMemoryError",
           "__version__"]

# Files and scene files load OpenImageIO; they are reached lazily so that
# `import defocus_cl` imports neither OpenImageIO nor pyopencl.
_LAZY = {"read_image": "io", "write_image": "io", "ImageIOError": "io",
         "load_scene": "scenefile", "load_deep": "deep"}
#: submodules reached as attributes (``dc.io.read_image``) without importing them up front
_LAZY_MODULES = ("io", "scenefile", "deep", "rgbd")


def __getattr__(name):
    import importlib
    if name in _LAZY_MODULES:
        return importlib.import_module(f".{name}", __name__)
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'defocus_cl' has no attribute {name!r}")
    return getattr(importlib.import_module(f".{mod}", __name__), name)
