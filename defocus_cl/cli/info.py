"""``info`` (the OpenCL platforms and devices, whether the kernels build there, versions) and
``bench`` (the benchmark suite, from :mod:`defocus_cl.bench`)."""
from __future__ import annotations

import argparse
import os

from .._version import __version__
from ._base import CLIError
from ._flags import _device_option

__all__ = ["add_info", "cmd_info", "add_bench", "cmd_bench"]


def add_info(sub):
    """Add the ``info`` command to the subparsers ``sub``."""
    p = sub.add_parser("info", help="OpenCL platforms and devices, whether the kernels build there, what 'auto' "
                                    "picks, versions")
    p.add_argument("--no-check", action="store_true",
                   help="do not build the kernels on each device (the check runs in a child process, once "
                        "per device and driver: later runs read its verdict)")
    _device_option(p)
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS)
    p.set_defaults(func=cmd_info)


def _version(mod):
    try:
        from importlib.metadata import version
        return version(mod)
    except Exception:
        return None


def _print_devices(cl, platforms, check=True):
    """Every platform and device, ``auto``'s order, and whether the kernels build there."""
    from ..backends import cl_devices
    from ..backends.cl_runtime import kernel_files, kernel_source
    found = cl_devices.devices(cl)
    order = {d.key: i for i, d in enumerate(cl_devices.auto_order(found))}
    programs = [(f, kernel_source(f), ()) for f in kernel_files()]
    print("OpenCL platforms (P:D is what --device, device= and PYOPENCL_CTX take):")
    for i, pf in enumerate(platforms):
        print(f"  [{i}] {pf.name.strip()}  ({pf.version.strip()})")
        try:
            devices = pf.get_devices()
        except cl.Error as exc:
            print(f"      no devices ({exc})")
            continue
        for j, d in enumerate(devices):
            info = next(x for x in found if (x.platform_index, x.device_index) == (i, j))
            kind = cl.device_type.to_string(d.type)
            print(f"      {i}:{j} {d.name.strip()}  [{kind}] {d.max_compute_units} compute units, "
                  f"{d.global_mem_size / 2**30:.1f} GiB, max alloc {d.max_mem_alloc_size / 2**30:.1f} GiB, "
                  f"max work-group {d.max_work_group_size}, {d.version.strip()}, driver {d.driver_version.strip()}")
            rank = f"auto's choice #{order[info.key] + 1}" if info.key in order else "not in auto's order"
            if not check:
                print(f"          {rank}; kernels not checked (--no-check)")
                continue
            reasons = cl_devices.build_verdicts(info, programs)
            bad = [(f, r) for (f, _, _), r in zip(programs, reasons) if r is not None]
            if bad:
                print(f"          {rank}; kernels DO NOT BUILD: " + "; ".join(
                    f"{f}: {r.strip().splitlines()[0][:160]}" for f, r in bad))
            else:
                print(f"          {rank}; kernels build ({len(programs)} programs, default options)")


def cmd_info(args):
    import platform
    import numpy as np
    print(f"defocus_cl {__version__}  (python {platform.python_version()}, numpy {np.__version__})")
    try:
        import OpenImageIO as oiio
        fmts = oiio.get_string_attribute("format_list").split(",")
        want = [f for f in ("openexr", "png", "tiff", "jpeg") if f in fmts]
        print(f"OpenImageIO {oiio.__version__}  (formats used here: {', '.join(want)})")
    except ImportError:
        print("OpenImageIO: not installed (pip install OpenImageIO): image files cannot be read or written")
    from ..backends import fft_engine
    print(f"FFT engine: {fft_engine.library()}, float64 on {os.cpu_count() or 1} thread(s) "
          f"(engine='auto' weighs it per layer on CPU devices; engine='fft' anywhere)")
    try:
        from ..backends.cl_devices import import_cl
        cl = import_cl()
    except ImportError:
        print("pyopencl: not installed (pip install 'pyopencl[pocl]')")
        cl = None
    if cl is not None:
        print(f"pyopencl {cl.VERSION_TEXT}")
        if os.environ.get("PYOPENCL_CTX") is not None:
            print(f"PYOPENCL_CTX={os.environ['PYOPENCL_CTX']!r}")
        try:
            platforms = cl.get_platforms()
        except cl.Error as exc:
            platforms = []
            print(f"OpenCL platforms: none ({exc}); install PoCL (pip install 'pyopencl[pocl]') or a GPU driver")
        if platforms:
            _print_devices(cl, platforms, check=not args.no_check)
    from ..backends.registry import available_backends, get_backend
    print(f"backends available: {', '.join(available_backends())}")
    try:
        be = get_backend("auto", quiet=True)
        print(f"backend 'auto' picks: {be.name}: {be.describe()}")
    except Exception as exc:
        print(f"backend 'auto' fails: {type(exc).__name__}: {exc}")
    return 0


def add_bench(sub):
    """Add the ``bench`` command to the subparsers ``sub``."""
    from .. import bench  # numpy and the standard library only; the bench extra is imported when it runs
    p = sub.add_parser("bench", help="speed against error: every model, aperture and backend (BENCHMARKS.md)",
                       description="Render a fixed suite of scenes built from scikit-image's photographs in the "
                                   "thesis' five focus cases with every model, aperture and backend; time each "
                                   "render and score it against converged rpb; measure scaling; write "
                                   "BENCHMARKS.md, plots and comparison sheets. The full run takes about 20 "
                                   "minutes on 2 cores; --quick checks the pipeline in under a minute. Needs "
                                   f"{bench.INSTALL_HINT}.")
    bench.add_arguments(p)
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS)
    p.set_defaults(func=cmd_bench)


def cmd_bench(args):
    from .. import bench
    missing = bench.missing_dependencies()
    if missing:
        raise CLIError(f"bench needs {', '.join(missing)} (the bench extra): {bench.INSTALL_HINT}")
    return bench.run(args)
