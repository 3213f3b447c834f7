"""OpenCL devices: which there are, which ``backend="auto"`` takes, how a user picks one, and
whether a program builds there, asked of a child process so that a compiler crash cannot take
this one down.

* :func:`devices` lists every device of every platform as a :class:`DeviceInfo` (indices,
  names, versions, kind), in the loader's order.
* :func:`auto_order` is the order ``backend="auto"`` tries them in: GPUs first (discrete before
  integrated, then by compute units), then CPU implementations by :data:`CPU_PREFERENCE`:
  Intel's OpenCL CPU runtime, then PoCL with the newest LLVM, then any other. The rule and the
  measurements behind it are in ``benchmarks/results/cpu_opencl.md``. A device where a program
  failed to build in this process (:func:`mark_failed`) is left out.
* :func:`select` resolves a user's choice (``device=`` / ``--device`` / ``$DEFOCUS_CL_DEVICE``):
  ``"P:D"`` platform and device indices as ``PYOPENCL_CTX`` takes them, an index into
  :func:`devices`, or text found (case-insensitive) in the device's description, e.g.
  ``"intel"``, ``"pocl 3.1"``, ``"llvm 14"``, ``"nvidia"`` (as a phrase, else as words in any
  order; of several matches, the one ``auto`` ranks first).
* :func:`build_verdict` says whether a program (source, options) builds **and its kernels
  compile for a launch** on a device. PoCL compiles a kernel's work-group function at its
  first launch, which is where PyPI's PoCL 3.0 once aborted the process (an LLVM error cannot
  be caught). So the first time a program is seen for a device it is built and each kernel
  launched once on dummy arguments in a spawned child (spawned, not forked: the OpenCL
  runtimes run threads), and the verdict is kept on disk keyed by the source, the options,
  the platform and driver versions and the device's name and version (PoCL's includes the
  ``HSTR`` target), so later processes pay nothing. ``$DEFOCUS_CL_BUILD_CHECK=0`` skips the
  child (a trusted driver, or a measurement of what the child costs).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import subprocess
import sys
import tempfile

DEVICE_ENV = "DEFOCUS_CL_DEVICE"
#: changes when what a verdict means changes (old verdicts are then asked again)
VERDICT_FORMAT = "4"
CHECK_ENV = "DEFOCUS_CL_BUILD_CHECK"
#: seconds a child may take to build and launch one program before it counts as failed
CHECK_TIMEOUT = 600.0
#: CPU implementations in the order ``auto`` prefers them (the first pattern that matches the
#: platform's name and version ranks it); PoCL's are then ordered by their LLVM version
CPU_PREFERENCE = (("intel", r"intel"), ("pocl", r"portable computing language|pocl"))


@dataclasses.dataclass(frozen=True)
class DeviceInfo:
    """One OpenCL device as :func:`devices` found it."""

    platform_index: int
    device_index: int
    platform: str
    platform_version: str
    name: str
    version: str
    driver_version: str
    is_gpu: bool
    is_cpu: bool
    host_unified_memory: bool
    compute_units: int

    @property
    def spec(self) -> str:
        """``"P:D"``: what ``PYOPENCL_CTX``, ``--device`` and ``device=`` take for this device."""
        return f"{self.platform_index}:{self.device_index}"

    @property
    def key(self) -> str:
        """What identifies the device and its compiler across processes."""
        return "|".join((self.platform, self.platform_version, self.name, self.version, self.driver_version))

    def describe(self) -> str:
        return f"{self.platform} {self.platform_version} / {self.name} ({self.version}, driver {self.driver_version})"

    def llvm_version(self) -> tuple:
        m = re.search(r"LLVM (\d+)(?:\.(\d+))?", self.platform_version)
        return (int(m.group(1)), int(m.group(2) or 0)) if m else (0, 0)


def _info(cl, pi, p, di, d) -> DeviceInfo:
    return DeviceInfo(platform_index=pi, device_index=di, platform=p.name.strip(),
                      platform_version=p.version.strip(), name=d.name.strip(), version=d.version.strip(),
                      driver_version=d.driver_version.strip(), is_gpu=bool(d.type & cl.device_type.GPU),
                      is_cpu=bool(d.type & cl.device_type.CPU),
                      host_unified_memory=bool(d.host_unified_memory), compute_units=int(d.max_compute_units))


def import_cl():
    """pyopencl, with the OpenCL drivers of pip extras made visible to its loader first
    (:func:`~defocus_cl.backends.icd.register_bundled_icds`)."""
    from .icd import register_bundled_icds
    register_bundled_icds()
    import pyopencl
    return pyopencl


def devices(cl=None) -> list[DeviceInfo]:
    """Every device of every platform (a platform that fails to list its devices has none)."""
    if cl is None:
        cl = import_cl()
    out = []
    for pi, p in enumerate(cl.get_platforms()):
        try:
            devs = p.get_devices()
        except cl.Error:
            continue
        out += [_info(cl, pi, p, di, d) for di, d in enumerate(devs)]
    return out


def info_of(device, cl=None) -> DeviceInfo:
    """The :class:`DeviceInfo` of a ``pyopencl.Device`` (its indices found in the loader's list)."""
    if cl is None:
        import pyopencl as cl
    for pi, p in enumerate(cl.get_platforms()):
        if p.int_ptr != device.platform.int_ptr:
            continue
        for di, d in enumerate(p.get_devices()):
            if d.int_ptr == device.int_ptr:
                return _info(cl, pi, p, di, d)
    return _info(cl, -1, device.platform, -1, device)


def cl_device(info: DeviceInfo, cl=None):
    """The ``pyopencl.Device`` of ``info`` (checked by name: the loader's order must not have
    changed under it)."""
    if cl is None:
        import pyopencl as cl
    d = cl.get_platforms()[info.platform_index].get_devices()[info.device_index]
    if d.name.strip() != info.name:
        raise LookupError(f"OpenCL device {info.spec} is now {d.name.strip()!r}, not {info.name!r}")
    return d


#: keys of devices on which a program failed to build in this process (``auto`` skips them)
_failed: dict = {}


def mark_failed(info_or_key, reason: str):
    key = info_or_key.key if isinstance(info_or_key, DeviceInfo) else str(info_or_key)
    _failed[key] = reason


def failed_devices() -> dict:
    """``{device key: reason}`` of the devices ``auto`` skips in this process."""
    return dict(_failed)


def forget_failures():
    _failed.clear()


def _cpu_rank(info: DeviceInfo):
    text = f"{info.platform} {info.platform_version}".lower()
    for i, (_, pattern) in enumerate(CPU_PREFERENCE):
        if re.search(pattern, text):
            return (i, tuple(-v for v in info.llvm_version()))
    return (len(CPU_PREFERENCE), (0, 0))


def rank_key(info: DeviceInfo):
    """Sort key of ``auto``'s order (see the module docs)."""
    if info.is_gpu:
        return (0, info.host_unified_memory, -info.compute_units, info.platform_index, info.device_index)
    return (1,) + _cpu_rank(info) + (info.platform_index, info.device_index)


def auto_order(found=None) -> list[DeviceInfo]:
    """The devices ``backend="auto"`` tries, best first, without those that failed here."""
    found = devices() if found is None else found
    return sorted((d for d in found if d.key not in _failed), key=rank_key)


def select(spec, found=None) -> DeviceInfo:
    """The device a user's ``spec`` names (see the module docs); ``ValueError`` naming the
    spec and the devices there are when none or several match."""
    found = devices() if found is None else found
    listing = "; ".join(f"{d.spec} {d.describe()}" for d in found) or "none"
    if isinstance(spec, int) and not isinstance(spec, bool):
        if 0 <= spec < len(found):
            return found[spec]
        raise ValueError(f"device={spec!r}: there are {len(found)} OpenCL devices ({listing})")
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"device must be 'P:D', an index or words of a device's description, got {spec!r}")
    text = spec.strip()
    m = re.fullmatch(r"(\d+)(?::(\d+))?", text)
    if m:
        if m.group(2) is None:
            return select(int(m.group(1)), found)
        hit = [d for d in found if (d.platform_index, d.device_index) == (int(m.group(1)), int(m.group(2)))]
        if hit:
            return hit[0]
        raise ValueError(f"device={spec!r}: no OpenCL device {text} (devices: {listing})")
    phrase = " ".join(text.lower().split())
    hit = [d for d in found if phrase in " ".join(d.describe().lower().split())]
    if not hit:  # then the words in any order
        hit = [d for d in found if all(w in d.describe().lower() for w in phrase.split())]
    if len(hit) == 1:
        return hit[0]
    if not hit:
        raise ValueError(f"device={spec!r} matches no OpenCL device (devices: {listing})")
    best = sorted(hit, key=rank_key)
    return best[0]


