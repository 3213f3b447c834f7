"""defocus_cl.io: OpenImageIO reading and writing (docs/guarantees.md, hard cases: *Files*)."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from defocus_cl import io as dio
from defocus_cl.io import _oiio  # the OpenImageIO calls, where a test makes a write fail

from conftest import require_module  # noqa: E402

oiio = require_module("OpenImageIO")


def _raw_write(path, data, fmt, *, straight=True, nch=None):
    """Write pixels with OIIO directly, as another program would (no conversion)."""
    data = np.ascontiguousarray(data)
    h, w, c = data.shape
    spec = oiio.ImageSpec(w, h, c, fmt)
    if c == 4:
        spec.alpha_channel = 3
    spec.attribute("oiio:UnassociatedAlpha", 1 if straight else 0)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec)
    assert out.write_image(data)
    assert out.close()


def _raw_read(path):
    cfg = oiio.ImageSpec()
    cfg.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(str(path), cfg)
    assert inp is not None, oiio.geterror()
    data = inp.read_image(format=inp.spec().format)  # the file's own type
    inp.close()
    return data


def _files(d):
    return sorted(os.listdir(d))


def _premult(rng, shape):
    a = rng.random(shape).astype(np.float32)
    a[..., :3] *= a[..., 3:4]
    return a


# ---------------------------------------------------------------------------
# EXR round trips
# ---------------------------------------------------------------------------
def test_exr_float_roundtrip_keeps_nan_inf_and_big_values_bit_for_bit(tmp_path):
    rng = np.random.default_rng(0)
    a = _premult(rng, (5, 7, 4))
    a[0, 0, 0] = np.nan
    a[0, 1, 1] = np.inf
    a[0, 2, 2] = -np.inf
    a[1, 0, 0] = 1e5
    a[1, 1, 1] = 3.4e38
    a[1, 2, 2] = -0.0
    a[1, 3, 0] = 1e-42  # float32 subnormal
    p = dio.write_image(tmp_path / "x.exr", a)
    b = dio.read_image(p)
    assert b.dtype == np.float32 and b.shape == a.shape
    assert np.array_equal(a.view(np.uint32), b.view(np.uint32))


def test_exr_half_roundtrip_of_representable_values_is_exact(tmp_path):
    rng = np.random.default_rng(1)
    a = _premult(rng, (4, 6, 4)).astype(np.float16).astype(np.float32)
    a[0, 0, 0], a[0, 1, 0], a[0, 2, 0] = np.nan, np.inf, 65504.0
    dio.write_image(tmp_path / "h.exr", a, half=True)
    b = dio.read_image(tmp_path / "h.exr")
    assert np.array_equal(a, b, equal_nan=True)
    inp = oiio.ImageInput.open(str(tmp_path / "h.exr"))
    assert inp.spec().format == oiio.TypeDesc("half")
    inp.close()


def test_exr_half_refuses_values_over_65504_and_writes_nothing(tmp_path):
    a = np.ones((3, 3, 4), np.float32)
    a[1, 1, 0] = 1e5
    with pytest.raises(ValueError, match=r"h\.exr.*1 value.*100000.*65504"):
        dio.write_image(tmp_path / "h.exr", a, half=True)
    assert _files(tmp_path) == []


def test_exr_half_clip_is_an_explicit_opt_in(tmp_path):
    a = np.ones((2, 3, 4), np.float32)
    a[0, 0, 0], a[0, 1, 0], a[0, 2, 0] = 1e5, -1e6, np.inf
    dio.write_image(tmp_path / "c.exr", a, half="clip")
    b = dio.read_image(tmp_path / "c.exr")
    assert b[0, 0, 0] == 65504 and b[0, 1, 0] == -65504 and b[0, 2, 0] == np.inf
    with pytest.raises(ValueError, match="half must be"):
        dio.write_image(tmp_path / "d.exr", a, half="yes")


def test_exr_header_attributes_roundtrip(tmp_path):
    attrs = {"defocus_cl:model": "coombs", "defocus_cl:focal_length": 0.05,
             "defocus_cl:pixel_pitch": 6e-6, "defocus_cl:samples": 64, "defocus_cl:focus_distance": 1.2}
    dio.write_image(tmp_path / "a.exr", np.zeros((2, 2, 4), np.float32), attributes=attrs)
    assert dio.read_header(tmp_path / "a.exr") == attrs  # floats as the decimal written


def test_exr_three_channels_read_opaque_and_extra_channels_are_ignored(tmp_path):
    rgb = np.random.default_rng(2).random((3, 5, 3)).astype(np.float32)
    dio.write_image(tmp_path / "rgb.exr", rgb)
    out = dio.read_image(tmp_path / "rgb.exr")
    assert np.array_equal(out[..., :3], rgb) and np.all(out[..., 3] == 1)
    # RGBA + Z: pick R, G, B, A by name
    data = np.random.default_rng(3).random((3, 4, 5)).astype(np.float32)
    spec = oiio.ImageSpec(4, 3, 5, "float")
    spec.channelnames = ("R", "G", "B", "A", "Z")
    spec.alpha_channel = 3
    o = oiio.ImageOutput.create(str(tmp_path / "z.exr"))
    assert o.open(str(tmp_path / "z.exr"), spec) and o.write_image(data) and o.close()
    out = dio.read_image(tmp_path / "z.exr")
    assert np.array_equal(out, data[..., :4])


def test_single_channel_output_is_not_transposed(tmp_path):
    g = np.arange(12, dtype=np.float32).reshape(3, 4)  # non-square: a transpose would show
    for name, img in (("two_d.exr", g), ("hw1.exr", g[..., None])):
        dio.write_image(tmp_path / name, img)
        raw = _raw_read(tmp_path / name)
        assert raw.shape == (3, 4, 1)
        assert np.array_equal(raw[..., 0], g)
        back = dio.read_image(tmp_path / name)
        assert np.array_equal(back[..., 0], g) and np.array_equal(back[..., 2], g)


# ---------------------------------------------------------------------------
# PNG / TIFF / JPEG: sRGB, straight alpha, premultiplied exactly once
# ---------------------------------------------------------------------------
def test_png_straight_alpha_is_linearised_then_premultiplied_exactly_once(tmp_path):
    data = np.zeros((1, 4, 4), np.uint8)
    data[0, :, 0] = 200
    data[0, :, 1] = [10, 128, 255, 60]
    data[0, :, 3] = [0, 64, 128, 255]
    _raw_write(tmp_path / "s.png", data, "uint8")
    out = dio.read_image(tmp_path / "s.png")
    a = data[0, :, 3] / 255.0
    want_r = dio.srgb_to_linear(200 / 255.0) * a
    want_g = dio.srgb_to_linear(data[0, :, 1] / 255.0) * a
    np.testing.assert_allclose(out[0, :, 0], want_r, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(out[0, :, 1], want_g, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(out[0, :, 3], a.astype(np.float32))
    # not OIIO's default (premultiplied in the encoded space), nor twice
    oiio_default = dio.srgb_to_linear(200 / 255.0 * a)
    assert abs(out[0, 1, 0] - oiio_default[1]) > 1e-3
    assert abs(out[0, 1, 0] - want_r[1] * a[1]) > 1e-3


@pytest.mark.parametrize("bits,ext", [(8, "png"), (16, "png"), (8, "tif"), (16, "tif")])
def test_integer_file_roundtrip_keeps_pixels_and_alpha(tmp_path, bits, ext):
    rng = np.random.default_rng(bits)
    top = (1 << bits) - 1
    dtype = np.uint8 if bits == 8 else np.uint16
    data = rng.integers(0, top + 1, size=(6, 9, 4)).astype(dtype)
    data[0, :, 3] = 0
    data[0, :, :3] = 0  # colour under alpha 0 carries no light: only 0 survives premultiplication
    data[1, :, 3] = top
    data[2, :3, 3] = [1, 2, 3]  # tiny alpha
    data[2, :3, :3] = 0  # colour under it quantises away, as in any premultiplied pipeline
    first = tmp_path / f"a.{ext}"
    second = tmp_path / f"b.{ext}"
    _raw_write(first, data, "uint8" if bits == 8 else "uint16")
    img = dio.read_image(first)
    dio.write_image(second, img, bits=bits)
    back = _raw_read(second)
    assert back.dtype == dtype
    np.testing.assert_array_equal(back[..., 3], data[..., 3])  # alpha unchanged
    np.testing.assert_array_equal(back, data)


def test_png_write_unpremultiplies_and_encodes_srgb(tmp_path):
    img = np.zeros((1, 3, 4), np.float32)
    img[0, :, 3] = [0.0, 0.5, 1.0]
    img[0, 1, :3] = 0.5 * 0.2  # straight 0.2 linear under alpha 0.5
    img[0, 2, :3] = 2.0  # over-range: clipped to white
    dio.write_image(tmp_path / "o.png", img)
    raw = _raw_read(tmp_path / "o.png")
    assert raw[0, 0].tolist() == [0, 0, 0, 0]
    enc = int(np.rint(dio.linear_to_srgb(0.2) * 255))
    assert raw[0, 1].tolist() == [enc, enc, enc, 128]
    assert raw[0, 2].tolist() == [255, 255, 255, 255]


def test_float_tiff_roundtrip_is_exact(tmp_path):
    a = _premult(np.random.default_rng(5), (4, 5, 4))
    a[0, 0, 0] = 1e5
    dio.write_image(tmp_path / "f.tif", a, bits=32)
    assert np.array_equal(dio.read_image(tmp_path / "f.tif"), a)


def test_jpeg_reads_opaque_linear(tmp_path):
    data = np.full((4, 6, 3), 128, np.uint8)
    o = oiio.ImageOutput.create(str(tmp_path / "j.jpg"))
    assert o.open(str(tmp_path / "j.jpg"), oiio.ImageSpec(6, 4, 3, "uint8"))
    assert o.write_image(data) and o.close()
    out = dio.read_image(tmp_path / "j.jpg")
    assert out.shape == (4, 6, 4) and np.all(out[..., 3] == 1)
    np.testing.assert_allclose(out[..., :3], dio.srgb_to_linear(128 / 255), atol=0.01)


def test_grey_alpha_png_and_overrides(tmp_path):
    data = np.array([[[100, 255], [100, 51]]], np.uint8)
    _raw_write(tmp_path / "ga.png", data, "uint8")
    out = dio.read_image(tmp_path / "ga.png")
    lin = dio.srgb_to_linear(100 / 255)
    np.testing.assert_allclose(out[0, :, 0], [lin, lin * 0.2], rtol=1e-6)
    np.testing.assert_allclose(out[0, :, 3], [1.0, 0.2], rtol=1e-6)
    # explicit overrides: treat the file as linear / as already premultiplied
    lin_p = dio.read_image(tmp_path / "ga.png", colorspace="linear", alpha="premultiplied")
    np.testing.assert_allclose(lin_p[0, :, 0], [100 / 255, 100 / 255], rtol=1e-6)
    with pytest.raises(ValueError, match="alpha must be one of"):
        dio.read_image(tmp_path / "ga.png", alpha="associated")
    with pytest.raises(ValueError, match="colorspace must be one of"):
        dio.read_image(tmp_path / "ga.png", colorspace="rec709")


def test_straight_exr_override_premultiplies_once(tmp_path):
    a = np.zeros((1, 2, 4), np.float32)
    a[0, :, :3] = 0.8
    a[0, :, 3] = [0.5, 1.0]
    dio.write_image(tmp_path / "s.exr", a)
    out = dio.read_image(tmp_path / "s.exr", alpha="straight")
    np.testing.assert_allclose(out[0, :, 0], [0.4, 0.8], rtol=1e-7)


def test_integer_outputs_refuse_nan(tmp_path):
    a = np.ones((2, 2, 4), np.float32)
    a[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match=r"n\.png.*NaN/Inf.*EXR"):
        dio.write_image(tmp_path / "n.png", a)
    assert _files(tmp_path) == []


# ---------------------------------------------------------------------------
# rejected files: an error naming the file
# ---------------------------------------------------------------------------
def _exr_bytes(tmp_path):
    a = np.random.default_rng(9).random((64, 48, 4)).astype(np.float32)
    dio.write_image(tmp_path / "good.exr", a)
    return (tmp_path / "good.exr").read_bytes()


def test_missing_file(tmp_path):
    with pytest.raises(dio.ImageIOError, match=r"nope\.exr: no such file"):
        dio.read_image(tmp_path / "nope.exr")


@pytest.mark.parametrize("name,content", [("garbage.exr", b"this is not an image" * 8),
                                          ("garbage.png", b"\x89PNG\r\n\x1a\nnonsense" * 4),
                                          ("garbage.tif", b"II*\x00garbage" * 4),
                                          ("noext", b"\x00\x01\x02" * 30)])
def test_garbage_file(tmp_path, name, content):
    (tmp_path / name).write_bytes(content)
    with pytest.raises(dio.ImageIOError, match=name.replace(".", r"\.")):
        dio.read_image(tmp_path / name)


def test_empty_file_and_directory(tmp_path):
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(dio.ImageIOError, match=r"empty\.png: file is empty"):
        dio.read_image(tmp_path / "empty.png")
    with pytest.raises(dio.ImageIOError, match="is a directory"):
        dio.read_image(tmp_path)


@pytest.mark.parametrize("frac", [0.1, 0.5, 0.9, 0.99])
def test_truncated_exr_opens_fine_but_is_rejected(tmp_path, frac):
    data = _exr_bytes(tmp_path)
    p = tmp_path / "trunc.exr"
    p.write_bytes(data[:int(len(data) * frac)])
    with pytest.raises(dio.ImageIOError, match=r"trunc\.exr"):
        dio.read_image(p)


def test_truncated_png_is_rejected(tmp_path):
    a = np.random.default_rng(4).random((40, 40, 4)).astype(np.float32)
    dio.write_image(tmp_path / "good.png", a)
    data = (tmp_path / "good.png").read_bytes()
    (tmp_path / "t.png").write_bytes(data[: len(data) // 2])
    with pytest.raises(dio.ImageIOError, match=r"t\.png"):
        dio.read_image(tmp_path / "t.png")


def test_truncated_png_prints_no_native_noise(tmp_path, capfd):
    """libpng writes "libpng error: ..." to descriptor 2 itself; the ImageIOError says it
    already, so nothing else reaches stderr (a successful read's text is still let through)."""
    a = np.random.default_rng(4).random((40, 40, 4)).astype(np.float32)
    dio.write_image(tmp_path / "good.png", a)
    data = (tmp_path / "good.png").read_bytes()
    (tmp_path / "t.png").write_bytes(data[: len(data) // 2])
    capfd.readouterr()
    with pytest.raises(dio.ImageIOError, match=r"t\.png: cannot read pixels .*end of file"):
        dio.read_image(tmp_path / "t.png")
    with pytest.raises(dio.ImageIOError, match=r"t\.png: cannot read rows"):
        dio.read_rows(tmp_path / "t.png", 0, 40)
    assert capfd.readouterr().err == ""
    assert dio.read_image(tmp_path / "good.png").shape == (40, 40, 4)


def test_output_names_without_a_known_extension(tmp_path):
    with pytest.raises(ValueError, match=r"cannot write a file without an extension; name the output with one of"):
        dio.write_image(tmp_path / "out", np.zeros((2, 2, 4)))
    with pytest.raises(ValueError, match=r"cannot write '\.jpg' files; name the output"):
        dio.write_image(tmp_path / "out.jpg", np.zeros((2, 2, 4)))


def test_missing_subimage(tmp_path):
    dio.write_image(tmp_path / "one.exr", np.zeros((2, 2, 4), np.float32))
    with pytest.raises(dio.ImageIOError, match=r"one\.exr: has no subimage/part 3"):
        dio.read_image(tmp_path / "one.exr", subimage=3)


# ---------------------------------------------------------------------------
# writing: bad requests, and atomic replacement
# ---------------------------------------------------------------------------
def test_bad_write_requests(tmp_path):
    img = np.zeros((2, 2, 4), np.float32)
    with pytest.raises(ValueError, match=r"x\.jpg.*'\.jpg'.*\.exr"):
        dio.write_image(tmp_path / "x.jpg", img)
    with pytest.raises(ValueError, match="bits must be one of"):
        dio.write_image(tmp_path / "x.png", img, bits=32)
    with pytest.raises(ValueError, match="half= applies to EXR"):
        dio.write_image(tmp_path / "x.png", img, half=True)
    with pytest.raises(TypeError, match="float array"):
        dio.write_image(tmp_path / "x.exr", np.zeros((2, 2, 4), np.uint8))
    with pytest.raises(ValueError, match=r"shape \(H, W\)"):
        dio.write_image(tmp_path / "x.exr", np.zeros((2, 2, 5), np.float32))
    with pytest.raises(dio.ImageIOError, match="does not exist"):
        dio.write_image(tmp_path / "no" / "dir" / "x.exr", img)
    assert _files(tmp_path) == []


def test_failed_write_leaves_existing_file_untouched(tmp_path, monkeypatch):
    p = tmp_path / "out.exr"
    dio.write_image(p, np.ones((4, 4, 4), np.float32))
    before = p.read_bytes()

    real = _oiio.write_oiio

    def half_then_fail(path, tmp, items):
        real(path, tmp, items)  # the temporary file is complete...
        raise dio.ImageIOError(f"{path}: simulated failure")  # ...and the run dies before the rename

    monkeypatch.setattr(_oiio, "write_oiio", half_then_fail)
    with pytest.raises(dio.ImageIOError, match="simulated"):
        dio.write_image(p, np.zeros((4, 4, 4), np.float32))
    assert p.read_bytes() == before
    assert _files(tmp_path) == ["out.exr"]

    def interrupted(path, tmp, items):
        with open(tmp, "wb") as fh:
            fh.write(b"half a file")
        raise KeyboardInterrupt

    monkeypatch.setattr(_oiio, "write_oiio", interrupted)
    with pytest.raises(KeyboardInterrupt):
        dio.write_image(p, np.zeros((4, 4, 4), np.float32))
    assert p.read_bytes() == before
    assert _files(tmp_path) == ["out.exr"]


def test_write_replaces_existing_file(tmp_path):
    p = tmp_path / "out.png"
    dio.write_image(p, np.zeros((2, 2, 4), np.float32))
    dio.write_image(p, np.ones((2, 2, 4), np.float32))
    assert _raw_read(p)[0, 0].tolist() == [255, 255, 255, 255]
    assert _files(tmp_path) == ["out.png"]


def test_multipart_roundtrip(tmp_path):
    rng = np.random.default_rng(6)
    parts = [("fg", _premult(rng, (3, 4, 4)), {"defocus_cl:depth": 1.5}),
             ("bg", _premult(rng, (3, 4, 4)), {"defocus_cl:coc": 4.25})]
    dio.write_parts(tmp_path / "m.exr", parts, attributes={"defocus_cl:f_number": 2.8})
    got = dio.read_parts(tmp_path / "m.exr")
    assert [g[0] for g in got] == ["fg", "bg"]
    assert got[0][1] == {"defocus_cl:depth": 1.5, "defocus_cl:f_number": 2.8}
    assert got[1][1] == {"defocus_cl:coc": 4.25, "defocus_cl:f_number": 2.8}
    for (_, img, _), (_, _, back) in zip(parts, got):
        assert np.array_equal(img, back)
    with pytest.raises(ValueError, match="unique"):
        dio.write_parts(tmp_path / "d.exr", [parts[0], parts[0]])
    with pytest.raises(ValueError, match=r"\.exr file"):
        dio.write_parts(tmp_path / "d.png", parts)


def test_srgb_transfer_inverse():
    v = np.linspace(0, 1, 1001)
    np.testing.assert_allclose(dio.linear_to_srgb(dio.srgb_to_linear(v)), v, atol=1e-12)


def test_import_defocus_cl_imports_neither_oiio_nor_pyopencl():
    code = ("import sys, defocus_cl, defocus_cl.io, defocus_cl.scenefile, defocus_cl.cli, defocus_cl.demo; "
            "bad = [m for m in ('OpenImageIO', 'pyopencl') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_associated_alpha_8bit_tiff_is_decoded_in_straight_colour(tmp_path):
    data = np.array([[[100, 100, 100, 128], [200, 50, 0, 255]]], np.uint8)  # premultiplied, sRGB-encoded
    _raw_write(tmp_path / "assoc.tif", data, "uint8", straight=False)
    out = dio.read_image(tmp_path / "assoc.tif")
    a = 128 / 255
    np.testing.assert_allclose(out[0, 0, :3], dio.srgb_to_linear(100 / 255 / a) * a, rtol=1e-6)
    np.testing.assert_allclose(out[0, 1, :3], dio.srgb_to_linear(data[0, 1, :3] / 255), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(out[0, :, 3], [a, 1.0], rtol=1e-7)


def test_white_disk_png_with_straight_alpha_has_no_dark_fringe_after_blur(tmp_path):
    import defocus_cl as dc
    y, x = np.mgrid[0:24, 0:24]
    cover = np.clip(7.5 - np.hypot(x - 11.5, y - 11.5), 0, 1)  # antialiased edge
    data = np.zeros((24, 24, 4), np.uint8)
    data[..., :3] = 255  # straight white everywhere, as paint programs save it
    data[..., 3] = np.rint(cover * 255).astype(np.uint8)
    _raw_write(tmp_path / "disk.png", data, "uint8")
    rgba = dio.read_image(tmp_path / "disk.png")
    out = dc.blur(rgba.astype(np.float64), 3.0, backend="numpy")
    a = out[..., 3]
    m = a > 1e-3
    np.testing.assert_allclose(out[..., :3][m] / a[m][:, None], 1.0, rtol=1e-6)


# ---------------------------------------------------------------------------
# the package's rooms, and arrays held in memory (decode_array)
# ---------------------------------------------------------------------------
def test_one_module_of_io_imports_openimageio():
    import ast
    from pathlib import Path
    root = Path(dio.__file__).parent
    importers = []
    for path in sorted(root.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            if any(n.split(".")[0] == "OpenImageIO" for n in names):
                importers.append(path.name)
    assert importers == ["_oiio.py"]


def test_the_choice_lists_are_the_ones_the_readers_check():
    assert dio.ALPHA_MODES == ("auto", "straight", "premultiplied")
    assert dio.COLORSPACES == ("auto", "srgb", "linear")
    with pytest.raises(ValueError, match=r"alpha must be one of \['auto', 'premultiplied', 'straight'\], got 'x'"):
        dio.read_rows("any.exr", 0, 1, alpha="x")
    with pytest.raises(ValueError, match=r"colorspace must be one of \['auto', 'linear', 'srgb'\], got 'p3'"):
        dio.read_parts("any.exr", colorspace="p3")


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_decode_array_of_srgb_codes_is_srgb_to_linear_of_them(dtype):
    top = np.iinfo(dtype).max
    rng = np.random.default_rng(3)
    codes = rng.integers(0, top + 1, (5, 7, 3)).astype(dtype)
    rgba, levels = dio.decode_array(codes, encoding="srgb")
    assert rgba.shape == (5, 7, 4) and rgba.dtype == np.float64
    assert np.array_equal(rgba[..., :3], dio.srgb_to_linear(codes / top))
    assert np.all(rgba[..., 3] == 1.0)
    assert np.array_equal(levels, codes.max(axis=2) / top)
    # floats in [0, 1] are the same values, and encoding them back gives the codes
    same, same_levels = dio.decode_array(codes / top, encoding="srgb")
    assert np.array_equal(same, rgba) and np.array_equal(same_levels, levels)
    assert np.array_equal(np.rint(dio.linear_to_srgb(rgba[..., :3]) * top), codes)
    # the level an encoded file would hold, from the linear image
    np.testing.assert_allclose(dio.srgb_level(rgba), levels, atol=1e-12)


def test_decode_array_premultiplies_straight_srgb_as_a_png_is_read(tmp_path):
    codes = np.array([[[255, 128, 0, 128], [10, 200, 30, 0], [40, 40, 40, 255]]], np.uint8)
    _raw_write(tmp_path / "s.png", codes, "uint8")
    rgba, levels = dio.decode_array(codes, encoding="srgb")           # "auto": straight
    np.testing.assert_allclose(rgba, dio.read_image(tmp_path / "s.png"), rtol=1e-6, atol=1e-7)
    a = codes[..., 3] / 255
    assert np.array_equal(rgba[..., :3], dio.srgb_to_linear(codes[..., :3] / 255) * a[..., None])
    assert np.array_equal(levels, codes[..., :3].max(axis=2) / 255)
    assert np.array_equal(dio.decode_array(codes, encoding="srgb", alpha_mode="straight")[0], rgba)


def test_decode_array_undoes_premultiplied_srgb_as_an_associated_tiff_is_read(tmp_path):
    codes = np.array([[[100, 100, 100, 128], [200, 50, 0, 255], [0, 0, 0, 0]]], np.uint8)
    _raw_write(tmp_path / "assoc.tif", codes, "uint8", straight=False)
    rgba, levels = dio.decode_array(codes, encoding="srgb", alpha_mode="premultiplied")
    np.testing.assert_allclose(rgba, dio.read_image(tmp_path / "assoc.tif"), rtol=1e-6, atol=1e-7)
    assert levels[0, 0] == pytest.approx(100 / 128)  # the straight colour's level


def test_decode_array_of_linear_floats():
    rgba = np.random.default_rng(1).random((4, 5, 4)).astype(np.float32)
    out, levels = dio.decode_array(rgba)
    assert out is rgba and levels is None                               # premultiplied: as it was
    straight, _ = dio.decode_array(rgba, alpha_mode="straight")
    assert straight.dtype == np.float32
    assert np.array_equal(straight[..., :3], rgba[..., :3] * rgba[..., 3:])
    assert np.array_equal(straight[..., 3], rgba[..., 3])
    rgb, _ = dio.decode_array(rgba[..., :3].astype(np.float16))
    assert rgb.dtype == np.float32 and np.all(rgb[..., 3] == 1.0)
    assert np.array_equal(rgb[..., :3], rgba[..., :3].astype(np.float16).astype(np.float32))
    grey, _ = dio.decode_array(np.full((2, 3, 1), 0.25))
    assert grey.dtype == np.float64 and np.all(grey == [0.25, 0.25, 0.25, 1.0])
    # alpha a hair outside [0, 1] is left for Layer to judge; colour gets it clipped
    edge = np.array([[[0.5, 0.5, 0.5, 1.0005], [0.5, 0.5, 0.5, -0.0005]]])
    out, _ = dio.decode_array(edge, alpha_mode="straight")
    assert out[..., 3].tolist() == [[1.0005, -0.0005]] and out[..., :3].tolist() == [[[0.5] * 3, [0.0] * 3]]


def test_decode_array_errors_name_the_input_and_the_value():
    codes = np.zeros((2, 2, 3), np.uint8)
    with pytest.raises(TypeError, match=r"photo has dtype uint8; pass encoding='srgb'.*srgb_to_linear"):
        dio.decode_array(codes, name="photo")
    with pytest.raises(TypeError, match=r"photo has dtype bool"):
        dio.decode_array(np.zeros((2, 2, 3), bool), name="photo")
    with pytest.raises(TypeError, match=r"photo has unsupported dtype complex128"):
        dio.decode_array(np.zeros((2, 2, 3), complex), name="photo")
    with pytest.raises(ValueError, match=r"photo must have shape \(H, W, C\).*got shape \(2, 2, 2\)"):
        dio.decode_array(np.zeros((2, 2, 2), np.uint8), encoding="srgb", name="photo")
    with pytest.raises(ValueError, match=r"got shape \(2, 2\)"):
        dio.decode_array(np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"encoding must be one of \['linear', 'srgb'\], got 'gamma'"):
        dio.decode_array(codes, encoding="gamma")
    with pytest.raises(ValueError, match=r"alpha_mode must be one of \['auto', 'premultiplied', 'straight'\], "
                                         r"got 'assoc'"):
        dio.decode_array(codes, encoding="srgb", alpha_mode="assoc")


def test_from_depth_takes_what_decode_array_gives():
    import defocus_cl as dc
    cam = dc.ThinLens(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=2e-5)
    codes = np.random.default_rng(2).integers(0, 256, (3, 4, 4)).astype(np.uint8)
    z = np.full((3, 4), 2.0)
    alpha_mode = "premultiplied"   # a linear array's convention; sRGB values stay straight
    s = dc.Scene.from_depth(codes, z, camera=cam, encoding="srgb", alpha_mode=alpha_mode)
    want = dio.decode_array(codes, encoding="srgb")[0]
    assert np.array_equal(s.rgbd.rgba, want)                           # what it sliced
    np.testing.assert_allclose(s.composite(), want, rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match=r"from_depth: encoding must be one of \['linear', 'srgb'\], got 'gamma'"):
        dc.Scene.from_depth(codes, z, camera=cam, encoding="gamma")
    with pytest.raises(ValueError, match=r"from_depth: alpha_mode must be one of .*got 'assoc'"):
        dc.Scene.from_depth(codes / 255, z, camera=cam, alpha_mode="assoc")


def test_highlights_of_an_array_are_those_of_the_same_image_in_a_file(tmp_path):
    """The level a highlight is judged by is that of the straight colour, for an array as for
    a file: semi-transparent premultiplied pixels are not darker than their colour."""
    import defocus_cl as dc
    cam = dc.ThinLens(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=2e-5)
    rng = np.random.default_rng(4)
    rgba = rng.random((6, 5, 4)).astype(np.float32)
    rgba[..., :3] *= rgba[..., 3:]
    dio.write_image(tmp_path / "p.exr", rgba)
    z = np.full((6, 5), 2.0)
    from_file = dc.Scene.from_depth(tmp_path / "p.exr", z, camera=cam, highlights=True).rgbd.rgba
    from_array = dc.Scene.from_depth(rgba, z, camera=cam, highlights=True).rgbd.rgba
    assert np.array_equal(from_array, from_file)
