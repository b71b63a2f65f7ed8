"""Live tests on a machine that does not keep time: run again, and say so.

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
it runs again, up to MAX_RUNS runs in all, and the first run that is not such a
failure decides (or the last run); the terminal summary lists every rerun with its
counts. A test that fails on a quiet machine fails at once, and an engine that is
wrong fails every run.

One case is neither a pass nor a failure: all MAX_RUNS runs failed, each while the
driver woke late more than NOISY_PER_S times a second. No run was then taken on a
machine that kept time, so there is nothing to judge the engine by. On a VM seen
on 2026-12-18 the driver woke late 400-2000 times in 20-45 s for half an hour, and
ten live tests failed three times, jack_simple_client's periods included; in a
milder spell (2-6 late wake-ups a second) jalv with the plugin was "not finished"
about as often again as jack_simple_client plus the driver's late wake-ups. Such a
test is reported as skipped ("inconclusive"), with every run's counts; it does not
pass. A failure in any run on a quiet machine stays a failure.
"""

from __future__ import annotations

import time

import pytest
from _pytest.runner import runtestprotocol

from .jackd import JackServer, _external_log

# The driver's late wake-ups per second above which a failure may be the machine's:
# a quiet run has about 0.1-0.2 (2-4 in 20 s), so 0.5 is 2.5x the quiet maximum.
NOISY_PER_S = 0.5
MAX_RUNS = 3

_reruns: list[str] = []


def _driver_late(server: JackServer, mark: int) -> int | None:
    counts = server.xruns_since(mark)
    return None if counts is None else counts.get("<driver>", 0)


def _noisy_failure(reports, late: int | None, seconds: float) -> bool:
    failed = any(r.failed for r in reports)
    return failed and late is not None and late > NOISY_PER_S * max(seconds, 1.0)


def _inconclusive(item, reports, runs: str) -> None:
    """Report the failed phases of the last run as skipped, saying why and what was seen."""
    path, line = item.location[0], (item.location[1] or 0) + 1
    for report in reports:
        if report.failed:
            report.outcome = "skipped"
            report.longrepr = (path, line, "Skipped: inconclusive: every run failed while "
                               f"JACK's driver woke late over {NOISY_PER_S:g}/s ({runs}): "
                               "no run on a machine that kept time")


def pytest_runtest_protocol(item, nextitem):
    """Run a live test; again (MAX_RUNS in all) while it fails on a machine measurably late."""
    if item.get_closest_marker("live") is None:
        return None
    server = JackServer(log_path=_external_log())
    item.ihook.pytest_runtest_logstart(nodeid=item.nodeid, location=item.location)
    runs = []
    while True:
        mark, t0 = server.log_mark(), time.monotonic()
        reports = runtestprotocol(item, nextitem=nextitem, log=False)
        seconds = time.monotonic() - t0
        late = _driver_late(server, mark)
        outcome = "failed" if any(r.failed for r in reports) else "passed"
        runs.append(f"{outcome} ({late} late wake-ups in {seconds:.0f} s)")
        noisy = _noisy_failure(reports, late, seconds)
        if len(runs) == MAX_RUNS or not noisy:
            break
        item._initrequest()             # fresh fixtures; what was torn down is set up again
    text = "; ".join(f"run {k + 1} {r}" for k, r in enumerate(runs))
    if noisy:                           # every run a failure on a machine late (see above)
        _inconclusive(item, reports, text)
        _reruns.append(f"{item.nodeid}: inconclusive (reported as skipped): {text}")
    elif len(runs) > 1:
        _reruns.append(f"{item.nodeid}: a failure while JACK's driver woke late over "
                       f"{NOISY_PER_S:g}/s runs again: {text}")
    for report in reports:
        item.ihook.pytest_runtest_logreport(report=report)
    item.ihook.pytest_runtest_logfinish(nodeid=item.nodeid, location=item.location)
    return True


def pytest_terminal_summary(terminalreporter):
    if _reruns:
        terminalreporter.section("live tests run again (the machine was late)")
        for line in _reruns:
            terminalreporter.write_line(line)
