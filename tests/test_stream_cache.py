"""Streaming at the speed of a render: files decoded once (a tiled cache for scanline and
sequential formats, removed afterwards, also on errors and Ctrl-C), reads bounded by the pass
area whatever the frame's width, progress while layers are scanned."""
from __future__ import annotations

import gc
import os
import pickle
import signal
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl import io as dio
from defocus_cl.scenefile import load_scene

from conftest import rel_l2, require_module

require_module("OpenImageIO")
TOP = Path(__file__).resolve().parents[1]


def _plane(h, w, k, seed=0):
    rng = np.random.default_rng(seed + k)
    img = np.zeros((h, w, 4))
    x0, x1 = w // 3, w // 3 + max(8, w // 4)
    img[:, x0:x1, :3] = rng.random((h, x1 - x0, 3))
    img[:, x0:x1, 3] = 1.0 if k else np.clip(rng.random((h, x1 - x0)) * 2 - 0.5, 0, 1)
    img[..., :3] *= img[..., 3:]
    return img.astype(np.float32).astype(np.float64)


def _cache_files(folder):
    return sorted(p.name for p in Path(folder).iterdir() if p.name.startswith("defocus_cl-cache-"))


@pytest.mark.parametrize("name,kw", [("a.exr", {}), ("a.png", {}), ("a.png", {"bits": 16}), ("a.tif", {"bits": 8})])
def test_scanline_files_are_decoded_once_into_a_tiled_cache(tmp_path, monkeypatch, name, kw):
    img = _plane(300, 140, 0)
    path = tmp_path / name
    dio.write_image(path, img, **kw)
    whole = dio.read_image(path)
    rows = {}
    from defocus_cl.io import _oiio  # the one module that reads through OpenImageIO
    real = _oiio.raw_region

    def counting(inp, spec, subimage, p, y0, y1, x0, x1):
        if spec.tile_width == 0:  # the scanline file itself (its cache is tiled)
            rows[p] = rows.get(p, 0) + (y1 - y0)
        return real(inp, spec, subimage, p, y0, y1, x0, x1)

    monkeypatch.setattr(_oiio, "raw_region", counting)
    cache = tmp_path / "cache"
    cache.mkdir()
    lay = dc.FileLayer(path, coc=2.0, cache_dir=cache)
    assert lay.cache_path is not None and Path(lay.cache_path).parent == cache
    assert _cache_files(cache) == [Path(lay.cache_path).name]
    for box in ((0, 300, 0, 140), (7, 211, 3, 139), (299, 300, 0, 1), (64, 128, 64, 128)):
        y0, y1, x0, x1 = box
        assert np.array_equal(lay.region(box), whole[y0:y1, x0:x1]), box
    assert rows[str(path)] == 300            # every row of the file decoded once, by the scan
    sc = dc.Scene([lay, dc.FileLayer(path, coc=-1.0, name="b", cache_dir=cache)])
    ref = dc.render(dc.Scene([dc.Layer(whole, coc=2.0), dc.Layer(whole, coc=-1.0, name="b")]), backend="numpy")
    out = dc.render_to_file(sc, tmp_path / "out.exr", max_pass=64, backend="numpy")
    assert rel_l2(dio.read_image(out), ref) <= 1e-6  # a float32 file
    assert rows[str(path)] == 600            # the second layer's scan; the passes read the caches
    for lay in sc.input_layers:
        lay.close()
    assert _cache_files(cache) == []


def test_tiled_files_need_no_cache_and_empty_regions_read_nothing(tmp_path):
    import OpenImageIO as oiio
    img = _plane(96, 200, 1).astype(np.float32)
    path = str(tmp_path / "t.exr")
    spec = oiio.ImageSpec(200, 96, 4, "float")
    spec.channelnames, spec.alpha_channel = ("R", "G", "B", "A"), 3
    spec.tile_width = spec.tile_height = 32
    out = oiio.ImageOutput.create(path)
    assert out.open(path, spec) and out.write_image(img) and out.close()
    lay = dc.FileLayer(path, coc=1.0, cache_dir=tmp_path)
    assert lay.cache_path is None and _cache_files(tmp_path) == []
    y0, y1, x0, x1 = lay.content_bbox()
    assert (x0, x1) == (66, 116)
    got = lay.region((0, 96, 0, 60))             # left of the content: zeros, no read
    assert lay.largest_read == 0 and not got.any() and got.shape == (96, 60, 4)
    assert np.array_equal(lay.region((10, 50, 50, 130)), img[10:50, 50:130])
    assert lay.largest_read == 64 * 64          # the content's columns only: two tile rows, 66:116 -> 64:128


