"""Exceptions raised by defocus_cl."""
from __future__ import annotations


class DefocusError(Exception):
    """Base class of the errors defocus_cl raises itself."""


class BackendUnavailableError(DefocusError, RuntimeError):
    """The requested backend cannot run here (e.g. no OpenCL platform)."""


class KernelBuildError(DefocusError, RuntimeError):
    """An OpenCL program failed to build; carries the file, options, device and build log."""

    def __init__(self, filename, options, device, log):
        self.filename, self.options, self.device, self.log = filename, tuple(options), device, log
        super().__init__(
            f"OpenCL build of {filename} failed on device {device!r} with options "
            f"{' '.join(self.options) or '(none)'}:\n{log}")


class DeviceMemoryError(DefocusError, MemoryError):
    """A buffer does not fit the device; names requested and available bytes."""


class HostMemoryError(DefocusError, MemoryError):
    """A frame does not fit the host's memory; names the bytes needed and available."""


class Terminated(BaseException):
    """SIGTERM reached the work (the command line turns it into this exception, so that
    temporary files are removed); like ``KeyboardInterrupt``, not an ``Exception``."""

    def __init__(self, signum=15):
        self.signum = int(signum)
        super().__init__(f"terminated by signal {self.signum}")
