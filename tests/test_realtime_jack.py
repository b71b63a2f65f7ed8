"""Real-time playing through JACK (engine/adapters/jack_rt.py), against a running server.

The JACK server: one already running if ``jack_lsp`` reaches it, else
``jackd -R -d dummy -r 48000 -p 128`` started here and stopped by its pid at the
end (tests/rt_tools/jackd.py). Without a server the JACK tests are skipped with
the reason -- unless UNDERTONE_REQUIRE_JACK=1 (CI), where they fail.

What is measured (printed with ``pytest -s``):

* two 20 s streams of 8 sounding voices, 128 frames at 48 kHz, idle and with a
  busy pure-Python thread in this process: callbacks (7 500 expected), xruns of
  our client and of JACK's C example client ``jack_simple_client`` run beside it
  in the same window (from the server log: "client = X was not finished"), block
  times p50/p99/max;
* end to end: a separate process sends 20 notes and CC1/CC74 changes to our MIDI
  port at known frames, another records our output with frame times (a frame
  clock from the sender, recorded beside it); the notes must have the right
  pitch, the controllers must move level and brightness the right way, the
  MIDI-to-audio latency must be the same for every note, and the recording must
  equal the offline path (mido -> MidiTranslator -> Engine.process) sample for
  sample.

Offline checks (no server needed): the callback's compiled code has no call into
the Python C API (no ``numba_gil_ensure``), and one callback period gives exactly
``Engine.process``'s output for the same MIDI.

These tests are real-time by nature: about 70 s in all.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import threading
import time

import mido
import numpy as np
import pytest

from undertone.engine.studies import analysis as A
from undertone.engine.model import presets
from undertone.engine.adapters import _native_jit as N
from undertone.engine.adapters import jack_rt as J
from undertone.engine.adapters import rt_kernels as RK
from undertone.engine.runtime.engine import Engine
from undertone.engine.errors import DeviceError
from undertone.engine.runtime.events import EventBuffer
from undertone.engine.midi.translator import DEFAULT_MAPPINGS, MidiTranslator

from rt_tools.jackd import (SAMPLE_RATE, PERIOD, CReference, JackServer, ServerClock,
                            jack_env, periods_between)
from rt_tools.noise import NOISY_PER_S

# every test here meets the live JACK server or its timing: see rt_tools/noise.py
pytestmark = pytest.mark.live

REQUIRE_JACK = os.environ.get("UNDERTONE_REQUIRE_JACK", "") not in ("", "0")
TOOLS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "rt_tools")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

WINDOW_S = 20.0
VOICES = 8
CHORD = (55, 59, 62, 67, 71, 74, 79, 83)          # 8 note-ons, one per voice
# A C client shows 4-19 xruns / 20 s on this 2-vCPU VM (shared/REALTIME.md), and 40
# on a noisier CI run: ours may show no more than the C client beside it (or this
# floor) plus a margin. The two counts are independent draws of the same scheduling
# noise (roughly Poisson), so the margin grows with it: 3 sigma of the difference of
# two counts of that size, at least XRUN_MARGIN. A callback that waits on the GIL
# shows thousands (shared/REALTIME.md), far outside it.
XRUN_FLOOR = 20
XRUN_MARGIN = 10
XRUN_SIGMAS = 3.0
CALLBACK_TOLERANCE = 0.01

# End to end: the G string's whole range chromatically, G3..C7, each note from silence
# (all-sound-off before it), with the player's bowing and the ear, as instruments play.
E2E_KEYS = tuple(range(55, 97))
E2E_START_S = 0.3
E2E_SPACING_S = 0.75
E2E_HOLD_S = 0.6
E2E_SILENCE_BEFORE_S = 0.2
E2E_VELOCITY = 100
CC_REPEAT = 4 * PERIOD              # controller messages go twice, this far apart
PITCH_WINDOW_S = (0.2, 0.58)
PITCH_TOLERANCE_CENTS = 10.0
PITCH_MIN_S = 0.1                   # shortest trusted stretch the pitch is measured on
LATENCY_SEARCH = 4 * PERIOD         # the first sound must come within this many frames
# Clients (the recorder, ours) are late a few times per 20 s: notes whose onset falls
# in a period the recorder did not trust, or that we missed, are not measured; at
# most 8 of the 42 may be lost.
MIN_MEASURED_NOTES = len(E2E_KEYS) - 8
# ... and each note must equal the offline render, except notes during which our
# callback missed a period (then the rest of the note is a period late); at least
# this many must be compared (misses are random: 5-20 per 20 s here).
MIN_IDENTICAL_NOTES = 10            # of 43 (42 notes and the CC segment)
CLOCK_WRAP = 1 << 24                # tests/rt_tools/sender.py's frame clock
CC_KEY = 55
CC_SEGMENT_S = 1.0
# The CC segment: a held note with the bow force at the top of CC1's range: far from
# the bridge (CC74 low) that is far above Schelleng's maximum (it grows as 1/beta) and
# the tone is a scratch; moved near the bridge (CC74 high) the same force is inside the
# Helmholtz range and the tone is clean and brighter; then less force (quieter).
# Just above the maximum the string may still find Helmholtz motion, depending on the
# controls' exact timing (physics, so not a test of the path): at CC74 20 a control a
# period later than planned (a missed callback) gave a clean tone (0.96) where the
# planned timing gave 0.72. At CC74 10 it scratches at every timing tried offline
# (CC before the note, and 32 delays from 0 to 9000 frames after it: periodicity
# 0.26-0.49 over the measured window).
CC74_FAR, CC74_NEAR = 10, 110       # bow far from / near the bridge
CC1_STRONG, CC1_WEAK = 127, 60      # bow force


def _unavailable(reason: str):
    if REQUIRE_JACK:
        pytest.fail(f"UNDERTONE_REQUIRE_JACK=1 but {reason}")
    pytest.skip(reason)


def _poly_instrument():
    inst = presets.load_instrument("violin-g")
    return dataclasses.replace(inst, mode="poly", voices=VOICES, bowing="player",
                               params={**inst.params, "intonation": 1.0})


# --- fixtures ------------------------------------------------------------------------------
@pytest.fixture(scope="session")
def jack_server():
    try:
        import jack  # noqa: F401  (the sender and recorder need JACK-Client)
    except ImportError:
        _unavailable("JACK-Client is not installed (pip install JACK-Client)")
    try:
        server = JackServer.acquire()
    except RuntimeError as exc:
        _unavailable(f"no JACK server: {exc}")
    try:
        yield server
    finally:
        server.release()


@pytest.fixture(scope="module")
def stream(jack_server):
    engine = Engine(_poly_instrument())
    s = J.JackStream(engine, client_name="undertone", connect_to_system=True)
    try:
        if (s.sample_rate, s.buffer_size) != (SAMPLE_RATE, PERIOD):
            _unavailable(f"the JACK server runs at {s.sample_rate} Hz / {s.buffer_size} "
                         f"frames; these tests need {SAMPLE_RATE} Hz / {PERIOD}")
        t0 = time.monotonic()
        s.start()
        print(f"\n[jack] {s!r}: started in {time.monotonic() - t0:.2f} s; ports "
              f"{s.midi_port_name}, {', '.join(s.output_port_names)}; server log: "
              f"{jack_server.log_path or 'not readable'}")
        yield s
    finally:
        s.stop()


# --- offline: no server needed ----------------------------------------------------------------
def test_callback_code_never_takes_the_gil():
    """The compiled callback (kernel + everything it calls, the parts it reaches by
    address included, + its C entry) calls no Python C API: no numba_gil_ensure, no
    PyErr_*, no allocation (NRT_MemInfo_alloc)."""
    from numba import njit

    # The cached dispatcher hides its IR; compile the same function, same flags, uncached.
    for process in (RK._process, RK._process32):          # float64 and float32 lanes
        fresh = njit(**dict(RK.CALLBACK, cache=False))(process.py_func)
        fresh.compile(RK.PROCESS_ARGS)
        kernel_ir = fresh.inspect_llvm(RK.PROCESS_ARGS)
        assert "engine_process" in kernel_ir and "translate_bytes" in kernel_ir
        assert "numba_gil_ensure" not in kernel_ir
        assert N.python_api_calls(kernel_ir) == []
    assert "<8 x float>" in kernel_ir or "<16 x float>" in kernel_ir or "<4 x float>" in kernel_ir
    for precision in ("float64", "float32"):
        for name, entry in J.entry_points(precision).items():
            assert "numba_gil_ensure" not in entry.llvm_ir, name
            assert N.python_api_calls(entry.llvm_ir) == [], name
    # the block's parts, which the callback reaches by address (kernels.part_table)
    from undertone.engine.kernels import part_table as PT
    from undertone.engine.runtime import backend

    eng = Engine(presets.load_instrument("violin"))
    eng.activate(48000, 64, 2, backend="numba")
    entry_types = backend.entry_types(eng)
    for name, (part, _returns, _at) in PT.PARTS.items():
        options = {k: v for k, v in part.targetoptions.items() if k != "nopython"}
        # the code the callback calls: a part's Python wrapper (silence_voice has one
        # for Python callers) is never reached from it
        fresh = njit(**dict(options, cache=False, no_cpython_wrapper=True))(part.py_func)
        argtypes = backend.part_types(part, entry_types)
        fresh.compile(argtypes)
        part_ir = fresh.inspect_llvm(argtypes)
        assert "numba_gil_ensure" not in part_ir and N.python_api_calls(part_ir) == [], name
    # every entry, the rings' and the translator's main-thread sides included: no
    # Python C API, and the result type its C signature declares (callback_layout)
    from numba import types

    results = {"void": types.none, "i32": types.int32, "i64": types.int64}
    for key, (kernel, argtypes, _void) in RK.ENTRIES.items():
        f = njit(**dict(RK.CALLBACK, cache=False))(kernel.py_func)
        f.compile(argtypes)
        if kernel not in (RK._process, RK._process32):
            assert N.python_api_calls(f.inspect_llvm(argtypes)) == [], key
        declared = RK.ENTRY_SIGNATURES[key][0]
        assert f.overloads[argtypes].signature.return_type == results[declared], key


def _midi_schedule_offline():
    """(block, frame, bytes): notes, controllers, bends across 40 blocks of 128."""
    msgs = []
    for b, key in enumerate((55, 62, 67, 71)):
        msgs.append((b * 6, 17 + b * 13, bytes((0x90, key, 90))))
        msgs.append((b * 6 + 1, 3, bytes((0xB0, 1, 40 + 10 * b))))
        msgs.append((b * 6 + 2, 100, bytes((0xB0, 74, 100 - 15 * b))))
        msgs.append((b * 6 + 3, 64, bytes((0xE0, 0, 64 + 8 * b))))
        msgs.append((b * 6 + 9, 5, bytes((0x80, key, 0))))
    msgs.append((30, 0, bytes((0xB0, 120, 0))))
    msgs.append((31, 127, bytes((0x90, 60, 127))))
    return msgs


@pytest.mark.parametrize("nframes, precision", [(128, "float64"), (37, "float64"),
                                               (512, "float64"), (128, "float32"),
                                               (512, "float32")])
def test_offline_period_is_engine_process(nframes, precision):
    """One callback period (through the C entry, as JACK calls it) equals Engine.process
    for the same MIDI, bit for bit -- also for periods longer than max_block (chunks),
    and for an engine with float32 lanes (its own callback)."""
    max_block = 128
    ref_engine = Engine(_poly_instrument(), precision)
    ref_engine.activate(48000.0, max_block, channels=2)
    rt_engine = Engine(_poly_instrument(), precision)
    rt_engine.activate(48000.0, max_block, channels=2)
    state = J.CallbackState(rt_engine)
    entry = J.entry_points(precision)["process"]
    translator = MidiTranslator(DEFAULT_MAPPINGS)
    schedule = _midi_schedule_offline()
    events = EventBuffer()
    ref = np.zeros((nframes, 2), dtype=np.float32)
    for block in range(40):
        midi = [(f % nframes, m) for b, f, m in schedule if b == block]
        events.clear()
        for f, m in midi:
            translator.translate(mido.Message.from_bytes(m), f, events)
        # Engine.process takes at most max_block frames: feed it in the same chunks
        for c0 in range(0, nframes, max_block):
            c1 = min(c0 + max_block, nframes)
            sub = EventBuffer()
            for row in events.rows():
                last = c1 == nframes
                if c0 <= row[0] < c1 or (last and row[0] >= c1):
                    sub._add(max(row[0] - c0, 0.0), *row[1:])
            ref_engine.process(ref[c0:c1], sub)
        got = state.run_offline(entry, nframes, midi)
        np.testing.assert_array_equal(got, ref, err_msg=f"block {block}")
    assert np.abs(ref).max() > 0.01
    assert state.ctr[J.C_MIDI_EVENTS] == len(schedule)
    assert state.ctr[J.C_DROPPED] == 0


def test_no_server_is_one_clear_device_error():
    code = ("import sys; sys.path.insert(0, %r)\n"
            "from undertone.engine.runtime.engine import Engine\n"
            "from undertone.engine.model import presets\n"
            "from undertone.engine.adapters.jack_rt import JackStream\n"
            "from undertone.engine.errors import DeviceError\n"
            "try:\n"
            "    JackStream(Engine(presets.load_instrument('violin-g')))\n"
            "except DeviceError as e:\n"
            "    print('DeviceError:', e)\n" % ROOT)
    env = jack_env()
    env["JACK_DEFAULT_SERVER"] = "undertone-no-such-server"
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=60)
    assert r.stdout.strip() == f"DeviceError: {J.NO_SERVER_MESSAGE}", r.stdout + r.stderr


def test_stop_fades_out_and_closes(jack_server):
    engine = Engine(_poly_instrument())
    s = J.JackStream(engine, client_name="undertone_stop", connect_to_system=False)
    s.start()
    ev = EventBuffer()
    ev.note_on(0, 62, 0.8)
    s.post_events(ev)
    time.sleep(0.2)
    assert engine.sounding_voices() == 1
    s.stop()
    assert s.state.ctr[J.C_STOP_STAGE] == 2          # the fade and silence ran in the callback
    assert engine.sounding_voices() == 0             # reset after closing
    assert "closed" in repr(s)
    s.stop()                                         # twice is fine
    with pytest.raises(DeviceError):
        s.start()


# --- 20 s streams ------------------------------------------------------------------------------
def _sound_chord(stream):
    ev = EventBuffer()
    ev.all_sound_off(0)
    for key in CHORD:
        ev.note_on(0, key, 0.8, channel=0)
    assert stream.post_events(ev) == ev.count
    deadline = time.monotonic() + 2.0
    while stream.engine.sounding_voices() < VOICES and time.monotonic() < deadline:
        time.sleep(0.01)
    assert stream.engine.sounding_voices() == VOICES


def stream_window(stream, server, client_name: str, *, busy: bool) -> dict:
    """The 20 s window of a running stream (JackStream or PortAudioStream) beside
    jack_simple_client, with or without a busy pure-Python thread in this process:
    callbacks against the server's periods and the wall time, the xruns the server log blames on each client, the
    stream's own counters and block times."""
    _sound_chord(stream)
    clock = ServerClock()
    ref = CReference()
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            sum(range(10000))

    thread = threading.Thread(target=spin, daemon=True) if busy else None
    try:
        ref.start()
        if thread:
            thread.start()
        time.sleep(0.3)
        mark = server.log_mark()
        f0, s0, t0 = clock.frames(), stream.stats(), time.monotonic()
        time.sleep(WINDOW_S)
        f1, s1, t1 = clock.frames(), stream.stats(), time.monotonic()
        log = server.xruns_since(mark)
        alive = stream.alive() if hasattr(stream, "alive") else True
    finally:
        stop.set()
        if thread is not None and thread.is_alive():    # not started if ref.start() failed
            thread.join()
        ref.stop()
        clock.close()
    us = stream.block_times_us(s0["callbacks"], s1["callbacks"])
    res = {
        "callbacks": s1["callbacks"] - s0["callbacks"],
        "expected": (t1 - t0) * SAMPLE_RATE / PERIOD,
        "server_periods": periods_between(f0, f1),
        "nominal": WINDOW_S * SAMPLE_RATE / PERIOD,
        "xruns": s1["xruns"] - s0["xruns"],
        "missed_periods": s1["missed_periods"] - s0["missed_periods"],
        "p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)),
        "max": float(us.max()), "sounding": stream.engine.sounding_voices(),
        "alive": alive, "ours": None, "c_client": None, "driver": None, "stats": s1,
        "label": "busy Python thread" if busy else "idle",
    }
    if log is not None:
        res["ours"] = log.get(client_name, 0)
        res["c_client"] = log.get(ref.name, 0)
        res["driver"] = log.get("<driver>", 0)
    return res


