"""Apertures by name: ``get_aperture`` resolves a built-in name, ``"polygon:N"``, an image file
(``"rgbimage:PATH"``: a colour aperture, one kernel per channel) or an instance; an image file is
read once per file version."""
from __future__ import annotations

import os

from .._cache import LRU
from .base import Aperture
from .disk import Disk
from .gaussian import Gaussian
from .image import ImageAperture
from .polygon import Polygon
from ._squeeze import Squeezable, check_squeeze

#: file extensions :func:`get_aperture` reads as an :class:`ImageAperture`
IMAGE_EXTENSIONS = (".png", ".exr", ".tif", ".tiff", ".jpg", ".jpeg")
_IMAGE_FILES = LRU(8)  # ImageApertures read from files, by (path, mtime, size, channels)
#: the name prefixes of an image file, and the ``channels`` each gives :class:`ImageAperture`
IMAGE_PREFIXES = {"image:": "luminance", "rgbimage:": "rgb"}


def _image_aperture(path: str, channels: str = "luminance") -> ImageAperture:
    """An :class:`ImageAperture` of ``path``, read once per file version."""
    st = os.stat(path)
    key = (os.path.abspath(path), st.st_mtime_ns, st.st_size, channels)
    ap = _IMAGE_FILES.get(key)
    if ap is None:
        ap = ImageAperture(path, channels=channels)
        _IMAGE_FILES.put(key, ap)
    return ap


def is_image_path(name) -> bool:
    """Whether an aperture name is an image file (``image:PATH``, ``rgbimage:PATH``, or a name
    ending in one of :data:`IMAGE_EXTENSIONS`) rather than a built-in aperture."""
    return isinstance(name, str) and (name.startswith(tuple(IMAGE_PREFIXES))
                                      or os.path.splitext(name)[1].lower() in IMAGE_EXTENSIONS)


def split_image_name(name: str):
    """``(prefix, path)`` of an image aperture name: ``("rgbimage:", "b.png")`` for
    ``"rgbimage:b.png"``, ``("", "b.png")`` for a bare path."""
    for prefix in IMAGE_PREFIXES:
        if name.startswith(prefix):
            return prefix, name[len(prefix):]
    return "", name


APERTURES = {"disk": Disk, "gaussian": Gaussian, "polygon": Polygon}


def get_aperture(aperture, *, squeeze=None) -> Aperture:
    """Resolve ``"disk"``, ``"gaussian"``, ``"polygon"`` / ``"polygon:N"``, an image file
    (``"bokeh.png"`` or ``"image:PATH"``: an :class:`ImageAperture`; ``"rgbimage:PATH"``: one
    with ``channels="rgb"``, a kernel per colour channel) or an :class:`Aperture`.

    ``squeeze`` (None: the aperture's own) gives the aperture that squeeze (a copy where it
    differs): the disk, the polygon and image apertures take one (``0.25 <= s <= 4``); any other
    aperture takes only ``squeeze=1``, which leaves it as it is."""
    ap = _resolve(aperture)
    if squeeze is None:
        return ap
    s = check_squeeze(squeeze)
    if isinstance(ap, Squeezable):
        return ap if ap.squeeze == s else ap.with_squeeze(s)
    if s != 1.0:
        raise ValueError(f"aperture {ap.name!r} takes no squeeze (disk, polygon and image apertures do), "
                         f"got squeeze={squeeze!r}")
    return ap


def _resolve(aperture) -> Aperture:
    if isinstance(aperture, Aperture):
        return aperture
    if is_image_path(aperture) and aperture.partition(":")[0] not in APERTURES:
        prefix, path = split_image_name(aperture)
        if not os.path.isfile(path):
            raise ValueError(f"aperture image {path!r}: no such file")
        return _image_aperture(path, IMAGE_PREFIXES.get(prefix, "luminance"))
    if isinstance(aperture, str):
        name, _, arg = aperture.partition(":")
        if name in APERTURES:
            if arg:
                if name != "polygon":
                    raise ValueError(f"aperture {aperture!r}: only 'polygon:N' takes a parameter")
                try:
                    return Polygon(int(arg))
                except ValueError:
                    raise ValueError(f"aperture {aperture!r}: 'polygon:N' needs an integer N >= 3") from None
            return APERTURES[name]()
    raise ValueError(f"aperture must be one of {sorted(APERTURES)} (or 'polygon:N', an image file, 'rgbimage:PATH', "
                     "or an Aperture), "
                     f"got {aperture!r}")
