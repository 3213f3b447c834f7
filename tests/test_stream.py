"""Streaming: layers read from files a region at a time (FileLayer), the output written pass
by pass (render_to_file), host memory bounded by a band of rows, never a partial file."""
from __future__ import annotations

import os
import tracemalloc

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl import cli
from defocus_cl import io as dio

from conftest import rel_l2, require_module

require_module("OpenImageIO")


def _planes(h, w, n, seed=3):
    """n premultiplied planes: textured shapes in front of an opaque textured back plane."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:h, :w].astype(float)
    out = []
    for k in range(n):
        img = np.empty((h, w, 4))
        img[..., 0] = 0.5 + 0.4 * np.sin(xx / (5.0 + k) + k)
        img[..., 1] = 0.5 + 0.4 * np.cos(yy / (7.0 + k))
        img[..., 2] = rng.random((h, w)) * 0.5 + 0.25
        if k == n - 1:
            a = np.ones((h, w))
        else:
            cx, cy = w * (0.3 + 0.2 * k), h * (0.4 + 0.1 * k)
            a = np.clip(min(h, w) * 0.22 - np.hypot(xx - cx, yy - cy), 0.0, 1.0)
        img[..., 3] = a
        img[..., :3] *= a[..., None]
        out.append(img.astype(np.float32).astype(np.float64))  # exactly what a float EXR holds
    return out


def _files(tmp_path, planes, cocs):
    paths = []
    for k, img in enumerate(planes):
        p = tmp_path / f"plane{k}.exr"
        dio.write_image(p, img)
        paths.append(p)
    file_scene = dc.Scene([dc.FileLayer(p, coc=c) for p, c in zip(paths, cocs)])
    mem_scene = dc.Scene([dc.Layer(img, coc=c, name=f"plane{k}") for k, (img, c) in enumerate(zip(planes, cocs))])
    return paths, file_scene, mem_scene


def test_file_layer_regions_equal_the_whole_file(tmp_path):
    rng = np.random.default_rng(1)
    h, w = 37, 29
    img = rng.random((h, w, 4)).astype(np.float32)
    img[..., 3] = (rng.random((h, w)) > 0.3) * rng.random((h, w))
    img[:5] = 0.0                      # empty rows: the content box starts lower
    for name, kw in (("a.exr", {}), ("a.png", {}), ("a.tif", {"bits": 16})):
        path = tmp_path / name
        dio.write_image(path, img, **kw)
        whole = dio.read_image(path)
        lay = dc.FileLayer(path, coc=2.0)
        assert lay.shape == (h, w) and lay.name == "a"
        for box in ((0, h, 0, w), (3, 11, 4, 20), (36, 37, 0, 1), (10, 30, 28, 29)):
            y0, y1, x0, x1 = box
            assert np.array_equal(lay.region(box), whole[y0:y1, x0:x1].astype(np.float64)), (name, box)
        assert lay.content_bbox() == dc.Layer(whole, coc=2.0).content_bbox()
        assert lay.content_bbox()[0] == 5


def test_file_layer_errors_name_the_file_and_the_rows(tmp_path):
    with pytest.raises(dio.ImageIOError, match="missing.exr"):
        dc.FileLayer(tmp_path / "missing.exr", coc=1.0)
    img = np.ones((300, 8, 4), np.float32)
    img[280, 3, 0] = np.nan                       # colour NaN where alpha is 1
    dio.write_image(tmp_path / "nan.exr", img)
    with pytest.raises(ValueError, match=r"layer 'nan'.*NaN/Inf colour in rows 256:300 of .*nan\.exr"):
        dc.FileLayer(tmp_path / "nan.exr", coc=1.0)
    with pytest.raises(ValueError, match="exactly one of depth"):
        dc.FileLayer(tmp_path / "nan.exr")


@pytest.mark.parametrize("model", ["coombs", "auto", "rpb", "mcb", "convolve"])
def test_streamed_render_equals_the_in_memory_render(model, backend, tmp_path):
    planes = _planes(70, 90, 4)
    # the two middle planes at one depth: merged lazily, in the order given
    _, file_scene, mem_scene = _files(tmp_path, planes, [-3.0, 1.5, 1.5, 4.0])
    kw = dict(model=model, samples=16, backend=backend)
    ref = dc.render(mem_scene, **kw)
    out = dc.render_to_file(file_scene, tmp_path / "out.exr", max_pass=32, **kw)
    got = dio.read_image(out)
    assert len(dc.plan(file_scene, max_pass=32, **kw).passes) == 9
    assert rel_l2(got, ref) <= 1e-6, model


def test_streaming_never_holds_the_frame(tmp_path):
    h, w, n = 1536, 384, 4
    _, file_scene, _ = _files(tmp_path, _planes(h, w, n), [-2.5, 1.0, 2.0, 3.5])
    frame32 = h * w * 4 * 4                     # one full-frame float32 RGBA image
    tracemalloc.start()
    try:
        dc.render_to_file(file_scene, tmp_path / "out.exr", model="coombs", backend="numpy", max_pass=64)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # the in-memory scene alone would hold n float64 frames (n * 2 * frame32)
    assert peak < frame32, (peak, frame32)
    ref = dc.render(dc.Scene([dc.Layer(dio.read_image(p), coc=c) for p, c in
                              zip(sorted(tmp_path.glob("plane*.exr")), [-2.5, 1.0, 2.0, 3.5])]),
                    model="coombs", backend="numpy")
    assert rel_l2(dio.read_image(tmp_path / "out.exr"), ref) <= 1e-6


def test_a_failed_stream_leaves_no_file_and_keeps_the_old_one(tmp_path, monkeypatch):
    planes = _planes(40, 48, 2)
    _, file_scene, _ = _files(tmp_path, planes, [-2.0, 3.0])
    target = tmp_path / "out.exr"
    dio.write_image(target, np.zeros((2, 2, 4)))
    before = target.read_bytes()
    be = dc.get_backend("numpy")
    calls = {"n": 0}
    real = be.download

    def failing(img):
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("device lost")
        return real(img)

    monkeypatch.setattr(be, "download", failing)
    with pytest.raises(RuntimeError, match="device lost"):
        dc.render_to_file(file_scene, target, backend=be, max_pass=16)
    assert target.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["out.exr", "plane0.exr", "plane1.exr"]


def test_cli_stream_flag_writes_the_same_image(tmp_path, capsys):
    planes = _planes(30, 40, 2)
    for k, img in enumerate(planes):
        dio.write_image(tmp_path / f"p{k}.exr", img)
    (tmp_path / "s.toml").write_text('[[layers]]\nimage = "p0.exr"\ncoc = -2.0\n'
                                     '[[layers]]\nimage = "p1.exr"\ncoc = 3.0\n')
    args = ["render", tmp_path / "s.toml", "--backend", "numpy", "--model", "auto", "--samples", "8"]
    assert cli.main([str(a) for a in args + ["-o", tmp_path / "a.exr"]]) == 0
    assert cli.main([str(a) for a in args + ["-o", tmp_path / "b.exr", "--stream", "--max-device-mb", "0.25"]]) == 0
    capsys.readouterr()
    assert rel_l2(dio.read_image(tmp_path / "b.exr"), dio.read_image(tmp_path / "a.exr")) <= 1e-6
    assert dio.read_header(tmp_path / "b.exr")["defocus_cl:model"] == "auto"


def test_layered_exr_streams_part_by_part(tmp_path):
    from defocus_cl.scenefile import load_scene, save_layered_exr
    planes = _planes(40, 56, 3)
    sc = dc.Scene([dc.Layer(p, coc=c, name=f"p{k}") for k, (p, c) in enumerate(zip(planes, [-2.0, 1.0, 3.5]))])
    save_layered_exr(tmp_path / "layers.exr", sc)
    streamed = load_scene(tmp_path / "layers.exr", stream=True).scene
    assert all(isinstance(l, dc.FileLayer) for l in streamed.layers)
    assert [l.name for l in streamed.layers] == ["p0", "p1", "p2"]
    whole = load_scene(tmp_path / "layers.exr").scene
    out = dc.render_to_file(streamed, tmp_path / "out.exr", model="auto", samples=8, max_pass=16, backend="numpy")
    assert rel_l2(dio.read_image(out), dc.render(whole, model="auto", samples=8, backend="numpy")) <= 1e-6


def test_file_layer_fixes_are_reported_once_per_file(tmp_path):
    img = np.full((600, 6, 4), 0.5, np.float32)    # three bands of the scan
    img[::10, 0, 3] = 1.0005                       # within the tolerance: clamped, with a warning
    dio.write_image(tmp_path / "a.exr", img)
    with pytest.warns(RuntimeWarning) as rec:
        lay = dc.FileLayer(tmp_path / "a.exr", coc=1.0)
    assert len(rec) == 1 and "clamped" in str(rec[0].message) and "2 more band" in str(rec[0].message)
    assert lay.region((0, 600, 0, 6))[..., 3].max() == 1.0


@pytest.mark.parametrize("seed", range(6))
def test_streamed_equals_in_memory_on_random_small_scenes(tmp_path, seed):
    """Odd sizes, 1-pixel frames, passes smaller than the reach, equal depths, every model."""
    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(1, 40)), int(rng.integers(1, 40))
    n = int(rng.integers(1, 4))
    cocs = [float(c) for c in rng.choice([-4.5, -1.2, 0.0, 0.7, 2.0, 5.5], size=n)]
    planes = []
    for k in range(n):
        img = rng.random((h, w, 4))
        img[..., 3] = np.where(rng.random((h, w)) < 0.4, 1.0, np.where(rng.random((h, w)) < 0.4, 0.0, img[..., 3]))
        img[..., :3] *= img[..., 3:]
        planes.append(img.astype(np.float32).astype(np.float64))
    _, file_scene, mem_scene = _files(tmp_path, planes, cocs)
    model = ["coombs", "auto", "rpb", "mcb", "convolve"][seed % 5]
    kw = dict(model=model, samples=8, boundary="epc" if seed % 2 and model != "convolve" else "zero",
              backend="numpy")
    out = dc.render_to_file(file_scene, tmp_path / "o.exr", max_pass=int(rng.choice([8, 16, 24])), **kw)
    ref = dc.render(mem_scene, **kw)
    assert rel_l2(dio.read_image(out), ref) <= 1e-6, (h, w, cocs, kw)


@pytest.mark.parametrize("name", ["tiled.exr", "tiled.tif"])
def test_file_layer_reads_tiled_files(tmp_path, name):
    """Tiled EXR/TIFF (common in VFX pipelines) have no scanline access: whole tiles are read."""
    import OpenImageIO as oiio
    h, w = 70, 50
    img = np.random.default_rng(4).random((h, w, 4)).astype(np.float32)
    spec = oiio.ImageSpec(w, h, 4, "float")
    spec.tile_width = spec.tile_height = 16
    spec.channelnames = ("R", "G", "B", "A")
    spec.alpha_channel = 3
    path = str(tmp_path / name)
    out = oiio.ImageOutput.create(path)
    assert out.open(path, spec) and out.write_image(img) and out.close()
    lay = dc.FileLayer(path, coc=2.0, alpha="premultiplied")
    for box in ((0, h, 0, w), (3, 40, 5, 30), (64, 70, 0, 50), (17, 18, 49, 50)):
        y0, y1, x0, x1 = box
        assert np.array_equal(lay.region(box), img[y0:y1, x0:x1].astype(np.float64)), box


@pytest.mark.parametrize("ext,kw", [("png", {}), ("png", {"bits": 16}), ("tif", {}), ("tif", {"bits": 32}),
                                    ("exr", {"half": True}), ("exr", {})])
def test_streamed_files_equal_write_image_in_every_format(tmp_path, ext, kw):
    rng = np.random.default_rng(2)
    a = rng.random((37, 29, 4))
    a[..., :3] *= a[..., 3:]
    sc = dc.Scene([dc.Layer(a, coc=2.0)])
    streamed = dc.render_to_file(sc, tmp_path / f"s.{ext}", max_pass=16, attributes={"defocus_cl:model": "x"},
                                 backend="numpy", **kw)
    whole = dio.write_image(tmp_path / f"w.{ext}", dc.render(sc, backend="numpy"), **kw)
    assert np.array_equal(dio.read_image(streamed), dio.read_image(whole))


def _write_tiled(path, img, tile=32):
    import OpenImageIO as oiio
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], 4, "float")
    spec.channelnames = ("R", "G", "B", "A")
    spec.alpha_channel = 3
    spec.tile_width = spec.tile_height = tile
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec) and out.write_image(np.asarray(img, np.float32)) and out.close()


def test_tiled_inputs_and_exr_output_hold_about_one_pass(tmp_path):
    """Tiled inputs are read by the tiles a pass needs and EXR output is written tiled, pass by
    pass: the host then holds about the passes' windows, not bands of full rows."""
    h, w = 256, 2048
    planes = _planes(h, w, 4)
    cocs = [-2.5, 1.0, 2.0, 3.5]
    for k, img in enumerate(planes):
        _write_tiled(tmp_path / f"t{k}.exr", img)
    fs = dc.Scene([dc.FileLayer(tmp_path / f"t{k}.exr", coc=c) for k, c in enumerate(cocs)])
    frame32 = h * w * 16
    tracemalloc.start()
    try:
        out = dc.render_to_file(fs, tmp_path / "out.exr", model="coombs", backend="numpy", max_pass=64)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < frame32 / 4, (peak, frame32)
    import OpenImageIO as oiio
    inp = oiio.ImageInput.open(str(out))
    assert inp.spec().tile_width == 64
    inp.close()
    ref = dc.render(dc.Scene([dc.Layer(p, coc=c) for p, c in zip(planes, cocs)]), model="coombs", backend="numpy")
    assert rel_l2(dio.read_image(out), ref) <= 1e-6


def test_tiled_stream_writer_checks_alignment_and_completeness(tmp_path):
    img = np.random.default_rng(5).random((40, 50, 4)).astype(np.float32)
    path = tmp_path / "t.exr"
    with dio.StreamWriter(path, 40, 50, tile=16) as wr:
        for y0, x0 in ((32, 48), (0, 0), (16, 32), (0, 16), (16, 0), (32, 0), (0, 32), (16, 16), (32, 16),
                       (32, 32), (0, 48), (16, 48)):   # any order
            y1, x1 = min(y0 + 16, 40), min(x0 + 16, 50)
            wr.write_region(y0, y1, x0, x1, img[y0:y1, x0:x1])
    assert np.array_equal(dio.read_image(path), img)
    wr = dio.StreamWriter(tmp_path / "u.exr", 40, 50, tile=16)
    with pytest.raises(ValueError, match="aligned"):
        wr.write_region(8, 24, 0, 16, img[8:24, :16])
    wr.write_region(0, 16, 0, 16, img[:16, :16])
    with pytest.raises(dio.ImageIOError, match="tiles were never written"):
        wr.close()
    assert not (tmp_path / "u.exr").exists() and sorted(os.listdir(tmp_path)) == ["t.exr"]
