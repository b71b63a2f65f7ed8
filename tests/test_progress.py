"""The progress bar on a terminal: the time left from the work's own rate, and the end
drawn once however often the caller reports it (a MIDI render's ring-out reports the
song's end after every block)."""

from __future__ import annotations

import io
import re

from undertone.cli import progress as PB


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def _bar(monkeypatch, clock):
    monkeypatch.setattr(PB.time, "monotonic", lambda: clock[0])
    term = _Terminal()
    return PB.ProgressBar("rendering", stream=term), term


def test_the_time_left_is_the_works_own_rate_not_the_wait_before_it(monkeypatch):
    clock = [100.0]
    bar, term = _bar(monkeypatch, clock)
    clock[0] = 106.6                     # a first start's compile, before any work
    bar.update(2, 1000)
    clock[0] = 106.8
    bar.update(32, 1000)                 # 30 units in 0.2 s: 968 left take 6.45 s
    last = term.getvalue().split("\r")[-1]
    elapsed, left = map(float, re.search(r"([\d.]+) s, +([\d.]+) s left", last).groups())
    assert elapsed == 6.8 and abs(left - 6.45) < 0.05, last
    assert "... s left" in term.getvalue().split("\r")[1]   # no rate yet at the first


def test_the_end_is_drawn_once_however_often_it_is_reported(monkeypatch):
    clock = [0.0]
    bar, term = _bar(monkeypatch, clock)
    for i in range(1, 11):
        clock[0] = 0.2 * i
        bar.update(100 * i, 1000)        # reaches the end at the 10th call
    drawn = term.getvalue().count("\r")
    for _ in range(500):                 # the ring-out: the end again, block after block
        clock[0] += 0.0001               # 500 reports within 0.05 s
        bar.update(1000, 1000)
    assert drawn == 10 and term.getvalue().count("\r") == 10
    clock[0] += 0.2
    bar.update(1000, 1000)               # later, the clock still moves at 10 redraws a second
    assert term.getvalue().count("\r") == 11
    bar.close()
    assert term.getvalue().endswith("\n")
