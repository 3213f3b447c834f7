"""Frames and passes on a Dask cluster (docs/distributed.md).

:func:`sweep` renders numbered frames on the workers of a ``distributed.Client`` (a focus
pull, or a sequence of per-frame images and camera keys, :mod:`defocus_cl.scenefile`);
:func:`render_to_file` renders one frame too large for one machine pass by pass, each pass of
the plan on a worker, and writes the tiles into the output file as they come back.
:func:`cluster` gives a client: an embedded ``distributed.LocalCluster`` of N worker
processes, or an existing scheduler's address.

What travels to a worker is plain data -- a scene file's path and a frame number, or a
:class:`~defocus_cl.Scene` (its :class:`~defocus_cl.FileLayer` layers are paths, not
pixels), a plan's pass, option names -- never a pyopencl object: each worker process builds
its backend once and keeps it, with the programs it has built.  A task that fails on its
input returns the error as a value, so the run fails once with the serial run's message (a
task is rerun only when its worker died).  Importing ``defocus_cl`` does not import Dask;
this module needs the extra: ``pip install 'defocus_cl[distributed]'``.
"""
from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import os
import re
import time
import uuid

import numpy as np

from ._sink import PassSink, tile_for
from ._version import __version__
from .backends.registry import get_backend
from .errors import DefocusError
from .planner import DEFAULT_MAX_PASS, plan as make_plan
from .renderer import execute, render
from .scene import Scene, as_scene

__all__ = ["sweep", "render_to_file", "cluster", "dashboard", "ClusterError", "INSTALL_HINT", "WORKER_ERRORS"]

INSTALL_HINT = "pip install 'defocus_cl[distributed]'"

#: errors a task returns as a value (bad input: the same on every worker, so never retried)
WORKER_ERRORS = (DefocusError, ValueError, TypeError, OSError, ArithmeticError)


class ClusterError(DefocusError, RuntimeError):
    """Dask is missing, the cluster cannot be reached, or its workers run other versions."""


def _dask():
    try:
        import distributed
    except ImportError:
        raise ClusterError(f"--workers/--scheduler need Dask distributed: {INSTALL_HINT}") from None
    return distributed


# ---------------------------------------------------------------------------
# the cluster
# ---------------------------------------------------------------------------
def worker_env(workers, cores=None) -> dict:
    """The environment of each of ``workers`` local worker processes: PoCL's threads limited to
    the worker's share of the cores, so N workers do not oversubscribe one machine."""
    cores = cores or os.cpu_count() or 1
    share = str(max(1, cores // max(1, int(workers))))
    return {"POCL_MAX_PTHREAD_COUNT": share, "OMP_NUM_THREADS": share}


#: Dask settings of the embedded cluster only (a cluster of the user's keeps its own): with
#: nothing to run, Dask's defaults cost an idle scheduler and worker ~0.13 s of CPU per second
#: (the worker's statistical profiler samples its threads every 10 ms, the GIL monitor every
#: 1 ms, the memory monitors every 0.1 s), ~13 ms of each 0.1 s frame on this machine
#: (benchmarks/results/bench_distributed.md).  The dashboard's Profile page stays empty.
QUIET_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.gil.enabled": False,
    "distributed.admin.system-monitor.interval": "1s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.tick.interval": "200ms",
}


@contextlib.contextmanager
def cluster(workers=None, scheduler=None, *, dashboard_address=None):
    """Yield a ``distributed.Client``: of an embedded ``LocalCluster`` of ``workers`` worker
    processes (one thread each, :func:`worker_env`), or of the running scheduler at
    ``scheduler`` (``tcp://HOST:PORT``).  The client's and workers' versions of Dask, NumPy and
    defocus_cl are checked before any work is sent (a mismatch is a :class:`ClusterError`).
    The embedded cluster's dashboard listens on ``dashboard_address`` (default: any free
    port; :func:`dashboard` gives its link)."""
    if (workers is None) == (scheduler is None):
        raise ValueError("give exactly one of workers (a number of local worker processes) or scheduler "
                         "(tcp://HOST:PORT)")
    distributed = _dask()
    import logging
    if scheduler is not None:
        try:
            client = distributed.Client(scheduler, timeout=30)
        except (OSError, TimeoutError) as exc:
            raise ClusterError(f"--scheduler {scheduler}: cannot connect ({exc}); start one with "
                               "`dask scheduler` and workers with `dask worker ADDRESS`") from None
        owned = None
    else:
        n = int(workers)
        if n < 1:
            raise ValueError(f"workers must be >= 1, got {workers!r}")
        import dask
        # the nanny's MALLOC_TRIM_THRESHOLD_ (glibc returns freed memory at once) makes each
        # frame's large arrays fault their pages in again: the workers keep glibc's default,
        # as the serial process does
        with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
                              **QUIET_CONFIG}):
            owned = distributed.LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, env=worker_env(n),
                dashboard_address=dashboard_address or ":0", silence_logs=logging.ERROR)
        client = distributed.Client(owned)
    try:
        check_versions(client)
        yield client
    finally:
        client.close()
        if owned is not None:
            owned.close()


