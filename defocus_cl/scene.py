"""Layers and scenes (DESIGN §2): premultiplied linear RGBA planes at known depths.

A :class:`Layer` is the in-focus image of one flat plane, ``(H, W, 4)``
premultiplied linear RGBA, placed by a ``depth`` in metres (needs the
scene's camera) or by a signed circle of confusion ``coc`` in pixels.

A :class:`Scene` validates its layers once, sorts them front (``k = 0``) to
back by signed ``coc`` (which sorts by depth), and merges layers of equal
``coc`` in focus with premultiplied *over* in the order given (the first
given is in front) before any blur.

Input policy (documented in the README):

* dtypes float64/float32/float16 are converted to float64; integer and bool
  arrays raise ``TypeError`` (their encoding is ambiguous: read files with
  :mod:`defocus_cl.io`, which linearises 8/16-bit data);
* non-finite colour where alpha is 0 is set to 0 (it carries no light);
  non-finite values where alpha > 0, and non-finite alpha, raise
  ``ValueError`` naming the layer and the pixel count, unless
  ``nonfinite="zero"`` (replace with 0 and warn);
* alpha within ``ALPHA_TOLERANCE`` outside ``[0, 1]`` is clamped with a
  warning; further outside raises ``ValueError``.
"""
from __future__ import annotations

import warnings

import numpy as np

from .camera import ThinLens
from ._validate import choice, finite_real

__all__ = ["Layer", "Scene", "ALPHA_TOLERANCE"]

ALPHA_TOLERANCE = 1e-3
_FLOAT_KINDS = (np.float16, np.float32, np.float64)


def _as_float_image(name: str, arr, what: str) -> np.ndarray:
    if hasattr(arr, "get") and not isinstance(arr, np.ndarray):  # pyopencl.array.Array
        arr = arr.get()
    a = np.asarray(arr)
    if a.dtype == np.bool_ or np.issubdtype(a.dtype, np.integer):
        raise TypeError(
            f"{name}: {what} has dtype {a.dtype}; pass linear float data (float16/32/64) or read "
            "8/16-bit files with defocus_cl.io.read_image, which converts sRGB to linear once")
    if not np.issubdtype(a.dtype, np.floating) or a.dtype.type not in _FLOAT_KINDS:
        raise TypeError(f"{name}: {what} has unsupported dtype {a.dtype}; use float16, float32 or float64")
    # native byte order, C-contiguous float64 (big-endian / strided / Fortran inputs are fine)
    return np.ascontiguousarray(a, dtype=np.float64)


