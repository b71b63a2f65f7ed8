"""Real-time playing through PortAudio (engine/adapters/portaudio_rt.py).

Run against PortAudio's JACK host API under a JACK server: one already running if
``jack_lsp`` reaches it, else ``jackd -R -d dummy -r 48000 -p 128`` started here
(tests/rt_tools/jackd.py). Without a server, or without PortAudio or its JACK host
API, the live tests are skipped with the reason -- unless UNDERTONE_REQUIRE_JACK=1
(CI), where they fail.

What is measured (printed with ``pytest -s``):

* two 20 s streams of 8 sounding voices, 128 frames at 48 kHz, idle and with a
  busy pure-Python thread in this process: callbacks (7 500 expected), the xruns
  the server log blames on PortAudio's JACK client against JACK's C example client
  ``jack_simple_client`` run beside it in the same window (the margin of
  tests/test_realtime_jack.py), PortAudio's own underflow flags and the missed
  periods the callback saw, block times p50/p99/max;
* ``undertone play --driver portaudio``: Ctrl-C fades out and exits 0 within 1 s,
  with the output latency PortAudio reports in ``--stats``; the JACK server killed
  under it ends it with one line and exit status 2; without --driver it is
  portaudio when no JACK server answers, jack when one does.

Offline (no server): the callback's compiled code has no call into the Python C
API; one period through the C entry, called as PortAudio calls it (interleaved
buffer, time info, status flags), equals ``Engine.process`` sample for sample, and
the underflow flag and a skipped period are counted.
"""

from __future__ import annotations

import ctypes
import dataclasses
import json
import os
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np
import pytest

from undertone.engine.adapters import _native_jit as N
from undertone.engine.adapters import jack_rt as J
from undertone.engine.adapters import portaudio_rt as PR
from undertone.engine.adapters import rt_kernels as RK
from undertone.engine.errors import DeviceError
from undertone.engine.model import presets
from undertone.engine.runtime.engine import Engine
from undertone.engine.runtime.events import EventBuffer

from console import UNDERTONE
from rt_tools.jackd import (PERIOD, SAMPLE_RATE, JackServer, jack_env,
                            stop_process)
from test_realtime_jack import (VOICES, XRUN_FLOOR, check_callbacks, stream_window,
                                xrun_margin)

# every test here meets the live JACK server or its timing: see rt_tools/noise.py
pytestmark = pytest.mark.live

REQUIRE_JACK = os.environ.get("UNDERTONE_REQUIRE_JACK", "") not in ("", "0")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
JACK_HOST_API = "JACK Audio Connection Kit"
CLIENT = "ut_portaudio"
STOP_S = 1.0
GONE_S = 3.0             # device gone -> exit: STALL_S + close timeout + poll, with room


def _unavailable(reason: str):
    if REQUIRE_JACK:
        pytest.fail(f"UNDERTONE_REQUIRE_JACK=1 but {reason}")
    pytest.skip(reason)


def _poly_instrument():
    inst = presets.load_instrument("violin-g")
    return dataclasses.replace(inst, mode="poly", voices=VOICES, bowing="player",
                               params={**inst.params, "intonation": 1.0})


# --- offline: no server needed ----------------------------------------------------------------
def test_callback_code_never_takes_the_gil():
    """The compiled PaStreamCallback (kernel + everything it calls + its C entry) and the
    finished callback call no Python C API: no numba_gil_ensure, PyErr_*, allocation."""
    from numba import njit

    fresh = njit(**dict(RK.CALLBACK, cache=False))(RK._pa_process.py_func)
    fresh.compile(RK.PA_PROCESS_ARGS)
    kernel_ir = fresh.inspect_llvm(RK.PA_PROCESS_ARGS)
    assert "engine_process" in kernel_ir and "translate_bytes" in kernel_ir
    assert "numba_gil_ensure" not in kernel_ir
    assert N.python_api_calls(kernel_ir) == []
    fin = njit(**dict(RK.CALLBACK, cache=False))(RK._pa_finished.py_func)
    fin.compile(RK.PA_FINISHED_ARGS)
    assert N.python_api_calls(fin.inspect_llvm(RK.PA_FINISHED_ARGS)) == []
    for name, entry in PR.entry_points().items():
        assert "numba_gil_ensure" not in entry.llvm_ir, name
        assert N.python_api_calls(entry.llvm_ir) == [], name
    # the check itself finds what it looks for
    assert N.python_api_calls("  call void @numba_gil_ensure(i8* %x)") == ["numba_gil_ensure"]


