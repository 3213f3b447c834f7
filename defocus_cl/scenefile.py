"""Scene files: a TOML description, or a layered (multi-part) EXR.

TOML (paths relative to the file; distances in metres, ``coc`` in pixels)::

    [camera]                      # needed when a layer gives a depth
    focal_length = 0.085          # metres: 85 mm
    f_number = 1.4
    focus_distance = 2.0
    sensor_width = 0.036          # or pixel_pitch = 9.375e-5 (metres)

    [defaults]                    # optional; the command line overrides them
    model = "coombs"              # convolve | mcb | coombs | rpb | auto
    aperture = "disk"             # disk | gaussian | polygon | polygon:N | an image ("bokeh.png"; "rgbimage:bokeh.png": a kernel per colour)
    squeeze = 2.0                 # optional: anamorphic, the blur twice as tall as wide (0.25..4)
    boundary = "epc"              # zero | epc
    samples = 128                 # rpb aperture samples
    nonfinite = "raise"           # raise | zero: NaN/Inf colour where alpha > 0 (a layer may say too)

    [[layers]]                    # any order; sorted by depth
    name = "foreground"           # optional (default: the image's stem)
    image = "fg.png"
    depth = 1.2                   # or coc = -9.5 (signed pixels, < 0 in front)
    alpha = "auto"                # auto | straight | premultiplied
    colorspace = "auto"           # auto | srgb | linear
    subimage = 0                  # optional: part of a multi-part file

A sequence (``defocus-cl sweep --frames 1001-1100``, ``load_scene(path, frame=1001)``):
an image may carry one printf frame field (``image = "fg.%04d.exr"``), and the camera
may be keyed per frame -- ``focus_distance`` and ``f_number``, interpolated linearly in
their inverse (the blur radius is linear in ``1/focus_distance`` and in ``1/f_number``)
between keys and held before the first and after the last::

    [[camera.keys]]
    frame = 1001
    focus_distance = 2.0

Layered EXR: one part per layer, each with a float attribute
``defocus_cl:depth`` (metres) or ``defocus_cl:coc`` (pixels) and a part
name; the camera is ``defocus_cl:focal_length``, ``defocus_cl:f_number``,
``defocus_cl:focus_distance`` and ``defocus_cl:pixel_pitch`` (all four, or
none) and the defaults ``defocus_cl:default_model`` etc., read from the
first part.  :func:`save_layered_exr` writes one.

Deep EXR (OpenEXR deep samples, docs/deep.md): sliced into layers by circle of confusion
with :func:`defocus_cl.deep.load_deep`, through the camera in its ``defocus_cl:*`` header, or
from TOML as ``[deep] image = "shot.exr"`` (optional ``coc_tolerance``, ``invalid_z``, ``z_scale``) beside
a ``[camera]`` (and ``[defaults]``) instead of ``[[layers]]``.

Every error is a :class:`SceneFileError` naming the file and the key.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
import os
import re

from . import io as dio
from .aperture import check_squeeze, get_aperture, is_image_path
from .aperture.registry import split_image_name
from .camera import FIELDS, ThinLens
from .errors import DefocusError
from .options import APERTURE_OPTIONS, BOUNDARIES, MODELS, NONFINITE, RENDER_DEFAULTS, RENDER_KEYS
from .scene import FileLayer, Layer, Scene

try:  # Python >= 3.11
    import tomllib as _toml
except ImportError:  # pragma: no cover - Python 3.10
    import tomli as _toml

__all__ = ["SceneFile", "SceneFileError", "load_scene", "is_rgbd", "scene_size", "save_layered_exr",
           "camera_attributes", "DEFAULT_KEYS", "check_frames", "frame_camera", "file_defaults", "FRAME_FIELD",
           "frame_fields"]

TOP_KEYS = ("camera", "defaults", "layers", "deep", "rgbd")
DEEP_KEYS = ("image", "coc_tolerance", "invalid_z", "z_scale")
CAMERA_KEYS = ("focal_length", "f_number", "focus_distance", "pixel_pitch", "sensor_width", "focus_tilt", "vignetting")
#: ``[[camera.keys]]``: the frame and the values keyed per frame (interpolated in their inverse)
CAMERA_KEY_KEYS = ("frame", "focus_distance", "f_number")
LAYER_KEYS = ("name", "image", "depth", "coc", "alpha", "colorspace", "subimage", "nonfinite")
#: keys of an ``[rgbd]`` table: a photograph and its depth map (``Scene.from_depth``)
RGBD_KEYS = ("image", "depth", "kind", "scale", "baseline", "focal_px", "disparity_offset", "near", "far",
             "coc_tolerance", "fill", "split_edges", "highlights", "focus_at", "name", "nonfinite")
#: the slice count is known only once the depth is read: the host-memory checks assume this many
RGBD_LAYER_ESTIMATE = 32
#: ``nonfinite`` is the layers' NaN/Inf policy (docs/guarantees.md), ``squeeze`` the aperture's
#: (``APERTURE_OPTIONS``), the others render options
DEFAULT_KEYS = RENDER_KEYS + APERTURE_OPTIONS + ("nonfinite",)
# NONFINITE (a layer's ``nonfinite`` choices) comes from defocus_cl.options, as the render options do
#: old names kept for one release, with a DeprecationWarning: ``old name -> new name``
_DEPRECATED = {"frame_size": "scene_size"}


def __getattr__(name):
    if name in _DEPRECATED:
        import warnings
        new = _DEPRECATED[name]
        warnings.warn(f"defocus_cl.scenefile.{name} is deprecated; use defocus_cl.scenefile.{new}",
                      DeprecationWarning, stacklevel=2)
        return globals()[new]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class SceneFileError(DefocusError, ValueError):
    """A scene file is missing, malformed or inconsistent; the message names the file and key."""


@dataclasses.dataclass
class SceneFile:
    """A scene loaded from a file: the :class:`Scene` plus the file's render defaults."""

    scene: Scene
    defaults: dict
    path: str

    @property
    def camera(self):
        return self.scene.camera


