"""A private JACK server for a measurement: dummy driver, its own name, stopped after.

A benchmark that meets JACK starts its own server (``jackd -n NAME -R [-S] -d dummy``)
so that no other client shares its graph, and points its clients at it through the
environment (``JACK_DEFAULT_SERVER``; ``JACK_NO_START_SERVER`` so that none starts
another behind its back). [main-thread] needs ``jackd`` and ``jack_wait`` (Debian:
jackd2). No numba here.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess

SERVER_TIMEOUT_S = 10


def server_env(name: str) -> dict:
    """This process's environment with every JACK client pointed at server ``name``."""
    env = dict(os.environ)
    env["JACK_DEFAULT_SERVER"] = name
    env["JACK_NO_START_SERVER"] = "1"
    return env


def start(env: dict, log_path: str, *, sample_rate_hz: int = 48000, period_frames: int = 128,
          sync: bool = False) -> subprocess.Popen:
    """Start the server ``env`` names and wait until it answers; RuntimeError (one line,
    the log's tail) when it does not."""
    jackd, wait = shutil.which("jackd"), shutil.which("jack_wait")
    if jackd is None or wait is None:
        raise RuntimeError("needs jackd and jack_wait (Debian: apt-get install jackd2)")
    argv = [jackd, "-n", env["JACK_DEFAULT_SERVER"], "-R", *(["-S"] if sync else []),
            "-d", "dummy", "-r", str(sample_rate_hz), "-p", str(period_frames)]
    with open(log_path, "ab") as log:
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)
    try:
        r = subprocess.run([wait, "-w", "-t", str(SERVER_TIMEOUT_S)], env=env,
                           capture_output=True, text=True, timeout=SERVER_TIMEOUT_S + 5)
        # the process must be ours and alive (not an old server of that name answering)
        if r.returncode != 0 or proc.poll() is not None:
            with open(log_path, errors="replace") as f:
                tail = f.read()[-300:].strip().replace("\n", " | ")
            raise RuntimeError(f"{' '.join(argv[1:])} did not start: {tail or r.stdout.strip()}")
    except BaseException:
        stop(proc)
        raise
    return proc


def stop(proc: subprocess.Popen) -> None:
    """SIGTERM (jackd cleans up its shared memory), SIGKILL after 5 s."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
