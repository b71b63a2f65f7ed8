"""A JACK server for the real-time tests: use a running one, or start the dummy driver.

``JackServer.acquire()`` returns a server object: the one already running (if
``jack_lsp`` can reach it), else ``jackd -R -d dummy -r 48000 -p 128`` started here
with its output in a log file, and stopped by its pid in ``release()``.

The server's log is where JACK says which client was late ("JackEngine::XRun:
client = NAME was not finished"): the xrun callback a client registers is told of
every xrun in the graph, whoever caused it, so per-client counts come from the
log. For a server started here the log is ours; for one already running we read
its stderr when it goes to a regular file (``/proc/PID/fd/2``), else per-client
counts are unavailable (``log_path`` is None).

Every JACK tool runs with JACK_NO_START_SERVER=1, so no client starts a server
behind our back.
"""

from __future__ import annotations

import collections
import os
import re
import shutil
import signal
import subprocess
import tempfile
import time

SAMPLE_RATE = 48000
PERIOD = 128
JACKD_ARGS = ("-d", "dummy", "-r", str(SAMPLE_RATE), "-p", str(PERIOD))
START_TIMEOUT_S = 10.0

_NOT_FINISHED = re.compile(r"client = (.+?) was not finished")
_DRIVER_XRUN = re.compile(r"JackTimedDriver::Process XRun|JackAudioDriver::ProcessGraph.*error")


def jack_env() -> dict:
    env = dict(os.environ)
    env["JACK_NO_START_SERVER"] = "1"
    return env


def server_running(timeout_s: float = 5.0) -> bool:
    if shutil.which("jack_lsp") is None:
        return False
    try:
        r = subprocess.run(["jack_lsp"], env=jack_env(), capture_output=True, text=True,
                           timeout=timeout_s)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0


def _server_name() -> str:
    return os.environ.get("JACK_DEFAULT_SERVER", "default")


def _external_log() -> str | None:
    """stderr of the running jackd of our server name, if it is a regular file."""
    want = _server_name()
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                argv = [a.decode(errors="replace") for a in f.read().split(b"\0") if a]
        except OSError:
            continue
        if not argv or os.path.basename(argv[0]) not in ("jackd", "jackdmp"):
            continue
        name = "default"
        for i, a in enumerate(argv[:-1]):
            if a in ("-n", "--name"):
                name = argv[i + 1]
        if name != want:
            continue
        try:
            target = os.readlink(f"/proc/{pid}/fd/2")
        except OSError:
            return None
        return target if os.path.isfile(target) else None
    return None