def test_the_finished_callback_marks_a_lost_device_only_without_a_stop_request():
    """PaStreamFinishedCallback gets the stream's userData (the table): without our stop
    request the device went away (C_SHUTDOWN); the table itself is left as it was."""
    engine = Engine(_poly_instrument())
    engine.activate(48000.0, 128, channels=2)
    state = J.CallbackState(engine)
    PR.bind_portaudio(state, 2, 48000.0)
    finished = ctypes.CFUNCTYPE(None, ctypes.c_void_p)(PR.entry_points()["finished"].address)
    table = state.table.copy()
    finished(state.address)
    assert state.ctr[J.C_SHUTDOWN] == 1
    assert np.array_equal(state.table, table)
    state.ctr[J.C_SHUTDOWN] = 0
    state.ctr[J.C_STOP_REQ] = 1                 # our own stop: not a loss
    finished(state.address)
    assert state.ctr[J.C_SHUTDOWN] == 0
    assert np.array_equal(state.table, table)


def _live_call(entry, state, out, dac_s, flags=0):
    """One callback as PortAudio makes it: interleaved float32 ``out``, a
    PaStreamCallbackTimeInfo with outputBufferDacTime ``dac_s``, status ``flags``."""
    ti = np.array([0.0, dac_s - 0.001, dac_s], dtype=np.float64)
    fn = PR.PA_CALLBACK(entry.address)
    return fn(None, out.ctypes.data, out.shape[0], ti.ctypes.data, flags, state.address)


@pytest.mark.parametrize("nframes, precision", [(128, "float64"), (37, "float64"),
                                               (512, "float64"), (128, "float32")])
def test_live_period_is_engine_process(nframes, precision):
    """Periods through the C entry, not offline (the live path: posted rows, clock,
    time info, the interleaved buffer PortAudio hands over), equal Engine.process on the
    same events sample for sample -- also for periods longer than max_block -- and
    every frame of every channel is written (the buffer starts as NaN). Also for an
    engine with float32 lanes (its own callback)."""
    max_block = 128
    ref_engine = Engine(_poly_instrument(), precision)
    ref_engine.activate(48000.0, max_block, channels=2)
    rt_engine = Engine(_poly_instrument(), precision)
    rt_engine.activate(48000.0, max_block, channels=2)
    state = J.CallbackState(rt_engine)
    PR.bind_portaudio(state, 2, 48000.0)
    entry = PR.entry_points(precision)["process"]
    keys = {0: (55, 62), 5: (67,), 9: (71, 74)}
    ref = np.zeros((nframes, 2), dtype=np.float32)
    heard = 0.0
    for block in range(24):
        ev = EventBuffer()
        for key in keys.get(block, ()):
            ev.note_on(0, key, 0.8)
        if block == 16:
            ev.all_notes_off(0)
        assert state.post_rows(ev.rows()) == ev.count
        for c0 in range(0, nframes, max_block):      # Engine.process: max_block at most
            ref_engine.process(ref[c0:min(c0 + max_block, nframes)], ev if c0 == 0
                               else EventBuffer())
        out = np.full((nframes, 2), np.nan, dtype=np.float32)
        assert _live_call(entry, state, out, block * nframes / 48000.0) == 0
        np.testing.assert_array_equal(out, ref, err_msg=f"block {block}")
        heard = max(heard, float(np.abs(out).max()))
    assert heard > 0.01
    assert state.ctr[J.C_CALLBACKS] == 24
    assert state.ctr[J.C_MISSED] == 0 and state.ctr[J.C_XRUNS] == 0
    assert state.ctr[J.C_DROPPED] == 0