# -- build verdicts ------------------------------------------------------------------------
def _verdict_dir() -> str:
    base = os.environ.get("DEFOCUS_CL_CACHE_DIR") or os.environ.get("XDG_CACHE_HOME") or \
        os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "defocus_cl", "build-verdicts")


def _verdict_key(info: DeviceInfo, source: str, options) -> str:
    import pyopencl
    h = hashlib.sha256()
    for part in (VERDICT_FORMAT, info.key, pyopencl.VERSION_TEXT, " ".join(options), source):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()[:32]


def check_enabled() -> bool:
    return os.environ.get(CHECK_ENV, "1").strip().lower() not in ("0", "no", "off", "false")


def build_verdict(info: DeviceInfo, source: str, options, filename: str = "<source>"):
    """``None`` when ``source`` with ``options`` builds and its kernels compile on ``info``
    (asked of a spawned child the first time, then read from the verdict cache), else the
    reason: the build log, or how the child died."""
    return build_verdicts(info, [(filename, source, tuple(options))])[0]


def build_verdicts(info: DeviceInfo, programs) -> list:
    """:func:`build_verdict` of each ``(filename, source, options)``: the ones not cached are
    asked of one child together (one that kills the child is named, and the rest asked again)."""
    programs = [(f, src, tuple(o)) for f, src, o in programs]
    paths = [os.path.join(_verdict_dir(), _verdict_key(info, src, o) + ".json") for _, src, o in programs]
    out = [None] * len(programs)
    todo = []
    for i, path in enumerate(paths):
        try:
            with open(path) as fh:
                out[i] = json.load(fh)["reason"]
        except (OSError, ValueError, KeyError):
            todo.append(i)
    while todo:
        got, died = _ask_child(info, [programs[i] for i in todo])
        for j, reason in enumerate(got):
            i = todo[j]
            if reason is not None and reason.startswith(_UNUSABLE):
                out[i] = None  # the child could not run at all (not the program's fault): build here
                continue
            out[i] = reason
            _keep(paths[i], info, programs[i], reason)
        if died is not None:  # the program after the last verdict killed the child
            i = todo[len(got)]
            out[i] = died.replace("{file}", programs[i][0])
            _keep(paths[i], info, programs[i], out[i])
            todo = todo[len(got) + 1:]
        else:
            todo = todo[len(got):] if len(got) < len(todo) else []
    return out


