"""OpenCL runtime of one backend instance: context, queue, programs, kernels.

* The context and queue are injected or resolved lazily (never at import): a ``device``
  given here, else ``PYOPENCL_CTX`` (through :func:`pyopencl.create_some_context`), else
  ``$DEFOCUS_CL_DEVICE``, else the first device of
  :func:`~defocus_cl.backends.cl_devices.auto_order` (GPUs first, then the CPU
  implementations by their documented rule, skipping devices that failed here).
* Each ``.cl`` file is built once per (file, options) for this context and
  each ``cl.Kernel`` object is fetched once and cached on this instance (no
  ``lru_cache`` on methods, which would keep contexts alive).
* A build failure raises :class:`~defocus_cl.errors.KernelBuildError` with
  the file, options, device name and build log, chained to pyopencl's error; so does a
  program that builds but holds no kernels, or lacks the one asked for.  Before a program is
  built here for the first time on a device, a spawned child builds it and launches its
  kernels (:func:`~defocus_cl.backends.cl_devices.build_verdict`): a compiler that aborts
  kills the child, and this process gets the error instead.
* Accuracy-critical kernels are built without any fast/unsafe math flag;
  :data:`FORBIDDEN_OPTIONS` lists the flags this module refuses.
* Every choice that depends on the device (CPU or GPU code shape, work-group
  sizes, samples in constant or global memory, memory budgets) reads
  :attr:`CLRuntime.limits`, a :class:`DeviceProfile`.  By default it is the
  device's own; ``profile="gpu"`` (or the environment variable
  ``DEFOCUS_CL_PROFILE=gpu``) takes the GPU code paths with a typical GPU's
  limits on any device, so that PoCL and Oclgrind run them in CI.  A profile
  only ever lowers the device's limits.
"""
from __future__ import annotations

import dataclasses
import importlib.resources
import os

from ..errors import BackendUnavailableError, KernelBuildError
from . import cl_devices

FORBIDDEN_OPTIONS = ("-cl-fast-relaxed-math", "-cl-unsafe-math-optimizations",
                     "-cl-finite-math-only", "-cl-mad-enable", "-cl-no-signed-zeros")


def kernel_source(filename: str) -> str:
    """Text of ``kernels/<filename>`` as installed in the package."""
    return importlib.resources.files("defocus_cl.kernels").joinpath(filename).read_text()


def kernel_files() -> list[str]:
    return sorted(p.name for p in importlib.resources.files("defocus_cl.kernels").iterdir()
                  if p.name.endswith(".cl"))


def _import_cl():
    try:
        cl = cl_devices.import_cl()
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise BackendUnavailableError(
            "backend 'opencl' needs pyopencl: pip install 'pyopencl[pocl]'") from exc
    return cl


@dataclasses.dataclass(frozen=True)
class DeviceProfile:
    """The device facts the code shapes itself by (bytes and work-item counts)."""

    is_cpu: bool
    max_work_group_size: int
    max_work_item_sizes: tuple
    max_constant_buffer_size: int
    local_mem_size: int
    global_mem_size: int
    max_mem_alloc_size: int
    #: the device works in host memory (CPUs, integrated GPUs): host arrays are wrapped, not
    #: copied, and results are mapped, not read back
    host_unified_memory: bool = False


#: the limits ``profile="gpu"`` imposes: a typical discrete GPU's (NVIDIA: 64 KiB of constant
#: memory, 48 KiB of local memory per work-group, 1024 work-items per group)
GPU_PROFILE = {"is_cpu": False, "max_work_group_size": 1024, "max_constant_buffer_size": 64 * 1024,
               "local_mem_size": 48 * 1024, "host_unified_memory": False}
PROFILE_ENV = "DEFOCUS_CL_PROFILE"


