"""OpenCL drivers that pip extras install inside this Python environment, made visible to the
OpenCL ICD loader of this process (and of its children) with no file written and no variable
set by hand.

* ``pip install "defocus_cl[intel]"`` brings Intel's oneAPI OpenCL CPU runtime from PyPI
  (``intel-opencl-rt``; ``intel-cmplr-lib-rt`` for the ``libimf``/``libsvml``/``libirng``/
  ``libintlc`` it needs but does not declare; ``tbb`` comes with it).  Its ICD library
  ``libintelocl.so`` is wheel *data*: it lands in the environment's ``lib/`` folder
  (``$VIRTUAL_ENV/lib``, ``$CONDA_PREFIX/lib``, ``~/.local/lib`` for ``--user``; in the wheel's
  record ``<site-packages>/../../libintelocl.so``), beside its dependencies, ``cl.cfg`` and
  the builtin libraries, which it finds through its RUNPATH ``$ORIGIN``: no ``LD_LIBRARY_PATH``.
  But no loader looks there.  Loaders read ``/etc/OpenCL/vendors``, and the ``.icd`` files the
  wheel puts in the environment's ``etc/OpenCL/vendors`` still name conda's placeholder prefix
  ``/opt/anaconda1anaconda2anaconda3`` (conda's post-link script rewrites it; pip runs none).
* :func:`register_bundled_icds` appends such libraries to ``OCL_ICD_FILENAMES``.  ocl-icd (the
  loader in pyopencl's PyPI wheel) and Khronos' loader load the libraries listed there **in
  addition** to the ``.icd`` files of the vendors folder (``/etc/OpenCL/vendors``, or
  ``$OCL_ICD_VENDORS`` / ``$OPENCL_VENDOR_PATH`` where set) and, for ocl-icd, pyopencl's own
  PoCL (``$PYOPENCL_HOME/.libs/pocl.icd``), so a system PoCL, a GPU driver and whatever the
  user set stay visible.  ``OCL_ICD_VENDORS`` is left alone: it *replaces* the vendors folder.
  Libraries in ``OCL_ICD_FILENAMES`` are loaded first and ocl-icd then orders platforms by
  their GPU and CPU counts only, so Intel's CPU platform comes before the other CPU-only ones:
  on a machine without a GPU it is platform 0 and the others' ``PYOPENCL_CTX`` indices grow
  by one.
* The loader reads these variables once, at the first OpenCL call of the process (such as
  ``pyopencl.get_platforms()``), not at ``import pyopencl``.  Call :func:`register_bundled_icds`
  before that call; called later it changes nothing in this process (which cannot be detected
  from here), only in processes it starts, which inherit ``os.environ``.
* A bundled library is not added where the loader already loads a library of the same name
  (``libintelocl.so`` of a system-wide oneAPI, through a ``.icd`` file or
  ``OCL_ICD_FILENAMES``): two copies of one driver in a process would show its platform twice
  and share one set of dependencies, found by soname.  Registration is idempotent (a library
  already listed is not listed again), Linux only, costs a few ``stat`` calls and never imports
  pyopencl.  ``DEFOCUS_CL_NO_BUNDLED_ICDS=1`` turns it off.
* It also unsets an *empty* ``OCL_ICD_FILENAMES``: ocl-icd (2.3, in pyopencl's wheel) counts no
  library in ``""`` but loads one, writing past its table, and aborts at random
  (``realloc(): invalid next size``).  The value it writes never holds an empty entry.
"""
from __future__ import annotations

import os
import sys

__all__ = ["register_bundled_icds", "bundled_icds", "environment_roots", "BUNDLED_ICDS", "OFF_ENV"]

#: set to 1 (or true/yes) to keep :func:`register_bundled_icds` from changing anything
OFF_ENV = "DEFOCUS_CL_NO_BUNDLED_ICDS"
FILENAMES_ENV = "OCL_ICD_FILENAMES"
VENDORS_ENV = "OCL_ICD_VENDORS"
VENDOR_PATH_ENV = "OPENCL_VENDOR_PATH"
SYSTEM_VENDORS = "/etc/OpenCL/vendors"

#: ICD libraries that PyPI packages install as wheel data: (distribution, path under the
#: environment's root, i.e. the wheel's ``*.data/data/`` folder)
BUNDLED_ICDS = (("intel-opencl-rt", "lib/libintelocl.so"),)


