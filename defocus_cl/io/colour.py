"""How stored values stand for light: the sRGB transfer functions, the alpha and colour-space
conventions, and the decoding of an image held in memory (NumPy only; no OpenImageIO).

The readers of :mod:`defocus_cl.io` decode files with the same functions; :func:`decode_array`
does for an array what :func:`defocus_cl.io.read_image` does for a file.
"""
from __future__ import annotations

import numpy as np

from .._arrays import is_device_array
from .._validate import choice

__all__ = ["ALPHA_MODES", "COLORSPACES", "ENCODINGS", "srgb_to_linear", "linear_to_srgb", "decode_array",
           "srgb_level", "check_conventions"]

#: how colour relates to alpha: ``"auto"`` (the format's convention: premultiplied for linear
#: floats and EXR, straight for sRGB-encoded values and PNG), or either one named
ALPHA_MODES = ("auto", "straight", "premultiplied")
#: how a file's values encode light: ``"auto"`` (8/16-bit data sRGB unless the header names a
#: linear space, float data linear), or either one named
COLORSPACES = ("auto", "srgb", "linear")
#: how an array's values encode light (:func:`decode_array`)
ENCODINGS = ("linear", "srgb")


def check_conventions(alpha, colorspace):
    """Raise ``ValueError`` naming the argument and value unless ``alpha`` is one of
    :data:`ALPHA_MODES` and ``colorspace`` one of :data:`COLORSPACES`."""
    choice("alpha", alpha, ALPHA_MODES)
    choice("colorspace", colorspace, COLORSPACES)


