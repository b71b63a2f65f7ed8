"""Progress on stderr for long work (a bar; a notice when the kernels compile); silent when
disabled or not a terminal."""

from __future__ import annotations

import os
import sys
import time

COMPILE_NOTICE = ("compiling the kernels for this CPU, which takes seconds; later starts load "
                  "them from numba's cache")


class ProgressBar:
    """``update(done, total)`` redraws at most 10 times a second; ``close()`` ends the line.

    On a terminal it redraws in place; elsewhere (logs, CI) it prints a line
    at every 25 % so long jobs still show they are alive.
    """

    def __init__(self, label: str, *, enabled: bool = True, stream=None):
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.start = time.monotonic()
        self.last = 0.0
        self.last_quarter = -1
        self.drawn = False
        self.shown = -1             # the last count drawn
        self.first = None           # (time, count) of the first update: the work's own start

    def update(self, done: int, total: int) -> None:
        if not self.enabled or total <= 0:
            return
        now = time.monotonic()
        frac = done / total
        if self.first is None:
            self.first = (now, done)
        if self.tty:
            # at most 10 redraws a second, but the end at once (and only once)
            if now - self.last < 0.1 and not (done >= total > self.shown):
                return
            self.last = now
            self.shown = done
            width = 30
            filled = int(width * min(frac, 1.0))
            elapsed = now - self.start
            # the rate since the first update: the time before it (a first start's
            # compile) is no measure of the work left
            t0, d0 = self.first
            left = (f"{(now - t0) / (done - d0) * max(total - done, 0):5.1f} s left"
                    if done > d0 else "  ... s left")
            self.stream.write(f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] "
                              f"{100 * frac:5.1f}%  {elapsed:5.1f} s, {left}")
            self.stream.flush()
            self.drawn = True
        else:
            quarter = int(frac * 4)
            if quarter > self.last_quarter:
                self.last_quarter = quarter
                self.stream.write(f"{self.label}: {100 * frac:.0f}%\n")
                self.stream.flush()

    def close(self) -> None:
        if self.drawn:
            self.stream.write("\n")
            self.stream.flush()
            self.drawn = False


_ANNOUNCING = False          # one notice per process, however often main() runs


def announce_compiles(stream=None) -> None:
    """Say once, on a terminal, when this process starts compiling the kernels (a cache
    miss: a machine's first start, a new numba or a changed kernel), so the seconds
    that follow are not a silent hang. Silent in pipes and logs, like the bar's
    redraws, and in the compile helpers forked from this process."""
    global _ANNOUNCING
    stream = stream or sys.stderr
    if _ANNOUNCING or not bool(getattr(stream, "isatty", lambda: False)()):
        return
    _ANNOUNCING = True
    from ..engine.kernels import compile_notice

    pid = os.getpid()
    said = []

    def say(_name: str) -> None:
        if said or os.getpid() != pid:
            return
        said.append(True)
        try:
            stream.write(f"undertone: {COMPILE_NOTICE}\n")
            stream.flush()
        except (OSError, ValueError):   # a closed terminal must not fail the compile
            pass

    compile_notice.on_compile(say)
