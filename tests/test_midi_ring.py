"""The rtmidi -> audio-callback MIDI ring (rt_kernels._ring_period, engine/adapters/midi_ring.py).

Offline: the callback is called through its C entry as PortAudio calls it (not an
offline period: the ring is read only by live periods), with arrival times on
the ring clock (_native.ring_clock: on Linux CLOCK_MONOTONIC, what
``time.monotonic_ns()`` reads).
"""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest
from numba import njit

from undertone.engine.adapters import _native as N
from undertone.engine.adapters import jack_rt as J
from undertone.engine.adapters import midi_ring as MR
from undertone.engine.adapters import portaudio_rt as PR
from undertone.engine.adapters import rt_kernels as RK
from undertone.engine.model import presets
from undertone.engine.runtime import events as E
from undertone.engine.runtime.engine import Engine

RATE = 48000
N_FRAMES = 128
PERIOD_NS = N_FRAMES * 1_000_000_000 // RATE


def _state():
    inst = dataclasses.replace(presets.load_instrument("violin-g"), mode="poly", voices=8,
                               bowing="player")
    engine = Engine(inst)
    engine.activate(float(RATE), N_FRAMES, channels=2)
    state = J.CallbackState(engine)
    PR.bind_portaudio(state, 2, float(RATE))
    return engine, state


def _call(state):
    out = np.zeros((N_FRAMES, 2), dtype=np.float32)
    ti = np.zeros(3)
    PR.PA_CALLBACK(PR.entry_points()["process"].address)(
        None, out.ctypes.data, N_FRAMES, ti.ctypes.data, 0, state.address)
    return out


def _rows(state, kind):
    n = int(state.events.shape[0])
    rows = state.events[:n]
    return rows[rows[:, E.EV_KIND] == kind]


@njit
def _compiled_clock_ns(tab):
    return RK._clock_ns(tab)


def test_the_callback_reads_the_clock_the_midi_thread_stamps_with():
    """_native.ring_clock: the compiled callback's reading (clock_gettime through its
    address) falls between two readings of the MIDI thread's Python clock."""
    kind, fn, clock_id, py_ns = N.ring_clock()
    assert kind == N.CLOCK_GETTIME and fn != 0 and clock_id == time.CLOCK_MONOTONIC
    assert py_ns is time.monotonic_ns
    _, state = _state()
    tab = state.table
    assert tab[J.T_CLOCK_KIND] == kind and tab[J.T_FN_CLOCK] == fn
    _compiled_clock_ns(tab)                         # compiled before it is timed
    for _ in range(100):
        before = py_ns()
        got = _compiled_clock_ns(tab)
        after = py_ns()
        assert before <= got <= after


def test_a_performance_counter_reads_in_ns_as_python_converts_it():
    """The Windows path (QueryPerformanceCounter at its frequency) with a stand-in of
    the same C shape, libc's time(&t) at 1 Hz; and the conversion against exact
    integer arithmetic for counts up to 95 years at 3.58 MHz .. 9 GHz."""
    import ctypes

    tab = np.zeros(J.TABLE_SIZE, dtype=np.int64)
    tab[J.T_CLOCK_KIND] = N.QPC
    tab[J.T_FN_CLOCK] = ctypes.cast(ctypes.CDLL(None).time, ctypes.c_void_p).value
    tab[J.T_CLOCK_ID] = 1
    # libc's time() reads the coarse real-time clock (Linux's vDSO), which trails
    # time.time() by up to a tick: at a second's turn it still says the last one
    coarse = getattr(time, "CLOCK_REALTIME_COARSE", None)
    seconds = ((lambda: int(time.clock_gettime(coarse))) if coarse is not None
               else (lambda: int(time.time())))
    before = seconds()
    got = _compiled_clock_ns(tab)
    assert before * 10**9 <= got <= (seconds() + 1) * 10**9 and got % 10**9 == 0
    rng = np.random.default_rng(7)
    for freq in (3_579_545, 10_000_000, 2_400_000_000, 9_000_000_000):
        top = min(2**62, freq * 3 * 10**9)       # 95 years of uptime (ns then fit in int64)
        for count in [0, 1, freq - 1, freq, top, *rng.integers(0, top, 50).tolist()]:
            assert _qpc_ns(np.int64(count), np.int64(freq)) == count * 10**9 // freq