_UNUSABLE = "defocus_cl-check-unusable:"
#: how a verdict starts when the compiler itself rejected the program (a plain build error, safe
#: to repeat in-process for pyopencl's own error; anything else is not repeated here)
BUILD_ERROR = "build error: "


def _keep(path, info, program, reason):
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), suffix=".tmp")
        with os.fdopen(fd, "w") as fh:
            json.dump({"device": info.key, "file": program[0], "options": list(program[2]), "reason": reason}, fh)
        os.replace(tmp, path)
    except OSError:
        pass  # an unwritable cache only costs the next process another child


#: the running check processes, one per device and environment: (process, stderr file)
_checkers: dict = {}


def _checker_key(info, env):
    return (info.key, hashlib.sha256(repr(sorted(env.items())).encode()).hexdigest())


def _start_checker(info, env):
    err = tempfile.TemporaryFile(mode="w+")
    proc = subprocess.Popen([sys.executable, "-m", "defocus_cl.backends.cl_devices"], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=err, text=True, bufsize=1, env=env)
    proc.stdin.write(json.dumps({"platform": info.platform_index, "device": info.device_index,
                                 "name": info.name}) + "\n")
    proc.stdin.flush()
    return proc, err


def _read_line(proc, timeout):
    """One line from the check process, ``""`` when it died, ``None`` on a time-out."""
    import select
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    if not ready:
        return None
    return proc.stdout.readline()


