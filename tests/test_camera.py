"""Thin-lens camera: the signed circle of confusion of docs/design.md §2.

``c(z) = K (1/d_o - 1/z)`` with ``K = R_A d_i / p``, ``R_A = f / 2N``,
``d_i = f d_o / (d_o - f)``.  For f = 50 mm, N = 2, d_o = 2 m, p = 5 um:
``R_A = 12.5 mm``, ``d_i = 0.1/1.95 m``, ``K = 128.205... px m``, so
``c(4) = K/4 = 32.05 px`` and ``c(1) = -K/2 = -64.10 px``.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import defocus_cl as dc


@pytest.fixture
def cam():
    return dc.ThinLens(focal_length=0.05, f_number=2, focus_distance=2.0, pixel_pitch=5e-6)


def test_worked_example(cam):
    K = (0.05 / 4) * (0.05 * 2.0 / 1.95) / 5e-6
    assert cam.aperture_radius == pytest.approx(0.0125, rel=1e-15)
    assert cam.sensor_distance == pytest.approx(0.1 / 1.95, rel=1e-15)
    assert cam.coc_scale == pytest.approx(K, rel=1e-14)
    assert cam.coc(4.0) == pytest.approx(32.05128205128205, rel=1e-13)
    assert cam.coc(1.0) == pytest.approx(-64.1025641025641, rel=1e-13)
    assert round(cam.coc(4.0), 2) == 32.05
    assert round(cam.coc(1.0), 2) == -64.10


def test_sign_conventions(cam):
    assert cam.coc(2.0) == 0.0                      # in focus: exactly 0
    assert cam.coc(3.0) > 0                         # behind the focus plane
    assert cam.coc(1.5) < 0                         # in front of it
    z = np.array([0.3, 0.7, 1.0, 1.9, 2.0, 2.1, 5.0, 1e3])
    c = cam.coc(z)
    assert isinstance(c, np.ndarray) and c.shape == z.shape
    assert np.all(np.diff(c) > 0)                   # c grows with depth: sorting by c sorts by depth
    # the radius of a plane at infinity is K / d_o and is approached from below
    assert cam.coc(1e12) == pytest.approx(cam.coc_scale / cam.focus_distance, rel=1e-9)
    assert cam.coc(1e12) < cam.coc_scale / cam.focus_distance


def test_scalar_in_scalar_out(cam):
    assert isinstance(cam.coc(3.0), float)
    assert isinstance(cam.coc(np.float32(3.0)), float)
    assert isinstance(cam.depth_at_coc(5.0), float)


@pytest.mark.parametrize("z", [0.2, 1.0, 1.999, 2.0, 3.0, 7.5, 400.0])
def test_depth_at_coc_inverts_coc(cam, z):
    assert cam.depth_at_coc(cam.coc(z)) == pytest.approx(z, rel=1e-11)


def test_depth_at_coc_array_and_limit(cam):
    c = np.linspace(-200.0, 60.0, 27)
    z = cam.depth_at_coc(c)
    np.testing.assert_allclose(cam.coc(z), c, rtol=0, atol=1e-9)
    limit = cam.coc_scale / cam.focus_distance
    assert cam.depth_at_coc(limit) == math.inf
    with pytest.raises(ValueError, match=r"plane at infinity"):
        cam.depth_at_coc(limit * 1.01)
    with pytest.raises(ValueError, match=r"nan"):
        cam.depth_at_coc(float("nan"))


def test_refocus_and_stop_down(cam):
    far = cam.with_focus(4.0)
    assert far.coc(4.0) == 0.0 and far.coc(2.0) < 0
    assert cam.with_f_number(4).coc(4.0) == pytest.approx(cam.coc(4.0) / 2, rel=1e-13)
    assert cam.focus_distance == 2.0                 # frozen: the original is untouched


def test_from_sensor_width():
    c = dc.ThinLens.from_sensor_width(focal_length=0.05, f_number=2, focus_distance=2.0,
                                      sensor_width=0.036, image_width=7200)
    assert c.pixel_pitch == pytest.approx(5e-6, rel=1e-15)
    assert c.coc(4.0) == pytest.approx(32.05128205128205, rel=1e-12)
    c2 = dc.ThinLens.from_sensor_width(focal_length=0.05, f_number=2, focus_distance=2.0,
                                       sensor_width=0.036, image_width=np.int64(3600))
    assert c2.coc(4.0) == pytest.approx(c.coc(4.0) / 2, rel=1e-12)   # half the pixels: twice the pitch, half the radius in px


@pytest.mark.parametrize("bad", [0, -10, 2.5, True, "7200"])
def test_from_sensor_width_rejects_image_width(bad):
    with pytest.raises(ValueError, match=r"image_width.*" + repr(bad).replace(".", r"\.")):
        dc.ThinLens.from_sensor_width(focal_length=0.05, f_number=2, focus_distance=2.0,
                                      sensor_width=0.036, image_width=bad)


@pytest.mark.parametrize("bad", [0.0, -0.036, float("inf"), float("nan")])
def test_from_sensor_width_rejects_sensor_width(bad):
    with pytest.raises(ValueError, match=r"sensor_width.*" + repr(bad)):
        dc.ThinLens.from_sensor_width(focal_length=0.05, f_number=2, focus_distance=2.0,
                                      sensor_width=bad, image_width=100)


GOOD = dict(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=5e-6)


@pytest.mark.parametrize("name,value,pattern", [
    ("focus_distance", 0.05, r"focus_distance must exceed focal_length.*0\.05"),
    ("focus_distance", 0.04, r"focus_distance must exceed focal_length.*0\.04"),
    ("f_number", 0.0, r"f_number must be > 0, got 0\.0"),
    ("f_number", -1.4, r"f_number must be > 0, got -1\.4"),
    ("f_number", float("nan"), r"f_number must be finite, got nan"),
    ("focal_length", float("inf"), r"focal_length must be finite, got inf"),
    ("focal_length", 0.0, r"focal_length must be > 0"),
    ("pixel_pitch", -5e-6, r"pixel_pitch must be > 0, got -5e-06"),
    ("pixel_pitch", float("nan"), r"pixel_pitch must be finite, got nan"),
    ("focus_distance", float("inf"), r"focus_distance must be finite, got inf"),
])
def test_invalid_camera_raises_naming_value(name, value, pattern):
    with pytest.raises(ValueError, match=pattern):
        dc.ThinLens(**{**GOOD, name: value})


def test_non_number_is_type_error():
    with pytest.raises(TypeError, match=r"f_number must be a real number, got '2'"):
        dc.ThinLens(**{**GOOD, "f_number": "2"})


@pytest.mark.parametrize("depth,pattern", [
    (float("nan"), r"got nan"),
    (-1.0, r"got -1\.0"),
    (0.0, r"got 0\.0"),
    (float("-inf"), r"got -inf"),
])
def test_invalid_depth_raises_naming_value(cam, depth, pattern):
    with pytest.raises(ValueError, match=r"depth must be finite and > 0.*" + pattern):
        cam.coc(depth)


def test_invalid_depth_in_array(cam):
    with pytest.raises(ValueError, match=r"depth must be finite and > 0"):
        cam.coc(np.array([1.0, 2.0, np.nan]))
    with pytest.raises(ValueError, match=r"depth must be finite and > 0"):
        cam.coc(np.array([1.0, -2.0]))


def test_coc_at_infinity_is_the_limit(cam):
    """``c(inf) = K / d_o``, the value finite depths approach from below, as a scalar and in an
    array; the inverse gives inf back."""
    limit = cam.coc_scale / cam.focus_distance
    assert cam.coc(math.inf) == limit and isinstance(cam.coc(math.inf), float)
    c = cam.coc(np.array([1.0, 4.0, np.inf]))
    assert c[2] == limit and c[1] < limit and c[0] == cam.coc(1.0)
    assert cam.depth_at_coc(cam.coc(math.inf)) == math.inf


def test_coc_of_inverse_depth_is_coc_of_the_depth(cam):
    z = np.array([0.3, 2.0, 7.5, np.inf])
    np.testing.assert_array_equal(cam.coc_of_inverse_depth(1.0 / z), cam.coc(z))
    assert cam.coc_of_inverse_depth(0.25) == cam.coc(4.0)
    assert cam.coc_of_inverse_depth(0.0) == cam.coc(math.inf)


def test_depth_at_coc_clip_gives_inf_beyond_the_limit(cam):
    limit = cam.coc_scale / cam.focus_distance
    with pytest.raises(ValueError, match=r"plane at infinity"):
        cam.depth_at_coc(np.nextafter(limit, 2 * limit))
    assert cam.depth_at_coc(np.nextafter(limit, 2 * limit), clip=True) == math.inf
    z = cam.depth_at_coc(np.array([-10.0, 0.0, limit, limit * 2]), clip=True)
    assert z.tolist() == [cam.depth_at_coc(-10.0), 2.0, math.inf, math.inf]


def test_camera_attributes_round_trip_and_their_errors(cam):
    attrs = cam.to_attributes("defocus_cl:")
    assert attrs == {"defocus_cl:focal_length": 0.05, "defocus_cl:f_number": 2.0,
                     "defocus_cl:focus_distance": 2.0, "defocus_cl:pixel_pitch": 5e-6}
    assert dc.ThinLens.from_attributes(attrs, "defocus_cl:") == cam
    assert dc.ThinLens.from_attributes({"defocus_cl:depth": 1.0}, "defocus_cl:") is None
    with pytest.raises(ValueError, match=r"partial camera: missing defocus_cl:focal_length, defocus_cl:pixel_pitch"):
        dc.ThinLens.from_attributes({"defocus_cl:f_number": 2.0, "defocus_cl:focus_distance": 2.0}, "defocus_cl:")
    with pytest.raises(ValueError, match=r"defocus_cl:f_number must be > 0, got -2\.0"):
        dc.ThinLens.from_attributes({**attrs, "defocus_cl:f_number": -2.0}, "defocus_cl:")
    with pytest.raises(TypeError, match=r"defocus_cl:f_number must be a real number, got 'x'"):
        dc.ThinLens.from_attributes({**attrs, "defocus_cl:f_number": "x"}, "defocus_cl:")


def test_a_tilt_and_vignetting_round_trip_through_the_attributes(cam):
    """A lens's tilt and vignetting are in the header too (a render's output file, a layered
    or deep file written from a scene): read back, the camera is the same lens."""
    P = "defocus_cl:"
    lens = cam.with_lens(focus_tilt=(-25.0, 4.5), vignetting=0.75)
    attrs = lens.to_attributes(P)
    assert {k: attrs[P + k] for k in dc.camera.LENS_FIELDS} == {"focus_tilt_x": -25.0, "focus_tilt_y": 4.5,
                                                                "vignetting": 0.75}
    assert dc.ThinLens.from_attributes(attrs, P) == lens
    only_v = cam.with_lens(vignetting=1.0).to_attributes(P)
    assert P + "focus_tilt_x" not in only_v and dc.ThinLens.from_attributes(only_v, P).vignetting == 1.0
    with pytest.raises(ValueError, match=r"partial camera: missing defocus_cl:focal_length"):
        dc.ThinLens.from_attributes({P + "vignetting": 1.0}, P)
    with pytest.raises(ValueError, match=r"defocus_cl:focus_tilt_x = 95\.0.*strictly between -90 and 90"):
        dc.ThinLens.from_attributes({**attrs, P + "focus_tilt_x": 95.0}, P)
    with pytest.raises(ValueError, match=r"defocus_cl:vignetting = 2\.5.*vignetting must be >= 0 and < 2"):
        dc.ThinLens.from_attributes({**attrs, P + "vignetting": 2.5}, P)
    with pytest.raises(ValueError, match=r"defocus_cl:vignetting must be finite"):
        dc.ThinLens.from_attributes({**attrs, P + "vignetting": float("nan")}, P)