def parse_profile(text: str) -> dict:
    """``"gpu"``, ``"device"`` or ``"gpu,max_constant_buffer_size=4096,..."`` as overrides."""
    out = {}
    for i, part in enumerate(p.strip() for p in text.split(",") if p.strip()):
        if i == 0 and part in ("gpu", "device"):
            out.update(GPU_PROFILE if part == "gpu" else {})
            continue
        key, sep, value = part.partition("=")
        fields = {f.name for f in dataclasses.fields(DeviceProfile)} - {"is_cpu", "max_work_item_sizes",
                                                                         "host_unified_memory"}
        if not sep or key not in fields:
            raise ValueError(f"{PROFILE_ENV}: expected 'gpu' or 'device' then KEY=BYTES with KEY in "
                             f"{sorted(fields)}, got {part!r}")
        try:
            out[key] = int(value)
        except ValueError:
            raise ValueError(f"{PROFILE_ENV}: {key} must be an integer, got {value!r}") from None
    return out


class CLRuntime:
    """Context, queue and kernel cache of one OpenCL backend.

    ``profile``: ``None`` (the device's own limits, or ``$DEFOCUS_CL_PROFILE``), ``"gpu"``, or a
    dict of :class:`DeviceProfile` fields to lower (see the module docs)."""

    def __init__(self, context=None, queue=None, profile=None, device=None):
        self._context = context if context is not None else (queue.context if queue is not None else None)
        self._device_spec = device
        self._info = None
        self._queue = queue
        self._programs = {}
        self._kernels = {}
        if profile is None:
            profile = os.environ.get(PROFILE_ENV) or {}
        self._overrides = parse_profile(profile) if isinstance(profile, str) else dict(profile)
        self._limits = None

    @property
    def limits(self) -> DeviceProfile:
        """The device's limits, lowered by the profile (read once)."""
        if self._limits is None:
            d = self.device
            real = DeviceProfile(
                is_cpu=bool(d.type & self.cl.device_type.CPU), max_work_group_size=int(d.max_work_group_size),
                max_work_item_sizes=tuple(int(v) for v in d.max_work_item_sizes),
                max_constant_buffer_size=int(d.max_constant_buffer_size), local_mem_size=int(d.local_mem_size),
                global_mem_size=int(d.global_mem_size), max_mem_alloc_size=int(d.max_mem_alloc_size),
                host_unified_memory=bool(d.host_unified_memory))
            o = self._overrides
            flags = ("is_cpu", "host_unified_memory")
            lowered = {k: min(int(v), getattr(real, k)) for k, v in o.items() if k not in flags}
            if "max_work_group_size" in lowered:
                lowered["max_work_item_sizes"] = tuple(min(v, lowered["max_work_group_size"])
                                                       for v in real.max_work_item_sizes)
            for k in flags:  # a profile can turn a capability off, never on
                if k in o:
                    lowered[k] = bool(o[k]) and getattr(real, k)
            self._limits = dataclasses.replace(real, **lowered)
        return self._limits

    @property
    def is_cpu(self) -> bool:
        """Take the CPU code shapes (wide vectors, one work-item per tile)."""
        return self.limits.is_cpu

    # -- lazily resolved handles ------------------------------------------
    @property
    def cl(self):
        return _import_cl()

    @property
    def context(self):
        if self._context is None:
            cl = _import_cl()
            try:
                spec = self._device_spec
                if spec is None and os.environ.get("PYOPENCL_CTX") is None:
                    spec = os.environ.get(cl_devices.DEVICE_ENV) or None
                if spec is not None:
                    try:
                        info = cl_devices.select(spec)
                    except ValueError as exc:
                        raise BackendUnavailableError(str(exc)) from None
                    self._context = cl.Context([cl_devices.cl_device(info, cl)])
                elif os.environ.get("PYOPENCL_CTX") is not None:
                    self._context = cl.create_some_context(interactive=False)
                else:
                    self._context = _default_context(cl)
            except cl.Error as exc:
                raise BackendUnavailableError(
                    f"no usable OpenCL device ({exc}); install PoCL with "
                    "pip install 'pyopencl[pocl]' or a GPU driver's ICD, or use backend='numpy'") from exc
        return self._context

    @property
    def queue(self):
        if self._queue is None:
            self._queue = self.cl.CommandQueue(self.context)
        return self._queue

    @property
    def device(self):
        return self.queue.device

    @property
    def info(self) -> "cl_devices.DeviceInfo":
        """The device as :mod:`~defocus_cl.backends.cl_devices` describes it."""
        if self._info is None:
            self._info = cl_devices.info_of(self.device, self.cl)
        return self._info

    def describe(self) -> str:
        d = self.device
        text = f"{d.platform.name.strip()} / {d.name.strip()} ({d.version.strip()})"
        return text + (" [GPU code paths forced]" if self.limits.is_cpu != bool(d.type & self.cl.device_type.CPU)
                       else "")

    # -- programs and kernels -----------------------------------------------
    def program(self, filename: str, options=()):
        options = tuple(options)
        bad = [o for o in options if o in FORBIDDEN_OPTIONS]
        if bad:
            raise ValueError(f"refusing unsafe OpenCL build options {bad} for {filename}")
        key = (filename, options)
        prg = self._programs.get(key)
        if prg is None:
            cl = self.cl
            src = kernel_source(filename)
            device = self.device.name.strip()
            if cl_devices.check_enabled():
                reason = cl_devices.build_verdict(self.info, src, options, filename)
                if reason is not None and not reason.startswith(cl_devices.BUILD_ERROR):
                    raise KernelBuildError(filename, options, device, reason)
                # a plain compile error is safe to repeat here: the build below raises it
            try:
                prg = cl.Program(self.context, src).build(options=list(options))
            except cl.Error as exc:
                raise KernelBuildError(filename, options, device, str(exc)) from exc
            if not cl_devices.program_kernels(cl, prg):
                raise KernelBuildError(filename, options, device,
                                       "the program built but holds no kernels (the compiler failed "
                                       "without saying so, or its cached binary is broken)")
            self._programs[key] = prg
        return prg

    def kernel(self, filename: str, name: str, options=()):
        key = (filename, tuple(options), name)
        k = self._kernels.get(key)
        if k is None:
            prg = self.program(filename, options)
            names = cl_devices.program_kernels(self.cl, prg)
            if name not in names:
                raise KernelBuildError(filename, options, self.device.name.strip(),
                                       f"the program built but has no kernel {name!r} (it has {names})")
            k = self.cl.Kernel(prg, name)
            self._kernels[key] = k
        return k

    def max_work_group_size(self, kernel) -> int:
        cl = self.cl
        return min(self.limits.max_work_group_size,
                   kernel.get_work_group_info(cl.kernel_work_group_info.WORK_GROUP_SIZE, self.device))

    def local_size_2d(self, kernel, preferred=(16, 16)):
        """A 2-D work-group shape within the device's and the kernel's limits."""
        limit = self.max_work_group_size(kernel)
        dims = self.limits.max_work_item_sizes
        lx, ly = min(preferred[0], dims[0]), min(preferred[1], dims[1])
        while lx * ly > limit:
            if ly >= lx and ly > 1:
                ly //= 2
            elif lx > 1:
                lx //= 2
        return max(lx, 1), max(ly, 1)

    def local_size_1d(self, kernel, preferred=64) -> int:
        return max(1, min(preferred, self.max_work_group_size(kernel), self.limits.max_work_item_sizes[0]))


def _default_context(cl):
    """The first device of ``auto``'s order (GPUs first; see :mod:`.cl_devices`)."""
    if not cl.get_platforms():
        raise cl.Error("no OpenCL platform found (PLATFORM_NOT_FOUND_KHR)")
    order = cl_devices.auto_order(cl_devices.devices(cl))
    if not order:
        skipped = cl_devices.failed_devices()
        raise cl.Error("no OpenCL device found" + (f" that builds the kernels (skipped: {skipped})"
                                                   if skipped else ""))
    return cl.Context([cl_devices.cl_device(order[0], cl)])


def round_up(n: int, m: int) -> int:
    return ((n + m - 1) // m) * m