def _off() -> bool:
    return os.environ.get(OFF_ENV, "").strip().lower() not in ("", "0", "false", "no")


def environment_roots() -> list:
    """Folders where pip puts this environment's wheel data: ``sys.prefix`` and, for every
    ``site-packages``/``dist-packages`` folder on ``sys.path``, the root it sits in
    (``<root>/lib/pythonX.Y/site-packages``: ``--user``, ``--prefix``, ``/usr/local``)."""
    roots = [sys.prefix]
    for entry in sys.path:
        if entry and os.path.basename(os.path.normpath(entry)) in ("site-packages", "dist-packages"):
            roots.append(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(entry)))))
    return list(dict.fromkeys(roots))


def bundled_icds(roots=None) -> list:
    """Paths of the :data:`BUNDLED_ICDS` libraries present under ``roots`` (default
    :func:`environment_roots`), one per library, first root first."""
    found, seen = [], set()
    for _dist, rel in BUNDLED_ICDS:
        for root in (environment_roots() if roots is None else roots):
            path = os.path.join(os.path.abspath(root), rel)
            if os.path.isfile(path):
                real = os.path.realpath(path)
                if real not in seen:
                    seen.add(real)
                    found.append(path)
                break
    return found


def _driver_name(path: str) -> str:
    """``libintelocl.so`` for ``/any/dir/libintelocl.so.2026.22.10.0``."""
    base = os.path.basename(path.strip())
    head, sep, _version = base.partition(".so")
    return head + sep


def _read_icd(path: str):
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return f.readline().strip() or None
    except OSError:
        return None


def _vendor_libraries() -> list:
    """The libraries the ``.icd`` files of the loader's vendors folder name (ocl-icd's rules:
    ``$OCL_ICD_VENDORS`` - a folder, one ``.icd`` file or one library - else
    ``$OPENCL_VENDOR_PATH``, else ``/etc/OpenCL/vendors``)."""
    vendor_path = os.environ.get(VENDOR_PATH_ENV) or SYSTEM_VENDORS
    where = os.environ.get(VENDORS_ENV) or vendor_path
    if not os.path.isdir(where):
        if not where.endswith(".icd"):
            return [where]
        if "/" not in where:
            where = os.path.join(vendor_path, where)
        lib = _read_icd(where)
        return [lib] if lib else []
    try:
        names = sorted(n for n in os.listdir(where) if n.endswith(".icd"))
    except OSError:
        return []
    return [lib for lib in (_read_icd(os.path.join(where, n)) for n in names) if lib]


def register_bundled_icds(roots=None) -> list:
    """Make the OpenCL loader see the ICD libraries pip extras installed in this environment
    (``pip install "defocus_cl[intel]"``), keeping every other ICD visible; see the module docs.

    Must run before the first OpenCL call of the process.  Appends each library found by
    :func:`bundled_icds` (``roots`` as there) to ``$OCL_ICD_FILENAMES``, after what is there,
    unless it is already listed or the loader already loads a library of that name.  Returns
    the bundled libraries ``$OCL_ICD_FILENAMES`` now lists (added by this call, an earlier one
    or a parent process); ``[]`` when none is installed, off Linux, or with
    ``$DEFOCUS_CL_NO_BUNDLED_ICDS`` set to 1.
    """
    if _off() or not sys.platform.startswith("linux"):
        return []
    if os.environ.get(FILENAMES_ENV) == "":
        del os.environ[FILENAMES_ENV]   # ocl-icd 2.3 counts no entry in "" but loads one: heap overflow
    found = bundled_icds(roots)
    if not found:
        return []
    current = os.environ.get(FILENAMES_ENV, "")
    listed = [p for p in current.split(":") if p]
    listed_real = {os.path.realpath(p) for p in listed if "/" in p}
    others = {_driver_name(p) for p in listed + _vendor_libraries()}
    registered, added = [], []
    for path in found:
        if os.path.realpath(path) in listed_real:
            registered.append(path)
        elif _driver_name(path) not in others and ":" not in path:
            added.append(path)
            registered.append(path)
    if added:
        head = current.rstrip(":")
        os.environ[FILENAMES_ENV] = ":".join(([head] if head.strip(":") else []) + added)
    return registered