class Layer:
    """One in-focus plane of a layered depth scene.

    Parameters
    ----------
    rgba : array_like, shape (H, W, 4), (H, W, 3) or (H, W, 1)
        Linear colour, premultiplied by alpha unless ``alpha_mode="straight"``.
        ``(H, W, 3)`` takes its alpha from ``alpha`` (else opaque);
        ``(H, W, 1)`` is grey.
    depth : float, optional
        Distance of the plane in metres (the scene needs a camera).
    coc : float, optional
        Signed circle-of-confusion radius in pixels (``< 0`` in front of the
        focus plane).  Give exactly one of ``depth`` and ``coc``.
    alpha : array_like, shape (H, W) or (H, W, 1), optional
        Separate alpha for a 1- or 3-channel ``rgba``.
    alpha_mode : {"premultiplied", "straight"}
        How colour relates to alpha in the input; straight colour is
        multiplied by alpha once, here.
    nonfinite : {"raise", "zero"}
        Policy for NaN/Inf where alpha > 0 (see module docs).
    name : str, optional
        Used in error messages.

    Examples
    --------
    >>> import numpy as np
    >>> lay = Layer(np.ones((2, 3, 3)), alpha=np.full((2, 3), 0.5), alpha_mode="straight", coc=-4.0)
    >>> lay.rgba[0, 0].tolist()
    [0.5, 0.5, 0.5, 0.5]
    """

    def __init__(self, rgba, *, depth=None, coc=None, alpha=None, alpha_mode="premultiplied",
                 nonfinite="raise", name=None):
        self.name = str(name) if name is not None else None
        label = self.label
        choice(f"{label}: alpha_mode", alpha_mode, {"premultiplied", "straight"})
        choice(f"{label}: nonfinite", nonfinite, {"raise", "zero"})
        if (depth is None) == (coc is None):
            raise ValueError(f"{label}: give exactly one of depth= (metres) or coc= (signed pixels), "
                             f"got depth={depth!r}, coc={coc!r}")
        if depth is not None:
            d = finite_real(f"{label}: depth", depth)
            if d <= 0:
                raise ValueError(f"{label}: depth must be > 0 metres, got {depth!r}")
            depth = d
        if coc is not None:
            coc = finite_real(f"{label}: coc", coc)
        self.depth, self._coc = depth, coc

        device = rgba if (type(rgba).__module__.startswith("pyopencl") and alpha is None
                          and alpha_mode == "premultiplied" and getattr(rgba, "dtype", None) == np.float32
                          and getattr(rgba, "ndim", 0) == 3 and rgba.shape[2] == 4) else None
        a = _as_float_image(label, rgba, "rgba")
        if a.ndim != 3:
            raise ValueError(f"{label}: rgba must have shape (H, W, C) with C in {{1, 3, 4}}, got shape {a.shape}")
        h, w, ch = a.shape
        if h == 0 or w == 0:
            raise ValueError(f"{label}: rgba is empty, shape {a.shape}")
        if ch not in (1, 3, 4):
            raise ValueError(f"{label}: rgba must have 1, 3 or 4 channels, got shape {a.shape}")
        if alpha is not None:
            if ch == 4:
                raise ValueError(f"{label}: alpha= given for a 4-channel rgba of shape {a.shape}; pass one or the other")
            al = _as_float_image(label, alpha, "alpha")
            if al.ndim == 3 and al.shape[2] == 1:
                al = al[..., 0]
            if al.shape != (h, w):
                raise ValueError(f"{label}: alpha shape {al.shape} does not match rgba shape {a.shape}")
        elif ch == 4:
            al = a[..., 3]
        else:
            al = np.ones((h, w))
        col = a[..., :3] if ch >= 3 else np.repeat(a, 3, axis=2)
        out = np.empty((h, w, 4))
        out[..., :3] = col
        out[..., 3] = al

        # alpha policy
        alpha_v = out[..., 3]
        if not np.all(np.isfinite(alpha_v)):
            n = int(np.count_nonzero(~np.isfinite(alpha_v)))
            raise ValueError(f"{label}: alpha has {n} non-finite pixel(s)")
        lo, hi = float(alpha_v.min()), float(alpha_v.max())
        if lo < -ALPHA_TOLERANCE or hi > 1 + ALPHA_TOLERANCE:
            raise ValueError(f"{label}: alpha must lie in [0, 1], got range [{lo:.6g}, {hi:.6g}]")
        if lo < 0 or hi > 1:
            n = int(np.count_nonzero((alpha_v < 0) | (alpha_v > 1)))
            warnings.warn(f"{label}: {n} alpha value(s) within {ALPHA_TOLERANCE} outside [0, 1] clamped",
                          RuntimeWarning, stacklevel=2)
            np.clip(alpha_v, 0.0, 1.0, out=alpha_v)
        if alpha_mode == "straight":
            out[..., :3] *= alpha_v[..., None]
        # non-finite colour policy
        bad = ~np.isfinite(out[..., :3])
        if bad.any():
            under = bad & (alpha_v[..., None] == 0)
            out[..., :3][under] = 0.0
            rest = bad & ~under
            if rest.any():
                n = int(np.count_nonzero(rest.any(axis=2)))
                if nonfinite == "raise":
                    raise ValueError(f"{label}: {n} pixel(s) with alpha > 0 have NaN/Inf colour "
                                     "(pass nonfinite='zero' to replace them with 0)")
                warnings.warn(f"{label}: {n} pixel(s) with NaN/Inf colour set to 0", RuntimeWarning, stacklevel=2)
                out[..., :3][rest] = 0.0
        self.rgba = out
        #: a pyopencl (H, W, 4) float32 array this layer came from, when validation left it as
        #: it was: an OpenCL render on its context copies it on the device instead of uploading
        self.device_rgba = device if (device is not None and np.array_equal(out, a)) else None

    @property
    def label(self) -> str:
        return f"layer {self.name!r}" if self.name else "layer"

    @property
    def shape(self):
        return self.rgba.shape[:2]

    def coc_with(self, camera: ThinLens | None) -> float:
        if self._coc is not None:
            return self._coc
        if camera is None:
            raise ValueError(f"{self.label}: has depth={self.depth!r} m but the scene has no camera; "
                             "pass camera=ThinLens(...) or give coc=")
        return float(camera.coc(self.depth))

    @property
    def coc(self):
        return self._coc

    def __repr__(self):
        where = f"depth={self.depth!r}" if self.depth is not None else f"coc={self._coc!r}"
        return f"Layer({self.label!r}, shape={self.rgba.shape}, {where})"


