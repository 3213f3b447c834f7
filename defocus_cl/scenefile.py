"""Scene files: a TOML description, or a layered (multi-part) EXR.

TOML (paths relative to the file; distances in metres, ``coc`` in pixels)::

    [camera]                      # needed when a layer gives a depth
    focal_length = 0.085          # metres: 85 mm
    f_number = 1.4
    focus_distance = 2.0
    sensor_width = 0.036          # or pixel_pitch = 9.375e-5 (metres)

    [defaults]                    # optional; the command line overrides them
    model = "coombs"              # convolve | mcb | coombs | rpb | auto
    aperture = "disk"             # disk | gaussian | polygon | polygon:N | an image ("bokeh.png")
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

Layered EXR: one part per layer, each with a float attribute
``defocus_cl:depth`` (metres) or ``defocus_cl:coc`` (pixels) and a part
name; the camera is ``defocus_cl:focal_length``, ``defocus_cl:f_number``,
``defocus_cl:focus_distance`` and ``defocus_cl:pixel_pitch`` (all four, or
none) and the defaults ``defocus_cl:default_model`` etc., read from the
first part.  :func:`save_layered_exr` writes one.

Every error is a :class:`SceneFileError` naming the file and the key.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
import os

from . import io as dio
from .aperture import get_aperture, is_image_path
from .camera import ThinLens
from .errors import DefocusError
from .options import BOUNDARIES, MODELS, RENDER_KEYS
from .scene import FileLayer, Layer, Scene

try:  # Python >= 3.11
    import tomllib as _toml
except ImportError:  # pragma: no cover - Python 3.10
    import tomli as _toml

__all__ = ["SceneFile", "SceneFileError", "load_scene", "frame_size", "save_layered_exr", "camera_attributes",
           "DEFAULT_KEYS"]

TOP_KEYS = ("camera", "defaults", "layers")
CAMERA_KEYS = ("focal_length", "f_number", "focus_distance", "pixel_pitch", "sensor_width")
LAYER_KEYS = ("name", "image", "depth", "coc", "alpha", "colorspace", "subimage", "nonfinite")
#: ``nonfinite`` is the layers' NaN/Inf policy (docs/guarantees.md), the others render options
DEFAULT_KEYS = RENDER_KEYS + ("nonfinite",)
NONFINITE = ("raise", "zero")
_CAM_ATTRS = ("focal_length", "f_number", "focus_distance", "pixel_pitch")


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
                # an image file (an ImageAperture), relative to the scene file
                img = value[len("image:"):] if value.startswith("image:") else value
                value = img if os.path.isabs(img) else os.path.join(os.path.dirname(os.path.abspath(path)), img)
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
    return out


def _camera(path, raw, image_width):
    where = "[camera]"
    if not isinstance(raw, dict):
        raise SceneFileError(f"{path}: camera must be a table ([camera]), got {raw!r}")
    _unknown(path, where, raw, CAMERA_KEYS)
    for key in ("focal_length", "f_number", "focus_distance"):
        if key not in raw:
            raise SceneFileError(f"{path}: {where} is missing {key}")
    vals = {k: _number(path, where, k, raw[k], positive=True) for k in raw}
    if vals["focal_length"] >= 1.0:
        raise SceneFileError(f"{path}: {where} focal_length is in metres (50 mm is 0.05), got {raw['focal_length']!r}")
    if ("pixel_pitch" in vals) == ("sensor_width" in vals):
        raise SceneFileError(f"{path}: {where} needs exactly one of pixel_pitch or sensor_width (metres)")
    if image_width is None and "sensor_width" in vals:
        image_width = 1  # validation pass: the real width comes with the first image
    try:
        if "pixel_pitch" in vals:
            return ThinLens(focal_length=vals["focal_length"], f_number=vals["f_number"],
                            focus_distance=vals["focus_distance"], pixel_pitch=vals["pixel_pitch"])
        return ThinLens.from_sensor_width(focal_length=vals["focal_length"], f_number=vals["f_number"],
                                          focus_distance=vals["focus_distance"],
                                          sensor_width=vals["sensor_width"], image_width=image_width)
    except ValueError as exc:
        raise SceneFileError(f"{path}: {where} {exc}") from None


# ---------------------------------------------------------------------------
# TOML
# ---------------------------------------------------------------------------
def _load_toml(path, stream=False, nonfinite=None, headers=False):
    try:
        with open(path, "rb") as fh:
            doc = _toml.load(fh)
    except _toml.TOMLDecodeError as exc:
        raise SceneFileError(f"{path}: invalid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise SceneFileError(f"{path}: not a text file: {exc}") from None
    _unknown(path, "the top level", doc, TOP_KEYS)
    base = os.path.dirname(os.path.abspath(path))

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
        img = _string(path, where, "image", t["image"])
        if ("depth" in t) == ("coc" in t):
            raise SceneFileError(f"{path}: {where} needs exactly one of depth (metres) or coc (signed pixels)")
        depth = coc = None
        if "depth" in t:
            depth = _number(path, where, "depth", t["depth"], positive=True)
        else:
            coc = _number(path, where, "coc", t["coc"])
        alpha = _string(path, where, "alpha", t.get("alpha", "auto"), ("auto", "straight", "premultiplied"))
        cs = _string(path, where, "colorspace", t.get("colorspace", "auto"), ("auto", "srgb", "linear"))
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

    raw_cam = doc.get("camera")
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
    for where, img, name, depth, coc, alpha, cs, sub, nf in specs:
        full = img if os.path.isabs(img) else os.path.join(base, img)
        try:
            h, w, _, _ = dio.read_spec(full, subimage=sub)
        except dio.ImageIOError as exc:
            raise SceneFileError(f"{path}: {where} image {img!r}: {exc}") from None
        sizes.append((where, name, h, w))
    _same_size(path, sizes)
    camera = None if raw_cam is None else _camera(path, raw_cam, sizes[0][3])
    if headers:
        return sizes[0][2], sizes[0][3], len(specs)

    # 3. the pixels
    layers_in = []
    for where, img, name, depth, coc, alpha, cs, sub, nf in specs:
        full = img if os.path.isabs(img) else os.path.join(base, img)
        try:
            if stream:  # read region by region at render time (validated here, in bands)
                rgba = FileLayer(full, depth=depth, coc=coc, name=name, alpha=alpha, colorspace=cs, subimage=sub,
                                 nonfinite=nf)
            else:
                rgba = dio.read_image(full, alpha=alpha, colorspace=cs, subimage=sub)
        except dio.ImageIOError as exc:
            raise SceneFileError(f"{path}: {where} image {img!r}: {exc}") from None
        except (ValueError, TypeError) as exc:
            raise SceneFileError(f"{path}: {where}: {exc}") from None
        layers_in.append((where, name, rgba, depth, coc, nf))
    return _build(path, layers_in, camera, defaults)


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


def _build(path, layers_in, camera, defaults):
    layers = []
    for where, name, rgba, depth, coc, nonfinite in layers_in:
        if isinstance(rgba, Layer):  # a FileLayer, built and validated already
            layers.append(rgba)
            continue
        try:
            layers.append(Layer(rgba, depth=depth, coc=coc, name=name, nonfinite=nonfinite))
        except (ValueError, TypeError) as exc:
            raise SceneFileError(f"{path}: {where}: {exc}") from None
    try:  # names were checked from the file, before any pixel was read
        scene = Scene(layers, camera=camera)
    except (ValueError, TypeError) as exc:
        raise SceneFileError(f"{path}: {exc}") from None
    return SceneFile(scene=scene, defaults=defaults, path=path)


# ---------------------------------------------------------------------------
# layered EXR
# ---------------------------------------------------------------------------
def camera_attributes(camera) -> dict:
    """Header attributes describing ``camera`` (empty for ``None``)."""
    if camera is None:
        return {}
    return {f"{dio.ATTR_PREFIX}{k}": float(getattr(camera, k)) for k in _CAM_ATTRS}


def _load_exr(path, stream=False, nonfinite=None, headers=False):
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
    present = [a for a in _CAM_ATTRS if P + a in first]
    camera = None
    if present:
        missing = [P + a for a in _CAM_ATTRS if P + a not in first]
        if missing:
            raise SceneFileError(f"{path}: part 0 has a partial camera: missing {', '.join(missing)}")
        try:
            camera = ThinLens(**{a: _number(path, "part 0", P + a, first[P + a], positive=True)
                                 for a in _CAM_ATTRS})
        except ValueError as exc:
            raise SceneFileError(f"{path}: part 0 camera: {exc}") from None
    elif any(d is not None for _, _, _, d, _ in layers_in):
        raise SceneFileError(f"{path}: parts give {P}depth but part 0 has no camera attributes "
                             f"({', '.join(P + a for a in _CAM_ATTRS)})")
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
                rgba = FileLayer(path, depth=d, coc=c, name=name, subimage=k, nonfinite=policy)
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


def frame_size(path):
    """``(height, width, number of layers)`` of a scene file, from its text and the images'
    headers: every check :func:`load_scene` makes without pixels, and no pixel read."""
    return _dispatch(path, headers=True)


def load_scene(path, *, stream=False, nonfinite=None) -> SceneFile:
    """Load a ``.toml`` scene file or a layered ``.exr`` as a :class:`SceneFile`.

    ``stream=True``: the layers are :class:`~defocus_cl.FileLayer` objects (one per image
    file, or per part of a layered EXR), read region by region when rendered (with
    :func:`defocus_cl.render_to_file` the frame streams through; each layer is scanned once
    here).  ``nonfinite`` ("raise" or "zero"), when given, is every layer's NaN/Inf policy
    (:class:`~defocus_cl.Layer`), over the file's ``nonfinite`` keys.

    Every check that needs no pixels -- keys and values, layer names, the images' sizes (from
    their headers), the camera -- runs for every layer before any pixel is read."""
    return _dispatch(path, stream=stream, nonfinite=nonfinite)


def _dispatch(path, **kw):
    path = os.fspath(path)
    if not os.path.exists(path):
        raise SceneFileError(f"{path}: no such scene file")
    if os.path.isdir(path):
        raise SceneFileError(f"{path}: is a directory, not a scene file (.toml or layered .exr)")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".toml":
        return _load_toml(path, kw.get("stream", False), _nonfinite(path, kw.get("nonfinite")), kw.get("headers"))
    if ext == ".exr":
        return _load_exr(path, kw.get("stream", False), _nonfinite(path, kw.get("nonfinite")), kw.get("headers"))
    raise SceneFileError(f"{path}: unknown scene file type {ext or '(none)'!r}; use a .toml scene file "
                         "or a layered .exr")