def _death(proc, err, killed=False):
    """Why the check process ended (``{file}``: the program it was building), and whether it was
    the compiler (else the check's own Python failed: no verdict)."""
    try:
        rc = proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        rc = proc.wait()
    err.seek(0)
    tail = err.read().strip()[-4000:]
    err.close()
    if killed:
        return f"building {{file}} took more than {CHECK_TIMEOUT:.0f} s in the check process", True
    if rc < 0:
        import signal
        try:
            sig = signal.Signals(-rc).name
        except ValueError:
            sig = f"signal {-rc}"
        return f"the compiler killed the check process ({sig}) building {{file}}:\n{tail}", True
    if "Traceback (most recent call last)" in tail:
        return f"{_UNUSABLE} {tail}", False
    return f"the check process exited {rc} building {{file}}:\n{tail}", True


def _ask_child(info, programs):
    """``(verdicts, died)``: one verdict per program the check process finished, in order, and
    ``None`` or why it died on the next one (with ``{file}`` for its name).  The process stays
    up for the next programs of this device (one start per device and process, not per
    program); one that died is started again for the next."""
    env = dict(os.environ)
    env.pop("PYOPENCL_CTX", None)
    key = _checker_key(info, env)
    verdicts = []
    for f, src, o in programs:
        entry = _checkers.get(key)
        if entry is None:
            try:
                entry = _checkers[key] = _start_checker(info, env)
            except OSError as exc:
                return verdicts + [f"{_UNUSABLE} {exc}"] * (len(programs) - len(verdicts)), None
            line = _read_line(entry[0], CHECK_TIMEOUT)
            v = _parse(line)
            if v is None or v.get("unusable"):  # no context there: not the programs' fault
                _checkers.pop(key, None)
                reason = v["reason"] if v else _death(entry[0], entry[1], killed=line is None)[0]
                if line is None:
                    entry[0].kill()
                return verdicts + [f"{_UNUSABLE} {reason}"] * (len(programs) - len(verdicts)), None
        proc, err = entry
        try:
            proc.stdin.write(json.dumps({"file": f, "source": src, "options": list(o)}) + "\n")
            proc.stdin.flush()
        except OSError:
            pass  # it died: the read below says how
        line = _read_line(proc, CHECK_TIMEOUT)
        v = _parse(line)
        if v is None:
            _checkers.pop(key, None)
            if line is None:
                proc.kill()
            died, compiler = _death(proc, err, killed=line is None)
            if not compiler:
                return verdicts + [died] * (len(programs) - len(verdicts)), None
            return verdicts, died
        verdicts.append(v.get("reason"))
    return verdicts, None


def _parse(line):
    if not line:
        return None
    try:
        return json.loads(line)
    except ValueError:
        return None


def _close_checkers():
    for proc, err in list(_checkers.values()):
        try:
            proc.stdin.close()
            proc.wait(timeout=5)
        except Exception:  # noqa: BLE001 - at exit: nothing more to do
            proc.kill()
        err.close()
    _checkers.clear()


import atexit  # noqa: E402 - beside what it closes
atexit.register(_close_checkers)


