"""defocus_cl.distributed on a real Dask LocalCluster of 2 worker processes (one for the module):
sweeps, sequences and streamed giant frames equal their serial renders bit for bit, a killed
worker costs only a rerun, bad input fails once with the serial run's error."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from defocus_cl import cli
from defocus_cl import io as dio
from defocus_cl.renderer import render
from defocus_cl.scene import FileLayer, Layer, Scene
from defocus_cl.scenefile import SceneFileError, load_scene
from defocus_cl.stream import render_to_file as serial_stream

from conftest import TWO_LAYER_TOML, require_module, require_opencl, write_two_layer_scene  # noqa: E402

require_module("OpenImageIO")
require_module("distributed")

from defocus_cl import distributed as dd  # noqa: E402

OCL = ["--backend", "opencl"]

def _scene_text(fg, keys=""):
    """The tests' two-layer scene file over ``fg`` (a file or a ``%04d`` sequence) and ``bg.exr``."""
    return TWO_LAYER_TOML.format(fg=fg, bg="bg.exr", defaults='model = "coombs"', keys=keys)


def _layers(h, w, seed=0):
    rng = np.random.default_rng(seed)
    fg = np.zeros((h, w, 4), np.float32)
    fg[h // 4:3 * h // 4, w // 5:w // 2] = rng.random((3 * h // 4 - h // 4, w // 2 - w // 5, 4))
    fg[..., :3] *= fg[..., 3:]
    bg = rng.random((h, w, 4)).astype(np.float32)
    bg[..., 3] = 1.0
    return fg, bg


@pytest.fixture(scope="module")
def client():
    require_opencl()
    with dd.cluster(workers=2) as c:
        c.wait_for_workers(2)
        yield c


@pytest.fixture()
def scene_dir(tmp_path):
    fg, bg = _layers(64, 72)
    write_two_layer_scene(tmp_path, fg, bg, fg_name="fg.exr")
    return tmp_path


def _same_frames(a, b):
    assert a and len(a) == len(b)
    for x, y in zip(a, b):
        assert np.array_equal(dio.read_image(x), dio.read_image(y)), (x, y)


def _files(d):
    return sorted(p.name for p in d.iterdir())


def test_import_defocus_cl_does_not_import_dask():
    code = "import sys, defocus_cl; print([m for m in ('dask', 'distributed') if m in sys.modules])"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "[]"


def test_camera_keys_interpolate_in_inverse_distance_and_hold(tmp_path):
    fg, bg = _layers(8, 8)
    dio.write_image(tmp_path / "fg.exr", fg)
    dio.write_image(tmp_path / "bg.exr", bg)
    keys = ("[[camera.keys]]\nframe = 10\nfocus_distance = 1.0\n"
            "[[camera.keys]]\nframe = 20\nfocus_distance = 4.0\nf_number = 4.0\n")
    (tmp_path / "s.toml").write_text(_scene_text("fg.exr", keys))
    at = {f: load_scene(tmp_path / "s.toml", frame=f).camera for f in (5, 10, 15, 20, 30)}
    assert at[5].focus_distance == at[10].focus_distance == 1.0  # held before the first key
    assert at[30].focus_distance == at[20].focus_distance == 4.0  # and after the last
    assert at[15].focus_distance == pytest.approx(1 / (0.5 / 1.0 + 0.5 / 4.0))  # halfway in 1/d: 1.6 m
    assert at[15].f_number == 4.0 and at[15].focal_length == 0.05  # f_number keyed once: held
    assert load_scene(tmp_path / "s.toml").camera.focus_distance == 2.0  # no frame: the [camera]
    (tmp_path / "bad.toml").write_text(_scene_text("fg.exr", "[[camera.keys]]\nfocus_distance = 1.0\n"))
    with pytest.raises(SceneFileError, match=r"camera.keys\[0\] needs frame"):
        load_scene(tmp_path / "bad.toml")


def test_sweep_on_the_cluster_equals_the_serial_sweep_and_resumes(scene_dir, client, capsys):
    a, b = scene_dir / "serial" / "f.%04d.exr", scene_dir / "dask" / "f.%04d.exr"
    assert cli.main(["sweep", str(scene_dir / "scene.toml"), "--focus", "1.5:4:4", "-o", str(a), *OCL]) == 0
    capsys.readouterr()
    args = ["sweep", str(scene_dir / "scene.toml"), "--focus", "1.5:4:4", "-o", str(b), *OCL,
            "--scheduler", client.scheduler.address]
    (scene_dir / "dask").mkdir()
    (scene_dir / "dask" / ".f.0002.tmp-999-abcd.exr").write_bytes(b"half")  # what a killed writer leaves
    assert cli.main(args) == 0
    err = capsys.readouterr().err
    assert "dask cluster: tcp://" in err and err.count("sweep [") == 4 and "4/4" in err
    _same_frames([str(a) % i for i in range(1, 5)], [str(b) % i for i in range(1, 5)])
    assert _files(scene_dir / "dask") == [f"f.{i:04d}.exr" for i in range(1, 5)]  # nothing else
    os.remove(str(b) % 3)  # resume: only the missing frame is rendered
    assert cli.main(args) == 0
    assert "1 frame(s) rendered, 3 existing skipped" in capsys.readouterr().out
    _same_frames([str(a) % 3], [str(b) % 3])
    # a frame rendered at another focus is refused before anything runs
    bad = ["sweep", str(scene_dir / "scene.toml"), "--focus", "1:4:4", "-o", str(b), *OCL,
           "--scheduler", client.scheduler.address]
    assert cli.main(bad) == 1
    assert "rendered at focus 1.5 m, not 1 m" in capsys.readouterr().err


def test_sequence_frames_and_keys_on_the_cluster_equal_serial(tmp_path, client, capsys):
    for f in (1001, 1002, 1003):
        fg, bg = _layers(48, 40, seed=f)
        dio.write_image(tmp_path / f"fg.{f:04d}.exr", fg)
    dio.write_image(tmp_path / "bg.exr", bg)
    keys = ("[[camera.keys]]\nframe = 1001\nfocus_distance = 1.2\n"
            "[[camera.keys]]\nframe = 1003\nfocus_distance = 5.0\n")
    (tmp_path / "seq.toml").write_text(_scene_text("fg.%04d.exr", keys))
    a, b = tmp_path / "a" / "o.%04d.exr", tmp_path / "b" / "o.%04d.exr"
    assert cli.main(["sweep", str(tmp_path / "seq.toml"), "--frames", "1001-1003", "-o", str(a), *OCL]) == 0
    sc = load_scene(tmp_path / "seq.toml", frame=1002).scene
    outs = dd.sweep(tmp_path / "seq.toml", [str(b) % f for f in (1001, 1002, 1003)], frames=[1001, 1002, 1003],
                    client=client, backend="opencl", model="coombs")
    _same_frames([str(a) % f for f in (1001, 1002, 1003)], outs)
    got = dio.read_header(str(a) % 1002)["defocus_cl:focus_distance"]
    assert got == pytest.approx(sc.camera.focus_distance, rel=1e-6)
    assert sc.camera.focus_distance == pytest.approx(1 / (0.5 / 1.2 + 0.5 / 5.0))
    # a missing frame is named before any worker starts, and nothing is written
    os.remove(tmp_path / "fg.1002.exr")
    c = tmp_path / "c" / "o.%04d.exr"
    with pytest.raises(SceneFileError, match=r"frame 1002: layers\[0\] image 'fg.1002.exr'"):
        dd.sweep(tmp_path / "seq.toml", [str(c) % f for f in (1001, 1002, 1003)], frames=[1001, 1002, 1003],
                 client=client, backend="opencl")
    assert not (tmp_path / "c").exists()
    assert cli.main(["sweep", str(tmp_path / "seq.toml"), "--frames", "1001-1003", "-o", str(c), *OCL,
                     "--scheduler", client.scheduler.address]) == 1
    assert "frame 1002" in capsys.readouterr().err and not (tmp_path / "c").exists()


def _giant(tmp_path, h=160, w=200):
    fg, bg = _layers(h, w, seed=3)
    dio.write_image(tmp_path / "gfg.exr", fg, attributes=None)
    dio.write_image(tmp_path / "gbg.exr", bg)
    return Scene([FileLayer(tmp_path / "gfg.exr", coc=-5.0), FileLayer(tmp_path / "gbg.exr", coc=3.5)])


@pytest.mark.parametrize("ext", [".exr", ".png"])
def test_streamed_giant_frame_on_the_cluster_equals_serial(tmp_path, client, ext):
    sc = _giant(tmp_path)
    kw = dict(max_pass=48, backend="opencl", model="auto", samples=16)
    a = serial_stream(sc, tmp_path / f"serial{ext}", **kw)
    seen = []
    b = serial_stream(sc, tmp_path / f"dask{ext}", client=client, progress=lambda d, t, w: seen.append((d, t)), **kw)
    assert np.array_equal(dio.read_image(a), dio.read_image(b))
    n = seen[-1][1]
    assert n > 4 and seen[0] == (0, n) and seen[-1] == (n, n) and len(seen) == n + 1  # one step per pass
    assert not [f for f in _files(tmp_path) if ".tmp-" in f or ".tiles-" in f]  # the spool folder is gone


def test_tiles_through_dask_or_through_the_spool_are_the_serial_tiles(tmp_path, client):
    sc = _giant(tmp_path)
    kw = dict(max_pass=48, backend="opencl", model="coombs")
    a = serial_stream(sc, tmp_path / "serial.exr", **kw)
    assert dd._local_workers(client)  # the embedded cluster: tiles come back through files by default
    spooled = []
    real = dd._spool_read
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(dd, "_spool_read", lambda path: spooled.append(path) or real(path))
        b = dd.render_to_file(sc, tmp_path / "spool.exr", client=client, **kw)
        c = dd.render_to_file(sc, tmp_path / "dask.exr", client=client, spool=False, **kw)
    n = len(spooled)
    assert n > 4 and all(os.path.basename(os.path.dirname(f)).startswith(".spool.exr.tiles-") for f in spooled)
    assert np.array_equal(dio.read_image(a), dio.read_image(b))
    assert np.array_equal(dio.read_image(a), dio.read_image(c))
    assert not [f for f in _files(tmp_path) if ".tmp-" in f or ".tiles-" in f]


def test_a_long_sweep_sends_a_few_frames_per_task_and_counts_frames(tmp_path, client):
    assert [dd._batch(n, w) for n, w in ((6, 2), (16, 2), (17, 2), (8, 1), (400, 2))] == [1, 2, 2, 2, 4]
    fg, bg = _layers(24, 24, seed=3)
    from defocus_cl.camera import ThinLens
    scene = Scene([Layer(fg, depth=1.0), Layer(bg, depth=6.0)],
                  camera=ThinLens(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=2e-4))
    focus = list(np.linspace(1.5, 4.0, 17))
    seen = []
    outs = dd.sweep(scene, [tmp_path / "o" / f"f{i:02d}.exr" for i in range(17)], focus=focus, client=client,
                    backend="opencl", model="coombs", progress=lambda d, t, w: seen.append((d, t)))
    assert seen[0] == (0, 17) and seen[-1] == (17, 17) and len(seen) == 1 + 9  # 9 tasks: 8 of 2 frames, 1 of 1
    refs = [dio.write_image(tmp_path / f"r{i:02d}.exr", render(scene.with_camera(scene.camera.with_focus(f)),
                                                                 backend="opencl", model="coombs"))
            for i, f in enumerate(focus)]
    _same_frames(refs, outs)
    # a task's frames stop at the first bad one, whose error goes back
    jobs = [dd.FrameJob(0, str(tmp_path / "e0.exr"), focus=2.0), dd.FrameJob(1, str(tmp_path / "e1.exr"), focus=2.0)]
    status, i, exc = dd._frames_task(Scene([Layer(fg, coc=2.0)]), jobs, "numpy", None, {}, {}, None)
    assert (status, i) == ("error", 0) and "needs a camera" in str(exc)
    assert not (tmp_path / "e1.exr").exists()


def test_render_stream_workers_cli_equals_serial(scene_dir, client, capsys):
    toml = str(scene_dir / "scene.toml")
    assert cli.main(["render", toml, "-o", str(scene_dir / "s.exr"), "--stream", "--max-device-mb", "0.3",
                     *OCL]) == 0
    capsys.readouterr()
    assert cli.main(["render", toml, "-o", str(scene_dir / "d.exr"), "--stream", "--max-device-mb", "0.3",
                     *OCL, "--scheduler", client.scheduler.address, "--progress"]) == 0
    err = capsys.readouterr().err
    assert "dask cluster:" in err and "render [" in err
    assert np.array_equal(dio.read_image(scene_dir / "s.exr"), dio.read_image(scene_dir / "d.exr"))


def _kill_a_busy_worker(client, prefix, stop):
    """SIGKILL the process of the first worker seen running a task whose key starts with ``prefix``."""
    pids = client.run(os.getpid)
    while not stop.is_set():
        for addr, keys in client.processing().items():
            if any(str(k).startswith(prefix) for k in keys):
                os.kill(pids[addr], signal.SIGKILL)
                return addr
        time.sleep(0.01)
    return None


@pytest.mark.parametrize("what", ["frames", "passes"])
def test_a_killed_worker_costs_a_rerun_and_the_output_is_complete(tmp_path, client, what):
    kw = dict(backend="opencl", model="rpb", samples=256)
    stop, killed = threading.Event(), []
    prefix = "defocus-frame" if what == "frames" else "defocus-pass"
    t = threading.Thread(target=lambda: killed.append(_kill_a_busy_worker(client, prefix, stop)))
    t.start()
    try:
        if what == "frames":
            fg, bg = _layers(96, 96, seed=5)
            scene = Scene([Layer(fg, coc=-5.0), Layer(bg, coc=3.5)])
            outs = dd.sweep(scene, [tmp_path / "o" / f"k{i}.exr" for i in range(6)], client=client, **kw)
            ref = dio.write_image(tmp_path / "r.exr", render(scene, **kw))  # what the serial sweep writes
            _same_frames([ref] * 6, outs)
            assert _files(tmp_path / "o") == [f"k{i}.exr" for i in range(6)]  # no partial, no duplicate
        else:
            sc = _giant(tmp_path, 96, 96)
            out = serial_stream(sc, tmp_path / "k.exr", client=client, max_pass=32, **kw)
            ref = serial_stream(sc, tmp_path / "r.exr", max_pass=32, **kw)
            _same_frames([ref], [out])
    finally:
        stop.set()
        t.join()
    assert killed and killed[0] is not None, "no task was seen running"
    client.wait_for_workers(2, timeout=60)  # the nanny restarts the killed worker
    assert not [f for f in _files(tmp_path) if ".tmp-" in f]


def test_bad_input_on_a_worker_fails_once_with_the_serial_error(tmp_path, client, capsys):
    for f in (1, 2, 3):
        fg, bg = _layers(24, 24, seed=f)
        if f == 2:
            fg[5, 5] = [np.nan, 0.0, 0.0, 1.0]  # NaN colour where alpha > 0: refused on load
        dio.write_image(tmp_path / f"fg.{f:04d}.exr", fg)
    dio.write_image(tmp_path / "bg.exr", bg)
    (tmp_path / "seq.toml").write_text(_scene_text("fg.%04d.exr", ""))
    base = ["sweep", str(tmp_path / "seq.toml"), "--frames", "1-3", *OCL]
    assert cli.main(base + ["-o", str(tmp_path / "a" / "o.%d.exr")]) == 1
    serial_err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "frame 2: layers[0]" in serial_err and "NaN/Inf" in serial_err
    t0 = time.perf_counter()
    assert cli.main(base + ["-o", str(tmp_path / "b" / "o.%d.exr"), "--scheduler", client.scheduler.address]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == serial_err and sum(line.startswith("defocus-cl: error") for line in err) == 1
    assert time.perf_counter() - t0 < 30
    assert not (tmp_path / "b" / "o.2.exr").exists()
    assert not [f for f in _files(tmp_path / "b") if ".tmp-" in f]


def test_ctrl_c_on_the_client_cancels_the_tasks_and_leaves_no_file(tmp_path, client):
    sc = _giant(tmp_path, 96, 96)

    def interrupt(done, total, what):
        if done == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        serial_stream(sc, tmp_path / "i.exr", client=client, max_pass=32, backend="opencl", model="rpb",
                      samples=64, progress=interrupt)
    assert not [f for f in _files(tmp_path) if f.startswith((".i.", "i."))]  # no file, no temporary
    deadline = time.time() + 10
    while any(str(k).startswith("defocus-pass") for ks in client.processing().values() for k in ks):
        assert time.time() < deadline, "the cluster still runs the interrupted render's tasks"
        time.sleep(0.05)


def test_a_worker_with_another_version_is_refused_before_any_work(client, monkeypatch):
    dd.check_versions(client)  # the same install everywhere: passes
    monkeypatch.setattr(dd, "__version__", "0.0.0-other")  # the client's only: workers keep their own
    with pytest.raises(dd.ClusterError, match=r"worker tcp://.* runs .*the client .*0\.0\.0-other"):
        dd.check_versions(client)


@pytest.mark.parametrize("args,match", [
    (["--frames", "5-3"], "last frame 3 is before the first 5"),
    (["--frames", "x"], "expected frames A-B"),
    (["--frames", "1-3", "--focus", "1:2:2"], "gives 2 frame"),
    ([], "needs --focus A:B:N"),
    (["--focus", "1:2:2", "--workers", "2", "--scheduler", "tcp://h:1"], "not allowed with argument"),
])
def test_sweep_frames_arguments_are_checked(scene_dir, capsys, args, match):
    try:
        rc = cli.main(["sweep", str(scene_dir / "scene.toml"), "-o", str(scene_dir / "o.%d.exr"), *OCL, *args])
    except SystemExit as exc:  # argparse's own usage errors
        rc = exc.code
    assert rc in (1, 2) and match in capsys.readouterr().err
    assert not list(scene_dir.glob("o.*"))


def test_a_worker_takes_the_gpu_of_its_index_unless_pyopencl_ctx_chooses(monkeypatch):
    import types
    gpus = [f"gpu{i}" for i in range(3)]
    fake = types.SimpleNamespace(
        device_type=types.SimpleNamespace(GPU=4),
        get_platforms=lambda: [types.SimpleNamespace(get_devices=lambda device_type: list(gpus))],
        Context=lambda devices: ("context", tuple(devices)))
    monkeypatch.setitem(sys.modules, "pyopencl", fake)
    monkeypatch.delenv("PYOPENCL_CTX", raising=False)
    monkeypatch.delenv("DEFOCUS_CL_DEVICE", raising=False)
    monkeypatch.setattr(dd, "_worker_index", lambda: 4)
    assert dd._device_context() == ("context", ("gpu1",))  # worker 4 of a 3-GPU node: GPU 4 mod 3
    monkeypatch.setenv("PYOPENCL_CTX", "0:2")
    assert dd._device_context() is None  # PYOPENCL_CTX chooses: the backend's own context
    monkeypatch.delenv("PYOPENCL_CTX")
    monkeypatch.setenv("DEFOCUS_CL_DEVICE", "nvidia")
    assert dd._device_context() is None  # so does --device / $DEFOCUS_CL_DEVICE
    monkeypatch.delenv("DEFOCUS_CL_DEVICE")
    del gpus[1:]
    assert dd._device_context() is None  # one GPU: nothing to choose