def _over(front: np.ndarray, back: np.ndarray) -> np.ndarray:
    return front + (1.0 - front[..., 3:4]) * back


class Scene:
    """A stack of :class:`Layer` objects and an optional camera.

    ``scene.layers`` and ``scene.cocs`` are front to back, equal-``coc``
    layers already merged.

    Examples
    --------
    >>> import numpy as np
    >>> fg = Layer(np.zeros((4, 4, 4)), coc=-2.0, name="fg")
    >>> bg = Layer(np.ones((4, 4, 4)), coc=3.0, name="bg")
    >>> s = Scene([bg, fg])
    >>> [l.name for l in s.layers], s.cocs
    (['fg', 'bg'], [-2.0, 3.0])
    """

    def __init__(self, layers, *, camera: ThinLens | None = None):
        if isinstance(layers, Layer):
            layers = [layers]
        layers = list(layers)
        if not layers:
            raise ValueError("a Scene needs at least one layer, got none")
        for i, lay in enumerate(layers):
            if not isinstance(lay, Layer):
                raise TypeError(f"layer {i} is {type(lay).__name__}, expected defocus_cl.Layer")
            if lay.name is None:
                lay.name = str(i)
        if camera is not None and not isinstance(camera, ThinLens):
            raise TypeError(f"camera must be a ThinLens, got {type(camera).__name__}")
        shape = layers[0].shape
        for lay in layers[1:]:
            if lay.shape != shape:
                raise ValueError(f"{lay.label}: shape {lay.rgba.shape} differs from {layers[0].label} "
                                 f"(shape {layers[0].rgba.shape})")
        self.camera = camera
        self.input_layers = layers
        cocs = [lay.coc_with(camera) for lay in layers]
        order = sorted(range(len(layers)), key=lambda i: (cocs[i], i))  # stable: given order breaks ties
        merged, mcocs = [], []
        for i in order:
            if mcocs and cocs[i] == mcocs[-1]:
                prev = merged[-1]
                m = Layer.__new__(Layer)
                m.name, m.depth, m._coc = f"{prev.name}+{layers[i].name}", prev.depth, prev._coc
                m.device_rgba = None
                m.rgba = _over(prev.rgba, layers[i].rgba)
                merged[-1] = m
            else:
                merged.append(layers[i])
                mcocs.append(cocs[i])
        self.layers = merged
        self.cocs = [float(c) for c in mcocs]

    @property
    def shape(self):
        return self.layers[0].shape

    @property
    def height(self):
        return self.shape[0]

    @property
    def width(self):
        return self.shape[1]

    def with_camera(self, camera: ThinLens) -> "Scene":
        """The same layers seen through another camera (e.g. refocused)."""
        return Scene(self.input_layers, camera=camera)

    def composite(self) -> np.ndarray:
        """The all-in-focus image: the layers composited front over back."""
        out = np.zeros_like(self.layers[-1].rgba)
        for lay in reversed(self.layers):
            out = _over(lay.rgba, out)
        return out

    def __len__(self):
        return len(self.layers)

    def __repr__(self):
        return f"Scene({len(self.layers)} layers, {self.height}x{self.width}, cocs={[round(c, 3) for c in self.cocs]})"
