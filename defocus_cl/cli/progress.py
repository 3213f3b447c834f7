"""Progress on stderr: :class:`WorkBar`, the bar of a command's renders (the API's
``progress(done, total, what)`` callback), and :class:`Progress`, the frame bar of ``sweep``.

``--progress`` / ``--no-progress`` and :data:`PROGRESS_ENV` say whether a bar is drawn where
stderr is not a terminal.
"""
from __future__ import annotations

import sys
import time

__all__ = ["Progress", "WorkBar", "PROGRESS_ENV"]


class Progress:
    """A plain-text progress bar of ``total`` frames on stderr (redrawn in place on a
    terminal, a line per update elsewhere), with the rate and time left of rendered frames."""

    def __init__(self, total, stream=None, width=24):
        self.total, self.width = total, width
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self.rendered = 0
        self._len = 0

    def update(self, done, note="", rendered=False):
        self.rendered += bool(rendered)
        k = int(round(self.width * done / max(self.total, 1)))
        bar = "#" * k + "-" * (self.width - k)
        elapsed = time.perf_counter() - self.t0
        rate = f"  {elapsed / self.rendered:.2f} s/frame" if self.rendered else ""
        left = self.total - done
        eta = f"  ETA {elapsed / self.rendered * left:.0f} s" if self.rendered and left else ""
        line = f"sweep [{bar}] {done}/{self.total}  {note}{rate}{eta}"
        if self.tty:
            self.stream.write("\r" + line.ljust(self._len))
            self._len = len(line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self):
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


#: ``DEFOCUS_CL_PROGRESS=1`` forces the work bar where stderr is not a terminal (one final
#: line), ``=0`` turns it off; ``--progress`` / ``--no-progress`` say the same per command
PROGRESS_ENV = "DEFOCUS_CL_PROGRESS"


class WorkBar:
    """The progress of a command's renders on stderr; the bar itself is the API's
    ``progress(done, total, what)`` callback (:func:`defocus_cl.render`).

    On a terminal it appears once the work has run ``delay`` seconds (quick work prints
    nothing), is redrawn in place, and its elapsed time is refreshed while one long step
    runs.  Anywhere else (a log file, a pipe) it draws nothing; forced (``force=True``), it
    writes one final line.  ``force=False`` turns it off."""

    def __init__(self, label, *, stream=None, force=None, delay=1.0, width=24):
        import threading
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.label, self.width, self.delay = label, width, delay
        self.enabled = self.tty if force is None else bool(force)
        self.t0 = time.perf_counter()
        self.frac, self.count, self.what = 0.0, "", ""
        self.shown = False
        self._len, self._drawn = 0, 0.0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._ticker = None
        if self.enabled and self.tty:
            self._ticker = threading.Thread(target=self._tick, name="defocus-cl progress", daemon=True)
            self._ticker.start()

    def __call__(self, done, total, what=""):
        self._set(done / total if total else 0.0, f"{done}/{total} steps", what)

    def part(self, i, n, what):
        """The callback for part ``i`` (from 0) of ``n`` renders (``compare``: one per model)."""
        def progress(done, total, _what=""):
            self._set((i + (done / total if total else 0.0)) / n, f"{i + 1}/{n} renders", what)
        progress(0, 1)
        return progress

    def note(self, what):
        """Say what runs now (a step that reports no progress of its own)."""
        self._set(self.frac, self.count, what)

    def _set(self, frac, count, what):
        with self._lock:
            self.frac, self.count, self.what = min(max(frac, 0.0), 1.0), count, what
        self._draw()

    def line(self):
        k = int(round(self.width * self.frac))
        parts = [f"{self.label} [{'#' * k}{'-' * (self.width - k)}]", self.count, self.what,
                 f"{time.perf_counter() - self.t0:.1f} s"]
        return "  ".join(p for p in parts if p)

    def _draw(self, final=False):
        if not (self.enabled and self.tty):
            return
        now = time.perf_counter()
        if not final and (now - self.t0 < self.delay or now - self._drawn < 0.1):
            return  # quick work shows nothing; a redraw at most every 0.1 s
        with self._lock:
            self._drawn = now
            line = self.line()
            self.stream.write("\r" + line.ljust(self._len))
            self._len = len(line)
            self.shown = True
            self.stream.flush()

    def _tick(self):
        while not self._stop.wait(0.25):
            self._draw()

    def close(self):
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join()
        if not self.enabled:
            return
        if self.tty:
            if self.shown:
                self._draw(final=True)
                self.stream.write("\n")
        else:
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
