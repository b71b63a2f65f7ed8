"""MIDI-to-audio latency of the real-time path, end to end through JACK.

    .venv/bin/python benchmarks/latency.py [--json FILE] [--periods 64,128,256]
                                           [--modes async,sync]
                                           [--paths jack-midi,rtmidi-jack,rtmidi-portaudio]

Three MIDI paths (``--paths``, default all three; a "path" column tells them apart):

- ``jack-midi``: JACK MIDI into the JACK driver (sample-accurate), below.
- ``rtmidi-jack``: rtmidi input (rtmidi's JACK API: a virtual port opened by
  ``undertone play --driver jack --virtual-midi NAME``) on the JACK driver, through
  the MIDI ring (engine/adapters/midi_ring.py).
- ``rtmidi-portaudio``: the same rtmidi input on the PortAudio driver, on
  PortAudio's JACK host API (``--host-api JACK --block-size P``).

The two rtmidi paths run ``undertone play`` as a user does, in its own process
(as tests/test_midi_ring.py::_live_run), and send each run's notes twice over:
once at offsets spread over the period (as the jack-midi rows) and once at
period starts. RtMidi's JACK backend stamps every message of a JACK cycle with
one time (the cycle's: the frame inside it is dropped), so notes at arbitrary
offsets arrive at a latency that spreads by up to a period -- what a player of a
USB keyboard on that backend gets, reported as it is ("in-graph" / "spread"); the
notes at period starts show what the ring itself adds ("period starts"), which
is constant. The rtmidi rows' total adds the playback latency JACK reports for
the output port (``jack_lsp -l``); we and RtMidi's client are other processes, so
our own missed periods come from play's --stats (``our_missed_periods``), not per
note: a note near one would show as an outlier, never be skipped.

For each JACK period (and each of JACK2's two modes: the default asynchronous
one, and synchronous ``jackd -S``) this starts its own server
(``jackd -n undertone-lat-P -R [-S] -d dummy -r 48000 -p P``), opens the engine's
JACK client (engine/adapters/jack_rt.py, a poly instrument), and runs the
end-to-end test's helper processes (tests/rt_tools): sender.py writes note-ons at
known frames, spread over the whole period, to ``undertone:midi_in``; recorder.py
records ``undertone:out_1`` beside the sender's frame clock. Per note, the
in-graph latency is the distance from the note's frame to the first non-zero
sample of our output (sender, engine and recorder run in the same graph cycle).
The total is that plus the playback latency JACK reports for our output port
(what the DAC adds) plus the capture latency of our MIDI input (what a MIDI
source upstream reports; 0 for a software sender).

A dummy-driver server paces its cycles by a timer like real hardware, so the
figures are those of a real card with the same period; this VM occasionally
misses a cycle (shared/REALTIME.md): notes whose onset falls near a period that
we, the sender or the recorder missed are skipped and counted.

``measure()`` returns one dict per (period, mode); ``markdown(rows)`` renders them.
"""

from __future__ import annotations

import argparse
import ctypes
import dataclasses
import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
TOOLS = os.path.join(ROOT, "tests", "rt_tools")
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))
from rt_tools.jackd import stop_process  # noqa: E402  (the real-time tests' own helper)
from undertone.engine.studies import private_jack  # noqa: E402

SAMPLE_RATE_HZ = 48000
PERIODS_FRAMES = (64, 128, 256)
VOICES = 8
KEYS = (55, 57, 59, 60, 62, 64, 65, 67)     # the violin-g poly instrument plays these well
NOTES = 16                                  # per run; offsets spread over the period
START_S = 0.3                               # first note after the sender's start
SPACING_S = 0.5                             # note to note
HOLD_S = 0.25                               # note-on to note-off
SILENCE_BEFORE_S = 0.15                     # all-sound-off this long before each note-on
VELOCITY = 100
LEAD_S = 0.5                                # the sender's start: first period + this
SEARCH_PERIODS = 4                          # the first sound must come within 4 periods
SERVER_TIMEOUT_S = 10.0
U32 = 1 << 32                               # JACK frame times are uint32
CLOCK_WRAP = 1 << 24                        # tests/rt_tools/sender.py's frame clock


