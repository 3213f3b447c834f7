"""The OpenCL backend itself: kernels shipped and building, errors, device plumbing."""
from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest

import defocus_cl as dc
from defocus_cl.backends import cl_runtime
from defocus_cl.errors import BackendUnavailableError, KernelBuildError

from conftest import REL_L2, rel_l2, require_opencl

#: every kernel the package launches, by file
EXPECTED_KERNELS = {
    "composite.cl": {"composite"},
    "epc_divide.cl": {"epc_divide"},
    "under.cl": {"under"},
    "add.cl": {"add"},
    "rpb_gather.cl": {"rpb_gather", "rpb_gather_pair", "alpha_plane"},
    "channels.cl": {"expand_channels", "pack_channels"},
    "count_nonfinite.cl": {"count_nonfinite"},
    "convolve_layout.cl": {"convolve_layout"},
    "convolve_spans.cl": {"convolve_spans"},
    "convolve_beta.cl": {"convolve_beta"},
    "zero_fill.cl": {"zero_fill"},
}


def _kernels_in(src):
    return set(re.findall(r"__kernel\s+(?:\w+\s+)*?void\s+(\w+)", src))


def test_every_expected_kernel_is_installed():
    files = cl_runtime.kernel_files()
    for fname, names in EXPECTED_KERNELS.items():
        assert fname in files, f"{fname} missing from the installed package ({files})"
        assert names <= _kernels_in(cl_runtime.kernel_source(fname)), fname


def test_every_kernel_file_has_a_header_and_builds_alone(opencl_backend):
    for fname in cl_runtime.kernel_files():
        src = cl_runtime.kernel_source(fname)
        assert src.lstrip().startswith("/*"), f"{fname} lacks its header comment"
        assert _kernels_in(src), f"{fname} declares no __kernel"
        opencl_backend.rt.program(fname)  # defaults only: every -D switch has an #ifndef default


def test_program_and_kernel_objects_are_cached(opencl_backend):
    k1 = opencl_backend.rt.kernel("composite.cl", "composite")
    k2 = opencl_backend.rt.kernel("composite.cl", "composite")
    assert k1 is k2
    assert opencl_backend.rt.program("composite.cl") is opencl_backend.rt.program("composite.cl")


def test_build_failure_raises_our_error_with_log_and_device(opencl_backend, monkeypatch):
    monkeypatch.setattr(cl_runtime, "kernel_source", lambda f: "__kernel void broken(__global float *x) { x[0] = y; }")
    rt = cl_runtime.CLRuntime(context=opencl_backend.rt.context)
    with pytest.raises(KernelBuildError) as info:
        rt.program("broken.cl", ("-DFOO=1",))
    err = info.value
    assert err.filename == "broken.cl" and "-DFOO=1" in str(err)
    assert opencl_backend.rt.device.name.strip() in str(err)
    assert "y" in err.log and err.__cause__ is not None


def test_unsafe_math_options_are_refused(opencl_backend):
    with pytest.raises(ValueError, match="fast-relaxed-math"):
        opencl_backend.rt.program("composite.cl", ("-cl-fast-relaxed-math",))


def test_import_touches_neither_pyopencl_nor_oiio():
    code = "import sys, defocus_cl; print('pyopencl' in sys.modules, 'OpenImageIO' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]


def test_auto_falls_back_to_numpy_with_a_notice(no_opencl_platform, capsys):
    be = dc.get_backend("auto")
    assert be.name == "numpy"
    err = capsys.readouterr().err
    assert "fell back to NumPy" in err and err.count("\n") == 1
    dc.get_backend("auto")  # one notice per process, not one per render
    assert capsys.readouterr().err == ""
    with pytest.raises(BackendUnavailableError, match="no OpenCL platform"):
        dc.get_backend("opencl")


def test_injected_context_and_queue_are_used(opencl_backend):
    import pyopencl as cl
    ctx = cl.Context([opencl_backend.rt.device])
    q = cl.CommandQueue(ctx)
    be = dc.get_backend("opencl", queue=q)
    assert be.rt.queue is q and be.rt.context == ctx
    assert dc.get_backend("opencl", queue=q) is be  # programs are built once per queue
    img = np.random.default_rng(0).random((9, 11, 4))
    out = dc.blur(img, 2.5, backend="opencl", queue=q)
    ref = dc.blur(img, 2.5, backend="numpy")
    assert rel_l2(out, ref) <= REL_L2["opencl"]


