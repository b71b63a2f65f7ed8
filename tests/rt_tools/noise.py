"""Live tests on a machine that does not keep time: run once more, and say so.

A test marked ``live`` measures real-time behaviour against JACK's dummy driver
(callback counts, xruns beside jack_simple_client, latencies, sample-exact
recordings). On a shared VM the driver itself sometimes wakes late for seconds on
end (steal time): CI once logged 149 late wake-ups of the driver in 20 s where a
quiet run logs 2-4. No client, JACK's own C example included, keeps time then. A
milder spell does it too: in a clean-clone CI of 2026-12-17 the driver woke late 17
times during the 20 s jalv test and jack_simple_client missed 20 periods.

The driver's late wake-ups ("JackTimedDriver::Process XRun" in the server's log)
happen before any client runs, so they measure the machine, not the engine. When
a live test fails while the driver woke late more than NOISY_PER_S times a second,
it runs once more, and the second run decides; the terminal summary lists every
such rerun with both counts. A test that fails on a quiet machine fails at once,
and an engine that is wrong fails twice: nothing here turns a failure into a pass
or a skip.
"""

from __future__ import annotations

import time

import pytest
from _pytest.runner import runtestprotocol

from .jackd import JackServer, _external_log

# The driver's late wake-ups per second above which a failure may be the machine's:
# a quiet run has about 0.1-0.2 (2-4 in 20 s), so 0.5 is 2.5x the quiet maximum.
NOISY_PER_S = 0.5

_reruns: list[str] = []


def _driver_late(server: JackServer, mark: int) -> int | None:
    counts = server.xruns_since(mark)
    return None if counts is None else counts.get("<driver>", 0)


def _noisy_failure(reports, late: int | None, seconds: float) -> bool:
    failed = any(r.failed for r in reports)
    return failed and late is not None and late > NOISY_PER_S * max(seconds, 1.0)


def pytest_runtest_protocol(item, nextitem):
    """Run a live test; once more when it failed on a machine measurably late."""
    if item.get_closest_marker("live") is None:
        return None
    server = JackServer(log_path=_external_log())
    item.ihook.pytest_runtest_logstart(nodeid=item.nodeid, location=item.location)
    mark, t0 = server.log_mark(), time.monotonic()
    reports = runtestprotocol(item, nextitem=nextitem, log=False)
    seconds = time.monotonic() - t0
    late = _driver_late(server, mark)
    if _noisy_failure(reports, late, seconds):
        line = (f"{item.nodeid}: failed while JACK's driver woke late {late} times in "
                f"{seconds:.0f} s (over {NOISY_PER_S:g}/s): ran once more")
        item._initrequest()             # fresh fixtures; what was torn down is set up again
        mark, t0 = server.log_mark(), time.monotonic()
        reports = runtestprotocol(item, nextitem=nextitem, log=False)
        late2 = _driver_late(server, mark)
        outcome = "failed" if any(r.failed for r in reports) else "passed"
        _reruns.append(f"{line}; the second run {outcome} ({late2} late wake-ups in "
                       f"{time.monotonic() - t0:.0f} s)")
    for report in reports:
        item.ihook.pytest_runtest_logreport(report=report)
    item.ihook.pytest_runtest_logfinish(nodeid=item.nodeid, location=item.location)
    return True


def pytest_terminal_summary(terminalreporter):
    if _reruns:
        terminalreporter.section("live tests run once more (the machine was late)")
        for line in _reruns:
            terminalreporter.write_line(line)
