"""Backends by name: the registry, availability probes and :func:`get_backend`.

The built-in backends (``numpy``, ``opencl``) are registered here by module and
imported only when first asked for, so importing this module imports neither
pyopencl nor OpenImageIO.  :func:`register_backend` adds or replaces one (a
program's own backend, or a test's stand-in); :func:`unregister_backend` puts the
built-in back.
"""
from __future__ import annotations

import importlib
import os
import sys
import weakref

from .._cache import LRU
from ..errors import BackendUnavailableError
from .._validate import choice
from .base import Backend, implements

__all__ = ["register_backend", "unregister_backend", "available_backends", "backend_names",
           "unavailable_reason", "get_backend", "fall_back"]


def _builtin(module, cls, probe=None):
    """A factory and probe that import ``module`` (in this package) when first called."""
    def load(name):
        return getattr(importlib.import_module(f"{__package__}.{module}"), name)
    return (lambda **kw: load(cls)(**kw)), ((lambda: load(probe)()) if probe else (lambda: None))


_BUILTIN = {"numpy": _builtin("numpy_backend", "NumpyBackend"),
            "opencl": _builtin("opencl_backend", "OpenCLBackend", "probe")}
_FACTORIES = dict(_BUILTIN)

#: the default instance per name, and for injected queues/contexts the few most recent (so
#: programs are built once per queue without keeping every context ever passed alive)
_default_instances: dict = {}
_by_queue = LRU(4)
_fallback_noted = [False]
#: the instances ``backend="auto"`` chose (only those fall back on a build failure)
_auto_chosen = weakref.WeakSet()


def register_backend(name: str, factory, probe=None):
    """Make ``get_backend(name)`` build ``factory(**options)``; ``probe()`` returns None when the
    backend can run here, else the reason (default: always available).  Replaces a backend of
    that name, built-ins included, and forgets instances made before."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"backend name must be a non-empty string, got {name!r}")
    _FACTORIES[name] = (factory, probe or (lambda: None))
    _forget(name)


def unregister_backend(name: str):
    """Remove a registered backend; a built-in one goes back to its own factory."""
    if name not in _FACTORIES:
        raise ValueError(f"no backend {name!r} is registered (registered: {backend_names()})")
    if name in _BUILTIN:
        _FACTORIES[name] = _BUILTIN[name]
    else:
        del _FACTORIES[name]
    _forget(name)


def _forget(name):
    _default_instances.pop(name, None)
    if name == "opencl":
        _by_queue.clear()
    _fallback_noted[0] = False


def unavailable_reason(name: str):
    """None when backend ``name`` can run here, else why not."""
    choice("backend", name, set(_FACTORIES))
    return _FACTORIES[name][1]()


def available_backends() -> list[str]:
    """Names of the backends that work here, e.g. ``['numpy', 'opencl']``."""
    return [n for n, (_, probe) in _FACTORIES.items() if probe() is None]


def backend_names() -> list[str]:
    """Every registered name, usable here or not."""
    return list(_FACTORIES)


def _every_device_failed() -> bool:
    """Whether a build failure has ruled out every OpenCL device for ``auto`` in this process."""
    from . import cl_devices
    return bool(cl_devices.failed_devices()) and _FACTORIES["opencl"] is _BUILTIN["opencl"] \
        and not cl_devices.auto_order()


def fall_back(be, exc, *, quiet=False) -> Backend:
    """The backend ``backend="auto"`` goes on with after ``exc`` (a
    :class:`~defocus_cl.errors.KernelBuildError`) on ``be``: the next OpenCL device of ``auto``'s
    order (the failed one is skipped for the rest of the process), else NumPy.  One line on
    stderr says what was skipped and why.  Raises ``exc`` when ``be`` was not ``auto``'s own."""
    if be not in _auto_chosen or be is not _default_instances.get("opencl") \
            or _FACTORIES["opencl"] is not _BUILTIN["opencl"]:
        raise exc
    from . import cl_devices
    info = be.rt.info
    cl_devices.mark_failed(info, str(exc))
    _default_instances.pop("opencl", None)
    chosen = os.environ.get("PYOPENCL_CTX") is not None or os.environ.get(cl_devices.DEVICE_ENV)
    rest = [] if chosen else cl_devices.auto_order()
    log = [ln.strip() for ln in str(getattr(exc, "log", exc)).splitlines() if ln.strip()]
    first = f"{getattr(exc, 'filename', 'a kernel')} does not build there ({log[0] if log else exc})"
    if rest:
        nxt = get_backend("opencl")
        _auto_chosen.add(nxt)
        what = f"goes on with {nxt.describe()}"
    else:
        nxt = get_backend("numpy")
        what = "falls back to NumPy (float64, slower)"
    if not quiet:
        print(f"defocus_cl: skipping OpenCL device {info.describe()}: {first}; backend='auto' {what}",
              file=sys.stderr)
    return nxt


def get_backend(backend="auto", *, context=None, queue=None, quiet=False, device=None) -> Backend:
    """Resolve ``backend`` (a name or an instance) to a backend instance.

    ``device`` picks the OpenCL device (``"P:D"`` as ``defocus-cl info`` lists them, or words
    of its description such as ``"intel"`` or ``"pocl 3.1"``: see
    :func:`defocus_cl.backends.cl_devices.select`); it implies ``backend="opencl"`` when
    ``backend`` is ``"auto"``.

    ``"auto"`` is OpenCL when a device exists, else NumPy with a one-line
    notice on stderr (once per process).  Instances are reused: one per name, and for
    OpenCL one per injected context/queue, so programs are built once.
    """
    if not isinstance(backend, str):
        if implements(backend):
            return backend
        raise TypeError(f"backend must be one of {['auto'] + backend_names()} or a backend instance, "
                        f"got {backend!r}")
    choice("backend", backend, set(_FACTORIES) | {"auto"})
    if device is not None:
        if backend not in ("auto", "opencl") or context is not None or queue is not None:
            raise ValueError(f"device={device!r} picks an OpenCL device: it goes with backend='opencl' and "
                             f"no context or queue, got backend={backend!r}")
        from . import cl_devices
        spec = cl_devices.select(device).spec  # a clear error now, not at the first launch
        hit = _by_queue.get(("opencl", "device", spec))
        if hit is None:
            hit = _FACTORIES["opencl"][0](device=spec)
            _by_queue.put(("opencl", "device", spec), hit)
        return hit
    auto = backend == "auto" and context is None and queue is None
    if backend == "auto":
        reason = unavailable_reason("opencl")
        if reason is None and _every_device_failed():
            reason = "no OpenCL device here builds the kernels"
        if reason is None:
            backend = "opencl"
        else:
            if not quiet and not _fallback_noted[0]:  # one line per process, not one per render
                _fallback_noted[0] = True
                print(f"defocus_cl: no OpenCL device ({reason}); backend='auto' fell back to NumPy",
                      file=sys.stderr)
            backend = "numpy"
    factory = _FACTORIES[backend][0]
    # the host reference takes no device: one instance whatever context is passed
    key = None if backend == "numpy" else (queue if queue is not None else context)
    if key is None:
        inst = _default_instances.get(backend)
        if inst is None:
            reason = unavailable_reason(backend)
            if reason is not None:
                raise BackendUnavailableError(f"backend {backend!r} is not available: {reason}")
            inst = _default_instances[backend] = factory()
        if auto:
            _auto_chosen.add(inst)
        return inst
    hit = _by_queue.get((backend, id(key)))
    if hit is not None and hit[0] is key:
        return hit[1]
    inst = factory(context=context, queue=queue)
    _by_queue.put((backend, id(key)), (key, inst))
    return inst