# ---------------------------------------------------------------------------
# sRGB transfer functions (IEC 61966-2-1), float64
# ---------------------------------------------------------------------------
def srgb_to_linear(v):
    """sRGB-encoded values in ``[0, 1]`` to linear light (IEC 61966-2-1), float64.

    The decoding every 8/16-bit file gets on reading; for an integer array in memory,
    ``srgb_to_linear(arr / 255)`` (or ``/ 65535``) gives what ``Layer`` and
    ``Scene.from_depth`` take (:func:`decode_array` does it and handles alpha).

    >>> srgb_to_linear([0.0, 0.5, 1.0]).round(4).tolist()
    [0.0, 0.214, 1.0]
    """
    v = np.asarray(v, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((np.maximum(v, 0.04045) + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(v):
    """Linear values in ``[0, 1]`` to sRGB encoding."""
    v = np.asarray(v, dtype=np.float64)
    return np.where(v <= 0.0031308, v * 12.92, 1.055 * np.maximum(v, 0.0031308) ** (1.0 / 2.4) - 0.055)


# ---------------------------------------------------------------------------
# arrays in memory
# ---------------------------------------------------------------------------
_FLOATS = (np.float16, np.float32, np.float64)


def decode_array(image, *, encoding="linear", alpha_mode="auto", name="image"):
    """An image held in memory as linear premultiplied RGBA, and its sRGB levels.

    Parameters
    ----------
    image : array_like or pyopencl.array.Array, shape (H, W, C), C in {1, 3, 4}
        Grey, colour, or colour and alpha (the last channel).
    encoding : {"linear", "srgb"}
        ``"linear"``: floats of linear light (float16/32/64); an integer array is refused.
        ``"srgb"``: sRGB-encoded values, integers (uint8/uint16 codes, bool, each divided by
        its type's largest value) or floats in ``[0, 1]``; the colour is decoded with
        :func:`srgb_to_linear`, the alpha taken as it is.
    alpha_mode : {"auto", "straight", "premultiplied"}
        How colour relates to alpha (:data:`ALPHA_MODES`).  ``"auto"``: premultiplied for
        linear floats, straight for sRGB values (the conventions of EXR and PNG files).
        sRGB colour premultiplied in its encoded space is un-premultiplied before it is
        decoded.  Straight colour is multiplied by alpha clipped to ``[0, 1]``; the alpha
        itself is returned as given, for ``Layer`` to check.
    name : str
        What the messages call the input.

    Returns
    -------
    rgba : ndarray, shape (H, W, 4)
        Linear premultiplied RGBA (alpha 1 where the input has none): float64 for sRGB input
        and float64 input, else float32.  Linear premultiplied RGBA input comes back as it
        was, not copied.
    levels : ndarray, shape (H, W), or None
        For sRGB input, each pixel's largest encoded colour channel in ``[0, 1]`` (the
        ``encoded_max`` of :func:`defocus_cl.rgbd.recover_highlights`), as stored; ``None``
        for linear input (:func:`srgb_level` computes it).

    Raises
    ------
    TypeError
        An integer or bool array without ``encoding="srgb"``, or a dtype that is neither
        float nor integer (names the input and its dtype).
    ValueError
        An unknown ``encoding`` or ``alpha_mode``, or a shape that is not (H, W, 1|3|4).

    Examples
    --------
    >>> import numpy as np
    >>> rgba, levels = decode_array(np.array([[[255, 128, 0, 128]]], np.uint8), encoding="srgb")
    >>> rgba.round(4).tolist(), levels.tolist()
    ([[[0.502, 0.1084, 0.0, 0.502]]], [[1.0]])
    """
    choice("encoding", encoding, ENCODINGS)
    choice("alpha_mode", alpha_mode, ALPHA_MODES)
    a = np.asarray(image.get() if is_device_array(image) else image)
    integer = a.dtype == np.bool_ or np.issubdtype(a.dtype, np.integer)
    if integer and encoding != "srgb":
        raise TypeError(
            f"{name} has dtype {a.dtype}; pass encoding='srgb' to decode sRGB integers "
            "(defocus_cl.io.srgb_to_linear does it: srgb_to_linear(arr / 255)), or linear floats")
    if not integer and a.dtype.type not in _FLOATS:
        raise TypeError(f"{name} has unsupported dtype {a.dtype}; use float16, float32 or float64")
    if a.ndim != 3 or a.shape[2] not in (1, 3, 4):
        raise ValueError(f"{name} must have shape (H, W, C) with C in {{1, 3, 4}}, got shape {a.shape}")
    srgb = encoding == "srgb"
    straight = alpha_mode == "straight" or (alpha_mode == "auto" and srgb)
    has_alpha = a.shape[2] == 4
    if not srgb and has_alpha and not straight:
        return a, None
    dtype = np.float64 if srgb or a.dtype == np.float64 else np.float32
    if srgb:
        if integer:
            enc = a.astype(np.float64) / (1.0 if a.dtype == np.bool_ else float(np.iinfo(a.dtype).max))
        else:
            enc = np.asarray(a, np.float64)
        col, alpha = enc[..., :3], (enc[..., 3] if has_alpha else None)
        if alpha is not None and not straight:  # premultiplied in the encoded space: undone first
            with np.errstate(divide="ignore", invalid="ignore"):
                col = np.where(alpha[..., None] > 0, col / np.where(alpha > 0, alpha, 1.0)[..., None], 0.0)
        levels = col.max(axis=2)
        col = srgb_to_linear(col)
    else:
        col, alpha, levels = a[..., :3], (a[..., 3] if has_alpha else None), None
    out = np.empty(a.shape[:2] + (4,), dtype)
    out[..., :3] = col
    if alpha is None:
        out[..., 3] = 1.0
    else:
        out[..., 3] = alpha
        out[..., :3] *= np.clip(out[..., 3:4], 0.0, 1.0)
    return out, levels


def srgb_level(rgba):
    """Each pixel's largest straight colour channel, clipped to ``[0, 1]`` and sRGB-encoded:
    the level an 8-bit file of the linear premultiplied ``rgba`` (``(H, W, 4)``) would store,
    over 255, as :func:`decode_array` gives it for sRGB input.  ``(H, W)`` float64."""
    a = np.asarray(rgba)
    alpha = a[..., 3:4]
    straight = np.where(alpha > 0, a[..., :3] / np.maximum(alpha, 1e-30), 0.0)
    return linear_to_srgb(np.clip(straight, 0, 1)).max(axis=2)