def test_underflow_flags_and_skipped_periods_are_counted():
    """The underflow flag is counted; two periods the host ran without us are two missed
    periods, however the host's time estimates wobble (late calls, each followed by
    an early one, are not misses; a call 0.9 periods late is, once)."""
    engine = Engine(_poly_instrument())
    engine.activate(48000.0, 128, channels=2)
    state = J.CallbackState(engine)
    PR.bind_portaudio(state, 2, 48000.0)
    entry = PR.entry_points()["process"]
    out = np.zeros((128, 2), dtype=np.float32)
    period = 128 / 48000.0
    jitter = (0.0, 0.6, -0.4, 0.3, -0.5)            # host time estimates wobble
    t = [(i + jitter[i % 5]) * period for i in range(20)]
    t += [(22 + 0.2) * period, (23 + 0.6) * period, 24 * period]   # 20, 21: not run
    for i, dac in enumerate(t):
        _live_call(entry, state, out, dac, flags=PR.P.PA_OUTPUT_UNDERFLOW if i == 3 else 0)
    assert state.ctr[J.C_CALLBACKS] == len(t)
    assert state.ctr[J.C_XRUNS] == 1
    assert state.ctr[J.C_MISSED] == 2
    assert state.ctr[J.C_MISS_EVENTS] == 1 and state.misses[0, 1] == 2
    for k in range(30):                              # 0.9 periods late, then on time again
        _live_call(entry, state, out, (25 + k + (0.9 if k == 5 else 0.0)) * period)
    assert state.ctr[J.C_MISSED] == 3 and state.ctr[J.C_MISS_EVENTS] == 2
    assert state.ctr[J.C_BLOCK_MAX_US] > 0


# --- live, against PortAudio's JACK host API -------------------------------------------------
@pytest.fixture(scope="module")
def jack_server():
    try:
        server = JackServer.acquire()
    except RuntimeError as exc:
        _unavailable(f"no JACK server: {exc}")
    try:
        yield server
    finally:
        server.release()


@pytest.fixture(scope="module")
def pa(jack_server):
    from undertone.engine.adapters import _portaudio as P

    try:
        lib = P.load(CLIENT)
    except DeviceError as exc:
        _unavailable(f"PortAudio: {exc}")
    apis = [h.name for h in P.host_apis(lib)]
    print(f"\n[portaudio] {lib.path}: {lib.Pa_GetVersionText().decode()}; host APIs {apis}")
    if JACK_HOST_API not in apis:
        _unavailable(f"this PortAudio ({lib.path}) has no JACK host API: {apis}")
    return lib


def test_portaudio_has_the_jack_host_api(pa):
    """Debian's libportaudio2 is built with the JACK host API, and it sees the server's
    playback ports as a device."""
    from undertone.engine.adapters import _portaudio as P

    dev = P.find_output(pa, None, "JACK")
    assert dev.host_api_name == JACK_HOST_API
    assert dev.max_output_channels >= 2 and dev.default_sample_rate_hz == SAMPLE_RATE


@pytest.fixture(scope="module")
def stream(pa):
    engine = Engine(_poly_instrument())
    s = PR.PortAudioStream(engine, host_api="JACK", block_size=PERIOD, client_name=CLIENT)
    try:
        t0 = time.monotonic()
        s.start()
        print(f"\n[portaudio] {s!r}: started in {time.monotonic() - t0:.2f} s; JACK client "
              f"{s.jack_client_name}")
        yield s
    finally:
        s.stop()