def _align(frames: float, period_frames: int) -> int:
    """The next multiple of the period: the schedule is laid out in whole periods, so a
    note's frame modulo the period is its offset inside the JACK period."""
    return int(-(-int(frames) // period_frames) * period_frames)


def _spread_offsets(period_frames: int) -> list[int]:
    """offsets 0 .. P-1 evenly: the first and the last frame of the period included"""
    return [round(i * (period_frames - 1) / (NOTES - 1)) for i in range(NOTES)]


def _schedule(period_frames: int, fs: int, offsets=None):
    """[(frame, bytes)] sorted, relative to the sender's start; [(frame, key)] note-ons.
    ``offsets``: each note's frame inside its period (default: spread over the period)."""
    events, onsets = [], []
    silence = int(SILENCE_BEFORE_S * fs)
    base, spacing = _align(START_S * fs, period_frames), _align(SPACING_S * fs, period_frames)
    if offsets is None:
        offsets = _spread_offsets(period_frames)
    for i, offset in enumerate(offsets):
        t = base + i * spacing + int(offset)
        key = KEYS[i % len(KEYS)]
        # all-sound-off twice, 4 periods apart: one copy may be lost in a missed period
        for dt in (silence, silence - 4 * period_frames):
            events.append((t - dt, [0xB0, 120, 0]))
        events.append((t, [0x90, key, VELOCITY]))
        events.append((t + int(HOLD_S * fs), [0x80, key, 0]))
        onsets.append((t, key))
    events.sort(key=lambda e: e[0])
    return events, onsets


def _trusted(clock, own, period_frames):
    """Per sample: True where the recorded period can be trusted -- the sender's clock
    counts on by one inside it and across both edges, and equals the recorder's own frame
    time (as in tests/test_realtime_jack.py: a late client can pair one cycle's audio
    with the next cycle's clock, next to a step of the clock)."""
    rows = len(clock) // period_frames
    c = clock[: rows * period_frames].reshape(rows, period_frames)
    o = own[: rows * period_frames].reshape(rows, period_frames)
    inner = np.all(np.diff(c, axis=1) % CLOCK_WRAP == 1, axis=1) & np.all(c == o, axis=1)
    edge = np.zeros(rows + 1, dtype=bool)
    edge[1:rows] = (c[1:, 0] - c[:-1, -1]) % CLOCK_WRAP == 1
    ok = np.zeros(len(clock), dtype=bool)
    ok[: rows * period_frames] = np.repeat(inner & edge[:rows] & edge[1:], period_frames)
    return ok


# --- processes ------------------------------------------------------------------------------
def _env(server: str) -> dict:
    return private_jack.server_env(server)     # no client may start a server behind our back


def _stop(proc) -> None:
    if proc is not None:
        stop_process(proc)


def _start_server(period_frames: int, sync: bool, env: dict, log_path: str):
    return private_jack.start(env, log_path, sample_rate_hz=SAMPLE_RATE_HZ,
                              period_frames=period_frames, sync=sync)


def _start_tool(args, env):
    """A tests/rt_tools helper in its own process (its Python callback must not share our
    GIL), once it prints "ready"."""
    p = subprocess.Popen([sys.executable, *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    line = p.stdout.readline().strip()
    if line != "ready":
        _stop(p)
        raise RuntimeError(f"{os.path.basename(args[0])} did not start: {line} "
                           f"{p.stderr.read()[-300:]}")
    return p


def _port_latency(stream, port, mode) -> tuple[int, int]:
    """(min, max) frames JACK reports for one of the stream's ports (jack_rt exposes only
    the playback side of out_1; the MIDI input's capture side is read the same way)."""
    rng = (ctypes.c_uint32 * 2)()
    stream._jack.jack_port_get_latency_range(port, mode, ctypes.byref(rng))
    return int(rng[0]), int(rng[1])


def _load_run(paths):
    """(what the sender wrote, the recording, the recorder's metadata) of one run."""
    with open(paths["sent"]) as f:
        sent = json.load(f)
    with open(paths["rec"][:-4] + ".json") as f:
        rec_meta = json.load(f)
    return sent, np.load(paths["rec"]), rec_meta


def _analyse(events, onsets, sent, rec, gaps, period_frames, fs, search_periods=SEARCH_PERIODS):
    """Per measured note: (in-graph latency frames, note offset in its period); and the
    skipped notes by reason. ``gaps``: periods our callback missed, [(frame, lost)]
    (empty when unknown: play in another process)."""
    audio, clock, own = rec[:, 0], rec[:, 1].astype(np.int64), rec[:, 2].astype(np.int64)
    ok = _trusted(clock, own, period_frames)
    actual = {}                                    # scheduled frame -> frame written
    for (t, data), (frame, _) in zip(events, sent["events"]):
        if data[0] == 0x90:
            actual[t] = frame

    def in_gap(frame):
        """Near a period JACK ran without our callback (its MIDI is lost, the audio steps)."""
        for f, lost in gaps:
            d = (frame - f + U32 // 2) % U32 - U32 // 2
            if -(lost + 1) * period_frames <= d < period_frames:
                return True
        return False

    search = search_periods * period_frames
    before = int(SILENCE_BEFORE_S * fs) // 2
    in_graph, offsets, skipped = [], [], {}

    def skip(reason):
        skipped[reason] = skipped.get(reason, 0) + 1

    for t, _key in onsets:
        frame = actual.get(t)
        hits = (np.flatnonzero(clock == frame % CLOCK_WRAP) if frame is not None
                else np.zeros(0, dtype=np.int64))
        if frame is None or frame != (sent["start_frame"] + t) % U32:
            skip("sender late")                    # written at another frame than scheduled
        elif in_gap(frame):
            skip("our callback missed a period")
        elif hits.size != 1 or hits[0] < before or not ok[hits[0] - before: hits[0] + search].all():
            skip("recorder late")                  # its timing of these samples is not sure
        elif np.any(audio[hits[0] - before: hits[0]] != 0.0):
            skip("not silent before")              # both all-sound-offs lost
        else:
            nz = np.flatnonzero(audio[hits[0]: hits[0] + search] != 0.0)
            if nz.size:
                in_graph.append(int(nz[0]))
                offsets.append(t % period_frames)  # the note's frame inside its period
            else:
                skip("no onset")                   # the note-on itself was lost
    return in_graph, offsets, skipped


# --- one run --------------------------------------------------------------------------------
def _measure_one(period_frames: int, sync: bool, workdir: str) -> dict:
    from undertone.engine.model import presets
    from undertone.engine.adapters import _native as N
    from undertone.engine.adapters import jack_rt as J
    from undertone.engine.runtime.engine import Engine

    fs = SAMPLE_RATE_HZ
    server = f"undertone-lat-{period_frames}" + ("-sync" if sync else "")
    env = _env(server)
    tag = f"{period_frames}-{'sync' if sync else 'async'}"
    paths = {k: os.path.join(workdir, f"{k}-{tag}{ext}") for k, ext in
             (("jackd", ".log"), ("schedule", ".json"), ("sent", ".json"), ("rec", ".npy"))}
    events, onsets = _schedule(period_frames, fs)
    with open(paths["schedule"], "w") as f:
        json.dump({"events": events}, f)
    lead_frames = _align(LEAD_S * fs, period_frames)
    saved = {k: os.environ.get(k) for k in ("JACK_DEFAULT_SERVER", "JACK_NO_START_SERVER")}
    jackd = stream = recorder = sender = None
    try:
        jackd = _start_server(period_frames, sync, env, paths["jackd"])
        os.environ.update({k: env[k] for k in saved})     # libjack in this process reads them
        instrument = dataclasses.replace(presets.load_instrument("violin-g"), mode="poly",
                                         voices=VOICES)
        # connected to system:playback so that JACK computes the DAC's latency for out_1
        stream = J.JackStream(Engine(instrument), client_name="undertone",
                              connect_to_system=True)
        if (stream.sample_rate, stream.buffer_size) != (fs, period_frames):
            raise RuntimeError(f"server {server} runs {stream.sample_rate} Hz / "
                               f"{stream.buffer_size} frames")
        stream.start()
        recorder = _start_tool([os.path.join(TOOLS, "recorder.py"), paths["rec"],
                                "--from", stream.output_port_names[0], "--name", "ut_recorder",
                                "--max-s", "60"], env)
        # lead: a whole number of periods (+0.5 frame against float truncation in the sender)
        sender = _start_tool([os.path.join(TOOLS, "sender.py"), paths["schedule"],
                              paths["sent"], "--to", stream.midi_port_name,
                              "--clock-to", "ut_recorder:clock",
                              "--lead-s", repr((lead_frames + 0.5) / fs)], env)
        time.sleep(0.3)                 # JACK recomputes latencies after connections
        playback = stream.playback_latency_frames()
        capture = _port_latency(stream, stream._midi_port, N.JACK_CAPTURE_LATENCY)
        out, err = sender.communicate(timeout=120)
        if sender.returncode != 0 or "done" not in out:
            raise RuntimeError(f"sender failed: {err[-300:]}")
        time.sleep(0.3)                 # the last note's tail reaches the recorder
        out, err = recorder.communicate("stop\n", timeout=60)
        if recorder.returncode != 0:
            raise RuntimeError(f"recorder failed: {err[-300:]}")
        gaps = stream.missed_periods_log()
        stats = stream.stats()
    finally:
        for p in (sender, recorder):
            _stop(p)
        if stream is not None:
            stream.stop()
        _stop(jackd)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v

    sent, rec, rec_meta = _load_run(paths)
    in_graph, offsets, skipped = _analyse(events, onsets, sent, rec, gaps, period_frames, fs)
    lat = np.array(in_graph, dtype=np.int64)
    med = int(np.median(lat)) if lat.size else None
    total = med + playback[1] + capture[1] if lat.size else None
    period_ms = 1e3 * period_frames / fs
    return {
        "path": "jack-midi",
        "period_frames": period_frames, "period_ms": round(period_ms, 3),
        "sample_rate_hz": fs, "jack_mode": "sync" if sync else "async",
        "notes_sent": len(onsets), "notes_measured": int(lat.size),
        "notes_skipped": sum(skipped.values()), "skipped_reasons": skipped,
        "in_graph_frames": {"min": int(lat.min()), "median": med, "max": int(lat.max())}
        if lat.size else None,
        "in_graph_frames_all": lat.tolist(),
        "note_offsets_in_period_frames": offsets,
        "playback_latency_frames": list(playback),          # JACK's (min, max) for out_1
        "midi_capture_latency_frames": list(capture),       # JACK's (min, max) for midi_in
        "total_latency_frames": total,
        "total_latency_ms": round(1e3 * total / fs, 3) if total is not None else None,
        "spread_frames": int(lat.max() - lat.min()) if lat.size else None,
        "spread_ms": round(1e3 * int(lat.max() - lat.min()) / fs, 3) if lat.size else None,
        "constant_within_1_frame": bool(lat.size and np.all(np.abs(lat - med) <= 1)),
        "within_one_period_plus_0_5_ms": bool(total is not None
                                              and 1e3 * total / fs <= period_ms + 0.5),
        "our_missed_periods": stats["missed_periods"],
        "sender_late_events": sent["late"],
        "recorder_irregular_steps": rec_meta["irregular_steps"],
    }


PLAY_PATHS = {"rtmidi-jack": "jack", "rtmidi-portaudio": "portaudio"}   # path -> --driver
PATHS = ("jack-midi", *PLAY_PATHS)
VIRTUAL_PORT = "ut_lat_keys"
PLAY_CLIENT = "undertone"
PLAY_SEARCH_PERIODS = 8      # RtMidi's cycle stamp + the ring's one period: more than 4
PLAY_START_TIMEOUT_S = 120.0  # a cold kernel cache compiles first


def _undertone() -> str:
    exe = shutil.which("undertone", path=os.path.dirname(sys.executable))
    if exe is None:
        raise RuntimeError(f"no 'undertone' command beside {sys.executable} "
                           "(pip install -e .)")
    return exe


def _jack_lsp(env, *flags) -> str:
    r = subprocess.run(["jack_lsp", *flags], env=env, capture_output=True, text=True,
                       timeout=10)
    return r.stdout


def _lsp_latency(env, port: str, kind: str) -> tuple[int, int]:
    """(min, max) of ``port``'s "port KIND latency = [ a b ]" line of ``jack_lsp -l``."""
    lines = _jack_lsp(env, "-l", port).splitlines()
    for line in lines:
        line = line.strip()
        if line.startswith(f"port {kind} latency = ["):
            a, b = line.split("[", 1)[1].split("]", 1)[0].split()
            return int(a), int(b)
    raise RuntimeError(f"jack_lsp -l {port}: no {kind} latency ({' | '.join(lines)[-200:]})")


def _stats_cells(lat):
    lat = np.asarray(lat, dtype=np.int64)
    if not lat.size:
        return None
    return {"min": int(lat.min()), "median": int(np.median(lat)), "max": int(lat.max())}


def _measure_play(path: str, period_frames: int, sync: bool, workdir: str) -> dict:
    """One rtmidi row: ``undertone play --driver D --virtual-midi`` in its own process on
    its own server; notes at spread offsets and notes at period starts, one run."""
    fs = SAMPLE_RATE_HZ
    driver = PLAY_PATHS[path]
    server = f"undertone-lat-{path}-{period_frames}" + ("-sync" if sync else "")
    env = _env(server)
    tag = f"{path}-{period_frames}-{'sync' if sync else 'async'}"
    paths = {k: os.path.join(workdir, f"{k}-{tag}{ext}") for k, ext in
             (("jackd", ".log"), ("schedule", ".json"), ("sent", ".json"), ("rec", ".npy"),
              ("stats", ".json"))}
    spread = _spread_offsets(period_frames)
    offsets = spread + [0] * NOTES                 # spread notes, then period-start notes
    events, onsets = _schedule(period_frames, fs, offsets)
    with open(paths["schedule"], "w") as f:
        json.dump({"events": events}, f)
    lead_frames = _align(LEAD_S * fs, period_frames)
    argv = [_undertone(), "play", "--driver", driver, "--client-name", PLAY_CLIENT,
            "--preset", "violin", "--virtual-midi", VIRTUAL_PORT, "--stats", paths["stats"]]
    if driver == "portaudio":
        argv += ["--host-api", "JACK", "--block-size", str(period_frames),
                 "--sample-rate", str(fs)]
    jackd = play = recorder = sender = None
    try:
        jackd = _start_server(period_frames, sync, env, paths["jackd"])
        play = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        first = play.stdout.readline()          # "playing ..." once the audio runs
        if not first.startswith("playing"):
            _stop(play)
            raise RuntimeError(f"undertone play --driver {driver} did not start: "
                               f"{first.strip()} {play.stderr.read()[-300:]}")
        deadline = time.monotonic() + SERVER_TIMEOUT_S
        while True:
            ports = _jack_lsp(env).splitlines()
            midi = [p for p in ports if p.endswith(f":{VIRTUAL_PORT}")]
            outs = sorted(p for p in ports if p.startswith(f"{PLAY_CLIENT}:out"))
            if len(midi) == 1 and outs:
                break
            if time.monotonic() > deadline:
                raise RuntimeError(f"no {VIRTUAL_PORT} / {PLAY_CLIENT}:out* port: {ports}")
            time.sleep(0.2)
        recorder = _start_tool([os.path.join(TOOLS, "recorder.py"), paths["rec"],
                                "--from", outs[0], "--name", "ut_recorder", "--max-s", "60"],
                               env)
        sender = _start_tool([os.path.join(TOOLS, "sender.py"), paths["schedule"],
                              paths["sent"], "--to", midi[0],
                              "--clock-to", "ut_recorder:clock",
                              "--lead-s", repr((lead_frames + 0.5) / fs)], env)
        time.sleep(0.3)                 # JACK recomputes latencies after connections
        playback = _lsp_latency(env, outs[0], "playback")
        capture = _lsp_latency(env, midi[0], "capture")
        out, err = sender.communicate(timeout=120)
        if sender.returncode != 0 or "done" not in out:
            raise RuntimeError(f"sender failed: {err[-300:]}")
        time.sleep(0.3)
        out, err = recorder.communicate("stop\n", timeout=60)
        if recorder.returncode != 0:
            raise RuntimeError(f"recorder failed: {err[-300:]}")
        play.send_signal(signal.SIGINT)
        out, err = play.communicate(timeout=30)
        if play.returncode != 0:
            raise RuntimeError(f"undertone play exited with {play.returncode}: {err[-300:]}")
        with open(paths["stats"]) as f:
            stats = json.load(f)
    finally:
        for p in (sender, recorder, play):
            _stop(p)
        _stop(jackd)

    sent, rec, rec_meta = _load_run(paths)
    period_ms = 1e3 * period_frames / fs
    groups = {}
    for name, lo, hi in (("spread", 0, NOTES), ("period_start", NOTES, 2 * NOTES)):
        lat, offs, skipped = _analyse(events, onsets[lo:hi], sent, rec, [], period_frames,
                                      fs, PLAY_SEARCH_PERIODS)
        groups[name] = (np.array(lat, dtype=np.int64), offs, skipped)
    lat, offs, skipped = groups["spread"]
    lat0, _, skipped0 = groups["period_start"]
    med = int(np.median(lat)) if lat.size else None
    total = med + playback[1] + capture[1] if lat.size else None
    spread_frames = int(lat.max() - lat.min()) if lat.size else None
    spread0 = int(lat0.max() - lat0.min()) if lat0.size else None
    return {
        "path": path,
        "period_frames": period_frames, "period_ms": round(period_ms, 3),
        "sample_rate_hz": fs, "jack_mode": "sync" if sync else "async",
        "driver": driver,
        "notes_sent": NOTES, "notes_measured": int(lat.size),
        "notes_skipped": sum(skipped.values()), "skipped_reasons": skipped,
        "in_graph_frames": _stats_cells(lat),
        "in_graph_frames_all": lat.tolist(),
        "note_offsets_in_period_frames": offs,
        "spread_frames": spread_frames,
        "spread_ms": round(1e3 * spread_frames / fs, 3) if spread_frames is not None else None,
        "period_start_notes_sent": NOTES, "period_start_notes_measured": int(lat0.size),
        "period_start_skipped_reasons": skipped0,
        "period_start_frames": _stats_cells(lat0),
        "period_start_frames_all": lat0.tolist(),
        "period_start_spread_frames": spread0,
        "period_start_spread_ms": round(1e3 * spread0 / fs, 3) if spread0 is not None else None,
        "playback_latency_frames": list(playback),        # jack_lsp -l, our out port
        "midi_capture_latency_frames": list(capture),     # jack_lsp -l, RtMidi's port
        "total_latency_frames": total,
        "total_latency_ms": round(1e3 * total / fs, 3) if total is not None else None,
        "constant_within_1_frame": bool(lat.size and np.all(np.abs(lat - med) <= 1)),
        "within_one_period_plus_0_5_ms": bool(total is not None
                                              and 1e3 * total / fs <= period_ms + 0.5),
        "our_missed_periods": stats.get("missed_periods"),
        "our_xruns": stats.get("xruns"),
        "midi_ring_messages": stats.get("midi_ring_messages"),
        "midi_ring_dropped": stats.get("midi_ring_dropped"),
        "output_latency_s": stats.get("output_latency_s"),   # PortAudio's own figure
        "sender_late_events": sent["late"],
        "recorder_irregular_steps": rec_meta["irregular_steps"],
    }


def measure(periods=PERIODS_FRAMES, sync_modes=(False, True), paths=PATHS) -> list[dict]:
    """One row per (path, period, mode): see the module docstring. Raises RuntimeError
    (one line) when jackd, jack_wait, jack_lsp or JACK-Client (for the helper
    processes) is missing, or a path is unknown."""
    unknown = set(paths) - set(PATHS)
    if unknown:
        raise RuntimeError(f"unknown path(s) {', '.join(sorted(unknown))}; "
                           f"paths: {', '.join(PATHS)}")
    for tool in ("jackd", "jack_wait") + (("jack_lsp",) if set(paths) & set(PLAY_PATHS) else ()):
        if shutil.which(tool) is None:
            raise RuntimeError(f"benchmarks/latency.py needs {tool} "
                               "(Debian: apt-get install jackd2)")
    if importlib.util.find_spec("jack") is None:
        raise RuntimeError("benchmarks/latency.py needs JACK-Client (pip install JACK-Client)")
    rows = []
    with tempfile.TemporaryDirectory(prefix="undertone-latency-") as workdir:
        for path in PATHS:                         # in this order, whatever order was asked
            if path not in paths:
                continue
            for period_frames in periods:
                for sync in sync_modes:
                    if path == "jack-midi":
                        rows.append(_measure_one(int(period_frames), bool(sync), workdir))
                    else:
                        rows.append(_measure_play(path, int(period_frames), bool(sync),
                                                  workdir))
    return rows


# --- output ---------------------------------------------------------------------------------
COLUMNS = ("path", "period (frames)", "period (ms)", "JACK mode", "notes",
           "in-graph frames min/med/max (med ms)", "spread frames (ms)",
           "period-start notes: frames min/med/max, spread (ms)",
           "playback latency max (frames)", "MIDI capture latency max (frames)", "total (frames)",
           "total (ms)", "constant ±1 frame", "≤ 1 period + 0.5 ms")


def _minmedmax(g) -> str:
    return f"{g['min']}/{g['median']}/{g['max']}" if g else "-"


def _cells(r: dict) -> list[str]:
    g = r["in_graph_frames"]
    notes = f"{r['notes_measured']}/{r['notes_sent']}"
    if r["notes_skipped"]:
        notes += " (" + ", ".join(f"{n} {k}" for k, n in r["skipped_reasons"].items()) + ")"
    spread = g["max"] - g["min"] if g else None
    ps = r.get("period_start_frames")
    if ps:
        ps_cell = (f"{_minmedmax(ps)}, {ps['max'] - ps['min']} "
                   f"({1e3 * (ps['max'] - ps['min']) / r['sample_rate_hz']:.3f})")
        if r["period_start_notes_measured"] < r["period_start_notes_sent"]:
            ps_cell += f" [{r['period_start_notes_measured']}/{r['period_start_notes_sent']}]"
    else:
        ps_cell = "-"
    return [r.get("path", "jack-midi"), str(r["period_frames"]), f"{r['period_ms']:.3f}",
            r["jack_mode"], notes,
            f"{_minmedmax(g)} ({1e3 * g['median'] / r['sample_rate_hz']:.3f})" if g else "-",
            f"{spread} ({1e3 * spread / r['sample_rate_hz']:.3f})" if g else "-", ps_cell,
            str(r["playback_latency_frames"][1]), str(r["midi_capture_latency_frames"][1]),
            str(r["total_latency_frames"]) if r["total_latency_frames"] is not None else "-",
            f"{r['total_latency_ms']:.3f}" if r["total_latency_ms"] is not None else "-",
            "yes" if r["constant_within_1_frame"] else "no",
            "yes" if r["within_one_period_plus_0_5_ms"] else "no"]


def markdown(rows) -> str:
    lines = ["## Latency through JACK", "",
             "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(_cells(r)) + " |" for r in rows]
    lines += ["", "Measured by `benchmarks/latency.py`: per row its own `jackd -R [-S] -d dummy "
              "-r 48000 -p P`; a sender process writes note-ons at known frames (spread over the "
              "period) to `undertone:midi_in`, a recorder process records `undertone:out_1` "
              "with the sender's frame clock; in-graph = note frame to first non-zero output "
              "sample, total = median in-graph + the playback latency JACK reports for "
              "`undertone:out_1` (the maximum of its range: the path to the DAC; the minimum, "
              "0, is the recorder's) + the capture latency of `undertone:midi_in` (0 from a "
              "software source; a hardware MIDI bridge adds its own).",
              "",
              "Paths: `jack-midi` = JACK MIDI into `--driver jack` (the sender writes to "
              "`undertone:midi_in`); `rtmidi-jack` and `rtmidi-portaudio` = `undertone play "
              "--virtual-midi` (rtmidi's JACK API) on `--driver jack` and on `--driver "
              "portaudio --host-api JACK --block-size P`, the sender writing to RtMidi's "
              "virtual port. RtMidi's JACK backend stamps every message of a JACK cycle with "
              "one time (the frame inside the cycle is dropped), so for notes at offsets "
              "spread over the period the latency spreads by up to one period (\"spread\"); "
              "16 more notes sent at period starts show what the MIDI ring adds on top "
              "(\"period-start notes\"). Spread = max - min over the notes measured.", ""]
    return "\n".join(lines)


def table(rows) -> str:
    cells = [list(COLUMNS)] + [_cells(r) for r in rows]
    widths = [max(len(c[i]) for c in cells) for i in range(len(COLUMNS))]
    return "\n".join("  ".join(c[i].ljust(widths[i]) for i in range(len(c))) for c in cells)


def write_json(path: str, rows) -> None:
    """Written to a temporary name and renamed: never a half-written file."""
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump({"date": time.strftime("%Y-%m-%d"), "rows": rows}, f, indent=2)
        f.write("\n")
    os.replace(tmp, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=os.path.join(HERE, "latency.json"),
                    help="output file (default benchmarks/latency.json)")
    ap.add_argument("--periods", default=",".join(map(str, PERIODS_FRAMES)),
                    help="JACK periods in frames, comma-separated (default 64,128,256)")
    ap.add_argument("--modes", default="async,sync",
                    help="JACK2 modes: async (default jackd), sync (jackd -S), or both")
    ap.add_argument("--paths", default=",".join(PATHS),
                    help="MIDI paths, comma-separated (default all: " + ",".join(PATHS) + ")")
    args = ap.parse_args(argv)
    paths = tuple(p.strip() for p in args.paths.split(",") if p.strip())
    if not paths or not set(paths) <= set(PATHS):
        ap.error(f"--paths takes some of {','.join(PATHS)}")
    periods = tuple(int(p) for p in args.periods.split(","))
    modes = tuple(m.strip() for m in args.modes.split(","))
    if not set(modes) <= {"async", "sync"}:
        ap.error("--modes takes async, sync or async,sync")
    try:
        rows = measure(periods, tuple(m == "sync" for m in modes), paths)
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(table(rows))
    write_json(args.json, rows)
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