def _stream_window(stream, server, *, busy: bool) -> dict:
    res = stream_window(stream, server, stream.client_name, busy=busy)
    print(f"\n[jack] 20 s, {VOICES} voices, {res['label']}: callbacks {res['callbacks']} "
          f"(server periods {res['server_periods']:.0f}, nominal {res['nominal']:.0f}, "
          f"expected from wall time {res['expected']:.0f}); "
          f"xruns ours {res['ours']} vs jack_simple_client {res['c_client']} "
          f"(driver {res['driver']}; xrun notifications {res['xruns']}, "
          f"missed periods {res['missed_periods']}); block us p50 {res['p50']:.0f} "
          f"p99 {res['p99']:.0f} max {res['max']:.0f}")
    return res


def xrun_margin(c_client_xruns: int) -> float:
    return max(XRUN_MARGIN, XRUN_SIGMAS * (2.0 * c_client_xruns) ** 0.5)


def check_callbacks(res):
    """Our callback ran in every period the server ran; and where the driver kept time
    (or its log is unreadable), the server ran at the nominal rate, so the callbacks
    match the wall time too. A driver that wakes late skips periods for every client
    (rt_tools/noise.py), JACK's own C client included, so then the server's count is the
    reference."""
    periods = res["server_periods"]
    assert abs(res["callbacks"] - periods) <= CALLBACK_TOLERANCE * periods, res
    if res["driver"] is None or res["driver"] <= NOISY_PER_S * WINDOW_S:
        assert abs(res["callbacks"] - res["expected"]) <= CALLBACK_TOLERANCE * res["expected"]
        assert abs(res["callbacks"] - res["nominal"]) <= CALLBACK_TOLERANCE * res["nominal"]