def program_kernels(cl, prg) -> list:
    """The kernel names a built program holds (none when the compiler failed silently).  The
    count is asked first: Intel's runtime answers the names of an empty program with an error."""
    try:
        if int(prg.get_info(cl.program_info.NUM_KERNELS)) == 0:
            return []
        return [n for n in prg.get_info(cl.program_info.KERNEL_NAMES).split(";") if n]
    except cl.Error:
        return []


def _dummy_args(cl, ctx, kernel):
    """One argument per kernel parameter: a small zeroed buffer for a pointer, 1 for a number."""
    import numpy as np
    aq = cl.kernel_arg_address_qualifier
    scalars = {"float": np.float32, "double": np.float64, "int": np.int32, "uint": np.uint32,
               "long": np.int64, "ulong": np.uint64, "short": np.int16, "ushort": np.uint16,
               "char": np.int8, "uchar": np.uint8, "size_t": np.uint64}
    args = []
    for i in range(kernel.num_args):
        qual = kernel.get_arg_info(i, cl.kernel_arg_info.ADDRESS_QUALIFIER)
        tname = kernel.get_arg_info(i, cl.kernel_arg_info.TYPE_NAME)
        if qual == aq.LOCAL:
            args.append(cl.LocalMemory(1024))
        elif qual in (aq.GLOBAL, aq.CONSTANT) or "*" in tname:
            args.append(cl.Buffer(ctx, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR,
                                  hostbuf=np.zeros(4096, np.uint8)))
        else:  # "int", "float4", "const uint"...: 1 in every lane
            m = re.fullmatch(r"(?:const\s+)?([a-z_]+?)(\d*)", tname.strip())
            dtype = scalars.get(m.group(1), np.int32) if m else np.int32
            width = int(m.group(2)) if m and m.group(2) else 1
            args.append(np.ones(width, dtype) if width > 1 else dtype(1))
    return args


def _child_main():
    """The check process: open the device named on the first line, then for each program line
    build it, launch each of its kernels once and answer one verdict line."""
    req = json.loads(sys.stdin.readline())
    try:
        import pyopencl as cl
        d = cl.get_platforms()[req["platform"]].get_devices()[req["device"]]
        if d.name.strip() != req["name"]:
            raise LookupError(f"device {req['platform']}:{req['device']} is {d.name.strip()!r}")
        ctx = cl.Context([d])
        q = cl.CommandQueue(ctx)
    except Exception as exc:  # noqa: BLE001 - the child reports, the parent decides
        print(json.dumps({"unusable": True, "reason": f"{type(exc).__name__}: {exc}"}), flush=True)
        return
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        prog = json.loads(line)
        if os.environ.get("DEFOCUS_CL_CHECK_SELFTEST") == "abort":  # tests: a compiler that aborts
            os.abort()
        print(json.dumps({"reason": _check(cl, ctx, q, prog)}), flush=True)


def _check(cl, ctx, q, prog):
    """None, or why ``prog`` does not build or launch."""
    def build(extra):
        # not from pyopencl's binary cache: Intel's runtime drops the argument info there
        return cl.Program(ctx, prog["source"]).build(options=prog["options"] + extra, cache_dir=False)
    try:
        # the options as the parent gives them, so that PoCL's kernel cache serves the parent
        prg = build([])
    except Exception as exc:  # noqa: BLE001
        return BUILD_ERROR + f"{type(exc).__name__}: {exc}"
    try:
        names = program_kernels(cl, prg)
        if not names:
            raise RuntimeError("the program built but holds no kernels")
        for n in names:
            k = cl.Kernel(prg, n)
            try:
                args = _dummy_args(cl, ctx, k)
            except cl.Error:  # no argument info without -cl-kernel-arg-info here
                k = cl.Kernel(build(["-cl-kernel-arg-info"]), n)
                args = _dummy_args(cl, ctx, k)
            k(q, (1,), (1,), *args)
        q.finish()
    except Exception as exc:  # noqa: BLE001
        return f"{type(exc).__name__}: {exc}"
    return None


if __name__ == "__main__":
    _child_main()