# ---------------------------------------------------------------------------
# value checks
# ---------------------------------------------------------------------------
def _number(path, where, key, value, *, positive=False):
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise SceneFileError(f"{path}: {where} {key} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise SceneFileError(f"{path}: {where} {key} must be finite, got {value!r}")
    if positive and v <= 0:
        raise SceneFileError(f"{path}: {where} {key} must be > 0, got {value!r}")
    return v


def _string(path, where, key, value, valid=None):
    if not isinstance(value, str):
        raise SceneFileError(f"{path}: {where} {key} must be a string, got {value!r}")
    if valid is not None and value not in valid:
        raise SceneFileError(f"{path}: {where} {key} must be one of {list(valid)}, got {value!r}")
    return value


def _unknown(path, where, table, valid):
    extra = [k for k in table if k not in valid]
    if extra:
        raise SceneFileError(f"{path}: unknown key {extra[0]!r} in {where} (valid keys: {', '.join(valid)})")


def _check_defaults(path, where, raw: dict) -> dict:
    out = {}
    for key, value in raw.items():
        if key == "model":
            out[key] = _string(path, where, key, value, MODELS)
        elif key == "boundary":
            out[key] = _string(path, where, key, value, BOUNDARIES)
        elif key == "aperture":
            _string(path, where, key, value)
            if is_image_path(value) and value.partition(":")[0] not in ("polygon",):
                # an image file (an ImageAperture), relative to the scene file; "rgbimage:" (a
                # colour aperture) stays in front of it
                prefix, img = split_image_name(value)
                img = img if os.path.isabs(img) else os.path.join(os.path.dirname(os.path.abspath(path)), img)
                value = ("rgbimage:" if prefix == "rgbimage:" else "") + img
            try:
                get_aperture(value)
            except (ValueError, TypeError, dio.ImageIOError) as exc:
                raise SceneFileError(f"{path}: {where} aperture: {exc}") from None
            out[key] = value
        elif key == "nonfinite":
            out[key] = _string(path, where, key, value, NONFINITE)
        elif key == "samples":
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise SceneFileError(f"{path}: {where} samples must be a positive integer, got {value!r}")
            out[key] = int(value)
        elif key == "squeeze":
            _number(path, where, key, value)   # a finite number, or its error
            try:
                out[key] = check_squeeze(value)
            except ValueError as exc:
                raise SceneFileError(f"{path}: {where} {exc}") from None
    if "squeeze" in out:   # with the file's aperture (a command line may give another, checked there)
        try:
            get_aperture(out.get("aperture", RENDER_DEFAULTS["aperture"]), squeeze=out["squeeze"])
        except ValueError as exc:
            raise SceneFileError(f"{path}: {where} squeeze: {exc}") from None
    return out


def _camera(path, raw, image_width):
    where = "[camera]"
    if not isinstance(raw, dict):
        raise SceneFileError(f"{path}: camera must be a table ([camera]), got {raw!r}")
    _unknown(path, where, raw, CAMERA_KEYS)
    for key in ("focal_length", "f_number", "focus_distance"):
        if key not in raw:
            raise SceneFileError(f"{path}: {where} is missing {key}")
    lens = {}
    if "focus_tilt" in raw:
        t = raw["focus_tilt"]
        if not isinstance(t, list) or len(t) != 2:
            raise SceneFileError(f"{path}: {where} focus_tilt must be two angles [tx, ty] in degrees, got {t!r}")
        lens["focus_tilt"] = tuple(_number(path, where, f"focus_tilt[{i}]", v) for i, v in enumerate(t))
    if "vignetting" in raw:
        lens["vignetting"] = _number(path, where, "vignetting", raw["vignetting"])
    vals = {k: _number(path, where, k, raw[k], positive=True) for k in raw if k not in ("focus_tilt", "vignetting")}
    if vals["focal_length"] >= 1.0:
        raise SceneFileError(f"{path}: {where} focal_length is in metres (50 mm is 0.05), got {raw['focal_length']!r}")
    if ("pixel_pitch" in vals) == ("sensor_width" in vals):
        raise SceneFileError(f"{path}: {where} needs exactly one of pixel_pitch or sensor_width (metres)")
    if image_width is None and "sensor_width" in vals:
        image_width = 1  # validation pass: the real width comes with the first image
    try:
        if "pixel_pitch" in vals:
            return ThinLens(focal_length=vals["focal_length"], f_number=vals["f_number"],
                            focus_distance=vals["focus_distance"], pixel_pitch=vals["pixel_pitch"], **lens)
        return ThinLens.from_sensor_width(focal_length=vals["focal_length"], f_number=vals["f_number"],
                                          focus_distance=vals["focus_distance"],
                                          sensor_width=vals["sensor_width"], image_width=image_width, **lens)
    except ValueError as exc:
        raise SceneFileError(f"{path}: {where} {exc}") from None


# ---------------------------------------------------------------------------
# TOML
# ---------------------------------------------------------------------------
def _layer_progress(progress, k, n, name):
    """``progress`` for the scan of layer ``k`` of ``n``: the layers' rows in one count."""
    if progress is None:
        return None
    return lambda done, total, _what="": progress(k * total + done, n * total,
                                                  f"scanning layer {k + 1}/{n} {name!r}")


def _load_toml(path, stream=False, nonfinite=None, headers=False, frame=None, progress=None, rgbd=None):
    try:
        with open(path, "rb") as fh:
            doc = _toml.load(fh)
    except _toml.TOMLDecodeError as exc:
        raise SceneFileError(f"{path}: invalid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise SceneFileError(f"{path}: not a text file: {exc}") from None
    _unknown(path, "the top level", doc, TOP_KEYS)
    if "deep" in doc:
        return _load_deep_toml(path, doc, headers, frame)
    base = os.path.dirname(os.path.abspath(path))
    if rgbd:
        if "rgbd" not in doc or not isinstance(doc["rgbd"], dict):
            raise SceneFileError(f"{path}: {', '.join(sorted(rgbd))} apply to a photo with a depth map, and this "
                                 "scene file has no [rgbd] table")
        doc = dict(doc, rgbd={**doc["rgbd"], **rgbd})
    if "rgbd" in doc:
        return _load_rgbd(path, doc, base, nonfinite, headers, frame)

    raw_layers = doc.get("layers")
    if raw_layers is None:
        raise SceneFileError(f"{path}: no layers: add one [[layers]] table per layer")
    if not isinstance(raw_layers, list) or not all(isinstance(t, dict) for t in raw_layers):
        raise SceneFileError(f"{path}: layers must be an array of tables ([[layers]]), got {raw_layers!r}")
    if not raw_layers:
        raise SceneFileError(f"{path}: layers is empty: add one [[layers]] table per layer")

    # 1. structure and values of every key, before any image is read
    specs = []
    for i, t in enumerate(raw_layers):
        where = f"layers[{i}]"
        _unknown(path, where, t, LAYER_KEYS)
        if "image" not in t:
            raise SceneFileError(f"{path}: {where} is missing image (a path relative to the scene file)")
        img = _frame_image(path, where, _string(path, where, "image", t["image"]), frame)
        if ("depth" in t) == ("coc" in t):
            raise SceneFileError(f"{path}: {where} needs exactly one of depth (metres) or coc (signed pixels)")
        depth = coc = None
        if "depth" in t:
            depth = _number(path, where, "depth", t["depth"], positive=True)
        else:
            coc = _number(path, where, "coc", t["coc"])
        alpha = _string(path, where, "alpha", t.get("alpha", "auto"), dio.ALPHA_MODES)
        cs = _string(path, where, "colorspace", t.get("colorspace", "auto"), dio.COLORSPACES)
        sub = t.get("subimage", 0)
        if isinstance(sub, bool) or not isinstance(sub, int) or sub < 0:
            raise SceneFileError(f"{path}: {where} subimage must be an integer >= 0, got {sub!r}")
        name = t.get("name")
        if name is not None:
            name = _string(path, where, "name", name)
        nf = None if "nonfinite" not in t else _string(path, where, "nonfinite", t["nonfinite"], NONFINITE)
        specs.append((where, img, name, depth, coc, alpha, cs, sub, nf))

    defaults = doc.get("defaults", {})
    if not isinstance(defaults, dict):
        raise SceneFileError(f"{path}: defaults must be a table ([defaults]), got {defaults!r}")
    _unknown(path, "[defaults]", defaults, DEFAULT_KEYS)
    defaults = _check_defaults(path, "[defaults]", defaults)

    raw_cam, keys = _split_camera_keys(path, doc.get("camera"))
    if raw_cam is None and any(d is not None for _, _, _, d, *_ in specs):
        first = next(w for w, _, _, d, *_ in specs if d is not None)
        raise SceneFileError(f"{path}: {first} gives a depth but the file has no [camera] "
                             "(add one, or give the layer a coc in pixels)")
    if raw_cam is not None:
        _camera(path, raw_cam, None)  # keys and values; sensor_width needs the image width below

    # 2. names, then every image's header (size), then the camera with the real width: all of
    #    it before any pixel is read (a 24000^2 layer takes minutes to scan)
    # the NaN/Inf policy: the caller's (--nonfinite), else the layer's, else [defaults]
    specs = [(where, img, name or os.path.splitext(os.path.basename(img))[0], depth, coc, alpha, cs, sub,
              nonfinite or nf or defaults.get("nonfinite", "raise"))
             for where, img, name, depth, coc, alpha, cs, sub, nf in specs]
    _unique_names(path, [s[2] for s in specs])
    sizes = []
    at = "" if frame is None else f"frame {frame}: "  # a sequence's errors name the frame
    for where, img, name, depth, coc, alpha, cs, sub, nf in specs:
        full = img if os.path.isabs(img) else os.path.join(base, img)
        try:
            h, w, _, _ = dio.read_spec(full, subimage=sub)
        except dio.ImageIOError as exc:
            raise SceneFileError(f"{path}: {at}{where} image {img!r}: {exc}") from None
        sizes.append((where, name, h, w))
    _same_size(path, sizes)
    camera = None if raw_cam is None else _keyed_camera(_camera(path, raw_cam, sizes[0][3]), keys, frame)
    if headers == "meta":
        return camera, defaults
    if headers:
        return sizes[0][2], sizes[0][3], len(specs)

    # 3. the pixels
    layers_in = []
    for k, (where, img, name, depth, coc, alpha, cs, sub, nf) in enumerate(specs):
        full = img if os.path.isabs(img) else os.path.join(base, img)
        try:
            if stream:  # read region by region at render time (validated here, in bands)
                rgba = FileLayer(full, depth=depth, coc=coc, name=name, alpha=alpha, colorspace=cs, subimage=sub,
                                 nonfinite=nf, progress=_layer_progress(progress, k, len(specs), name))
            else:
                rgba = dio.read_image(full, alpha=alpha, colorspace=cs, subimage=sub)
        except dio.ImageIOError as exc:
            raise SceneFileError(f"{path}: {at}{where} image {img!r}: {exc}") from None
        except (ValueError, TypeError) as exc:
            raise SceneFileError(f"{path}: {at}{where}: {exc}") from None
        layers_in.append((where, name, rgba, depth, coc, nf))
    return _build(path, layers_in, camera, defaults, at)


def _load_rgbd(path, doc, base, nonfinite=None, headers=False, frame=None):
    """A TOML ``[rgbd]`` table (a photo and its depth map) beside ``[camera]``: every key and
    both files' headers are checked before a pixel is read.  ``image`` and ``depth`` may name
    frame sequences (``photo.%04d.png``) and the camera may be keyed per frame, as for layers."""
    from .rgbd import DEPTH_KINDS
    raw = doc["rgbd"]
    where = "[rgbd]"
    if not isinstance(raw, dict):
        raise SceneFileError(f"{path}: rgbd must be a table ([rgbd]), got {raw!r}")
    if "layers" in doc:
        raise SceneFileError(f"{path}: give [rgbd] (a photo and its depth map) or [[layers]], not both")
    _unknown(path, where, raw, RGBD_KEYS)
    for key in ("image", "depth"):
        if key not in raw:
            raise SceneFileError(f"{path}: {where} is missing {key} (a path relative to the scene file)")
    files = {k: _frame_image(path, where, _string(path, where, k, raw[k]), frame) for k in ("image", "depth")}
    at = "" if frame is None else f"frame {frame}: "  # a sequence's errors name the frame
    kw = {"kind": _string(path, where, "kind", raw.get("kind", "metric"), DEPTH_KINDS)}
    for key in ("scale", "baseline", "focal_px", "near", "coc_tolerance"):
        if key in raw:
            kw[key] = _number(path, where, key, raw[key], positive=True)
    if "far" in raw:
        far = raw["far"]
        if isinstance(far, bool) or not isinstance(far, numbers.Real) or not far > 0:
            raise SceneFileError(f"{path}: {where} far must be a number > 0 (metres) or inf, got {far!r}")
        kw["far"] = float(far)
    if "disparity_offset" in raw:
        kw["disparity_offset"] = _number(path, where, "disparity_offset", raw["disparity_offset"])
    for key in ("fill", "split_edges", "highlights"):
        if key in raw:
            if not isinstance(raw[key], bool):
                raise SceneFileError(f"{path}: {where} {key} must be true or false, got {raw[key]!r}")
            kw[key] = raw[key]
    if "focus_at" in raw:
        fa = raw["focus_at"]
        if not (isinstance(fa, list) and len(fa) == 2 and all(isinstance(v, int) and not isinstance(v, bool)
                                                              for v in fa)):
            raise SceneFileError(f"{path}: {where} focus_at must be a pixel [x, y] of two integers, got {fa!r}")
        kw["focus_at"] = tuple(fa)
    kw["name"] = _string(path, where, "name", raw.get("name", os.path.splitext(os.path.basename(files["image"]))[0]))
    nf = nonfinite or (None if "nonfinite" not in raw else _string(path, where, "nonfinite", raw["nonfinite"],
                                                                   NONFINITE))
    defaults = doc.get("defaults", {})
    if not isinstance(defaults, dict):
        raise SceneFileError(f"{path}: defaults must be a table ([defaults]), got {defaults!r}")
    _unknown(path, "[defaults]", defaults, DEFAULT_KEYS)
    defaults = _check_defaults(path, "[defaults]", defaults)
    kw["nonfinite"] = nf or defaults.get("nonfinite", "raise")
    raw_cam, keys = _split_camera_keys(path, doc.get("camera"))
    if raw_cam is None:
        raise SceneFileError(f"{path}: [rgbd] needs a [camera] (focal_length, f_number, sensor_width or "
                             "pixel_pitch, and focus_distance unless [rgbd] gives focus_at)")
    if isinstance(raw_cam, dict) and "focus_at" in kw:
        if "focus_distance" in raw_cam:
            raise SceneFileError(f"{path}: give [camera] focus_distance or [rgbd] focus_at, not both")
        if any("focus_distance" in k for _, k in keys):
            raise SceneFileError(f"{path}: give [[camera.keys]] focus_distance or [rgbd] focus_at, not both")
        raw_cam = dict(raw_cam, focus_distance=1e6)   # a placeholder: focus_at replaces it
    _camera(path, raw_cam, None)
    full = {k: (v if os.path.isabs(v) else os.path.join(base, v)) for k, v in files.items()}
    sizes = {}
    for key in ("image", "depth"):
        try:
            h, w, _, _ = dio.read_spec(full[key])
        except dio.ImageIOError as exc:
            raise SceneFileError(f"{path}: {at}{where} {key} {files[key]!r}: {exc}") from None
        sizes[key] = (h, w)
    if sizes["image"] != sizes["depth"]:
        (hi, wi), (hd, wd) = sizes["image"], sizes["depth"]
        raise SceneFileError(f"{path}: {where} depth {files['depth']!r} of {wd} x {hd} px differs from image "
                             f"{files['image']!r} of {wi} x {hi} px; they must have the same size")
    camera = _keyed_camera(_camera(path, raw_cam, sizes["image"][1]), keys, frame)
    if headers == "meta":
        return camera, defaults
    if headers:
        return sizes["image"][0], sizes["image"][1], RGBD_LAYER_ESTIMATE
    try:
        depth = dio.read_depth(full["depth"])
    except dio.ImageIOError as exc:
        raise SceneFileError(f"{path}: {at}{where} depth {files['depth']!r}: {exc}") from None
    try:
        scene = Scene.from_depth(full["image"], depth, camera=camera, **kw)
    except dio.ImageIOError as exc:
        raise SceneFileError(f"{path}: {at}{where} image {files['image']!r}: {exc}") from None
    except (ValueError, TypeError) as exc:
        raise SceneFileError(f"{path}: {at}{where} depth {files['depth']!r}: {exc}") from None
    return SceneFile(scene=scene, defaults=defaults, path=path)


def is_rgbd(path) -> bool:
    """Whether ``path`` is a TOML scene file with an ``[rgbd]`` table (False for anything else,
    unreadable files included: :func:`load_scene` reports those)."""
    path = os.fspath(path)
    if os.path.splitext(path)[1].lower() != ".toml":
        return False
    try:
        with open(path, "rb") as fh:
            return "rgbd" in _toml.load(fh)
    except (OSError, ValueError):
        return False


def _nonfinite(path, value):
    if value is not None and value not in NONFINITE:
        raise ValueError(f"{path}: nonfinite must be one of {list(NONFINITE)}, got {value!r}")
    return value


def _unique_names(path, names):
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup is not None:
        raise SceneFileError(f"{path}: layer name {dup!r} is used twice; give each layer its own name")


def _same_size(path, sizes):
    """``sizes``: ``(where, name, height, width)`` per layer, from the headers."""
    where0, name0, h0, w0 = sizes[0]
    for where, name, h, w in sizes[1:]:
        if (h, w) != (h0, w0):
            raise SceneFileError(f"{path}: {where}: layer {name!r} of {w} x {h} px differs from layer {name0!r} "
                                 f"({where0}) of {w0} x {h0} px; every layer must have the same size")


def _build(path, layers_in, camera, defaults, at=""):
    layers = []
    for where, name, rgba, depth, coc, nonfinite in layers_in:
        if isinstance(rgba, Layer):  # a FileLayer, built and validated already
            layers.append(rgba)
            continue
        try:
            layers.append(Layer(rgba, depth=depth, coc=coc, name=name, nonfinite=nonfinite))
        except (ValueError, TypeError) as exc:
            raise SceneFileError(f"{path}: {at}{where}: {exc}") from None
    try:  # names were checked from the file, before any pixel was read
        scene = Scene(layers, camera=camera)
    except (ValueError, TypeError) as exc:
        raise SceneFileError(f"{path}: {exc}") from None
    return SceneFile(scene=scene, defaults=defaults, path=path)


# ---------------------------------------------------------------------------
# sequences: per-frame images and camera keys
# ---------------------------------------------------------------------------
#: a printf integer field that numbers the frames of a sequence: ``%04d``, ``%d``
FRAME_FIELD = re.compile(r"%[-+ #0]*\d*[diu]")


def frame_fields(pattern):
    """``(fields, well_formed)`` of a frame pattern: how many :data:`FRAME_FIELD` it holds
    (``%%`` is a literal percent sign), and whether it is one such field and no other ``%``.

    >>> from defocus_cl.scenefile import frame_fields
    >>> frame_fields("out.%04d.exr"), frame_fields("plate.exr"), frame_fields("%d_%d.exr")
    ((1, True), (0, False), (2, False))
    """
    rest = pattern.replace("%%", "")
    n = len(FRAME_FIELD.findall(rest))
    return n, n == 1 and rest.count("%") == 1


def _frame_image(path, where, img, frame):
    """``img`` with its printf frame field (if any) filled with ``frame``."""
    fields, well_formed = frame_fields(img)
    if not fields:
        return img
    if not well_formed:
        raise SceneFileError(f"{path}: {where} image {img!r}: a sequence needs one frame-number field "
                             "such as %04d")
    if frame is None:
        raise SceneFileError(f"{path}: {where} image {img!r} names a frame sequence: give a frame "
                             "(sweep --frames A-B, or load_scene(..., frame=N))")
    return img % int(frame)


def _split_camera_keys(path, raw_cam):
    """``([camera] without its keys, [(frame, {key: value}), ...] sorted by frame)``."""
    if not isinstance(raw_cam, dict) or "keys" not in raw_cam:
        return raw_cam, []
    raw_cam = dict(raw_cam)
    raw = raw_cam.pop("keys")
    if not isinstance(raw, list) or not all(isinstance(t, dict) for t in raw) or not raw:
        raise SceneFileError(f"{path}: camera.keys must be a non-empty array of tables ([[camera.keys]]), "
                             f"got {raw!r}")
    keys = []
    for i, t in enumerate(raw):
        where = f"camera.keys[{i}]"
        _unknown(path, where, t, CAMERA_KEY_KEYS)
        f = t.get("frame")
        if isinstance(f, bool) or not isinstance(f, int):
            raise SceneFileError(f"{path}: {where} needs frame = an integer frame number, got {f!r}")
        vals = {k: _number(path, where, k, t[k], positive=True) for k in CAMERA_KEY_KEYS[1:] if k in t}
        if not vals:
            raise SceneFileError(f"{path}: {where} keys nothing: give focus_distance and/or f_number")
        keys.append((f, vals))
    frames = [f for f, _ in keys]
    dup = next((f for f in frames if frames.count(f) > 1), None)
    if dup is not None:
        raise SceneFileError(f"{path}: camera.keys: frame {dup} is keyed twice")
    return raw_cam, sorted(keys, key=lambda k: k[0])


def _keyed(keys, name, frame):
    """The keyed value of ``name`` at ``frame`` (None: not keyed): linear in ``1/value`` between
    the two keys around it, held outside them."""
    pts = [(f, v[name]) for f, v in keys if name in v]
    if not pts:
        return None
    if frame <= pts[0][0]:
        return pts[0][1]
    for (f0, v0), (f1, v1) in zip(pts, pts[1:]):
        if frame <= f1:
            t = (frame - f0) / (f1 - f0)
            return 1.0 / ((1 - t) / v0 + t / v1)
    return pts[-1][1]


def _keyed_camera(camera, keys, frame):
    """``camera`` with its keyed values at ``frame`` (unchanged without keys or a frame)."""
    if not keys or frame is None:
        return camera
    focus, fnum = _keyed(keys, "focus_distance", frame), _keyed(keys, "f_number", frame)
    if focus is not None:
        camera = camera.with_focus(focus)
    if fnum is not None:
        camera = camera.with_f_number(fnum)
    return camera


def check_frames(path, frames):
    """Check every frame of a sequence from the scene file's text and the images' headers (no
    pixel read): a missing or mismatched image is a :class:`SceneFileError` naming the frame.
    Returns ``(height, width, number of layers)``, the same for every frame."""
    size = None
    for f in frames:
        got = _dispatch(path, headers=True, frame=f)
        if size is not None and got != size:
            raise SceneFileError(f"{path}: frame {f}: {got[1]} x {got[0]} px with {got[2]} layer(s) differs from "
                                 f"frame {frames[0]} ({size[1]} x {size[0]} px, {size[2]} layer(s))")
        size = got
    return size


# ---------------------------------------------------------------------------
# layered EXR
# ---------------------------------------------------------------------------
def camera_attributes(camera) -> dict:
    """Header attributes describing ``camera`` (empty for ``None``)."""
    return {} if camera is None else camera.to_attributes(dio.ATTR_PREFIX)


def _load_exr(path, stream=False, nonfinite=None, headers=False, progress=None):
    try:  # every header first: the pixels are read only once every check passed
        parts = dio.read_part_headers(path)
        sizes = [dio.read_spec(path, subimage=k)[:2] for k in range(len(parts))]
    except dio.ImageIOError as exc:
        raise SceneFileError(str(exc)) from None
    P = dio.ATTR_PREFIX
    first = parts[0][1]
    raw = {key: first[P + "default_" + key] for key in DEFAULT_KEYS if P + "default_" + key in first}
    defaults = _check_defaults(path, "part 0", raw)
    policy = nonfinite or defaults.get("nonfinite", "raise")
    layers_in = []
    for k, (name, attrs) in enumerate(parts):
        where = f"part {k}" + (f" ({name!r})" if name else "")
        depth, coc = attrs.get(P + "depth"), attrs.get(P + "coc")
        if (depth is None) == (coc is None):
            raise SceneFileError(f"{path}: {where} needs exactly one float attribute {P}depth (metres) or "
                                 f"{P}coc (signed pixels); it has "
                                 f"{sorted(attrs) or 'no defocus_cl attributes'}")
        key = P + ("depth" if depth is not None else "coc")
        val = _number(path, where, key, depth if depth is not None else coc, positive=depth is not None)
        d, c = (val if depth is not None else None), (val if coc is not None else None)
        layers_in.append((where, name or f"part{k}", None, d, c))
    _unique_names(path, [lay[1] for lay in layers_in])
    _same_size(path, [(where, name, h, w) for (where, name, *_), (h, w) in zip(layers_in, sizes)])
    try:
        camera = ThinLens.from_attributes(first, P)
    except (TypeError, ValueError) as exc:
        raise SceneFileError(f"{path}: part 0 {exc}") from None
    if camera is None and any(d is not None for _, _, _, d, _ in layers_in):
        raise SceneFileError(f"{path}: parts give {P}depth but part 0 has no camera attributes "
                             f"({', '.join(P + a for a in FIELDS)})")
    if headers == "meta":
        return camera, defaults
    if headers:
        return sizes[0][0], sizes[0][1], len(parts)
    # the pixels: streaming reads each part region by region at render time (scanned here)
    try:
        pixels = [None] * len(parts) if stream else [rgba for _, _, rgba in dio.read_parts(path)]
    except dio.ImageIOError as exc:
        raise SceneFileError(str(exc)) from None
    for k, ((where, name, _, d, c), rgba) in enumerate(zip(layers_in, pixels)):
        if stream:
            try:
                rgba = FileLayer(path, depth=d, coc=c, name=name, subimage=k, nonfinite=policy,
                                 progress=_layer_progress(progress, k, len(parts), name))
            except (ValueError, TypeError, dio.ImageIOError) as exc:
                raise SceneFileError(f"{path}: {where}: {exc}") from None
        layers_in[k] = (where, name, rgba, d, c, policy)
    return _build(path, layers_in, camera, defaults)


def save_layered_exr(path, scene: Scene, *, defaults=None, half=False):
    """Write ``scene`` as a layered EXR (one part per input layer), atomically."""
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be a defocus_cl.Scene, got {type(scene).__name__}")
    P = dio.ATTR_PREFIX
    common = camera_attributes(scene.camera)
    for key, value in (defaults or {}).items():
        if key not in DEFAULT_KEYS:
            raise ValueError(f"unknown default {key!r} (valid: {', '.join(DEFAULT_KEYS)})")
        if value is not None:
            common[P + "default_" + key] = value
    parts = []
    for lay in scene.input_layers:
        attrs = {P + "depth": lay.depth} if lay.depth is not None else {P + "coc": lay.coc}
        parts.append((lay.name, lay.rgba, attrs))
    return dio.write_parts(path, parts, half=half, attributes=common)


def scene_size(path, frame=None):
    """``(height, width, number of layers)`` of the scene a file describes (at ``frame`` of a
    sequence), from its text and the images' headers: every check :func:`load_scene` makes
    without pixels, and no pixel read (a deep EXR's samples are read, not composited:
    :func:`defocus_cl.deep.sliced_size`).  (``frame_size``, its old name, is deprecated.)"""
    return _dispatch(path, headers=True, frame=frame)


def frame_camera(path, frame=None):
    """The camera of a scene file at ``frame`` (None: the layers give coc), from its text and the
    images' headers: no pixel read."""
    return _dispatch(path, headers="meta", frame=frame)[0]


def file_defaults(path, frame=None) -> dict:
    """The render defaults of a scene file (``[defaults]``, or a layered EXR's), checked; no
    pixel read (``frame``: a frame of a sequence, whose images' headers are read)."""
    return _dispatch(path, headers="meta", frame=frame)[1]


def load_scene(path, *, stream=False, nonfinite=None, frame=None, progress=None, rgbd=None) -> SceneFile:
    """Load a ``.toml`` scene file or a layered ``.exr`` as a :class:`SceneFile`.

    ``stream=True``: the layers are :class:`~defocus_cl.FileLayer` objects (one per image
    file, or per part of a layered EXR), read region by region when rendered (with
    :func:`defocus_cl.render_to_file` the frame streams through; each layer is scanned once
    here).  ``nonfinite`` ("raise" or "zero"), when given, is every layer's NaN/Inf policy
    (:class:`~defocus_cl.Layer`), over the file's ``nonfinite`` keys.  ``progress(done,
    total, what)``: called as the streamed layers are scanned (rows of every layer).

    Every check that needs no pixels -- keys and values, layer names, the images' sizes (from
    their headers), the camera -- runs for every layer before any pixel is read.

    ``frame``: the frame of a sequence (a TOML file's ``%04d`` images and
    ``[[camera.keys]]``; see the module docs); a layered EXR is the same at every frame.

    ``rgbd``: ``[rgbd]`` keys that override the file's own, checked as the file's are
    (``{"highlights": True, "fill": False}``: the CLI's ``--highlights`` and ``--no-fill``);
    only for a file with an ``[rgbd]`` table."""
    return _dispatch(path, stream=stream, nonfinite=nonfinite, frame=frame, progress=progress, rgbd=rgbd)


def _is_deep(path):
    try:
        return dio.is_deep(path)
    except dio.ImageIOError:
        return False  # the layered EXR loader reports the file's problem


def _load_deep(path, camera, options, headers=False, where=None):
    """A deep EXR (docs/deep.md) sliced into layers; ``camera`` None: the file's own."""
    from .deep import load_deep, sliced_size
    try:
        if headers == "meta":  # the camera: given, else the file's own (its samples are read and kept)
            return (camera if camera is not None else load_deep(path, **options).camera), {}
        if headers:  # the samples' depths, no pixel composited (a deep file has no cheaper header)
            return sliced_size(path, camera=camera, **options)
        scene = load_deep(path, camera=camera, **options)
    except (DefocusError, ValueError, TypeError) as exc:
        raise SceneFileError(f"{where}: {exc}" if where else str(exc)) from None
    return SceneFile(scene=scene, defaults={}, path=path)


def _load_deep_toml(path, doc, headers, frame=None):
    """``[deep] image = ...`` (with ``coc_tolerance``, ``invalid_z``, ``z_scale``) beside a ``[camera]``."""
    raw = doc["deep"]
    if not isinstance(raw, dict):
        raise SceneFileError(f"{path}: deep must be a table ([deep]), got {raw!r}")
    if "layers" in doc:
        raise SceneFileError(f"{path}: give either [deep] or [[layers]], not both")
    _unknown(path, "[deep]", raw, DEEP_KEYS)
    if "image" not in raw:
        raise SceneFileError(f"{path}: [deep] is missing image (a deep EXR, relative to the scene file)")
    img = _frame_image(path, "[deep]", _string(path, "[deep]", "image", raw["image"]), frame)
    options = {}
    if "coc_tolerance" in raw:
        options["coc_tolerance"] = _number(path, "[deep]", "coc_tolerance", raw["coc_tolerance"], positive=True)
    if "z_scale" in raw:
        options["z_scale"] = _number(path, "[deep]", "z_scale", raw["z_scale"], positive=True)
    if "invalid_z" in raw:
        from .deep import INVALID_Z
        options["invalid_z"] = _string(path, "[deep]", "invalid_z", raw["invalid_z"], INVALID_Z)
    defaults = doc.get("defaults", {})
    if not isinstance(defaults, dict):
        raise SceneFileError(f"{path}: defaults must be a table ([defaults]), got {defaults!r}")
    _unknown(path, "[defaults]", defaults, RENDER_KEYS + APERTURE_OPTIONS)
    defaults = _check_defaults(path, "[defaults]", defaults)
    full = img if os.path.isabs(img) else os.path.join(os.path.dirname(os.path.abspath(path)), img)
    camera = None
    raw_cam, keys = _split_camera_keys(path, doc.get("camera"))
    if raw_cam is not None:
        try:
            width = dio.read_spec(full)[1]
        except dio.ImageIOError as exc:
            raise SceneFileError(f"{path}: [deep] image {img!r}: {exc}") from None
        camera = _keyed_camera(_camera(path, raw_cam, width), keys, frame)
    out = _load_deep(full, camera, options, headers, where=f"{path}: [deep] image {img!r}")
    if headers == "meta":
        return out[0], defaults
    if not headers:
        out = SceneFile(scene=out.scene, defaults=defaults, path=path)
    return out


def _dispatch(path, **kw):
    path = os.fspath(path)
    if not os.path.exists(path):
        raise SceneFileError(f"{path}: no such scene file")
    if os.path.isdir(path):
        raise SceneFileError(f"{path}: is a directory, not a scene file (.toml or layered .exr)")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".toml":
        return _load_toml(path, kw.get("stream", False), _nonfinite(path, kw.get("nonfinite")), kw.get("headers"),
                          kw.get("frame"), kw.get("progress"), kw.get("rgbd"))
    if kw.get("rgbd"):
        raise SceneFileError(f"{path}: {', '.join(sorted(kw['rgbd']))} apply to a photo with a depth map (a .toml "
                             "scene file's [rgbd] table), not to a layered .exr")
    if ext == ".exr":
        if _is_deep(path):
            return _load_deep(path, None, {}, kw.get("headers"))
        return _load_exr(path, kw.get("stream", False), _nonfinite(path, kw.get("nonfinite")), kw.get("headers"),
                         kw.get("progress"))
    raise SceneFileError(f"{path}: unknown scene file type {ext or '(none)'!r}; use a .toml scene file "
                         "or a layered .exr")