def _check_window(res):
    assert res["sounding"] == VOICES
    check_callbacks(res)
    if res["ours"] is not None:
        ours, theirs = res["ours"], res["c_client"]
    else:                 # server log not readable: JACK's notifications are graph-wide
        ours, theirs = res["xruns"], 0
    allowed = max(theirs, XRUN_FLOOR) + xrun_margin(theirs)
    assert ours <= allowed, (allowed, res)
    assert res["missed_periods"] <= allowed, (allowed, res)
    assert res["p99"] < 0.5 * PERIOD / SAMPLE_RATE * 1e6, res     # half the period


def test_stream_20s_eight_voices(stream, jack_server):
    _check_window(_stream_window(stream, jack_server, busy=False))


def test_stream_20s_eight_voices_busy_python_thread(stream, jack_server):
    _check_window(_stream_window(stream, jack_server, busy=True))


# --- end to end ----------------------------------------------------------------------------------
def _e2e_schedule(fs):
    """(frame, bytes) relative to the sender's start, sorted; (note-on frame, key) of the
    20 notes; the frames where each note's all-sound-off begins; the CC note's frame.

    Controller messages go twice, CC_REPEAT frames apart (repeating them changes
    nothing): a period JACK runs without our callback loses its MIDI, and one lost
    copy must not change the test. Notes cannot be repeated; a lost note is skipped.
    """
    ev, onsets, cuts = [], [], []

    def cc(t, number, value):
        ev.append((t, [0xB0, number, value]))
        ev.append((t + CC_REPEAT, [0xB0, number, value]))

    silence = int(E2E_SILENCE_BEFORE_S * fs)
    for i, key in enumerate(E2E_KEYS):
        t = int((E2E_START_S + i * E2E_SPACING_S) * fs) + (i * 37) % PERIOD
        cc(t - silence, 120, 0)
        cuts.append(t - silence)
        ev.append((t, [0x90, key, E2E_VELOCITY]))
        ev.append((t + int(E2E_HOLD_S * fs), [0x80, key, 0]))
        onsets.append((t, key))
    t = int((E2E_START_S + len(E2E_KEYS) * E2E_SPACING_S + 0.2) * fs)
    seg = int(CC_SEGMENT_S * fs)
    cc(t - silence, 120, 0)
    cuts.append(t - silence)
    cc(t - silence // 2, 74, CC74_FAR)
    cc(t - silence // 2, 1, CC1_STRONG)
    ev.append((t, [0x90, CC_KEY, E2E_VELOCITY]))
    cc(t + seg, 74, CC74_NEAR)
    cc(t + 2 * seg, 1, CC1_WEAK)
    ev.append((t + 3 * seg, [0x80, CC_KEY, 0]))
    ev.sort(key=lambda e: e[0])
    return ev, onsets, cuts, t


def _start_tool(args):
    p = subprocess.Popen([sys.executable, *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=jack_env(), cwd=ROOT)
    line = p.stdout.readline().strip()
    if line != "ready":
        p.kill()
        out, err = p.communicate(timeout=10)
        raise AssertionError(f"{args[0]} did not start: {line} {out} {err}")
    return p


def _longest_run(mask):
    """(start, stop) of the longest run of True in ``mask`` ((0, 0) if none)."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    if edges.size == 0:
        return 0, 0
    starts, stops = edges[::2], edges[1::2]
    k = int(np.argmax(stops - starts))
    return int(starts[k]), int(stops[k])


def _trusted_periods(clock, own, period):
    """Per sample: True where the recorded period can be trusted -- the sender's clock
    counts on by one inside it and across both its edges, and agrees with the
    recorder's own frame time. A client late across a cycle boundary (ours or the
    recorder) can pair our output of one cycle with the clock of the next: such a
    period sits next to a step of the clock, so both periods beside a step go."""
    rows = len(clock) // period
    c = clock[: rows * period].reshape(rows, period)
    o = own[: rows * period].reshape(rows, period)
    inner = np.all((np.diff(c, axis=1) % CLOCK_WRAP) == 1, axis=1) & np.all(c == o, axis=1)
    edge = np.zeros(rows + 1, dtype=bool)           # edge[p]: step into period p is regular
    edge[1:rows] = (c[1:, 0] - c[:-1, -1]) % CLOCK_WRAP == 1
    good = inner & edge[:rows] & edge[1:]
    ok = np.zeros(len(clock), dtype=bool)
    ok[: rows * period] = np.repeat(good, period)
    return ok


def _trusted(x, ok, min_len):
    """The longest stretch of ``x`` where the recorder's clock counts on (``ok``)."""
    a, b = _longest_run(ok)
    assert b - a >= min_len, f"only {b - a} trusted samples; need {min_len}"
    return x[a:b]


def _centroid_hz(x, fs):
    spec = np.abs(np.fft.rfft(x * np.hanning(len(x))))
    f = np.fft.rfftfreq(len(x), 1.0 / fs)
    return float((spec * f).sum() / spec.sum())


def _periodicity(x, fs):
    """Normalised autocorrelation at the period (1: a clean tone, low: noise)."""
    return A.autocorr_period_s(np.asarray(x, dtype=np.float64), fs,
                               min_period_s=1 / 400, max_period_s=1 / 50)[1]


def _rms(x):
    return float(np.sqrt(np.mean(np.asarray(x, dtype=np.float64) ** 2)))


def _offline_render(sent, first_frame, total, fs):
    """The same MIDI, at the same frames, through the offline path (mido ->
    MidiTranslator -> Engine.process), from frame ``first_frame`` on."""
    engine = Engine(_poly_instrument())
    engine.activate(float(fs), PERIOD, channels=1)
    translator = MidiTranslator(DEFAULT_MAPPINGS)
    msgs = sorted((((f - first_frame) % CLOCK_WRAP), bytes(b)) for f, b in sent)
    out = np.zeros(total // PERIOD * PERIOD, dtype=np.float32)
    block = np.zeros((PERIOD, 1), dtype=np.float32)
    events = EventBuffer()
    j = 0
    for b0 in range(0, out.size, PERIOD):
        events.clear()
        while j < len(msgs) and msgs[j][0] < b0 + PERIOD:
            translator.translate(mido.Message.from_bytes(msgs[j][1]), msgs[j][0] - b0, events)
            j += 1
        engine.process(block, events)
        out[b0:b0 + PERIOD] = block[:, 0]
    return out


def test_end_to_end_midi_to_audio(stream, tmp_path):
    """Sender process -> undertone:midi_in -> undertone:out_1 -> recorder process."""
    fs = stream.sample_rate
    schedule, onsets, cut_frames, cc_t = _e2e_schedule(fs)
    sched_path, sent_path, rec_path = (tmp_path / "schedule.json", tmp_path / "sent.json",
                                       tmp_path / "rec.npy")
    sched_path.write_text(json.dumps({"events": schedule}))
    s0 = stream.stats()
    recorder = _start_tool([os.path.join(TOOLS, "recorder.py"), str(rec_path),
                            "--from", stream.output_port_names[0], "--name", "ut_recorder"])
    try:
        sender = _start_tool([os.path.join(TOOLS, "sender.py"), str(sched_path),
                              str(sent_path), "--to", stream.midi_port_name,
                              "--clock-to", "ut_recorder:clock"])
        out, err = sender.communicate(timeout=120)
        assert sender.returncode == 0 and "done" in out, err
        # The sender's ports are gone now: the stream must go on regardless.
        c_before = stream.stats()["callbacks"]
        time.sleep(0.5)
        c_after = stream.stats()["callbacks"]
    finally:
        out, err = recorder.communicate("stop\n", timeout=60)
    assert recorder.returncode == 0, err
    assert c_after - c_before >= 0.9 * 0.5 * fs / stream.buffer_size
    s1 = stream.stats()
    assert not s1["server_shutdown"]
    assert s1["dropped_events"] == s0["dropped_events"]

    sent = json.loads(sent_path.read_text())
    meta = json.loads(rec_path.with_suffix(".json").read_text())
    rec = np.load(rec_path)
    audio, clock, own = rec[:, 0], rec[:, 1].astype(np.int64), rec[:, 2].astype(np.int64)
    assert len(sent["events"]) == len(schedule)
    # Absolute (sender) frame of every scheduled event: the sender reports what it wrote.
    absolute = {}
    for (rel, _), (frame, _) in zip(schedule, sent["events"]):
        absolute.setdefault(rel, frame)
    first = min(f for f, _ in sent["events"])

    def at(frame):                  # a JACK frame time, relative to the first event sent
        return (frame - first) % CLOCK_WRAP

    ok = _trusted_periods(clock, own, stream.buffer_size)
    pos = at(clock)

    def locate(rel):                # recording index of a scheduled event
        hits = np.flatnonzero(pos == at(absolute[rel]))
        return int(hits[0]) if hits.size == 1 else None

    def where(p):                   # first trusted recording index at or after position p
        hits = np.flatnonzero(ok & (pos >= p) & (pos < p + CLOCK_WRAP // 2))
        return int(hits[0]) if hits.size else len(pos)

    # Periods JACK ran without our callback (the VM's noise floor, like the C client's
    # xruns): what was sounding then is a period late from there on, until silenced.
    period = stream.buffer_size
    gaps = [(at(f) - (lost + 1) * period, at(f) + period)
            for f, lost in stream.missed_periods_log() if at(f) < CLOCK_WRAP // 2]

    def in_gap(lo, hi):
        return any(g0 < hi and lo < g1 for g0, g1 in gaps)

    for g0, g1 in gaps:             # our own gaps: the audio jumps a period there
        ok &= ~((pos >= g0) & (pos < g1))
    # Every MIDI message reached the callback, except those sent in a period it missed,
    # and none twice, except those the sender wrote just before a period it missed
    # (JACK leaves the port's old buffer there, and our callback may read it again).
    lost = sum(1 for f, _ in sent["events"] if in_gap(at(f), at(f) + 1))
    received = s1["midi_events"] - s0["midi_events"]
    assert len(schedule) - lost <= received <= len(schedule) + sent["repeatable"], (
        received, len(schedule), lost, sent["repeatable"])

    latencies, cents, skipped, unpitched = [], [], [], []
    before = int(E2E_SILENCE_BEFORE_S * fs) // 2
    for t, key in onsets:
        i = locate(t)
        onset = at(absolute[t])
        if (i is None or i < before or not ok[i - 2 * period: i + LATENCY_SEARCH].all()
                or in_gap(onset, onset + 1)):
            skipped.append(key)     # the recorder, or we, were late around this onset
            continue
        quiet = audio[i - before: i][ok[i - before: i]]
        assert np.all(quiet == 0.0), f"note {key} at {t}: not silent before its note-on"
        nz = np.flatnonzero(audio[i: i + LATENCY_SEARCH] != 0.0)
        assert nz.size, f"note {key} at {t}: no sound within {LATENCY_SEARCH} frames"
        latencies.append(int(nz[0]))
        f0 = 440.0 * 2.0 ** ((key - 69) / 12.0)
        a, b = (where(onset + int(w * fs)) for w in PITCH_WINDOW_S)
        lo, hi = _longest_run(ok[a:b])
        if hi - lo < int(PITCH_MIN_S * fs):
            unpitched.append(key)   # the recorder was late too often in the note's window
            continue
        x = audio[a + lo: a + hi]
        hz = A.pitch_hz(x, fs, min_period_s=0.7 / f0, max_period_s=1.4 / f0)
        cents.append(1200.0 * np.log2(hz / f0))
    latencies = np.array(latencies)
    cents = np.array(cents)
    playback = stream.playback_latency_frames()

    # Sample for sample: the recording against the offline path with the same MIDI
    # frames, note by note (from one all-sound-off to the next), except notes during
    # which our callback missed a period.
    offline = _offline_render(sent["events"], first, int(at(max(absolute.values()))) + fs, fs)
    cuts = [at(absolute[rel]) for rel in cut_frames] + [offline.size]
    identical, excused = 0, 0
    for lo, hi in zip(cuts[:-1], cuts[1:]):
        if in_gap(lo, hi):
            excused += 1
            continue
        sel = ok & (pos >= lo) & (pos < hi)
        assert np.count_nonzero(sel) > 0.5 * (hi - lo)
        diff = np.flatnonzero(audio[sel] != offline[pos[sel]])
        assert diff.size == 0, (f"note from frame {lo}: {diff.size} samples differ from the "
                                f"offline render, first at {pos[sel][diff[0]] - lo}")
        identical += 1

    print(f"\n[jack] end to end: {len(latencies)} of {len(onsets)} notes measured (late around "
          f"{skipped or 'none'}; our missed periods in the run: {len(gaps)}; MIDI messages "
          f"lost in them: {lost}; the sender was late {sent['late']} times (events it may have "
          f"repeated: {sent['repeatable']}), the recorder's "
          f"frame time stepped irregularly {meta['irregular_steps']} times); MIDI-to-audio "
          f"latency (sender's frame -> first non-zero sample of our output, same graph cycle) "
          f"{latencies.min()}..{latencies.max()} frames = {1e3 * latencies.min() / fs:.3f}.."
          f"{1e3 * latencies.max() / fs:.3f} ms (+ the playback latency JACK reports for our "
          f"outputs, {playback} frames = {1e3 * playback[1] / fs:.2f} ms, to a speaker); pitch "
          f"error cents {np.round(cents, 1).tolist()} (no trusted stretch of "
          f"{PITCH_MIN_S} s for {unpitched or 'none'}); {identical} of {len(cuts) - 1} notes "
          f"identical to the offline render sample for sample ({excused} excused: a missed "
          f"period)")
    assert len(latencies) >= MIN_MEASURED_NOTES
    assert len(cents) >= MIN_MEASURED_NOTES, unpitched
    assert latencies.max() - latencies.min() <= 1, latencies
    assert 0 <= latencies.min() <= stream.buffer_size
    assert np.all(np.abs(cents) <= PITCH_TOLERANCE_CENTS), cents
    assert identical >= MIN_IDENTICAL_NOTES
    assert excused <= len(gaps)

    seg = int(CC_SEGMENT_S * fs)

    def segment(k):                 # the last 0.45 s of CC segment k (settled)
        p = at(absolute[cc_t]) + k * seg + int(0.5 * fs)
        a, b = where(p), where(p + int(0.45 * fs))
        return _trusted(audio[a:b], ok[a:b], int(0.15 * fs))

    far, near, weak = segment(0), segment(1), segment(2)
    c_far, c_near = _centroid_hz(far, fs), _centroid_hz(near, fs)
    r_near, r_weak = _rms(near), _rms(weak)
    tone_far, tone_near = _periodicity(far, fs), _periodicity(near, fs)
    print(f"[jack] CC74 {CC74_FAR}->{CC74_NEAR}: periodicity {tone_far:.3f} -> {tone_near:.3f}, "
          f"spectral centroid {c_far:.0f} -> {c_near:.0f} Hz; CC1 {CC1_STRONG}->{CC1_WEAK}: "
          f"level {20 * np.log10(r_near):.1f} -> {20 * np.log10(r_weak):.1f} dBFS")
    # The heavy bow far from the bridge is above Schelleng's maximum (it grows as 1/beta):
    # a scratch; moved toward the bridge it is a clean Helmholtz tone (offline 0.31 -> 1.00).
    assert tone_far < 0.8 < 0.98 < tone_near
    assert r_weak < 0.85 * r_near          # less bow force: quieter (offline: x0.75)