def test_pyopencl_ctx_is_honoured(opencl_backend, monkeypatch):
    """``PYOPENCL_CTX="P"`` (and ``"P:D"``) picks that platform's device, for every platform
    there is (here PoCL 3.0, Debian's PoCL 3.1 and Intel's CPU runtime), and wins over
    ``$DEFOCUS_CL_DEVICE`` naming another platform's device."""
    from defocus_cl.backends import cl_devices
    cl = cl_devices.import_cl()
    platforms = cl.get_platforms()
    for i, plat in enumerate(platforms):
        want = plat.get_devices()[0]
        other = platforms[(i + 1) % len(platforms)].get_devices()[0]
        monkeypatch.setenv(cl_devices.DEVICE_ENV, cl_devices.info_of(other, cl).spec)
        for ctx in (str(i), f"{i}:0"):
            monkeypatch.setenv("PYOPENCL_CTX", ctx)
            dev = cl_runtime.CLRuntime().device
            assert (dev.platform.name, dev.name, dev.int_ptr) == (plat.name, want.name, want.int_ptr), \
                (ctx, dev.platform.name, [p.name for p in platforms])


def test_one_upload_per_layer_and_one_download_per_render(opencl_backend):
    rng = np.random.default_rng(3)
    layers = []
    for k, c in enumerate((-3.0, 0.0, 4.0)):
        a = rng.random((16, 20, 4))
        a[..., 3] = rng.random((16, 20)) > 0.4
        a[..., :3] *= a[..., 3:]
        layers.append(dc.Layer(a, coc=c))
    scene = dc.Scene(layers)
    be = dc.backends.opencl_backend.OpenCLBackend(context=opencl_backend.rt.context)
    for model in ("coombs", "mcb", "rpb"):
        up0, down0 = be.bytes_uploaded, be.bytes_downloaded
        dc.render(scene, model=model, backend=be, samples=16)
        assert be.bytes_uploaded - up0 == 3 * 16 * 20 * 16, model
        assert be.bytes_downloaded - down0 == 16 * 20 * 16, model


def test_device_arrays_in_and_out(opencl_backend):
    import pyopencl.array as cla
    rng = np.random.default_rng(4)
    host = rng.random((12, 17, 4)).astype(np.float32)
    dev = cla.to_device(opencl_backend.queue, host)
    out = dc.blur(dev, 3.0, backend="opencl")
    assert isinstance(out, cla.Array) and out.shape == (12, 17, 4)
    ref = dc.blur(host.astype(np.float64), 3.0, backend="numpy")
    assert rel_l2(out.get(), ref) <= REL_L2["opencl"]


def test_render_takes_and_returns_device_arrays(opencl_backend):
    import pyopencl.array as cla
    rng = np.random.default_rng(5)
    fg = rng.random((20, 24, 4)).astype(np.float32)
    fg[..., 3] = (rng.random((20, 24)) > 0.5)
    fg[..., :3] *= fg[..., 3:]
    bg = rng.random((20, 24, 4)).astype(np.float32)
    bg[..., 3] = 1
    dev = [cla.to_device(opencl_backend.queue, a) for a in (fg, bg)]
    scene = dc.Scene([dc.Layer(dev[0], coc=-2.0), dc.Layer(dev[1], coc=3.0)])
    assert all(l.device_rgba is not None for l in scene.layers)
    be = dc.backends.opencl_backend.OpenCLBackend(context=opencl_backend.rt.context)
    scene_host = dc.Scene([dc.Layer(fg, coc=-2.0), dc.Layer(bg, coc=3.0)])
    for model in ("coombs", "rpb", "auto"):
        up0 = be.bytes_uploaded
        out = dc.render(scene, model=model, backend=be, samples=32, device_output=True)
        assert isinstance(out, cla.Array) and out.shape == (20, 24, 4)
        assert be.bytes_uploaded == up0, "device layers must not be uploaded from the host"
        ref = dc.render(scene_host, model=model, backend="numpy", samples=32)
        assert rel_l2(out.get(), ref) <= REL_L2["opencl"], model
    with pytest.raises(ValueError, match="device_output"):
        dc.render(scene_host, backend="numpy", device_output=True)


def test_freed_buffers_are_reused_without_changing_any_image():
    require_opencl()
    import gc
    from defocus_cl.backends.opencl_backend import OpenCLBackend
    rng = np.random.default_rng(7)

    def scene(h, w):
        fg = rng.random((h, w, 4))
        fg[..., 3] = (rng.random((h, w)) > 0.4).astype(float)
        fg[..., :3] *= fg[..., 3:]
        return dc.Scene([dc.Layer(fg, coc=-2.5), dc.Layer(rng.random((h, w, 4)) * [1, 1, 1, 0] + [0, 0, 0, 1],
                                                                  coc=3.5)])
    a, b = scene(40, 48), scene(33, 29)
    be = OpenCLBackend()
    fresh = {k: dc.render(s, model="auto", samples=16, backend=OpenCLBackend()) for k, s in (("a", a), ("b", b))}
    first = dc.render(a, model="auto", samples=16, backend=be)
    gc.collect()
    held = be.held_bytes
    assert held > 0                                   # freed buffers are kept for the next render
    again = dc.render(a, model="auto", samples=16, backend=be)
    gc.collect()
    if be.rt.limits.host_unified_memory:
        # ... and reused; the result is mapped to the caller, so its buffer (maybe a held one of
        # the same size) leaves the pool for good: at most that one buffer less
        assert held - first.nbytes <= be.held_bytes <= held
    else:
        assert be.held_bytes == held                  # ... and reused: nothing new was allocated
    other = dc.render(b, model="auto", samples=16, backend=be)
    third = dc.render(a, model="auto", samples=16, backend=be)
    for img, ref in ((first, fresh["a"]), (again, fresh["a"]), (other, fresh["b"]), (third, fresh["a"])):
        assert np.array_equal(img, ref)
    be.release_scratch()
    assert be.held_bytes == 0 and be.scratch_bytes == 0
    dc.render(a, model="auto", samples=16, backend=be)
    gc.collect()
    be.hold_within(0)
    assert be.held_bytes == 0


