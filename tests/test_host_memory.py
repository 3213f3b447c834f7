"""Frames larger than the host's memory: the bytes are estimated from the headers before any
allocation; ``render`` then streams, commands that cannot stream refuse with HostMemoryError
naming the bytes needed, the bytes available and ``--stream`` (a fake, small availability is
injected: no real huge allocation)."""
from __future__ import annotations

import io
import os

import numpy as np
import pytest

from defocus_cl import cli
from defocus_cl.errors import DefocusError, HostMemoryError
from defocus_cl.planner import memory

from conftest import require_module

require_module("OpenImageIO")
from defocus_cl import io as dio  # noqa: E402

NP = ["--backend", "numpy"]


def test_the_estimate_counts_layers_and_frames():
    assert memory.host_frame_bytes(10, 20, 3, 8) == 200 * 4 * (3 * 4 + 2 * 8)
    assert memory.host_frame_bytes(10, 20, 3, 4, frames=7) == 200 * 4 * (3 * 4 + 8 * 4)
    # the frame: 24000 x 24000, 3 float32 layers, float32 output -> far above 12 GiB
    assert memory.host_frame_bytes(24000, 24000, 3, 4) > 12.9 * 2**30
    assert issubclass(HostMemoryError, (DefocusError, MemoryError))


def _meminfo_bytes(key):
    with open("/proc/meminfo") as fh:
        return next(int(line.split()[1]) * 1024 for line in fh if line.startswith(key + ":"))


def test_available_host_bytes_is_this_hosts_figure():
    """The figure of this host, not None (None turns every refusal off): on Linux the kernel's
    MemAvailable, which changes between two reads but stays positive and within MemTotal;
    elsewhere free pages times the page size."""
    n = memory.available_host_bytes()
    if os.path.exists("/proc/meminfo"):
        assert isinstance(n, int) and 0 < n <= _meminfo_bytes("MemTotal")
        assert abs(n - _meminfo_bytes("MemAvailable")) < 0.25 * _meminfo_bytes("MemTotal")
    else:
        assert n == os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") and n > 0


class _MemInfo(io.StringIO):
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_available_host_bytes_reads_memavailable_then_free_pages(monkeypatch):
    """MemAvailable (kiB) when /proc/meminfo has it; free pages x page size when it cannot be
    read or lacks the line; None only where neither is known."""
    text = "MemTotal:       16000000 kB\nMemFree:  1000 kB\nMemAvailable:    8000000 kB\n"
    monkeypatch.setattr(memory, "open", lambda path, *a, **k: _MemInfo(text), raising=False)
    assert memory.available_host_bytes() == 8000000 * 1024
    pages = {"SC_AVPHYS_PAGES": 300, "SC_PAGE_SIZE": 4096}
    monkeypatch.setattr(os, "sysconf", lambda name: pages[name])
    monkeypatch.setattr(memory, "open", lambda path, *a, **k: _MemInfo("MemTotal: 1 kB\n"), raising=False)
    assert memory.available_host_bytes() == 300 * 4096

    def unreadable(path, *a, **k):
        raise PermissionError(path)
    monkeypatch.setattr(memory, "open", unreadable, raising=False)
    assert memory.available_host_bytes() == 300 * 4096

    def unknown(name):
        raise ValueError(f"unrecognized configuration name {name!r}")
    monkeypatch.setattr(os, "sysconf", unknown)
    assert memory.available_host_bytes() is None


class _Float32Backend:
    dtype = np.dtype(np.float32)


def test_require_host_memory_names_both_figures_and_the_advice(monkeypatch):
    need = memory.host_frame_bytes(100, 200, 3, 4, frames=2)
    monkeypatch.setattr(memory, "available_host_bytes", lambda: need)
    assert memory.host_need(100, 200, 3, _Float32Backend(), frames=2) == (need, need)
    memory.require_host_memory("x", 100, 200, 3, _Float32Backend(), frames=2)      # exactly fits
    with pytest.raises(HostMemoryError) as e:
        memory.require_host_memory("sweep s.toml", 100, 200, 3, _Float32Backend(), frames=3, advice="stream it")
    more = memory.host_frame_bytes(100, 200, 3, 4, frames=3)
    assert str(e.value) == (f"sweep s.toml: 200 x 100 px with 3 layer(s) needs about {memory.format_gib(more)} "
                            f"({more} bytes) of host memory, {memory.format_gib(need)} ({need} bytes) is "
                            "available; stream it")
    monkeypatch.setattr(memory, "available_host_bytes", lambda: None)    # unknown: nothing is refused
    memory.require_host_memory("x", 10**6, 10**6, 9, _Float32Backend())
    assert memory.format_gib(int(2.25 * 2**30)) == "2.2 GiB" and memory.format_gib(2**31) == "2.0 GiB"


@pytest.fixture
def scene(tmp_path):
    rng = np.random.default_rng(0)
    for k in range(2):
        img = rng.random((24, 40, 4)).astype(np.float32)
        img[..., 3] = 1.0 if k else (rng.random((24, 40)) > 0.5)
        img[..., :3] *= img[..., 3:]
        dio.write_image(tmp_path / f"l{k}.exr", img)
    (tmp_path / "s.toml").write_text('[[layers]]\nimage = "l0.exr"\ncoc = -2.0\n'
                                     '[[layers]]\nimage = "l1.exr"\ncoc = 3.0\n')
    return tmp_path


@pytest.fixture
def little_memory(monkeypatch):
    monkeypatch.setattr(memory, "available_host_bytes", lambda: 5000)


def test_render_streams_when_the_frame_does_not_fit(scene, capsys, monkeypatch):
    rc = cli.main(["render", str(scene / "s.toml"), "-o", str(scene / "ref.exr"), *NP])
    assert rc == 0 and "note" not in capsys.readouterr().err
    monkeypatch.setattr(memory, "available_host_bytes", lambda: 5000)
    read = []
    real = dio.read_image
    monkeypatch.setattr(dio, "read_image", lambda *a, **k: read.append(a) or real(*a, **k))
    rc = cli.main(["render", str(scene / "s.toml"), "-o", str(scene / "out.exr"), *NP])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "rendering with --stream" in err and "0.0 GiB is available" in err
    assert read == []                               # no layer was read whole
    assert np.array_equal(dio.read_image(scene / "out.exr"), dio.read_image(scene / "ref.exr"))


@pytest.mark.parametrize("argv", [
    ["demo", "--size", "64x48"],
    ["compare", "{scene}/s.toml"],
    ["sweep", "{scene}/s.toml", "--focus", "1:2:2"],
])
def test_commands_that_cannot_stream_refuse_before_allocating(scene, capsys, little_memory, argv):
    out = scene / ("f%d.exr" if argv[0] == "sweep" else "o.png")
    rc = cli.main([a.format(scene=scene) for a in argv] + ["-o", str(out), *NP])
    err = capsys.readouterr().err
    assert rc == 1, err
    line = err.strip()
    assert line.count("\n") == 0 and line.startswith("defocus-cl: error: ") and "internal error" not in line
    assert "bytes) of host memory" in line and "(5000 bytes) is available" in line and "--stream" in line
    assert not any(p.name.startswith(("o.", "f1")) for p in scene.iterdir())
