"""Scene files: TOML and layered EXR (defocus_cl.scenefile)."""
from __future__ import annotations

import os

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl import io as dio
from defocus_cl.scenefile import SceneFileError, load_scene, save_layered_exr

from conftest import require_module  # noqa: E402

require_module("OpenImageIO")

CAMERA = """
[camera]
focal_length = 0.05
f_number = 2.0
focus_distance = 2.0
pixel_pitch = 2e-5
"""


def _layers(d, h=6, w=8):
    """A straight-alpha 8-bit PNG foreground and a float EXR background in ``d``."""
    fg = np.zeros((h, w, 4), np.float32)
    fg[:, : w // 2] = [0.2, 0.1, 0.05, 1.0]
    fg[1, -1] = [0.1, 0.1, 0.1, 0.5]
    bg = np.random.default_rng(0).random((h, w, 4)).astype(np.float32)
    bg[..., 3] = 1.0
    bg[0, 0, 0] = 1e5  # HDR survives in EXR
    dio.write_image(d / "fg.png", fg)
    dio.write_image(d / "bg.exr", bg)
    return dio.read_image(d / "fg.png"), bg


def _write(d, text, name="scene.toml"):
    p = d / name
    p.write_text(text)
    return p


def _scene_text(extra_layer="", camera=CAMERA, defaults=""):
    return camera + defaults + f"""
[[layers]]
name = "fg"
image = "fg.png"
depth = 1.0
{extra_layer}
[[layers]]
image = "bg.exr"
depth = 5.0
"""


def test_toml_scene_loads_png_and_exr_layers_relative_to_the_file(tmp_path, monkeypatch):
    fg, bg = _layers(tmp_path)
    p = _write(tmp_path, _scene_text(defaults='[defaults]\nmodel = "rpb"\nsamples = 16\nboundary = "zero"\n'))
    monkeypatch.chdir(os.path.dirname(tmp_path))  # paths resolve against the file, not the cwd
    sf = load_scene(p)
    cam = dc.ThinLens(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=2e-5)
    assert sf.camera == cam
    assert sf.defaults == {"model": "rpb", "samples": 16, "boundary": "zero"}
    assert [lay.name for lay in sf.scene.layers] == ["fg", "bg"]
    assert sf.scene.cocs == [cam.coc(1.0), cam.coc(5.0)]
    np.testing.assert_array_equal(sf.scene.layers[0].rgba, fg)
    np.testing.assert_array_equal(sf.scene.layers[1].rgba, bg)  # 1e5 included
    out = dc.render(sf.scene, model="coombs", backend="numpy")
    assert out.shape == (6, 8, 4) and np.all(np.isfinite(out))


def test_sensor_width_gives_pixel_pitch_from_image_width(tmp_path):
    _layers(tmp_path)
    cam = CAMERA.replace("pixel_pitch = 2e-5", "sensor_width = 0.036")
    sf = load_scene(_write(tmp_path, _scene_text(camera=cam)))
    assert sf.camera.pixel_pitch == pytest.approx(0.036 / 8)


def test_coc_layers_need_no_camera(tmp_path):
    _layers(tmp_path)
    sf = load_scene(_write(tmp_path, """
[[layers]]
image = "fg.png"
coc = -3.5
alpha = "straight"
[[layers]]
image = "bg.exr"
coc = 2
colorspace = "linear"
"""))
    assert sf.camera is None and sf.scene.cocs == [-3.5, 2.0] and sf.defaults == {}


def test_example_scene_in_the_repository_loads():
    here = os.path.join(os.path.dirname(__file__), os.pardir, "examples", "scene", "scene.toml")
    assert os.path.exists(here), here  # shipped with the repository
    sf = load_scene(here)
    assert len(sf.scene) == 3 and sf.camera is not None and sf.defaults["model"] == "coombs"


# ---------------------------------------------------------------------------
# rejected scene files: errors name the file and the key
# ---------------------------------------------------------------------------
BAD = [
    ("nonsense = [", r"invalid TOML"),
    (CAMERA, r"no layers"),
    ("layers = []\n" + CAMERA, r"layers is empty"),
    ("layers = 3\n" + CAMERA, r"layers must be an array of tables"),
    (CAMERA + "[layers]\nimage = 'fg.png'", r"layers must be an array of tables"),
    (_scene_text() + "\n[extra]\n", r"unknown key 'extra' in the top level"),
    (_scene_text(extra_layer="opacity = 1"), r"unknown key 'opacity' in layers\[0\]"),
    (_scene_text(camera=CAMERA + "iso = 100\n"), r"unknown key 'iso' in \[camera\]"),
    (_scene_text(defaults="[defaults]\nbackend = 'opencl'\n"), r"unknown key 'backend' in \[defaults\]"),
    (_scene_text(defaults="[defaults]\nmodel = 'fast'\n"), r"\[defaults\] model must be one of.*'fast'"),
    (_scene_text(defaults="[defaults]\nboundary = 'wrap'\n"), r"\[defaults\] boundary must be one of"),
    (_scene_text(defaults="[defaults]\naperture = 'heart'\n"), r"\[defaults\] aperture.*'heart'"),
    (_scene_text(defaults="[defaults]\nsamples = 0\n"), r"\[defaults\] samples must be a positive integer"),
    (_scene_text(defaults="[defaults]\nsamples = 2.5\n"), r"samples must be a positive integer"),
    (_scene_text(defaults="[defaults]\nsqueeze = 5\n"),
     r"\[defaults\] squeeze must be a finite number in \[0\.25, 4\], got 5$"),
    (_scene_text(defaults="[defaults]\nsqueeze = 0.2\n"), r"\[defaults\] squeeze must be a finite number"),
    (_scene_text(defaults="[defaults]\nsqueeze = 'wide'\n"), r"\[defaults\] squeeze must be a number, got 'wide'"),
    (_scene_text(defaults="[defaults]\nsqueeze = nan\n"), r"\[defaults\] squeeze must be finite"),
    (_scene_text(defaults="[defaults]\naperture = 'gaussian'\nsqueeze = 2\n"),
     r"\[defaults\] squeeze: aperture 'gaussian' takes no squeeze"),
    (_scene_text(extra_layer="coc = 3"), r"layers\[0\] needs exactly one of depth .* or coc"),
    (CAMERA + "[[layers]]\nimage = 'fg.png'\n", r"layers\[0\] needs exactly one of depth"),
    (CAMERA + "[[layers]]\ndepth = 1\n", r"layers\[0\] is missing image"),
    (CAMERA + "[[layers]]\nimage = 3\ndepth = 1\n", r"layers\[0\] image must be a string"),
    (CAMERA + "[[layers]]\nimage = 'fg.png'\ndepth = -1\n", r"layers\[0\] depth must be > 0, got -1"),
    (CAMERA + "[[layers]]\nimage = 'fg.png'\ndepth = 0\n", r"layers\[0\] depth must be > 0"),
    (CAMERA + "[[layers]]\nimage = 'fg.png'\ndepth = 'far'\n", r"layers\[0\] depth must be a number, got 'far'"),
    (CAMERA + "[[layers]]\nimage = 'fg.png'\ndepth = nan\n", r"layers\[0\] depth must be finite"),
    (CAMERA + "[[layers]]\nimage = 'fg.png'\ndepth = true\n", r"depth must be a number"),
    (CAMERA + "[[layers]]\nimage = 'fg.png'\ncoc = inf\n", r"layers\[0\] coc must be finite"),
    (CAMERA + "[[layers]]\nimage = 'fg.png'\ndepth = 1\nalpha = 'assoc'\n", r"layers\[0\] alpha must be one of"),
    (CAMERA + "[[layers]]\nimage = 'fg.png'\ndepth = 1\ncolorspace = 'p3'\n", r"colorspace must be one of"),
    (CAMERA + "[[layers]]\nimage = 'fg.png'\ndepth = 1\nsubimage = -1\n", r"subimage must be an integer"),
    (CAMERA + "[[layers]]\nimage = 'fg.png'\ndepth = 1\nsubimage = 2\n", r"layers\[0\] image 'fg.png'.*no subimage"),
    (CAMERA + "[[layers]]\nimage = 'missing.png'\ndepth = 1\n",
     r"layers\[0\] image 'missing.png': .*missing\.png: no such file"),
    (CAMERA + "[[layers]]\nimage = 'junk.png'\ndepth = 1\n", r"layers\[0\] image 'junk.png'.*cannot open"),
    (CAMERA + "[[layers]]\nimage = 'fg.png'\ndepth = 1\n[[layers]]\nimage = 'small.exr'\ndepth = 3\n",
     r"layer 'small'.*differs"),
    (CAMERA + "[[layers]]\nimage = 'fg.png'\ndepth = 1\n[[layers]]\nimage = 'fg.png'\ndepth = 3\n",
     r"layer name 'fg' is used twice"),
    ("[[layers]]\nimage = 'fg.png'\ndepth = 1\n", r"layers\[0\] gives a depth but the file has no \[camera\]"),
    ("[camera]\nfocal_length = 0.05\nf_number = 2\n[[layers]]\nimage = 'fg.png'\ncoc = 1\n",
     r"\[camera\] is missing focus_distance"),
    (CAMERA.replace("pixel_pitch = 2e-5", "") + "[[layers]]\nimage = 'fg.png'\ncoc = 1\n",
     r"\[camera\] needs exactly one of pixel_pitch or sensor_width"),
    (CAMERA + "sensor_width = 0.036\n[[layers]]\nimage = 'fg.png'\ncoc = 1\n", r"needs exactly one of pixel_pitch"),
    (CAMERA.replace("0.05", "50") + "[[layers]]\nimage = 'fg.png'\ncoc = 1\n",
     r"\[camera\] focal_length is in metres \(50 mm is 0.05\), got 50"),
    (CAMERA.replace("f_number = 2.0", "f_number = 0") + "[[layers]]\nimage = 'fg.png'\ncoc = 1\n",
     r"\[camera\] f_number must be > 0"),
    (CAMERA.replace("focus_distance = 2.0", "focus_distance = 0.04") + "[[layers]]\nimage = 'fg.png'\ncoc = 1\n",
     r"\[camera\] focus_distance must exceed focal_length"),
    ("camera = 3\n[[layers]]\nimage = 'fg.png'\ncoc = 1\n", r"camera must be a table"),
]


@pytest.mark.parametrize("text,match", BAD, ids=[f"bad{i}" for i in range(len(BAD))])
def test_rejected_scene_files_name_the_file_and_key(tmp_path, text, match):
    _layers(tmp_path)
    dio.write_image(tmp_path / "small.exr", np.ones((3, 3, 4), np.float32))
    (tmp_path / "junk.png").write_bytes(b"not a png at all" * 4)
    p = _write(tmp_path, text, "bad.toml")
    with pytest.raises(SceneFileError, match=match) as info:
        load_scene(p)
    assert str(p) in str(info.value)
    assert isinstance(info.value, ValueError)


def test_rejected_paths(tmp_path):
    with pytest.raises(SceneFileError, match=r"nope\.toml: no such scene file"):
        load_scene(tmp_path / "nope.toml")
    with pytest.raises(SceneFileError, match="is a directory"):
        load_scene(tmp_path)
    (tmp_path / "scene.yaml").write_text("layers: []")
    with pytest.raises(SceneFileError, match=r"scene\.yaml: unknown scene file type '\.yaml'"):
        load_scene(tmp_path / "scene.yaml")
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(SceneFileError, match=r"bin\.toml"):
        load_scene(tmp_path / "bin.toml")


# ---------------------------------------------------------------------------
# layered EXR
# ---------------------------------------------------------------------------
def test_layered_exr_roundtrip(tmp_path):
    _layers(tmp_path)
    sf = load_scene(_write(tmp_path, _scene_text(defaults='[defaults]\nmodel = "mcb"\naperture = "polygon:6"\n')))
    save_layered_exr(tmp_path / "layers.exr", sf.scene, defaults=sf.defaults)
    back = load_scene(tmp_path / "layers.exr")
    assert back.camera == sf.camera
    assert back.defaults == {"model": "mcb", "aperture": "polygon:6"}
    assert [lay.name for lay in back.scene.input_layers] == ["fg", "bg"]
    assert [lay.depth for lay in back.scene.input_layers] == [1.0, 5.0]
    assert back.scene.cocs == sf.scene.cocs
    for a, b in zip(sf.scene.layers, back.scene.layers):
        np.testing.assert_array_equal(a.rgba.astype(np.float32), b.rgba)


def test_squeeze_in_the_defaults_beside_the_aperture(tmp_path):
    """``squeeze`` in ``[defaults]`` (or a layered EXR's ``defocus_cl:default_squeeze``): the
    aperture's anamorphic squeeze, checked with the file's aperture, kept through ``pack``."""
    _layers(tmp_path)
    sf = load_scene(_write(tmp_path, _scene_text(defaults='[defaults]\naperture = "polygon:5"\nsqueeze = 2\n')))
    assert sf.defaults == {"aperture": "polygon:5", "squeeze": 2.0}
    assert load_scene(_write(tmp_path, _scene_text(defaults="[defaults]\nsqueeze = 0.25\n"))).defaults == {
        "squeeze": 0.25}   # with the default aperture, the disk
    save_layered_exr(tmp_path / "layers.exr", sf.scene, defaults=sf.defaults)
    assert load_scene(tmp_path / "layers.exr").defaults == {"aperture": "polygon:5", "squeeze": 2.0}
    save_layered_exr(tmp_path / "bad.exr", sf.scene, defaults={"aperture": "gaussian", "squeeze": 2.0})
    with pytest.raises(SceneFileError, match=r"bad\.exr: part 0 squeeze: aperture 'gaussian' takes no squeeze"):
        load_scene(tmp_path / "bad.exr")


def test_layered_exr_with_coc_layers_and_no_camera(tmp_path):
    rng = np.random.default_rng(1)
    scene = dc.Scene([dc.Layer(rng.random((4, 5, 4)) * [1, 1, 1, 0] + [0, 0, 0, 1], coc=-2.5, name="near"),
                      dc.Layer(np.ones((4, 5, 4)), coc=3.0, name="far")])
    save_layered_exr(tmp_path / "c.exr", scene)
    back = load_scene(tmp_path / "c.exr")
    assert back.camera is None and back.scene.cocs == [-2.5, 3.0]
    assert [lay.name for lay in back.scene.layers] == ["near", "far"]


def test_layered_exr_rejections(tmp_path):
    img = np.ones((3, 4, 4), np.float32)
    dio.write_parts(tmp_path / "nodepth.exr", [("a", img, {"defocus_cl:depth": 1.0}), ("b", img, {})])
    with pytest.raises(SceneFileError, match=r"nodepth\.exr: part 1 \('b'\) needs exactly one .*defocus_cl:depth"):
        load_scene(tmp_path / "nodepth.exr")
    dio.write_image(tmp_path / "plain.exr", img)
    with pytest.raises(SceneFileError, match=r"plain\.exr: part 0 needs"):
        load_scene(tmp_path / "plain.exr")
    dio.write_parts(tmp_path / "nocam.exr", [("a", img, {"defocus_cl:depth": 1.0})])
    with pytest.raises(SceneFileError, match=r"nocam\.exr: parts give defocus_cl:depth but part 0 has no camera"):
        load_scene(tmp_path / "nocam.exr")
    dio.write_parts(tmp_path / "partial.exr", [("a", img, {"defocus_cl:coc": 1.0, "defocus_cl:f_number": 2.0})])
    with pytest.raises(SceneFileError, match=r"partial\.exr: part 0 has a partial camera: missing defocus_cl:focal_length"):
        load_scene(tmp_path / "partial.exr")
    cam = {f"defocus_cl:{k}": v for k, v in
           (("focal_length", 0.05), ("f_number", 2.0), ("focus_distance", 2.0), ("pixel_pitch", 1e-5))}
    dio.write_parts(tmp_path / "badcam.exr", [("a", img, {"defocus_cl:coc": 1.0, **cam, "defocus_cl:f_number": -2.0})])
    with pytest.raises(SceneFileError, match=r"badcam\.exr: part 0 defocus_cl:f_number must be > 0, got -2\.0"):
        load_scene(tmp_path / "badcam.exr")
    dio.write_parts(tmp_path / "near.exr", [("a", img, {"defocus_cl:coc": 1.0, **cam, "defocus_cl:focus_distance": 0.04})])
    with pytest.raises(SceneFileError, match=r"near\.exr: part 0 focus_distance must exceed focal_length"):
        load_scene(tmp_path / "near.exr")
    dio.write_parts(tmp_path / "neg.exr", [("a", img, {"defocus_cl:depth": -1.0})])
    with pytest.raises(SceneFileError, match=r"neg\.exr: part 0 \('a'\) defocus_cl:depth must be > 0"):
        load_scene(tmp_path / "neg.exr")
    data = (tmp_path / "plain.exr").read_bytes()
    (tmp_path / "trunc.exr").write_bytes(data[: len(data) // 2])
    with pytest.raises(SceneFileError, match=r"trunc\.exr"):
        load_scene(tmp_path / "trunc.exr")
    with pytest.raises(ValueError, match="unknown default"):
        save_layered_exr(tmp_path / "x.exr", dc.Scene([dc.Layer(img, coc=0.0)]), defaults={"speed": 1})


# ---------------------------------------------------------------------------
# cheap checks first: nothing that needs no pixels waits for the pixels
# ---------------------------------------------------------------------------
@pytest.fixture
def no_pixels(monkeypatch):
    """``no_pixels()``: from then on reading any pixel fails the test; headers may be read."""
    def refuse(*a, **k):
        raise AssertionError("pixels were read before the header-only checks")

    def start():
        for name in ("read_image", "read_rows", "read_parts"):
            monkeypatch.setattr(dio, name, refuse)
    return start


SECOND_FG = '[[layers]]\nname = "fg"\nimage = "bg.exr"\ncoc = 2.0\n'


@pytest.mark.parametrize("stream", [False, True])
@pytest.mark.parametrize("text,match", [
    # the same name twice (the duplicate is the last layer: every image before it is real)
    ('[[layers]]\nname = "fg"\nimage = "fg.png"\ncoc = 1.0\n' + SECOND_FG, "layer name 'fg' is used twice"),
    # a camera the lens refuses, with sensor_width (needs the image width, from the header)
    ('[camera]\nfocal_length = 0.05\nf_number = 2.0\nfocus_distance = 0.04\nsensor_width = 0.036\n'
     '[[layers]]\nimage = "fg.png"\ndepth = 1.0\n', r"\[camera\]"),
    # sizes that differ
    ('[[layers]]\nimage = "fg.png"\ncoc = 1.0\n[[layers]]\nimage = "small.exr"\ncoc = 2.0\n',
     "layer 'small' of 3 x 3 px differs from layer 'fg'"),
])
def test_header_only_checks_run_before_any_pixel_is_read(tmp_path, no_pixels, stream, text, match):
    _layers(tmp_path)
    dio.write_image(tmp_path / "small.exr", np.ones((3, 3, 4), np.float32))
    no_pixels()
    with pytest.raises(SceneFileError, match=match):
        load_scene(_write(tmp_path, text), stream=stream)


def test_layered_exr_headers_are_checked_before_its_pixels(tmp_path, no_pixels):
    sc = dc.Scene([dc.Layer(np.ones((4, 5, 4)), coc=1.0, name="a"), dc.Layer(np.ones((4, 5, 4)), coc=2.0, name="b")])
    save_layered_exr(tmp_path / "l.exr", sc)
    dio.write_parts(tmp_path / "nodepth.exr", [("a", np.ones((4, 5, 4)), {"defocus_cl:coc": 1.0}),
                                           ("b", np.ones((4, 5, 4)), {"defocus_cl:coc": 2.0}),
                                           ("c", np.ones((4, 5, 4)), {})])  # no depth/coc
    no_pixels()
    with pytest.raises(SceneFileError, match="part 2 .*needs exactly one"):
        load_scene(tmp_path / "nodepth.exr")
    with pytest.raises(AssertionError, match="pixels were read"):  # a good file gets to its pixels
        load_scene(tmp_path / "l.exr")


# ---------------------------------------------------------------------------
# nonfinite: the NaN policy the error message advises, from the file and the command line
# ---------------------------------------------------------------------------
def _nan_layers(d):
    bad = np.full((6, 8, 4), 0.5, np.float32)
    bad[..., 3] = 1.0
    bad[2, 3, 0] = np.nan
    dio.write_image(d / "nan.exr", bad)
    dio.write_image(d / "ok.exr", np.ones((6, 8, 4), np.float32))


@pytest.mark.parametrize("stream", [False, True])
def test_nonfinite_from_the_layer_or_the_defaults(tmp_path, stream):
    _nan_layers(tmp_path)
    layers = '[[layers]]\nimage = "nan.exr"\ncoc = 1.0\n{key}[[layers]]\nimage = "ok.exr"\ncoc = 3.0\n'
    with pytest.raises(SceneFileError, match="nonfinite='zero'"):
        load_scene(_write(tmp_path, layers.format(key="")), stream=stream)
    for text in (layers.format(key='nonfinite = "zero"\n'),
                 '[defaults]\nnonfinite = "zero"\n' + layers.format(key="")):
        with pytest.warns(RuntimeWarning, match="set to 0"):
            sf = load_scene(_write(tmp_path, text), stream=stream)
        nan_layer = next(lay for lay in sf.scene.input_layers if lay.name == "nan")
        assert np.all(np.isfinite(nan_layer.region((0, 6, 0, 8))))
    # the caller's choice wins over the file's
    with pytest.raises(SceneFileError, match="NaN/Inf"):
        load_scene(_write(tmp_path, layers.format(key='nonfinite = "zero"\n')), stream=stream, nonfinite="raise")
    with pytest.raises(SceneFileError, match=r"nonfinite must be one of \['raise', 'zero'\]"):
        load_scene(_write(tmp_path, layers.format(key='nonfinite = "ignore"\n')))


def test_nonfinite_in_a_layered_exr_default(tmp_path):
    _nan_layers(tmp_path)
    bad = dio.read_image(tmp_path / "nan.exr")
    dio.write_parts(tmp_path / "l.exr", [("nan", bad, {"defocus_cl:coc": 1.0}),
                                         ("ok", np.ones((6, 8, 4)), {"defocus_cl:coc": 3.0})],
                    attributes={"defocus_cl:default_nonfinite": "zero"})
    with pytest.warns(RuntimeWarning):
        sf = load_scene(tmp_path / "l.exr")
    assert sf.defaults["nonfinite"] == "zero"
    with pytest.raises(SceneFileError, match="NaN/Inf"):
        load_scene(tmp_path / "l.exr", nonfinite="raise")


def test_scene_size_and_the_camera_attributes_of_a_layered_exr(tmp_path):
    """scene_size reads headers only; the camera's header attributes are ThinLens's own
    (to_attributes on write, from_attributes on read)."""
    cam = dc.ThinLens(focal_length=0.05, f_number=2.8, focus_distance=3.0, pixel_pitch=1e-5)
    img = np.ones((5, 7, 4), np.float32)
    scene = dc.Scene([dc.Layer(img, depth=2.0, name="a"), dc.Layer(img, coc=4.0, name="b")], camera=cam)
    path = save_layered_exr(tmp_path / "s.exr", scene)
    assert dc.scenefile.camera_attributes(cam) == cam.to_attributes(dio.ATTR_PREFIX)
    assert dc.ThinLens.from_attributes(dio.read_header(path), dio.ATTR_PREFIX) == cam
    assert dc.scenefile.scene_size(path) == (5, 7, 2)
    assert load_scene(path).camera == cam


def test_a_layered_exr_keeps_the_lens_tilt_and_vignetting(tmp_path):
    """A scene written from a tilted, vignetted camera loads with the same lens, and renders as
    the scene it was written from."""
    cam = dc.ThinLens(focal_length=0.05, f_number=2.8, focus_distance=3.0, pixel_pitch=1e-5,
                      focus_tilt=(-10.0, 3.0), vignetting=0.5)
    rng = np.random.default_rng(3)
    img = rng.random((24, 20, 4)).astype(np.float32)
    scene = dc.Scene([dc.Layer(img, depth=2.0, name="a"), dc.Layer(np.ones_like(img), depth=6.0, name="b")],
                     camera=cam)
    back = load_scene(save_layered_exr(tmp_path / "s.exr", scene)).scene
    assert back.camera == cam
    ref = dc.render(scene, model="coombs", backend="numpy")
    np.testing.assert_allclose(dc.render(back, model="coombs", backend="numpy"), ref, atol=1e-6)
