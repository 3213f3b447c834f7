"""Ctrl-C (and, in the command line, SIGTERM) that stops the work instead of vanishing.

Python runs a signal's handler at the next bytecode the main thread executes.  During an
OpenCL render that is often a finalizer -- the backend recycles a freed device buffer from a
``weakref.finalize`` callback -- and an exception raised inside a finalizer is printed as
"Exception ignored in ..." and dropped: the render went on, wrote its file and exited 0.

:func:`guard` installs, for the work it wraps, a handler that records the signal and raises
only where the exception can propagate: inside a finalizer it raises nothing and asks again
10 ms later (a timer thread re-delivers the signal).  :func:`check`, called at safe points
(between passes, before an output is renamed into place), raises a recorded signal that was
swallowed anyway.  The handler is installed only in the main thread and only over Python's
default handlers, so a program's own handlers are left alone.
"""
from __future__ import annotations

import _thread
import contextlib
import signal
import threading
import weakref

from .errors import Terminated

__all__ = ["guard", "check", "pending"]

#: the signal recorded and not yet delivered as an exception (None: none)
_state = {"pending": None}
#: finalizer frames: an exception raised in them is swallowed
_FINALIZER_CODES = frozenset({weakref.finalize.__call__.__code__})
_RETRY_S = 0.01


def pending():
    """The signal number recorded by :func:`guard`'s handler and not yet handled, or None."""
    return _state["pending"]


def _exception(signum):
    if signum == signal.SIGINT:
        return KeyboardInterrupt()
    return Terminated(signum)


def _in_finalizer(frame) -> bool:
    while frame is not None:
        code = frame.f_code
        if code in _FINALIZER_CODES or code.co_name == "__del__":
            return True
        frame = frame.f_back
    return False


def _redeliver(signum):
    if _state["pending"] == signum:
        _thread.interrupt_main(signum)  # runs the handler again at the main thread's next bytecode


def _handler(signum, frame):
    _state["pending"] = signum
    if _in_finalizer(frame):
        t = threading.Timer(_RETRY_S, _redeliver, (signum,))
        t.daemon = True
        t.start()
        return
    raise _exception(signum)


def check():
    """Raise the signal :func:`guard` recorded if its exception was swallowed (main thread
    only; elsewhere and with nothing recorded this does nothing)."""
    signum = _state["pending"]
    if signum is not None and threading.current_thread() is threading.main_thread():
        raise _exception(signum)


def _default(signum):
    return signal.default_int_handler if signum == signal.SIGINT else signal.SIG_DFL


@contextlib.contextmanager
def guard(signals=(signal.SIGINT,)):
    """Run the enclosed work with :mod:`this module <defocus_cl._interrupt>`'s handler for
    ``signals`` where they have Python's default handler (in the main thread); on leaving,
    a signal recorded but swallowed is raised, and the handlers are put back."""
    installed = []
    if threading.current_thread() is threading.main_thread():
        for signum in signals:
            if signal.getsignal(signum) is _default(signum):
                signal.signal(signum, _handler)
                installed.append(signum)
    if not installed:  # another guard (or the program) handles these signals
        yield
        return
    try:
        yield
        check()  # a signal swallowed after the last safe point
    finally:
        for signum in installed:
            signal.signal(signum, _default(signum))
        _state["pending"] = None