def dashboard(client):
    """The dashboard's address of ``client``'s scheduler (with a note where bokeh, which
    draws its pages, is missing here), or None where none runs."""
    try:
        services = client.scheduler_info().get("services", {})
    except Exception:  # noqa: BLE001 - a scheduler that cannot say has no dashboard to show
        return None
    if "dashboard" not in services:
        return None
    note = "" if importlib.util.find_spec("bokeh") is not None else " (its pages need bokeh: pip install bokeh)"
    return client.dashboard_link + note


def _versions():
    import numpy
    return {"defocus_cl": __version__, "numpy": numpy.__version__}


def check_versions(client):
    """Dask's own check between client, scheduler and workers (``get_versions(check=True)``),
    and defocus_cl's and NumPy's versions equal on every worker."""
    try:
        client.get_versions(check=True)
    except ValueError as exc:
        raise ClusterError(f"the cluster's Dask versions differ from the client's: {exc}") from None
    mine = _versions()
    for addr, theirs in client.run(_versions).items():
        if theirs != mine:
            raise ClusterError(f"worker {addr} runs {theirs}, the client {mine}: install the same versions")


def _workers(client) -> int:
    return max(1, len(client.scheduler_info().get("workers", {})))


# ---------------------------------------------------------------------------
# worker side: one backend and a few scenes per worker process, kept
# ---------------------------------------------------------------------------
_backends: dict = {}
_scenes: dict = {}
_SCENES_KEPT = 2


def _worker_index() -> int:
    """The worker's number: LocalCluster names them 0..N-1; ``dask worker --nworkers`` ends
    each name with ``-i``."""
    try:
        from distributed import get_worker
        name = get_worker().name
    except (ImportError, ValueError):
        return 0
    if isinstance(name, int):
        return name
    m = re.search(r"(\d+)$", str(name))
    return int(m.group(1)) if m else 0


def _device_context():
    """A context on the worker's own GPU where the node has several (worker index modulo their
    number) and neither ``PYOPENCL_CTX`` nor ``$DEFOCUS_CL_DEVICE`` chooses; None otherwise (the
    backend's default)."""
    if os.environ.get("PYOPENCL_CTX") is not None or os.environ.get("DEFOCUS_CL_DEVICE"):
        return None
    try:
        from .backends.cl_devices import import_cl
        cl = import_cl()
        gpus = [d for p in cl.get_platforms() for d in p.get_devices(device_type=cl.device_type.GPU)]
    except Exception:  # noqa: BLE001 - no platform, no GPU: the backend's own choice and message
        return None
    if len(gpus) < 2:
        return None
    return cl.Context([gpus[_worker_index() % len(gpus)]])


def worker_backend(name):
    """This process's backend for ``name``, built once (its OpenCL context and programs stay)."""
    be = _backends.get(name)
    if be is None:
        ctx = _device_context() if name in ("opencl", "auto") else None
        be = get_backend("opencl", context=ctx) if ctx is not None else get_backend(name, quiet=True)
        _backends[name] = be
    return be