@njit
def _qpc_ns(count, freq):
    return RK.qpc_ns(count, freq)


def _arrivals_then_a_period(keys):
    """Ten note-ons that arrived 1.5 .. 0.6 ms ago and one not due yet, then a period;
    again (a fresh engine) while the system took more than 1 ms to run that period:
    the frames below need it within 1.17 ms."""
    for _ in range(20):
        engine, state = _state()
        writer = MR.RingWriter(state)
        _call(state)
        state.events[:] = -1.0
        t = time.monotonic_ns()
        arrivals = [t - 1_500_000 + k * 100_000 for k in range(10)]   # 0.1 ms apart
        for a, key in zip(arrivals, keys):
            assert writer.push(bytes((0x90, key, 100)), a)
        late = t + 50 * PERIOD_NS                       # not due yet: waits in the ring
        assert writer.push(bytes((0x90, 80, 100)), late)
        state.ctr[J.C_MR_START_NS] = 0                  # the period starts at the call
        _call(state)
        start = int(state.ctr[J.C_MR_START_NS])
        if start - t < 1_000_000:
            return engine, state, t, arrivals, start
    raise AssertionError("the period never ran within 1 ms of the arrivals")


def test_messages_land_one_period_after_arrival_at_their_frame():
    keys = [55 + k for k in range(10)]
    engine, state, t, arrivals, start = _arrivals_then_a_period(keys)
    assert start >= t
    ons = _rows(state, E.NOTE_ON)
    assert ons[:, E.EV_KEY].tolist() == keys
    want = [min(max((a + PERIOD_NS - start) * RATE // 1_000_000_000, 0), N_FRAMES - 1)
            for a in arrivals]
    assert ons[:, E.EV_OFFSET].astype(int).tolist() == want
    # 0.1 ms apart = 4.8 frames apart (one period of latency, constant), none clamped
    assert want[0] > 0 and want[-1] < N_FRAMES - 1, (want, start - t)
    assert np.all(np.diff(want) >= 4) and np.all(np.diff(want) <= 5), want
    assert state.ctr[J.C_MR_MESSAGES] == 10
    assert state.ctr[J.C_MR_HEAD] - state.ctr[J.C_MR_TAIL] == 1
    assert engine.sounding_voices() == 8            # 10 note-ons on 8 voices


def test_a_burst_of_10000_controllers_never_loses_a_note_off():
    engine, state = _state()
    writer = MR.RingWriter(state)
    _call(state)
    t = time.monotonic_ns() - PERIOD_NS
    notes, ccs = 0, 0
    keys = (55, 59, 62, 67)
    for i in range(10_000):
        assert writer.push(bytes((0xB0, 1, i % 128)), t + i)
        ccs += 1
        if i % 1000 == 10:                          # a note-on, then its note-off
            key = keys[(i // 1000) % 4]
            assert writer.push(bytes((0x90, key, 90)), t + i)
            assert writer.push(bytes((0x80, key, 0)), t + i)
            notes += 2
    state.events[:] = -1.0
    state.ctr[J.C_MR_START_NS] = 0
    _call(state)
    room = state.events.shape[0] // J.MR_ROWS_PER_MSG
    kept_cc = room - notes
    assert state.ctr[J.C_MR_DROPPED] == ccs - kept_cc       # the oldest controllers
    assert state.ctr[J.C_MR_MESSAGES] == notes + kept_cc
    assert state.ctr[J.C_MR_TAIL] == state.ctr[J.C_MR_HEAD]  # nothing left behind
    assert len(_rows(state, E.NOTE_ON)) == notes // 2
    assert len(_rows(state, E.NOTE_OFF)) == notes // 2       # every note-off
    assert state.ctr[J.C_DROPPED] == 0


def test_ring_full_drops_controllers_and_waits_with_notes():
    engine, state = _state()
    writer = MR.RingWriter(state)
    t = time.monotonic_ns() - 10 * PERIOD_NS
    cap = J.MIDI_RING
    for i in range(cap):
        assert writer.push(bytes((0xB0, 1, i % 128)), t)
    assert not writer.push(bytes((0xB0, 1, 5)), t)           # full: dropped, counted
    assert state.ctr[J.C_MR_FULL] == 1
    done = []
    th = threading.Thread(target=lambda: done.append(writer.push(bytes((0x80, 60, 0)), t)))
    th.start()
    time.sleep(0.05)
    assert not done                                          # a note-off waits for room
    _call(state)                                             # the callback makes room
    th.join(timeout=2.0)
    assert done == [True]
    assert state.ctr[J.C_MR_FULL] == 1


def test_a_full_ring_drops_note_less_messages_and_keeps_note_messages():
    """The ring's one rule (rt_kernels._keeps_notes, through the push's C entry): with the
    ring full, note on/off, sustain, sostenuto and channel-mode messages wait (MR_WAIT);
    everything else is dropped and counted (MR_DROPPED, C_MR_FULL)."""
    _, state = _state()
    msg = np.zeros(J.MIDI_RING_BYTES, dtype=np.uint8)
    calls = state.calls
    fill = [calls.mring_push(state.ctr, state.mring_t, state.mring_b, i, msg, 3)
            for i in range(J.MIDI_RING)]
    assert fill == [J.MR_PUSHED] * J.MIDI_RING
    kept = ((0x90, 60, 1), (0x80, 60, 0), (0x9F, 1, 0), (0xB0, 64, 0), (0xB0, 66, 0),
            (0xB3, 120, 0), (0xB0, 123, 0), (0xB0, 127, 0))
    dropped = ((0xB0, 1, 3), (0xB0, 65, 0), (0xB0, 119, 0), (0xE0, 0, 64), (0xD0, 3),
               (0xC0, 1), (0xA0, 60, 3))
    for expect, messages in ((J.MR_WAIT, kept), (J.MR_DROPPED, dropped)):
        for m in messages:
            msg[: len(m)] = m
            got = calls.mring_push(state.ctr, state.mring_t, state.mring_b, 0, msg, len(m))
            assert got == expect, m
    assert state.ctr[J.C_MR_FULL] == len(dropped)
    assert state.ctr[J.C_MR_HEAD] == J.MIDI_RING                 # nothing more went in


# --- live: rtmidi's JACK API -> the ring -> our output, for both drivers ---------------------
# RtMidi's JACK backend stamps every message of a JACK cycle with one time (the cycle's,
# jack_get_time() in its process callback: the event's frame inside the cycle is
# dropped), so notes sent at arbitrary frames could not be told apart within a period
# whatever the ring does. The notes go out at period starts; what is measured is that
# the ring keeps the latency constant -- the old forwarder (a Python thread posting at
# the next period's start) jumped by whole periods with its polling and the GIL.
LIVE_NOTES = 20
LIVE_SPACING_S = 0.5
LIVE_SPREAD_MS = 1.0
LIVE_MIN_NOTES = 16          # of 20: a note in a period the VM made late is not measured
LIVE_MAX_LATENCY_FRAMES = 2 * N_FRAMES
LIVE_MAX_LOST = 3            # of 60 messages
# A late cycle of the graph (the VM's noise: the recorder began it more than LATE_FRAMES
# into the cycle, or the frame time skipped) spoils the notes whose sender period, ring
# hop or play period it may be: those are not measured. (Not JACK's xrun callback: in
# a Python client it takes the GIL from the process callback and feeds more xruns.)
LATE_FRAMES = N_FRAMES // 2
LATE_BEFORE_FRAMES = 2 * N_FRAMES
LATE_AFTER_FRAMES = 4 * N_FRAMES
LIVE_MIN_MEASURED = 10       # of 20 clear of late cycles


def _live_attempt(driver, tmp_path):
    """One live run: play, the recorder and the sender. Returns each note's latency in
    frames (-1 where its clock sample was not recorded), whether a late cycle fell near
    it, play's --stats and the number of messages sent."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    import json
    import os
    import signal
    import subprocess
    import sys

    import pytest

    from console import UNDERTONE
    from rt_tools.jackd import jack_env, server_running
    from test_portaudio_rt import _unavailable

    if not server_running():
        _unavailable("no JACK server running (scripts/test.sh starts one)")
    try:
        import jack  # noqa: F401  (sender and recorder)
        import rtmidi
    except ImportError as exc:
        _unavailable(f"{exc.name} is not installed")
    if rtmidi.API_UNIX_JACK not in rtmidi.get_compiled_api():
        _unavailable("python-rtmidi has no JACK API")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    tools = os.path.join(root, "tests", "rt_tools")
    env = {**jack_env(), "PYTHONPATH": root}
    client = f"ut_ring_{driver}"
    stats = tmp_path / "stats.json"
    play = subprocess.Popen([UNDERTONE, "play", "--driver", driver, "--client-name", client,
                             "--virtual-midi", "ut_keys", "--duration", "60", "--stats",
                             str(stats)], cwd=root, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    rec = None
    try:
        first = play.stdout.readline()
        assert first.startswith("playing"), (first, play.stderr.read() if play.poll() else "")
        time.sleep(0.5)
        ports = subprocess.run(["jack_lsp"], env=env, capture_output=True, text=True,
                               timeout=10).stdout.splitlines()
        midi = [p for p in ports if p.endswith(":ut_keys")]
        out = [p for p in ports if p.startswith(f"{client}:out")]
        assert len(midi) == 1 and out, ports
        events = []
        for i in range(LIVE_NOTES):
            t = int((0.3 + i * LIVE_SPACING_S) * RATE) // N_FRAMES * N_FRAMES
            events.append((t - int(0.2 * RATE) // N_FRAMES * N_FRAMES, [0xB0, 120, 0]))
            events.append((t, [0x90, 60 + i % 12, 100]))
            events.append((t + int(0.3 * RATE), [0x80, 60 + i % 12, 0]))
        events.sort(key=lambda e: e[0])
        (tmp_path / "sched.json").write_text(json.dumps({"events": events}))
        rec = subprocess.Popen([sys.executable, os.path.join(tools, "recorder.py"),
                                str(tmp_path / "rec.npy"), "--from", out[0], "--name",
                                f"ut_rec_{driver}"], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env=env)
        assert rec.stdout.readline().strip() == "ready"
        snd = subprocess.run([sys.executable, os.path.join(tools, "sender.py"),
                              str(tmp_path / "sched.json"), str(tmp_path / "sent.json"),
                              "--to", midi[0], "--clock-to", f"ut_rec_{driver}:clock",
                              "--name", f"ut_snd_{driver}"], env=env, capture_output=True,
                             text=True, timeout=120)
        assert snd.returncode == 0, snd.stderr
        time.sleep(0.5)
        rec.communicate("stop\n", timeout=60)
        play.send_signal(signal.SIGINT)
        play.communicate(timeout=20)
    finally:
        for p in (play, rec):
            if p is not None and p.poll() is None:
                p.kill()
    assert play.returncode == 0
    sent = json.loads((tmp_path / "sent.json").read_text())
    r = np.load(tmp_path / "rec.npy")
    audio, clock = r[:, 0], r[:, 1].astype(np.int64)
    rec_meta = json.loads((tmp_path / "rec.json").read_text())
    frames = np.array(rec_meta["frame_times"], dtype=np.int64)
    steps = np.diff(frames, prepend=frames[:1] - N_FRAMES) % (1 << 32)
    late = frames[(np.array(rec_meta["late_frames"]) > LATE_FRAMES) | (steps != N_FRAMES)]
    lat, spoiled = [], []
    for frame, data in sent["events"]:
        if data[0] != 0x90:
            continue
        since = (late - frame) % (1 << 32)
        spoiled.append(bool(np.any((since <= LATE_AFTER_FRAMES) |
                                   (since >= (1 << 32) - LATE_BEFORE_FRAMES))))
        hit = np.flatnonzero(clock == frame % (1 << 24))
        if hit.size != 1:
            lat.append(-1)
            continue
        nz = np.flatnonzero(audio[hit[0]: hit[0] + 4 * N_FRAMES] != 0.0)
        lat.append(int(nz[0]) if nz.size else 10 ** 6)
    return (np.array(lat), np.array(spoiled, dtype=bool), json.loads(stats.read_text()),
            len(events), late.size)


def _live_run(driver, tmp_path):
    lat, spoiled, data, sent, late = _live_attempt(driver, tmp_path)
    measured = lat[~spoiled & (lat >= 0)]
    assert measured.size >= LIVE_MIN_MEASURED, (lat, spoiled, late)
    med = float(np.median(measured))
    close = np.abs(lat - med) <= 0.5 * LIVE_SPREAD_MS * RATE / 1000
    print(f"\n[ring] {driver}: MIDI (rtmidi JACK API) -> audio latency frames {lat.tolist()} "
          f"(median {1e3 * med / RATE:.2f} ms; {int(close.sum())} of {lat.size} within "
          f"{LIVE_SPREAD_MS} ms; {int(spoiled.sum())} with a late cycle near); ring messages "
          f"{data['midi_ring_messages']}, dropped {data['midi_ring_dropped']}; xruns "
          f"{data['xruns']}, late cycles {late}")
    # RtMidi's own JACK client loses what was sent in a cycle it missed (the VM's noise)
    assert sent - LIVE_MAX_LOST <= data["midi_ring_messages"] <= sent
    assert data["midi_ring_dropped"] == 0
    # a note off the median is the ring's fault unless a late cycle fell near it
    assert (~close & ~spoiled).sum() <= LIVE_NOTES - LIVE_MIN_NOTES, (lat, spoiled)
    assert 0 <= med <= LIVE_MAX_LATENCY_FRAMES


@pytest.mark.live
def test_live_rtmidi_notes_keep_a_constant_latency_portaudio(tmp_path):
    _live_run("portaudio", tmp_path)


@pytest.mark.live
def test_live_rtmidi_notes_keep_a_constant_latency_jack(tmp_path):
    _live_run("jack", tmp_path)


# --- live: the MIDI input's owner goes away; play keeps playing and says so -------------------
# The owner: a JACK client with one MIDI output (what a USB keyboard's bridge, or another
# program, looks like to play). With --driver portaudio, --midi-in reaches it through
# rtmidi's JACK API (the ring's MIDI thread watches the port list); with --driver jack it
# is a JACK MIDI connection (play's wait loop watches it). Both: once a second at most.
# The owner clears its buffer every cycle, as a MIDI source does (a python-jack client
# without a process callback stalls every client downstream of it: measured here).
OWNER = """
import sys, jack
c = jack.Client(sys.argv[1], no_start_server=True)
port = c.midi_outports.register("keys")
c.set_process_callback(lambda frames: port.clear_buffer())
with c:
    print("ready", flush=True)
    sys.stdin.readline()
"""
LOSS_DURATION_S = 6.0
LOSS_KILL_AT_S = 1.5


def _port_loss_run(driver, tmp_path):
    import json
    import os
    import signal
    import subprocess
    import sys

    from console import UNDERTONE
    from rt_tools.jackd import jack_env, server_running
    from test_portaudio_rt import _unavailable

    if not server_running():
        _unavailable("no JACK server running (scripts/test.sh starts one)")
    try:
        import jack  # noqa: F401  (the owner)
        import rtmidi
    except ImportError as exc:
        _unavailable(f"{exc.name} is not installed")
    if driver == "portaudio" and rtmidi.API_UNIX_JACK not in rtmidi.get_compiled_api():
        _unavailable("python-rtmidi has no JACK API")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {**jack_env(), "PYTHONPATH": root}
    owner_name = f"ut_owner_{driver}"
    port = f"{owner_name}:keys"
    stats = tmp_path / "stats.json"
    owner = subprocess.Popen([sys.executable, "-c", OWNER, owner_name], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    play = None
    try:
        assert owner.stdout.readline().strip() == "ready", owner.stderr.read()
        play = subprocess.Popen([UNDERTONE, "play", "--driver", driver, "--client-name",
                                 f"ut_loss_{driver}", "--midi-in", port, "--duration",
                                 str(LOSS_DURATION_S), "--stats", str(stats)], cwd=root,
                                env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        first = play.stdout.readline()
        assert first.startswith("playing"), (first, play.stderr.read() if play.poll() else "")
        time.sleep(LOSS_KILL_AT_S)
        # The owner is killed and its port vanishes. SIGINT: Python unwinds and the client
        # closes (as when a program quits or a USB bridge drops a device). A SIGKILLed
        # client instead stays in the graph until jackd times it out: the whole server
        # (every client, play's too) misses cycles meanwhile -- not what is tested here.
        owner.send_signal(signal.SIGINT)
        owner.wait(timeout=10)
        time.sleep(0.5)
        assert play.poll() is None                   # still playing
        out, err = play.communicate(timeout=LOSS_DURATION_S + 20)
    finally:
        for p in (play, owner):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=10)
    lines = [ln for ln in err.splitlines() if port in ln]
    print(f"\n[port loss] {driver}: {lines}")
    assert play.returncode == 0, err
    assert len(lines) == 1 and "went away" in lines[0], err
    assert out.startswith("played"), out
    data = json.loads(stats.read_text())
    assert data["midi_port"] == port
    assert data["midi_port_lost"] is True
    # reported within about a second of the kill (the port list is read once a second)
    assert LOSS_KILL_AT_S - 0.5 <= data["midi_port_lost_after_s"] <= LOSS_KILL_AT_S + 3.0, data
    assert data["seconds"] >= LOSS_DURATION_S - 0.5          # played to the end
    expect = data["seconds"] * data["sample_rate"] / data["buffer_size"]
    assert data["callbacks"] >= 0.9 * expect, data           # the audio kept running


@pytest.mark.live
def test_live_midi_port_loss_keeps_playing_portaudio(tmp_path):
    _port_loss_run("portaudio", tmp_path)


@pytest.mark.live
def test_live_midi_port_loss_keeps_playing_jack(tmp_path):
    _port_loss_run("jack", tmp_path)


def test_port_loss_is_seen_once_a_second_at_most_and_reported_once(monkeypatch):
    """Offline, with a stand-in for python-rtmidi: the MIDI thread reads the port list at
    most every PORT_CHECK_S, reports a vanished port once (on_lost) and keeps running."""
    import sys
    import types

    ports = ["keys:out"]
    calls = []

    class FakeIn:
        def __init__(self, api, name):
            pass

        def ignore_types(self, **kw):
            pass

        def get_ports(self):
            calls.append(time.monotonic())
            return list(ports)

        def open_port(self, i):
            pass

        def open_virtual_port(self, name):
            pass

        def get_message(self):
            return None

        def close_port(self):
            pass

    monkeypatch.setitem(sys.modules, "rtmidi", types.SimpleNamespace(
        MidiIn=FakeIn, API_UNSPECIFIED=0, API_UNIX_JACK=3))
    monkeypatch.setattr(MR, "PORT_CHECK_S", 0.05)
    backend = types.SimpleNamespace(api="UNIX_JACK")
    lines = []
    inp = MR.RtMidiRingInput(backend, "keys:out", None, None, on_lost=lines.append)
    calls.clear()                                   # the open's own look-up
    t0 = time.monotonic()
    inp.start()
    try:
        time.sleep(0.3)
        assert not inp.lost and not lines
        ports.clear()                               # the owner is gone
        time.sleep(0.3)
        assert inp.lost and len(lines) == 1, lines
        assert "'keys:out'" in lines[0] and "went away" in lines[0]
        n = len(calls)
        time.sleep(0.2)
        assert len(calls) == n                      # no more look-ups once lost
        assert inp._thread.is_alive()               # still forwarding (nothing, here)
        assert len(calls) <= (time.monotonic() - t0) / MR.PORT_CHECK_S + 1
        st = inp.port_stats()
        assert st["midi_port"] == "keys:out" and st["midi_port_lost"] is True
        assert 0.2 <= st["midi_port_lost_after_s"] <= 0.5
    finally:
        inp.stop()
    virtual = MR.RtMidiRingInput(backend, None, "ut_keys", None, on_lost=lines.append)
    calls.clear()
    virtual.start()
    time.sleep(0.2)
    virtual.stop()
    assert not calls and not virtual.port_stats()["midi_port_lost"]   # nothing to lose