def test_the_largest_read_is_bounded_by_the_pass_not_the_frame_width(tmp_path):
    """Scanline inputs used to be held as bands of full-width rows; now a pass reads its window's
    tiles from the cache, and the host's peak while rendering does not grow with the width."""
    peaks, reads = {}, {}
    for w in (1024, 4096):
        h = 192
        for k in range(2):
            dio.write_image(tmp_path / f"w{w}_{k}.exr", _plane(h, w, k))
        sc = dc.Scene([dc.FileLayer(tmp_path / f"w{w}_{k}.exr", coc=c, cache_dir=tmp_path)
                       for k, c in enumerate((-3.0, 4.0))])
        tracemalloc.start()
        try:
            dc.render_to_file(sc, tmp_path / f"out{w}.exr", max_pass=64, backend="numpy")
            _, peaks[w] = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        reads[w] = max(l.largest_read for l in sc.input_layers)
        ref = dc.render(dc.Scene([dc.Layer(_plane(h, w, k), coc=c, name=f"w{w}_{k}")
                                  for k, c in enumerate((-3.0, 4.0))]), backend="numpy")
        assert rel_l2(dio.read_image(tmp_path / f"out{w}.exr"), ref) <= 1e-6  # a float32 file
        for lay in sc.input_layers:
            lay.close()
    # a 64-px pass with a 4-px reach reads a 72-px window: at most 3 x 3 64-px cache tiles
    assert reads[1024] == reads[4096] and reads[4096] <= (3 * 64) ** 2, reads
    assert reads[4096] < 72 * 4096                 # what one band of full rows of the window was
    assert peaks[4096] < 1.5 * peaks[1024], peaks  # 4x the width, about the same peak


def test_progress_is_reported_while_layers_are_scanned(tmp_path):
    for k in range(2):
        dio.write_image(tmp_path / f"p{k}.png", _plane(700, 50, k))
    calls = []
    lay = dc.FileLayer(tmp_path / "p0.png", coc=1.0, cache_dir=tmp_path, progress=lambda *a: calls.append(a))
    assert [c[0] for c in calls] == [256, 512, 700] and all(c[1] == 700 and "p0.png" in c[2] for c in calls)
    lay.close()
    (tmp_path / "s.toml").write_text('[[layers]]\nimage = "p0.png"\ncoc = -2.0\n'
                                     '[[layers]]\nimage = "p1.png"\ncoc = 3.0\n')
    calls.clear()
    sf = load_scene(tmp_path / "s.toml", stream=True, progress=lambda *a: calls.append(a))
    done = [c[0] for c in calls]
    assert done == sorted(done) and done[-1] == calls[-1][1] == 1400
    assert "layer 1/2 'p0'" in calls[0][2] and "layer 2/2 'p1'" in calls[-1][2]
    for lay in sf.scene.input_layers:
        lay.close()


def test_the_cache_is_removed_on_close_collection_and_failed_scans(tmp_path):
    dio.write_image(tmp_path / "a.png", _plane(300, 40, 0))
    lay = dc.FileLayer(tmp_path / "a.png", coc=1.0, cache_dir=tmp_path)
    assert len(_cache_files(tmp_path)) == 1
    copy = pickle.loads(pickle.dumps(lay))       # a worker's copy reads the same cache...
    assert np.array_equal(copy.region((5, 290, 0, 40)), lay.region((5, 290, 0, 40)))
    del copy
    gc.collect()
    assert len(_cache_files(tmp_path)) == 1      # ...and never removes it
    del lay
    gc.collect()
    assert _cache_files(tmp_path) == []
    bad = _plane(600, 40, 0).astype(np.float32)
    bad[520, 20, 0] = np.nan                     # found in the scan's third band
    dio.write_image(tmp_path / "bad.exr", bad)
    with pytest.raises(ValueError, match=r"NaN/Inf colour in rows 512:600 of .*bad\.exr"):
        dc.FileLayer(tmp_path / "bad.exr", coc=1.0, cache_dir=tmp_path)
    assert _cache_files(tmp_path) == []
    code = ("import defocus_cl as dc, sys; lay = dc.FileLayer(sys.argv[1], coc=1.0, cache_dir=sys.argv[2]); "
            "print(lay.cache_path)")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "a.png"), str(tmp_path)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "defocus_cl-cache-" in r.stdout, r.stderr
    assert _cache_files(tmp_path) == []          # never closed: removed when the interpreter exits