def test_async_transfers_give_the_same_image_and_release_host_copies():
    require_opencl()
    from defocus_cl.backends.opencl_backend import OpenCLBackend
    rng = np.random.default_rng(11)
    h, w = 90, 100
    fg = rng.random((h, w, 4))
    fg[..., 3] = (rng.random((h, w)) > 0.5).astype(float)
    fg[..., :3] *= fg[..., 3:]
    bg = rng.random((h, w, 4))
    bg[..., 3] = 1.0
    sc = dc.Scene([dc.Layer(fg, coc=-3.0), dc.Layer(bg, coc=4.0)])
    sync, asyn = OpenCLBackend(async_transfers=False), OpenCLBackend(async_transfers=True)
    for model in ("coombs", "auto", "mcb"):
        imgs = []
        for be in (sync, asyn):
            p = dc.plan(sc, model=model, samples=16, backend=be, max_pass=32)
            assert len(p.passes) == 12         # 3 x 4 passes of 32 px
            imgs.append(dc.execute(p, sc, be))
            assert be.mem.pending == []       # every host copy was released once its upload ran
        assert np.array_equal(imgs[0], imgs[1]), model
    out = dc.render(sc, model="coombs", backend=asyn, device_output=True)
    assert asyn.mem.pending == [] and out.shape == (h, w, 4)


def test_an_async_upload_keeps_its_event_with_its_host_copy_not_on_the_array():
    """pyopencl's event for a copy from host memory waits for the copy when destroyed, and the
    copy waits for all the work enqueued before it: an array holding it stalled the host
    wherever a temporary was deleted while the device was busy.  The event stays in ``pending``
    with the host copy, released once the queue is known to have run it."""
    require_opencl()
    import pyopencl as cl
    from defocus_cl.backends.opencl_backend import OpenCLBackend
    be = OpenCLBackend(async_transfers=True)
    host = np.arange(64, dtype=np.float32)
    arr = be.mem.to_device(host)
    assert not arr.events
    held = [x for x in be.mem.pending if isinstance(x, tuple) and x[0] is host]
    assert len(held) == 1 and isinstance(held[0][1], cl.Event)
    img = be.upload(np.ones((6, 8, 4), np.float32))
    assert be.download(img).shape == (6, 8, 4) and be.mem.pending == []   # a blocking read: all ran
    np.testing.assert_array_equal(arr.get(), host)


def test_the_ray_shortcut_builds_no_program_of_its_own(opencl_backend, rng):
    """auto's front shortcut launches alpha_plane from the gather's own program (the same file
    and switches): a render builds each kernel file once, and rpb_gather.cl with one set of
    switches (a program of its own for alpha_plane cost a cold first render ~0.6 s on PoCL 3.0)."""
    from defocus_cl.backends.opencl_backend import OpenCLBackend
    h, w = 32, 40
    fg = rng.random((h, w, 4))
    fg[..., 3] = (np.arange(w) < 18).astype(float)
    fg[..., :3] *= fg[..., 3:]
    bg = rng.random((h, w, 4))
    bg[..., 3] = 1.0
    sc = dc.Scene([dc.Layer(fg, coc=-3.0), dc.Layer(bg, coc=4.0)])
    be = OpenCLBackend(context=opencl_backend.rt.context)
    p = dc.plan(sc, model="auto", samples=16, backend=be)
    assert p.ray_front >= 0 and p.ray_pair
    built = []
    real = be.rt.program

    def program(filename, options=()):
        built.append((filename, tuple(options)))
        return real(filename, options)
    be.rt.program = program
    out = dc.execute(p, sc, be)
    rays = {o for f, o in built if f == "rpb_gather.cl"}
    assert len(rays) == 1 and "channels.cl" not in {f for f, _ in built}, built
    kernels = {k for (f, o, k) in be.rt._kernels if f == "rpb_gather.cl"}
    assert kernels == {"rpb_gather_pair", "alpha_plane"}, kernels
    assert rel_l2(out, dc.render(sc, model="auto", samples=16, backend="numpy")) <= REL_L2["opencl"]