def _worker_scene(source, frame, nonfinite):
    """The scene of a task: ``source`` a Scene (:func:`_shared`), or a scene file's path loaded at
    ``frame`` (kept for the next task of the same frame: a focus pull loads it once)."""
    if isinstance(source, Scene):
        return source
    key = (source, frame, nonfinite, os.path.getmtime(source))
    sc = _scenes.get(key)
    if sc is None:
        from .scenefile import load_scene
        sc = load_scene(source, frame=frame, nonfinite=nonfinite).scene
        while len(_scenes) >= _SCENES_KEPT:
            _scenes.pop(next(iter(_scenes)))
        _scenes[key] = sc
    return sc


@dataclasses.dataclass(frozen=True)
class FrameJob:
    """One frame of a sweep: its output, its sequence frame, its camera changes."""

    index: int
    output: str
    frame: int | None = None
    focus: float | None = None
    f_number: float | None = None


def _frame_task(source, job, backend, nonfinite, options, write, attributes):
    """Render and write one frame on a worker; ``("ok", index, seconds)`` or ``("error", index, exc)``."""
    t0 = time.perf_counter()
    try:
        from .io import write_image
        sc = _worker_scene(source, job.frame, nonfinite)
        if job.focus is not None or job.f_number is not None:
            if sc.camera is None:
                raise ValueError(f"frame {job.output}: a focus or f-number change needs a camera, but the scene "
                                 "has none")
            cam = sc.camera
            cam = cam if job.focus is None else cam.with_focus(job.focus)
            cam = cam if job.f_number is None else cam.with_f_number(job.f_number)
            sc = sc.with_camera(cam)
        be = worker_backend(backend)
        out = render(sc, backend=be, **options)
        attrs = attributes(sc, be) if callable(attributes) else attributes
        write_image(job.output, out, attributes=attrs, **write)
    except WORKER_ERRORS as exc:
        return ("error", job.index, _portable(exc))
    return ("ok", job.index, time.perf_counter() - t0)


def _frames_task(source, jobs, backend, nonfinite, options, write, attributes):
    """Frames ``jobs`` (a few consecutive ones, :func:`_batch`) one after another on a worker:
    ``("ok", index of the first, number of frames)`` or the first failing frame's ``("error", index, exc)``."""
    for job in jobs:
        status, i, value = _frame_task(source, job, backend, nonfinite, options, write, attributes)
        if status == "error":
            return status, i, value
    return ("ok", jobs[0].index, len(jobs))