class JackServer:
    """A reachable JACK server; ``started_here`` tells whether release() stops it."""

    def __init__(self, proc=None, log_path=None, workdir=None):
        self.proc = proc
        self.log_path = log_path
        self._workdir = workdir

    @property
    def started_here(self) -> bool:
        return self.proc is not None

    @classmethod
    def acquire(cls) -> "JackServer":
        """A running server, or one started now; raises RuntimeError saying why not."""
        if server_running():
            return cls(log_path=_external_log())
        jackd = shutil.which("jackd")
        if jackd is None:
            raise RuntimeError("jackd is not installed (Debian: apt-get install jackd2)")
        workdir = tempfile.mkdtemp(prefix="undertone-jackd-")
        log_path = os.path.join(workdir, "jackd.log")
        errors = []
        # -R (real-time scheduling) as the brief measured; without it if the system refuses.
        name = os.environ.get("JACK_DEFAULT_SERVER")
        named = ("-n", name) if name and name != "default" else ()
        for extra in (named + ("-R",), named):
            log = open(log_path, "ab")
            proc = subprocess.Popen([jackd, *extra, *JACKD_ARGS], stdout=log,
                                    stderr=subprocess.STDOUT, env=jack_env(),
                                    start_new_session=True)
            log.close()
            deadline = time.monotonic() + START_TIMEOUT_S
            while time.monotonic() < deadline:
                if proc.poll() is not None:
                    break
                if server_running(timeout_s=2.0):
                    return cls(proc, log_path, workdir)
                time.sleep(0.2)
            stop_process(proc)
            with open(log_path, errors="replace") as f:
                tail = f.read()[-400:].strip().replace("\n", " | ")
            errors.append(f"jackd {' '.join(extra + JACKD_ARGS)}: {tail or 'no output'}")
        raise RuntimeError("cannot start jackd: " + "; ".join(errors))

    def release(self) -> None:
        if self.proc is not None:
            stop_process(self.proc)
            self.proc = None

    # --- xruns by client, from the log -------------------------------------------------------
    def log_mark(self) -> int:
        """A position in the log (bytes), for counting what happens after it."""
        if not self.log_path:
            return 0
        try:
            return os.path.getsize(self.log_path)
        except OSError:
            return 0

    def xruns_since(self, mark: int) -> collections.Counter | None:
        """Counter: client name -> "was not finished" lines; key "<driver>" for the
        driver's own late wake-ups. None when the log is not readable."""
        if not self.log_path:
            return None
        with open(self.log_path, "rb") as f:
            f.seek(mark)
            text = f.read().decode(errors="replace")
        counts = collections.Counter()
        for line in text.splitlines():
            m = _NOT_FINISHED.search(line)
            if m:
                counts[m.group(1)] += 1
            elif _DRIVER_XRUN.search(line) and "XRun" in line:
                counts["<driver>"] += 1
        return counts


def stop_process(proc: subprocess.Popen) -> None:
    """Stop a process we started, by its pid: SIGTERM, then SIGKILL."""
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)


class ServerClock:
    """The server's own cycle count, read by a JACK client of the test (never activated).

    ``jack_last_frame_time`` is the frame counter at the start of the current cycle;
    JACK adds one period to it per cycle it runs, so the difference of two readings is
    the periods the server ran between them. When the dummy driver wakes late it skips
    the periods it missed (JackTimedDriver re-anchors its clock), so on a machine that
    does not keep time this count falls short of the wall time, for every client alike.
    """

    def __init__(self, name: str = "ut_server_clock"):
        import ctypes

        from undertone.engine.adapters._native import load_libjack, quiet_stderr

        self.jack = load_libjack()
        status = ctypes.c_int(0)
        with quiet_stderr():
            self.client = self.jack.jack_client_open(name.encode(), 1, ctypes.byref(status))
        if not self.client:
            raise RuntimeError(f"cannot open the JACK client {name!r} (status 0x{status.value:x})")

    def frames(self) -> int:
        return int(self.jack.jack_last_frame_time(self.client))

    def close(self) -> None:
        if self.client:
            self.jack.jack_client_close(self.client)
            self.client = None


def periods_between(frames0: int, frames1: int, period: int = PERIOD) -> float:
    """Periods the server ran from one ``ServerClock.frames`` reading to another."""
    return ((frames1 - frames0) % (1 << 32)) / period


class CReference:
    """``jack_simple_client`` (JACK's own C example client) running beside ours."""

    def __init__(self, name: str = "c_reference"):
        self.name = name
        self.proc = None

    def start(self) -> None:
        exe = shutil.which("jack_simple_client")
        if exe is None:
            raise RuntimeError("jack_simple_client is not installed (Debian: jackd2)")
        self.proc = subprocess.Popen([exe, self.name], stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL, env=jack_env(),
                                     start_new_session=True)
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            r = subprocess.run(["jack_lsp"], env=jack_env(), capture_output=True, text=True)
            if f"{self.name}:" in r.stdout:
                return
            if self.proc.poll() is not None:
                raise RuntimeError(f"jack_simple_client exited with {self.proc.returncode}")
            time.sleep(0.1)
        raise RuntimeError("jack_simple_client did not register its ports")

    def stop(self) -> None:
        if self.proc is not None:
            stop_process(self.proc)
            self.proc = None
