"""Thin-lens camera: signed circle of confusion in pixels (docs/design.md §2).

For focal length ``f``, f-number ``N``, focus distance ``d_o`` and pixel
pitch ``p`` (all SI, metres)::

    R_A = f / (2 N)              aperture radius
    d_i = f d_o / (d_o - f)      sensor distance of the focused plane
    K   = R_A d_i / p            pixels per dioptre of defocus
    c(z) = K (1/d_o - 1/z)

``c > 0`` behind the focus plane, ``c < 0`` in front of it, ``c = 0`` in
focus; ``c`` grows with ``z``, towards ``K / d_o`` at ``z = inf``.  This is the one place
the formula is written: scenes, depth maps and deep images all call :meth:`ThinLens.coc`
(or :meth:`ThinLens.coc_of_inverse_depth`, the same line in ``w = 1/z``).  Layers keep the thesis' constant-``d_i``
approximation (§3.1): all layers are aligned on the sensor grid.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from ._validate import finite_positive, finite_real

__all__ = ["ThinLens", "FIELDS", "LENS_FIELDS"]

#: the parameters of a :class:`ThinLens`, as file headers name them (after a prefix:
#: ``defocus_cl:focal_length`` ...; :meth:`ThinLens.to_attributes`)
FIELDS = ("focal_length", "f_number", "focus_distance", "pixel_pitch")
#: the lens's optional parameters in a header, written only where they differ from a plain lens:
#: ``focus_tilt`` as its two angles ``(tx, ty)`` (degrees), and ``vignetting``
LENS_FIELDS = ("focus_tilt_x", "focus_tilt_y", "vignetting")


@dataclasses.dataclass(frozen=True)
class ThinLens:
    """A thin-lens camera in SI units.

    Parameters
    ----------
    focal_length : float
        Focal length in metres (``0.05`` is 50 mm).
    f_number : float
        Aperture f-number ``N`` (> 0).
    focus_distance : float
        Distance of the plane in focus, metres; must exceed ``focal_length``.
    pixel_pitch : float
        Size of one sensor pixel, metres.

    Examples
    --------
    >>> cam = ThinLens(focal_length=0.05, f_number=2, focus_distance=2.0,
    ...                pixel_pitch=5e-6)
    >>> round(cam.coc(4.0), 2), round(cam.coc(1.0), 2)
    (32.05, -64.1)
    >>> round(cam.depth_at_coc(cam.coc(3.0)), 12)
    3.0
    """

    focal_length: float
    f_number: float
    focus_distance: float
    pixel_pitch: float
    #: ``(tx, ty)`` degrees: the plane of sharp focus is ``Z = D - X tan(ty) - Y tan(tx)``
    #: (docs/design.md §8); ``(0, 0)`` is the plane ``Z = D``
    focus_tilt: tuple = (0.0, 0.0)
    #: optical vignetting ``v >= 0`` (the cat's eye; 0 none, docs/design.md §8)
    vignetting: float = 0.0

    def __post_init__(self):
        f = finite_positive("focal_length", self.focal_length)
        n = finite_positive("f_number", self.f_number)
        d = finite_positive("focus_distance", self.focus_distance)
        p = finite_positive("pixel_pitch", self.pixel_pitch)
        if d <= f:
            raise ValueError(
                f"focus_distance must exceed focal_length ({f!r} m), got {self.focus_distance!r} m")
        for name, v in (("focal_length", f), ("f_number", n), ("focus_distance", d), ("pixel_pitch", p)):
            object.__setattr__(self, name, v)
        tilt = self.focus_tilt
        if isinstance(tilt, (str, bytes)) or np.ndim(tilt) != 1 or len(tilt) != 2:
            raise ValueError(f"focus_tilt must be two angles (tx, ty) in degrees, got {tilt!r}")
        tx, ty = (finite_real(f"focus_tilt[{i}]", t) for i, t in enumerate(tilt))
        for i, t in enumerate((tx, ty)):
            if abs(t) >= 90.0:
                raise ValueError(f"focus_tilt[{i}] must lie strictly between -90 and 90 degrees, got {t!r}")
        object.__setattr__(self, "focus_tilt", (tx, ty))
        v = finite_real("vignetting", self.vignetting)
        if not 0.0 <= v < 2.0:
            raise ValueError(f"vignetting must be >= 0 and < 2 (at 2 the frame's corners see no aperture), "
                             f"got {self.vignetting!r}")
        object.__setattr__(self, "vignetting", v)

    @classmethod
    def from_sensor_width(cls, *, focal_length, f_number, focus_distance, sensor_width, image_width, **lens):
        """Camera whose pixel pitch is ``sensor_width / image_width`` (``lens``: ``focus_tilt``,
        ``vignetting``)."""
        sw = finite_positive("sensor_width", sensor_width)
        if isinstance(image_width, bool) or not isinstance(image_width, (int, np.integer)) or image_width <= 0:
            raise ValueError(f"image_width must be a positive integer, got {image_width!r}")
        return cls(focal_length=focal_length, f_number=f_number,
                   focus_distance=focus_distance, pixel_pitch=sw / int(image_width), **lens)

    # -- derived quantities -------------------------------------------------
    @property
    def aperture_radius(self) -> float:
        """``R_A = f / (2N)`` in metres."""
        return self.focal_length / (2.0 * self.f_number)

    @property
    def sensor_distance(self) -> float:
        """``d_i = f d_o / (d_o - f)`` in metres."""
        return self.focal_length * self.focus_distance / (self.focus_distance - self.focal_length)

    @property
    def coc_scale(self) -> float:
        """``K = R_A d_i / p``: pixels of blur radius per dioptre."""
        return self.aperture_radius * self.sensor_distance / self.pixel_pitch

    def with_focus(self, focus_distance) -> "ThinLens":
        """The same camera focused at ``focus_distance``."""
        return dataclasses.replace(self, focus_distance=focus_distance)

    def with_f_number(self, f_number) -> "ThinLens":
        return dataclasses.replace(self, f_number=f_number)

    def with_lens(self, **lens) -> "ThinLens":
        """The same camera with ``focus_tilt`` and/or ``vignetting`` changed."""
        unknown = set(lens) - {"focus_tilt", "vignetting"}
        if unknown:
            raise TypeError(f"with_lens() takes focus_tilt and vignetting, got {sorted(unknown)}")
        return dataclasses.replace(self, **lens)

    def focused_through(self, points, shape) -> "ThinLens":
        """The camera whose tilted plane of focus passes through three points ``(x, y, z)``
        (pixel ``(x, y)`` of an ``(H, W)`` frame at depth ``z`` m): focus distance and
        ``focus_tilt`` solved (:func:`defocus_cl.lens.focus_through`)."""
        from .lens import focus_through
        return focus_through(self, points, shape)

    @property
    def tilted(self) -> bool:
        """Whether the plane of focus is tilted (``focus_tilt != (0, 0)``)."""
        return self.focus_tilt != (0.0, 0.0)

    def field(self, shape):
        """The lens field of an ``(H, W)`` frame (:class:`defocus_cl.lens.LensField`): the
        ramp every layer's ``c`` gains from the tilt and the vignetting, or None when the lens
        has neither.  Refuses a tilt that puts ``1/d_f`` outside ``[0, 1/f)`` in the frame."""
        from .lens import LensField
        return LensField.of(self, shape)

    # -- the map between depth and blur -----------------------------------
    def coc(self, depth):
        """Signed circle-of-confusion radius in pixels of a plane at ``depth`` m.

        Accepts a scalar or an array; ``inf`` (a plane at infinity) gives ``K / d_o``, the
        limit.  Raises ``ValueError`` for a depth that is NaN, ``-inf`` or not positive.

        >>> cam = ThinLens(focal_length=0.05, f_number=2, focus_distance=2.0, pixel_pitch=5e-6)
        >>> cam.coc(float("inf")) == cam.coc_scale / cam.focus_distance
        True
        """
        z = np.asarray(depth, dtype=np.float64)
        if np.any(np.isnan(z)) or np.any(z <= 0):
            raise ValueError(f"depth must be finite and > 0 (metres), or inf (a plane at infinity), got {depth!r}")
        return self.coc_of_inverse_depth(1.0 / z)

    def coc_of_inverse_depth(self, inverse_depth):
        """:meth:`coc` of planes given by their inverse depth ``w = 1/z`` (1/m; 0 at infinity):
        ``K (1/d_o - w)``, linear in ``w``.  Scalar in, float out; an array in, an array out.
        No check: ``w`` is what a depth map or the caller made finite already."""
        c = self.coc_scale * (1.0 / self.focus_distance - np.asarray(inverse_depth, dtype=np.float64))
        return float(c) if np.ndim(c) == 0 else c

    def depth_at_coc(self, coc, *, clip=False):
        """Inverse of :meth:`coc`: the depth in metres whose signed radius is ``coc``.

        ``coc`` must be at most ``K / d_o`` (the radius of a plane at infinity);
        at exactly that value the depth is ``inf``.  ``clip=True``: a radius beyond it gives
        ``inf`` too, instead of raising (a radius computed from depths at infinity may lie a
        rounding error beyond it).
        """
        c = np.asarray(coc, dtype=np.float64)
        if not np.all(np.isfinite(c)):
            raise ValueError(f"coc must be finite, got {coc!r}")
        inv = 1.0 / self.focus_distance - c / self.coc_scale
        if clip:
            inv = np.maximum(inv, 0.0)
        elif np.any(inv < 0):
            limit = self.coc_scale / self.focus_distance
            raise ValueError(f"coc must be <= {limit:.6g} px (a plane at infinity) for this camera, got {coc!r}")
        with np.errstate(divide="ignore"):
            z = np.where(inv == 0, math.inf, 1.0 / np.where(inv == 0, 1.0, inv))
        return float(z) if np.ndim(z) == 0 else z

    # -- the camera in a file's header ------------------------------------
    def to_attributes(self, prefix) -> dict:
        """The header attributes that describe this camera: ``{prefix + field: value}`` for
        each of :data:`FIELDS` (files use ``defocus_cl.io.ATTR_PREFIX``), and for each of
        :data:`LENS_FIELDS` where the lens has a tilt or vignetting.

        >>> cam = ThinLens(focal_length=0.05, f_number=2, focus_distance=2.0, pixel_pitch=5e-6)
        >>> ThinLens.from_attributes(cam.to_attributes("lens:"), "lens:") == cam
        True
        >>> sorted(cam.with_lens(vignetting=1.0).to_attributes("")) == sorted(FIELDS + ("vignetting",))
        True
        """
        out = {prefix + f: float(getattr(self, f)) for f in FIELDS}
        if self.tilted:
            out[prefix + "focus_tilt_x"], out[prefix + "focus_tilt_y"] = (float(t) for t in self.focus_tilt)
        if self.vignetting:
            out[prefix + "vignetting"] = float(self.vignetting)
        return out

    @classmethod
    def from_attributes(cls, attributes, prefix):
        """The camera that :meth:`to_attributes` wrote into ``attributes`` (a header's dict),
        or None when it holds none of them.  Raises ``ValueError`` naming the missing
        attributes of a partial camera (a tilt or vignetting without the four is one), and
        ``ValueError``/``TypeError`` naming the attribute for a value that is not a finite
        positive number (a finite one for :data:`LENS_FIELDS`) or a lens value out of range."""
        present = [f for f in FIELDS + LENS_FIELDS if prefix + f in attributes]
        if not present:
            return None
        missing = [prefix + f for f in FIELDS if f not in present]
        if missing:
            raise ValueError(f"has a partial camera: missing {', '.join(missing)}")
        cam = cls(**{f: finite_positive(prefix + f, attributes[prefix + f]) for f in FIELDS})
        lens = {k: finite_real(prefix + k, attributes[prefix + k]) for k in LENS_FIELDS if prefix + k in attributes}
        if not lens:
            return cam
        tilt = (lens.get("focus_tilt_x", 0.0), lens.get("focus_tilt_y", 0.0))
        try:
            return cam.with_lens(focus_tilt=tilt, vignetting=lens.get("vignetting", 0.0))
        except ValueError as exc:
            named = ", ".join(f"{prefix}{k} = {v!r}" for k, v in lens.items())
            raise ValueError(f"has a lens out of range ({named}): {exc}") from None