def test_an_unusable_cache_folder_is_a_clear_error(tmp_path, monkeypatch):
    dio.write_image(tmp_path / "a.png", _plane(70, 40, 0))
    monkeypatch.setenv(dio.CACHE_ENV, str(tmp_path / "missing"))
    with pytest.raises(dio.ImageIOError,
                       match=r"a\.png: cannot create its tiled cache in .*missing.*DEFOCUS_CL_CACHE_DIR"):
        dc.FileLayer(tmp_path / "a.png", coc=1.0)


@pytest.mark.parametrize("when", ["scan", "passes"])
def test_ctrl_c_leaves_no_output_and_no_cache(tmp_path, when):
    """SIGINT while the layers are scanned into their caches, or while the passes run: exit 130,
    no output file (nor its temporary), no cache file."""
    h, w = 1024, 1024
    for k in range(2):
        with dio.StreamWriter(tmp_path / f"l{k}.png", h, w) as wr:
            for y in range(0, h, 256):
                wr.write_rows(_plane(256, w, k, seed=y))
    (tmp_path / "s.toml").write_text('[[layers]]\nimage = "l0.png"\ncoc = -3.0\n'
                                     '[[layers]]\nimage = "l1.png"\ncoc = 5.0\n')
    cache = tmp_path / "cache"
    cache.mkdir()
    env = dict(os.environ, DEFOCUS_CL_CACHE_DIR=str(cache))
    cmd = [sys.executable, "-m", "defocus_cl", "render", str(tmp_path / "s.toml"), "-o", str(tmp_path / "out.exr"),
           "--stream", "--backend", "numpy", "--model", "rpb", "--samples", "64"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=tmp_path)
    deadline = time.monotonic() + 120

    def started():
        if when == "scan":
            return len(_cache_files(cache)) >= 1
        return any(n.startswith(".out.tmp-") for n in os.listdir(tmp_path))

    while not started() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert proc.poll() is None, "finished before the signal: make the scene larger"
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-2000:]
    assert _cache_files(cache) == []
    assert sorted(os.listdir(tmp_path)) == ["cache", "l0.png", "l1.png", "s.toml"]


def test_the_stream_benchmark_runs_to_its_report(tmp_path):
    """benchmarks/bench_stream.py at a tiny size (its figures mean nothing there): it runs, the
    streamed outputs equal the direct render (else it exits 1), and it writes its report."""
    from conftest import require_opencl
    require_opencl()
    out = tmp_path / "bench_stream.md"
    r = subprocess.run([sys.executable, str(TOP / "benchmarks" / "bench_stream.py"), "--size", "384",
                        "--out", str(out)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0 and "Traceback" not in r.stderr, (r.stdout + r.stderr)[-3000:]
    text = out.read_text()
    assert "| exr | stream (this branch) |" in text and "| png | stream (this branch) |" in text


def test_a_copy_that_cannot_see_the_cache_reads_the_file_itself(tmp_path):
    """A worker on another machine gets the layer pickled with the client's cache path, which
    it cannot open: it reads the image file instead, and gets the same pixels."""
    dio.write_image(tmp_path / "a.png", _plane(300, 40, 0))
    lay = dc.FileLayer(tmp_path / "a.png", coc=1.0, cache_dir=tmp_path)
    want = lay.region((5, 290, 3, 37))
    blob = pickle.dumps(lay)
    lay.close()                                  # the cache is gone, as on a node that never had it
    assert _cache_files(tmp_path) == []
    copy = pickle.loads(blob)
    assert np.array_equal(copy.region((5, 290, 3, 37)), want)
    assert copy.cache_path is None
