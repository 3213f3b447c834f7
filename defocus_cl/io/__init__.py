"""Image files through OpenImageIO, and the sRGB decoding of arrays held in memory.

Everything that leaves :func:`read_image` (and :func:`decode_array`) is **linear,
premultiplied RGBA**, ``(H, W, 4)``, whatever the file or array held:

* float files (EXR half/float, float TIFF) are taken as linear; EXR is
  premultiplied by definition, other files as their header says;
* 8/16-bit files (PNG, TIFF, JPEG) are sRGB-encoded (unless the header names
  a linear colour space) with straight alpha (PNG always; TIFF as marked).

OIIO's own alpha handling is switched off on both sides
(``oiio:UnassociatedAlpha = 1``): by default it premultiplies 8-bit data on
read *in the encoded space* and un-premultiplies on write, which would be a
second, gamma-wrong conversion.  Here the one path is: decode to float,
un-premultiply if the file was premultiplied-and-encoded, sRGB to linear on
straight colour, then premultiply exactly once.  Writing PNG/TIFF is the
reverse: un-premultiply, clip to ``[0, 1]``, linear to sRGB, quantise, and
write with straight alpha.

OIIO reports errors by return value, not exceptions: every call is checked and a failure
raises :class:`ImageIOError` naming the file.  Every write goes to a temporary name in the
output's directory and is renamed into place, so a failed or interrupted write never
leaves a broken or half-overwritten file.

The rooms (every public name is importable from here):

* :mod:`~defocus_cl.io.colour`: sRGB transfer functions, the alpha and colour-space
  choices (:data:`ALPHA_MODES`, :data:`COLORSPACES`, :data:`ENCODINGS`), :func:`decode_array`;
* :mod:`~defocus_cl.io.read`: whole images, rows, headers, depth maps, EXR parts;
* :mod:`~defocus_cl.io.regions`: :class:`ImageRegions` (region by region, tiled cache),
  :func:`scan_image`;
* :mod:`~defocus_cl.io.write`: :func:`write_image`, :func:`write_parts`,
  :class:`StreamWriter`, :func:`atomic_path`;
* :mod:`~defocus_cl.io.deep`: deep EXR samples;
* ``_oiio`` (the only module that imports OpenImageIO, on first use) and ``_pixels``
  (file pixels to linear premultiplied RGBA): shared internals.
"""
from __future__ import annotations

from ._oiio import ATTR_PREFIX, COLOUR_CHANNELS, OUTPUT_FORMATS, ImageIOError
from .colour import (ALPHA_MODES, COLORSPACES, ENCODINGS, decode_array, linear_to_srgb, srgb_level,
                     srgb_to_linear)
from .deep import is_deep, read_deep, write_deep
from .read import (DEPTH_CHANNELS, read_depth, read_header, read_image, read_part_headers, read_parts,
                   read_rows, read_spec)
from .regions import CACHE_ENV, CACHE_TILE, ImageRegions, cache_dir, scan_image
from .write import HALF_MAX, StreamWriter, atomic_path, write_image, write_parts

__all__ = ["ImageIOError", "read_image", "read_depth", "read_rows", "read_spec", "read_header", "read_parts",
           "write_image", "ImageRegions", "scan_image", "cache_dir", "write_parts", "read_part_headers", "StreamWriter",
           "atomic_path", "srgb_to_linear", "linear_to_srgb", "HALF_MAX", "OUTPUT_FORMATS",
           "ATTR_PREFIX", "is_deep", "read_deep", "write_deep", "DEPTH_CHANNELS", "CACHE_TILE", "CACHE_ENV",
           "ALPHA_MODES", "COLORSPACES", "ENCODINGS", "decode_array", "srgb_level", "COLOUR_CHANNELS"]