def _window(stream, server, *, busy: bool) -> dict:
    res = stream_window(stream, server, stream.jack_client_name, busy=busy)
    res["underflows"] = res["xruns"]              # PortAudio's output underflow flags
    res["latency_s"] = res["stats"]["output_latency_s"]
    print(f"\n[portaudio] 20 s, {VOICES} voices, {res['label']}: callbacks {res['callbacks']} "
          f"(server periods {res['server_periods']:.0f}, nominal {res['nominal']:.0f}, "
          f"expected from wall time {res['expected']:.0f}); "
          f"xruns ours {res['ours']} vs jack_simple_client {res['c_client']} (driver "
          f"{res['driver']}; PortAudio underflow flags {res['underflows']}, missed periods "
          f"{res['missed_periods']}); block us p50 {res['p50']:.0f} p99 {res['p99']:.0f} "
          f"max {res['max']:.0f}; output latency {1e3 * res['latency_s']:.2f} ms")
    return res


def _check_window(res):
    assert res["alive"] and res["sounding"] == VOICES
    check_callbacks(res)
    theirs = res["c_client"] if res["ours"] is not None else 0
    allowed = max(theirs, XRUN_FLOOR) + xrun_margin(theirs)
    if res["ours"] is not None:
        assert res["ours"] <= allowed, (allowed, res)
    assert res["underflows"] <= allowed, (allowed, res)
    assert res["missed_periods"] <= allowed, (allowed, res)
    assert res["p99"] < 0.5 * PERIOD / SAMPLE_RATE * 1e6, res     # half the period
    # PortAudio reports the stream's output latency: at least the period it buffers
    assert PERIOD / SAMPLE_RATE - 1e-6 <= res["latency_s"] < 0.1, res


def test_stream_20s_eight_voices(stream, jack_server):
    assert stream.device.host_api_name == JACK_HOST_API
    _check_window(_window(stream, jack_server, busy=False))


def test_stream_20s_eight_voices_busy_python_thread(stream, jack_server):
    _check_window(_window(stream, jack_server, busy=True))


def test_stop_fades_out_and_closes(stream):
    """After the windows: stop() runs the fade and the silence in the callback, closes,
    resets the engine; twice is fine; a closed stream does not start again."""
    ev = EventBuffer()
    ev.note_on(0, 62, 0.8)
    stream.post_events(ev)
    time.sleep(0.2)
    assert stream.engine.sounding_voices() >= 1
    t0 = time.monotonic()
    stream.stop()
    assert time.monotonic() - t0 < STOP_S
    assert stream.state.ctr[J.C_STOP_STAGE] == 2
    assert stream.engine.sounding_voices() == 0
    assert "closed" in repr(stream) and not stream.alive()
    stream.stop()
    with pytest.raises(DeviceError):
        stream.start()


