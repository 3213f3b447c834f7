"""Ctrl-C and SIGTERM stop a render: a real signal to a real process mid-render leaves the old
output as it was, no temporary file, and exit 130 (SIGINT) or 143 (SIGTERM).  An interrupt that
lands in a finalizer (the OpenCL backend recycles buffers from ``weakref.finalize``), where
Python would print "Exception ignored" and go on, is delivered anyway."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import weakref

import numpy as np
import pytest

from defocus_cl import _interrupt

from conftest import require_module, require_opencl

OLD = b"the previous output, which an interrupted render must leave as it was"


def _busy(seconds):
    t0 = time.perf_counter()
    n = 0
    while time.perf_counter() - t0 < seconds:
        n += 1
    return n


def _raise_in_callback():
    signal.raise_signal(signal.SIGINT)
    return _busy(0.001)  # Python bytecode: the handler runs here, inside the finalizer


@pytest.fixture
def swallowed(monkeypatch):
    """Exceptions Python swallows ("Exception ignored in ..."), as they are reported."""
    seen = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: seen.append(u.exc_type))
    return seen


def test_an_interrupt_inside_a_finalizer_is_delivered_after_it(swallowed):
    class Obj:
        pass
    finished = False
    with pytest.raises(KeyboardInterrupt):
        with _interrupt.guard():
            o = Obj()
            weakref.finalize(o, _raise_in_callback)
            del o  # runs the finalizer, which takes the signal
            _busy(1.0)
            finished = True
    assert not finished
    assert swallowed == []  # the handler raised nothing inside the finalizer
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert _interrupt.pending() is None


def test_a_swallowed_interrupt_is_raised_at_the_next_check(swallowed):
    """A callback the handler cannot recognise (a plain weakref callback) swallows the
    exception; the recorded signal is raised at the next safe point."""
    class Obj:
        pass
    reached = []
    with pytest.raises(KeyboardInterrupt):
        with _interrupt.guard():
            o = Obj()
            ref = weakref.ref(o, lambda r: _raise_in_callback())  # noqa: F841
            del o
            reached.append("after the callback")  # the exception did not reach here
            _interrupt.check()
            reached.append("after check")
    assert reached == ["after the callback"]
    assert swallowed == [KeyboardInterrupt]  # Python dropped it in the callback


def test_guard_leaves_a_programs_own_handler_alone():
    seen = []
    old = signal.signal(signal.SIGINT, lambda s, f: seen.append(s))
    try:
        with _interrupt.guard():
            assert signal.getsignal(signal.SIGINT) is not _interrupt._handler
            signal.raise_signal(signal.SIGINT)
            _busy(0.01)
        assert seen == [signal.SIGINT]
    finally:
        signal.signal(signal.SIGINT, old)


# ---------------------------------------------------------------------------
# real processes, real signals
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def long_scene(tmp_path_factory):
    """Three 768x768 planes; rendered by ``rpb`` with 1024 samples in 8 MiB passes it takes
    several seconds on 2 cores (the ray gather only: no convolution)."""
    require_module("OpenImageIO")
    from defocus_cl import io as dio
    d = tmp_path_factory.mktemp("long")
    h = w = 768
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[:h, :w]
    for k in range(3):
        img = rng.random((h, w, 4)).astype(np.float32)
        a = ((xx // 97 + yy // 89 + k) % 2).astype(np.float32) if k < 2 else np.ones((h, w), np.float32)
        img[..., 3] = a
        img[..., :3] *= a[..., None]
        dio.write_image(d / f"l{k}.exr", img)
    (d / "s.toml").write_text('[[layers]]\nimage = "l0.exr"\ncoc = -9.0\n'
                              '[[layers]]\nimage = "l1.exr"\ncoc = 4.0\n'
                              '[[layers]]\nimage = "l2.exr"\ncoc = 14.0\n')
    return d


RENDER = ["render", "s.toml", "-o", "out.exr", "--backend", "opencl", "--model", "rpb", "--samples", "1024",
          "--max-device-mb", "8"]


def _temporaries(d):
    return sorted(f for f in os.listdir(d) if ".tmp-" in f)


def _start(d, extra=(), **kw):
    (d / "out.exr").write_bytes(OLD)
    return subprocess.Popen([sys.executable, "-m", "defocus_cl", *RENDER, *extra], cwd=d,
                            stdout=subprocess.PIPE, text=True, **kw)


def _stopped(p, d, sig, code, seen=b""):
    t0 = time.perf_counter()
    p.send_signal(sig)
    out, err = p.communicate(timeout=30)
    took = time.perf_counter() - t0
    assert p.returncode == code, (p.returncode, out, err, seen)
    assert "wrote" not in out                        # it did not finish
    assert took < 3.0, f"took {took:.1f} s to stop after the signal"
    assert (d / "out.exr").read_bytes() == OLD       # the old output is as it was
    assert _temporaries(d) == []                     # and no temporary file is left
    return err


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_mid_stream_stops_it_and_leaves_no_temporary(long_scene, sig, code):
    """--stream writes a temporary file from the first pass on: the signal comes once it exists."""
    require_opencl()
    d = long_scene
    p = _start(d, ["--stream"], stderr=subprocess.PIPE)
    deadline = time.monotonic() + 20
    while not _temporaries(d):
        assert p.poll() is None, p.communicate()
        assert time.monotonic() < deadline, "the render never started writing"
        time.sleep(0.02)
    time.sleep(0.5)  # passes are being rendered (and finalizers run)
    assert p.poll() is None, "the render finished before the signal: make it longer"
    err = _stopped(p, d, sig, code)
    assert ("interrupted" if sig == signal.SIGINT else "terminated") in err
    assert "Exception ignored" not in err


def test_ctrl_c_mid_render_on_a_terminal_stops_it(long_scene):
    """In memory (no temporary file yet) with stderr on a terminal: the progress bar shows the
    render is running, then Ctrl-C."""
    require_opencl()
    import pty
    d = long_scene
    master, slave = pty.openpty()
    try:
        p = _start(d, stderr=slave)
        os.close(slave)
        seen, deadline = b"", time.monotonic() + 20
        while b"render [" not in seen:
            assert time.monotonic() < deadline, f"no progress bar on the terminal: {seen!r}"
            seen += os.read(master, 4096)
        time.sleep(0.3)
        assert p.poll() is None, "the render finished before the signal: make it longer"
        _stopped(p, d, signal.SIGINT, 130, seen)
        while True:
            try:
                chunk = os.read(master, 4096)
            except OSError:
                break
            if not chunk:
                break
            seen += chunk
        assert b"interrupted" in seen and b"Exception ignored" not in seen
    finally:
        os.close(master)