def _batch(n, workers) -> int:
    """Frames per task: each task costs the cluster a fixed few ms of CPU (scheduling, the
    worker's task machinery, the result's return; ~5 ms on this project's 2-core machine), so
    consecutive frames share one task -- yet every worker still gets ``TASKS_PER_WORKER``
    tasks or more (to balance the load; a killed worker's rerun is at most one task's frames)
    and a task holds at most ``MAX_BATCH`` frames."""
    return max(1, min(MAX_BATCH, n // (TASKS_PER_WORKER * max(1, workers))))


TASKS_PER_WORKER = 4
MAX_BATCH = 4


def _pass_task(scene, plan, p, k, backend, spool=None):
    """Run pass ``p`` of ``plan`` on a worker: ``("ok", k, (region, pixels))`` or ``("error", k, exc)``;
    with ``spool`` (a folder the client made) the tile goes into a file there and ``pixels`` is its path."""
    try:
        be = worker_backend(backend)
        got = []
        execute(dataclasses.replace(plan, passes=[p]), scene, be, sink=lambda region, px: got.append((region, px)))
        if spool is not None:
            region, px = got[0]
            return ("ok", k, (region, _spool_write(spool, k, px)))
    except WORKER_ERRORS as exc:
        return ("error", k, _portable(exc))
    return ("ok", k, got[0])


def _spool_write(spool, k, pixels):
    """Pass ``k``'s tile as a ``.npy`` file in ``spool``, whole or not at all (written under a
    temporary name, then renamed); the folder is never made here: once the client has removed
    it (a cancelled run), a late task's write fails instead of leaving a file."""
    path = os.path.join(spool, f"pass-{k}.npy")
    tmp = f"{path}.tmp-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    try:
        with open(tmp, "xb") as fh:
            np.lib.format.write_array(fh, np.ascontiguousarray(pixels), allow_pickle=False)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise
    return path


def _spool_read(path):
    """A spooled tile's pixels (:func:`_spool_write`); the file is removed."""
    with open(path, "rb") as fh:
        px = np.lib.format.read_array(fh, allow_pickle=False)
    os.remove(path)
    return px


def _unspooled(value):
    """A pass's ``(region, pixels)`` as it came back, its pixels read from the spool file if
    they were spooled (``render_to_file``'s ``spool``)."""
    region, pixels = value
    return region, (_spool_read(pixels) if isinstance(pixels, str) else pixels)


def _local_workers(client) -> bool:
    """Whether every worker listens on this machine's loopback (an embedded LocalCluster): they
    then see the client's files."""
    from urllib.parse import urlsplit
    addrs = list(client.scheduler_info().get("workers", {}))
    return bool(addrs) and all(urlsplit(a).hostname in ("127.0.0.1", "localhost", "::1") for a in addrs)


def _remove_spool(spool):
    """The tile folder of a run, emptied and removed (again, briefly, where a task of a cancelled
    run was just writing into it)."""
    import shutil
    for _ in range(5):
        shutil.rmtree(spool, ignore_errors=True)
        if not os.path.exists(spool):
            return
        time.sleep(0.05)


def _portable(exc):
    """``exc`` if it survives pickling (it goes back to the client), else a ClusterError with its text."""
    import pickle
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: BLE001 - any exception whose constructor does not round-trip
        return ClusterError(f"{type(exc).__name__}: {exc}")


# ---------------------------------------------------------------------------
# client side
# ---------------------------------------------------------------------------
@contextlib.contextmanager
def _client_for(client, workers, scheduler):
    if client is not None:
        if workers is not None or scheduler is not None:
            raise ValueError("give client, or workers/scheduler, not both")
        yield client
        return
    if workers is None and scheduler is None:
        raise ValueError("give client (a distributed.Client), workers (local worker processes) or scheduler")
    with cluster(workers, scheduler) as c:
        yield c


def _run(client, submit, n, progress, what, on_result, window=None, total=None, count=None):
    """Submit task ``i`` (``submit(i)`` gives its future) for ``i`` in ``range(n)``, at most
    ``window`` at once, and hand each result to ``on_result`` as it arrives.  A task's error
    cancels every other task and is raised once; so is Ctrl-C (and any other exception).
    Progress counts ``count(value)`` items of ``total`` per task (default: one of ``n``)."""
    from distributed import as_completed
    window = n if window is None else max(1, window)
    futures, nxt, done = {}, 0, 0
    total = n if total is None else total
    pending = as_completed()
    try:
        while nxt < min(n, window):
            f = submit(nxt)
            futures[f.key] = f
            pending.add(f)
            nxt += 1
        if progress is not None:
            progress(0, total, f"0/{total} {what}")
        for f in pending:
            status, i, value = f.result()
            futures.pop(f.key, None)
            if status == "error":
                raise value
            on_result(i, value)
            done += 1 if count is None else count(value)
            if progress is not None:
                progress(done, total, f"{done}/{total} {what}")
            if nxt < n:
                g = submit(nxt)
                futures[g.key] = g
                pending.add(g)
                nxt += 1
    except BaseException:
        client.cancel(list(futures.values()), force=True)
        raise


def _identity(value):
    return value


def _shared(client, value, key):
    """``value`` on the cluster for every task of a run, as a task's result rather than scattered
    data: if every worker holding it dies, the scheduler computes it again from the task (a
    scattered value would be lost, and every task needing it cancelled)."""
    return client.submit(_identity, value, key=key, pure=False)


def _per_frame(values, n, name):
    if values is None:
        return [None] * n
    values = list(values)
    if len(values) != n:
        raise ValueError(f"{name}: {len(values)} value(s) for {n} output(s)")
    return values


def _remove_debris(outputs):
    """Temporary files a killed worker left beside the outputs (``io.atomic_path``'s
    ``.STEM.tmp-*``): every task of the run has finished, so none is being written."""
    folders: dict = {}
    for out in outputs:  # one listing per folder, not one per frame (N frames: N names looked up, not N^2)
        folders.setdefault(os.path.dirname(os.path.abspath(out)), set()).add(os.path.splitext(os.path.basename(out)))
    tmp = re.compile(r"\.(.*)\.tmp-\d+-[0-9a-f]+(\.[^.]*|)", re.DOTALL)  # io.atomic_path's names
    for folder, names in folders.items():
        try:
            entries = os.listdir(folder)
        except OSError:
            continue
        for entry in entries:
            m = tmp.fullmatch(entry)
            if m and (m.group(1), m.group(2)) in names:
                with contextlib.suppress(OSError):
                    os.remove(os.path.join(folder, entry))


def _backend_name(backend):
    return backend if isinstance(backend, str) else backend.name


def sweep(scene, outputs, *, frames=None, focus=None, f_number=None, client=None, workers=None, scheduler=None,
          backend="auto", nonfinite=None, half=False, bits=None, attributes=None, skip_existing=False,
          progress=None, **options):
    """Render frames on a Dask cluster: frame ``i`` to ``outputs[i]``.

    ``scene``: a scene file's path (each worker loads it, at ``frames[i]`` for a sequence:
    :func:`defocus_cl.scenefile.load_scene`'s ``frame``) or a :class:`~defocus_cl.Scene`
    (sent to every worker once).  ``focus`` / ``f_number``: per-frame camera changes (None:
    the scene's camera, keyed per frame in a sequence).  ``client``: a ``distributed.Client``
    of the caller's, else ``workers`` (an embedded local cluster) or ``scheduler`` (an
    address).  ``options``: :func:`defocus_cl.render`'s (``model``, ``aperture``, ...);
    ``backend`` a name (each worker builds its own).  ``half``/``bits``/``attributes`` as for
    :func:`defocus_cl.io.write_image` (``attributes`` may be ``f(scene, backend) -> dict``,
    called on the worker).  Each frame is written by its worker atomically;
    ``skip_existing`` leaves frames whose file exists.  Every sequence frame's images are
    checked from their headers before any task starts.  ``progress(done, total, what)`` over
    frames.  Returns the outputs."""
    outputs = [os.fspath(o) for o in outputs]
    n = len(outputs)
    frames, focus, f_number = (_per_frame(v, n, k) for v, k in ((frames, "frames"), (focus, "focus"),
                                                                 (f_number, "f_number")))
    if isinstance(scene, (str, os.PathLike)):
        from .scenefile import check_frames
        source = os.path.abspath(os.fspath(scene))
        check_frames(source, sorted({f for f in frames if f is not None}) or [None])
    elif isinstance(scene, Scene):
        source = scene
    else:
        raise TypeError(f"scene must be a scene file's path or a defocus_cl.Scene, got {type(scene).__name__}")
    for d in sorted({os.path.dirname(os.path.abspath(o)) for o in outputs}):
        os.makedirs(d, exist_ok=True)
    jobs = [FrameJob(i, os.path.abspath(o), frames[i], focus[i], f_number[i]) for i, o in enumerate(outputs)
            if not (skip_existing and os.path.exists(o))]
    write = {"half": half, "bits": bits}
    name = _backend_name(backend)
    tag = uuid.uuid4().hex[:8]
    try:
        with _client_for(client, workers, scheduler) as cl:
            src = source if isinstance(source, str) else _shared(cl, source, f"defocus-scene-{tag}")

            b = _batch(len(jobs), _workers(cl))
            batches = [jobs[k:k + b] for k in range(0, len(jobs), b)]

            def submit(i):
                return cl.submit(_frames_task, src, batches[i], name, nonfinite, options, write, attributes,
                                 key=f"defocus-frame-{batches[i][0].index}-{tag}", pure=False, retries=0)

            _run(cl, submit, len(batches), progress, "frames", lambda i, count: None, total=len(jobs),
                 count=lambda count: count)
    finally:
        _remove_debris([j.output for j in jobs])
    return outputs


def render_to_file(scene, path, *, client=None, workers=None, scheduler=None, half=False, bits=None,
                   attributes=None, max_pass=None, progress=None, window=None, spool=None, **options):
    """:func:`defocus_cl.render_to_file` with each pass of the plan run on a Dask worker.

    The client plans (as the serial stream does, same passes), sends the scene once (its
    :class:`~defocus_cl.FileLayer` layers are paths: a worker reads only its pass's window)
    and each pass to a worker, and writes every returned tile into the output (tiled EXR;
    other formats in bands of full rows, in order) -- at most ``window`` passes in flight
    (default two per worker), so neither the workers nor the client hold more.  The image is
    the serial render's, bit for bit on the same backend.  The file appears only when every
    pixel is written; an error, a task's bad input or Ctrl-C cancels the cluster's tasks and
    leaves no file.  ``client`` / ``workers`` / ``scheduler`` as for :func:`sweep`;
    ``progress(done, total, what)`` over passes.  ``spool``: tiles come back through files in a
    temporary folder beside the output (``.NAME.tiles-*``, removed at the end) instead of
    Dask's connections -- on this machine about half the cluster's CPU cost of a 4 MiB tile
    (benchmarks/results/bench_distributed.md); default: where every worker is on this machine
    (an embedded cluster), True needs storage the client and every worker see."""
    from .io import StreamWriter
    if options.get("context") is not None or options.get("queue") is not None:
        raise ValueError("context/queue are this process's OpenCL objects and cannot travel to workers; "
                         "pass backend='opencl' (each worker builds its own)")
    options.pop("context", None)
    options.pop("queue", None)
    sc = as_scene(scene)
    backend = options.pop("backend", "auto")
    name = _backend_name(backend)
    be = get_backend(backend)  # the client's: the plan's device limits and budget
    tag = uuid.uuid4().hex[:8]
    with _client_for(client, workers, scheduler) as cl:
        # sent before the plan reads any pixel: a layer's cached rows stay here
        scene_f = _shared(cl, sc, f"defocus-scene-{tag}")
        p = make_plan(sc, max_pass=DEFAULT_MAX_PASS if max_pass is None else max_pass, backend=be, **options)
        H, W = p.shape
        plan_f = _shared(cl, dataclasses.replace(p, passes=[]), f"defocus-plan-{tag}")
        tile = tile_for(p, path)
        sink = PassSink(path, W, tile)
        folder = None
        if spool or (spool is None and _local_workers(cl)):
            stem = os.path.basename(os.fspath(path))
            folder = os.path.join(os.path.dirname(os.path.abspath(os.fspath(path))), f".{stem}.tiles-{tag}")
        try:
            if folder is not None:
                os.makedirs(os.path.dirname(folder), exist_ok=True)
                os.mkdir(folder)
            with StreamWriter(path, H, W, 4, half=half, bits=bits, attributes=attributes, tile=tile) as writer:
                sink.writer = writer

                def submit(k):
                    return cl.submit(_pass_task, scene_f, plan_f, p.passes[k], k, name, folder,
                                     key=f"defocus-pass-{k}-{tag}", pure=False, retries=0)

                _run(cl, submit, len(p.passes), progress, "passes", lambda k, value: sink(k, *_unspooled(value)),
                     window=2 * _workers(cl) + 1 if window is None else window)
        finally:
            if folder is not None:
                _remove_spool(folder)
    return writer.path