# --- the command ---------------------------------------------------------------------------------
def _play(args, env):
    p = subprocess.Popen([UNDERTONE, "play", *args], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    first = p.stdout.readline()
    if not first.startswith("playing"):
        p.kill()
        out, err = p.communicate(timeout=10)
        raise AssertionError(f"play did not start: {first!r} {out} {err}")
    return p, first


def test_play_ctrl_c_fades_and_exits_within_a_second(pa, tmp_path):
    stats = tmp_path / "stats.json"
    env = {**jack_env(), "PYTHONPATH": ROOT}
    play, first = _play(["--driver", "portaudio", "--host-api", "JACK", "--client-name",
                         "ut_pa_play", "--duration", "60", "--stats", str(stats)], env)
    try:
        assert JACK_HOST_API in first and "output latency" in first
        time.sleep(1.0)
        ports = subprocess.run(["jack_lsp", "-c"], env=env, capture_output=True, text=True,
                               timeout=10).stdout
        assert "ut_pa_play:out_0" in ports and "system:playback_1" in ports
        t0 = time.monotonic()
        play.send_signal(signal.SIGINT)
        out, err = play.communicate(timeout=10)
        elapsed = time.monotonic() - t0
    finally:
        if play.poll() is None:
            play.kill()
    assert play.returncode == 0, err
    assert "Traceback" not in err and err.strip() == "", err
    assert elapsed < STOP_S, f"took {elapsed:.2f} s to stop"
    data = json.loads(stats.read_text())
    assert data["driver"] == "portaudio" and data["host_api"] == JACK_HOST_API
    assert data["stopped_cleanly"] is True and data["device_lost"] is False
    assert data["output_latency_s"] >= PERIOD / SAMPLE_RATE - 1e-6
    assert data["buffer_size"] == PERIOD and data["sample_rate"] == SAMPLE_RATE
    expected = data["seconds"] * SAMPLE_RATE / PERIOD
    assert abs(data["callbacks"] - expected) <= 0.05 * expected + 10, data


@pytest.mark.parametrize("driver", ["portaudio", "jack"])
def test_play_device_gone_is_one_line_and_exit_2(pa, tmp_path, driver):
    """A JACK server of its own, killed under `play --driver portaudio` (PortAudio's JACK
    host API) or `--driver jack`: one line on stderr, exit status 2, within GONE_S --
    never a hang."""
    name = f"ut-pa-gone-{driver}-{os.getpid()}"
    env = {**jack_env(), "PYTHONPATH": ROOT, "JACK_DEFAULT_SERVER": name}
    log = open(tmp_path / "jackd.log", "wb")
    jackd = subprocess.Popen(["jackd", "-n", name, "-d", "dummy", "-r", str(SAMPLE_RATE),
                              "-p", str(PERIOD)], stdout=log, stderr=subprocess.STDOUT,
                             env=env, start_new_session=True)
    log.close()
    play = None
    try:
        deadline = time.monotonic() + 10
        while subprocess.run(["jack_lsp"], env=env, capture_output=True).returncode != 0:
            assert time.monotonic() < deadline and jackd.poll() is None, "jackd did not start"
            time.sleep(0.2)
        stats = tmp_path / "stats.json"
        play, _ = _play(["--driver", driver, "--duration", "60", "--stats", str(stats)], env)
        time.sleep(1.0)
        stop_process(jackd)
        t0 = time.monotonic()
        out, err = play.communicate(timeout=30)
        elapsed = time.monotonic() - t0
    finally:
        if play is not None and play.poll() is None:
            play.kill()
        stop_process(jackd)
    assert play.returncode == 2, (play.returncode, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "went away" in lines[0] and "Traceback" not in err, err
    assert lines[0].startswith("undertone play: error: ")
    assert elapsed < GONE_S, f"took {elapsed:.2f} s to notice"
    data = json.loads(stats.read_text())
    assert data["device_lost"] is True and data["callbacks"] > 0.5 * SAMPLE_RATE / PERIOD


def test_default_driver_is_jack_with_a_server_and_portaudio_without(jack_server):
    """--audio-device is refused for jack and looked up for portaudio: which of the two
    happens tells the default."""
    env = {**jack_env(), "PYTHONPATH": ROOT}
    with_server = subprocess.run([UNDERTONE, "play", "--audio-device", "no such card",
                                  "--duration", "1"], cwd=ROOT, env=env, capture_output=True,
                                 text=True, timeout=60)
    assert with_server.returncode == 2
    assert "is for --driver portaudio" in with_server.stderr, with_server.stderr
    env["JACK_DEFAULT_SERVER"] = f"undertone-no-such-server-{os.getpid()}"
    without = subprocess.run([UNDERTONE, "play", "--audio-device", "no such card",
                              "--duration", "1"], cwd=ROOT, env=env, capture_output=True,
                             text=True, timeout=60)
    assert without.returncode == 2
    lines = without.stderr.strip().splitlines()
    assert len(lines) == 1 and "no audio output" in lines[0] and "no such card" in lines[0], \
        without.stderr
