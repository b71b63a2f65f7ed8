"""How long ``undertone play`` takes from its launch until JACK runs its callback.

:func:`play_start_s` launches ``undertone play --driver jack`` in a fresh interpreter
against a private JACK server (dummy driver, 48 kHz, 128 frames; started here and
stopped at the end, so no other client shares it) and times the launch to the
"playing" line, which play prints once its client is active: JACK's first period
follows within one period (2.7 ms). The run's ``--stats`` say which back ends ran
the callback and the engine block (``callback_backend``, ``engine_backend``).

[main-thread] needs ``jackd`` and ``jack_wait`` (Debian: jackd2). No numba here.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time

from . import private_jack

PLAY_TIMEOUT_S = 120
PLAY_SCRIPT = """
import sys
from undertone.cli.main import main
sys.exit(main(["play", "--driver", "jack", "--client-name", "ut_play_start",
               "--duration", "0.3", "--stats", sys.argv[1]]))
"""


def _one_start(env: dict, stats_path: str) -> tuple[float, dict]:
    t0 = time.perf_counter()
    play = subprocess.Popen([sys.executable, "-c", PLAY_SCRIPT, stats_path], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # a play that hangs before its "playing" line is killed, so readline returns
    guard = threading.Timer(PLAY_TIMEOUT_S, play.kill)
    guard.start()
    try:
        first = play.stdout.readline()
        elapsed = time.perf_counter() - t0
        _, err = play.communicate(timeout=PLAY_TIMEOUT_S)
    finally:
        guard.cancel()
        if play.poll() is None:
            play.kill()
            play.wait()
    if not first.startswith("playing") or play.returncode != 0:
        raise RuntimeError(f"undertone play did not start: {first.strip()} "
                           f"{err.strip()[-200:]}")
    with open(stats_path) as f:
        return elapsed, json.load(f)


def play_start_s(*, repeats: int = 5, aot: bool = True) -> dict:
    """Seconds from launching ``undertone play`` to its client running, median of
    ``repeats`` (after one launch that fills whatever cache it needs). ``aot``: with
    the engine library (``undertone build-engine``; built first if missing, see
    ``built_now`` and ``build_s``); without, ``UNDERTONE_AOT=0`` (numba's cache)."""
    report = {}
    if aot:
        from ..adapters import engine_lib
        from ..runtime import aot as library

        report["built_now"] = not library.built()
        t0 = time.perf_counter()
        engine_lib.build()
        report["build_s"] = time.perf_counter() - t0
    env = private_jack.server_env(f"undertone-play-start-{os.getpid()}")
    env.pop("UNDERTONE_AOT", None)
    if not aot:
        env["UNDERTONE_AOT"] = "0"
    times, backends = [], set()
    with tempfile.TemporaryDirectory(prefix="undertone-play-start-") as tmp:
        server = private_jack.start(env, os.path.join(tmp, "jackd.log"))
        try:
            for k in range(repeats + 1):
                elapsed, stats = _one_start(env, os.path.join(tmp, f"stats-{k}.json"))
                if k:                   # the first launch may have filled a cache
                    times.append(elapsed)
                backends.add(f"{stats['callback_backend']}/{stats['engine_backend']}")
        finally:
            private_jack.stop(server)
    report.update(seconds=statistics.median(times), min=min(times), max=max(times),
                  repeats=repeats, aot=aot, backend=",".join(sorted(backends)))
    return report
