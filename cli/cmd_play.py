"""``undertone play``: play a preset live from MIDI, through JACK or PortAudio.

Both drivers run a compiled audio callback that never takes the GIL, so a busy
Python thread in the same process cannot make it drop out (shared/REALTIME.md).
With ``--driver jack`` JACK calls it directly (engine/adapters/jack_rt.py); MIDI
arrives through the client's own JACK MIDI port, sample-accurately, or (both
drivers) from an ALSA/CoreMIDI/rtmidi port: a helper thread puts each message
with its arrival time into a lock-free ring that the callback reads, placing it
one period after its arrival at its frame (engine/adapters/midi_ring.py). With ``--driver portaudio``
PortAudio calls it as its stream callback (engine/adapters/portaudio_rt.py) on
any host API (CoreAudio, WASAPI, ALSA, JACK...); ``--audio-device`` and
``--host-api`` pick the output by name or by the index ``undertone devices``
shows. Without ``--driver``: jack when a JACK server answers, else portaudio.

Ctrl-C fades out and closes within a second. A vanished audio device (the JACK
server gone, the PortAudio stream stopped or silent) ends ``play`` with one
line and exit status 2. A vanished MIDI input (``--midi-in``: its owner gone)
does not: ``play`` says so in one line on stderr and keeps playing, and --stats
has ``"midi_port_lost": true``.

Fail fast, say it once: every device the command needs (the JACK server, the
MIDI backend and port, the PortAudio output) is checked before anything compiles
(engine/adapters/preflight.py), so a missing one is one line on stderr and exit
status 2 within a second, not after the seconds the kernels take to compile.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path

from ..engine.model import presets
from ..engine.model.instrument import PRECISIONS
from ..engine.adapters.audiofile import atomic_path, check_output_path
from ..engine.errors import DeviceError, ParameterError

log = logging.getLogger("undertone.play")



def register(sub) -> None:
    p = sub.add_parser("play", help="play live from a MIDI controller")
    p.add_argument("--preset", default="violin", help="instrument preset (default violin)")
    midi = p.add_mutually_exclusive_group()
    midi.add_argument("--midi-in", metavar="PORT",
                      help="MIDI input: a JACK MIDI port (connected sample-accurately) or an "
                           "ALSA/rtmidi port name")
    midi.add_argument("--virtual-midi", metavar="NAME", help="open a virtual rtmidi input port")
    p.add_argument("--audio-device", metavar="DEVICE",
                   help="PortAudio output device: a name (or a unique part of one) or an index "
                        "as `undertone devices` lists them (default: the default output)")
    p.add_argument("--host-api", metavar="API",
                   help="PortAudio host API (name, a unique part of one, or index), e.g. ALSA, "
                        "JACK, \"Core Audio\", WASAPI")
    p.add_argument("--driver", choices=("jack", "portaudio"), default=None,
                   help="audio driver (default: jack when a JACK server runs, else portaudio)")
    p.add_argument("--block-size", type=int, default=128, metavar="N",
                   help="frames per callback for PortAudio, 1..8192 (JACK uses the server's "
                        "period)")
    p.add_argument("--sample-rate", type=float, default=None, metavar="HZ",
                   help="PortAudio sample rate (default: the device's; JACK uses the server's)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--stats", metavar="FILE.json", help="write callback statistics on exit")
    p.add_argument("--client-name", default="undertone", help="JACK client name")
    p.add_argument("--precision", choices=PRECISIONS, default=None,
                   help="the engine's modal lanes, float64 or float32 (twice the strings per "
                        "vector; default: the preset's, else float64)")
    p.set_defaults(func=run)


def default_driver(midi_in=None):
    """[main-thread] ("jack", what the probe saw) when a JACK server answers a probe
    client, else ("portaudio", None). One probe: preflight reuses what it saw."""
    from ..engine.adapters import _native as N
    from ..engine.adapters import preflight as P

    try:
        return "jack", P.jack_server(midi_in)
    except DeviceError as exc:
        text = str(exc)
        if text == N.NO_SERVER_MESSAGE or text.startswith(N.NO_LIBJACK_MESSAGE):
            return "portaudio", None
        raise                    # a server, and --midi-in names one of its non-MIDI ports


def run(args) -> int:
    probe = None
    if args.driver is None:
        args.driver, probe = default_driver(args.midi_in)
    if args.duration is not None and not (0 < args.duration <= 24 * 3600):
        raise ParameterError(f"--duration {args.duration:g} s is out of range; allowed 0 < S <= "
                             f"86400 s")
    for name, value in (("--audio-device", args.audio_device), ("--host-api", args.host_api)):
        if value is not None and args.driver != "portaudio":
            raise ParameterError(f"{name} {value!r} is for --driver portaudio; JACK connects "
                                 f"to the system playback ports")
    if not (1 <= args.block_size <= 8192):
        raise ParameterError(f"--block-size {args.block_size} is out of range; allowed 1 .. "
                             f"8192 frames")
    if args.sample_rate is not None and not (8000 <= args.sample_rate <= 384000):
        raise ParameterError(f"--sample-rate {args.sample_rate:g} Hz is out of range; allowed "
                             f"8000 .. 384000 Hz")
    if args.stats:
        check_output_path(args.stats, {".json": "JSON"})
    instrument = presets.load_instrument(args.preset)
    devices = preflight(args, jack=probe)            # before anything compiles
    from ..engine.runtime.engine import Engine

    engine = Engine(instrument, args.precision)
    stop = threading.Event()
    previous = signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        if args.driver == "jack":
            stats = _play_jack(args, devices, engine, stop)
        else:
            stats = _play_portaudio(args, devices, engine, stop)
    finally:
        signal.signal(signal.SIGINT, previous)
    if args.stats:
        with atomic_path(Path(args.stats)) as tmp:
            Path(tmp).write_text(json.dumps(stats, indent=2))
    if stats.get("device_lost"):
        raise DeviceError(stats["device_lost_message"])
    print(f"played {stats.get('seconds', 0):.1f} s: {stats.get('callbacks', 0)} callbacks, "
          f"{stats.get('xruns', 0)} xruns, {stats.get('midi_events', 0)} MIDI events, "
          f"block p99 {stats.get('block_us_p99', float('nan')):.0f} us")
    if _library_would_help(stats, engine.precision):
        print("tip: `undertone build-engine` (once, about a minute) compiles the engine for "
              "this CPU; later starts of play and render then skip numba's import and "
              "cache load")
    return 0


def _library_would_help(stats: dict, precision: str) -> bool:
    """numba ran the callback where an engine library could have (float64, this host's
    own target, the library not switched off, and none built: one that is built but
    was not used is not the user's to fix with a build)."""
    from ..engine.runtime import aot

    return (stats.get("callback_backend") == "numba" and precision == "float64"
            and aot.enabled() and not aot.built())


@dataclasses.dataclass
class Devices:
    """What :func:`preflight` found: ``jack`` (preflight.JackServer) for --driver
    jack, ``audio`` (preflight.PortAudioOutput) for --driver portaudio, ``midi``
    (preflight.RtMidi) when MIDI comes through rtmidi (--virtual-midi, or a
    --midi-in that is no JACK port)."""

    jack: object = None
    audio: object = None
    midi: object = None


def preflight(args, *, jack=None) -> Devices:
    """[main-thread] Check every device ``args`` needs, before anything compiles.

    Each failure is one DeviceError (one line, exit 2), raised within a second.
    Whether --midi-in names a JACK port is known only to a JACK client: the
    probe client decides (``jack``: what an earlier probe saw, reused).
    """
    from ..engine.adapters import preflight as P

    found = Devices()
    if args.driver == "jack":
        found.jack = jack if jack is not None else P.jack_server(args.midi_in)
    else:
        found.audio = P.portaudio_output(args.audio_device, args.sample_rate,
                                         host_api=args.host_api,
                                         client_name=args.client_name)
    jack_midi = found.jack is not None and found.jack.midi_source is not None
    if args.virtual_midi or (args.midi_in and not jack_midi):
        found.midi = P.rtmidi_input(
            args.midi_in, args.virtual_midi,
            jack_midi_outputs=found.jack.midi_outputs if found.jack is not None else None)
    return found


def _midi_lost(message: str) -> None:
    """One line on stderr when the MIDI input vanishes (play keeps playing)."""
    print(f"undertone play: warning: {message}", file=sys.stderr, flush=True)


class _JackMidiWatch:
    """[main-thread] Is the JACK MIDI source ``--midi-in`` connected to still there?
    Looked up at most once a second (jack_port_by_name), from play's wait loop."""

    def __init__(self, stream, source: str):
        self.stream, self.source = stream, source
        self.t0 = self.next = time.monotonic()
        self.lost_after_s = None

    def alive(self) -> bool:
        now = time.monotonic()
        if self.lost_after_s is None and now >= self.next:
            self.next = now + 1.0
            s = self.stream
            if not s._jack.jack_port_by_name(s._client, self.source.encode()):
                self.lost_after_s = now - self.t0
                _midi_lost(f"JACK MIDI port {self.source!r} went away after "
                           f"{self.lost_after_s:.1f} s; audio continues without it")
        return True

    def port_stats(self) -> dict:
        lost = self.lost_after_s is not None
        return {"midi_port": self.source, "midi_port_lost": lost,
                "midi_port_lost_after_s": self.lost_after_s}


def _play_jack(args, devices, engine, stop) -> dict:
    from ..engine.adapters.jack_rt import JackStream
    from ..engine.adapters.midi_ring import RtMidiRingInput

    stream = JackStream(engine, client_name=args.client_name, midi_port=True,
                        connect_to_system=True)
    forwarder = None
    try:
        if devices.midi is not None:         # opened before the audio starts
            forwarder = RtMidiRingInput(devices.midi, args.midi_in, args.virtual_midi,
                                        stream.state, on_lost=_midi_lost)
        stream.start()
        source = devices.jack.midi_source
        if source is not None and stream.connect(source, stream.midi_port_name):
            raise DeviceError(f"cannot connect JACK MIDI port {source} to "
                              f"{stream.midi_port_name}")
        watch = _JackMidiWatch(stream, source) if source is not None else None
        if forwarder:
            forwarder.start()
        print(f"playing {engine.instrument.name} on JACK as {stream.client_name} "
              f"({stream.sample_rate} Hz, {stream.buffer_size} frames); MIDI in: "
              f"{stream.midi_port_name}; Ctrl-C stops", flush=True)
        from ..engine.adapters.jack_rt import C_SHUTDOWN
        seconds = _wait_alive(lambda: not stream.state.ctr[C_SHUTDOWN]
                              and (watch is None or watch.alive()), stop, args.duration)
    finally:
        if forwarder:
            forwarder.stop()
        stream.stop()
    stats = stream.stats()
    stats["seconds"] = seconds
    stats.update(_midi_port_stats(forwarder or watch))
    if stats.get("server_shutdown"):
        stats["device_lost"] = True
        stats["device_lost_message"] = (f"the JACK server went away after {seconds:.1f} s "
                                        f"({stats['callbacks']} callbacks); stopped")
    # The callback faded every note to silence before the client was closed.
    from ..engine.adapters.jack_rt import C_STOP_STAGE
    stats["stopped_cleanly"] = bool(stream.state.ctr[C_STOP_STAGE] >= 2
                                    or stats.get("server_shutdown"))
    return stats


def _midi_port_stats(source) -> dict:
    """The --stats fields of MIDI port loss (``source``: the rtmidi forwarder or the
    JACK MIDI watch; None without a named MIDI input)."""
    if source is None:
        return {"midi_port": None, "midi_port_lost": False, "midi_port_lost_after_s": None}
    return source.port_stats()


def _wait_alive(alive, stop: threading.Event, duration) -> float:
    """Like :func:`_wait`, and ends early when ``alive()`` turns False (the audio
    device went away)."""
    t0 = time.monotonic()
    while not stop.is_set() and alive():
        if duration is not None and time.monotonic() - t0 >= duration:
            break
        stop.wait(0.05)
    return time.monotonic() - t0


def _play_portaudio(args, devices, engine, stop) -> dict:
    from ..engine.adapters.midi_ring import RtMidiRingInput
    from ..engine.adapters.portaudio_rt import PortAudioStream

    dev = devices.audio.device
    stream = PortAudioStream(engine, device=dev.index, sample_rate_hz=devices.audio.sample_rate,
                             block_size=args.block_size, client_name=args.client_name)
    forwarder = None
    lost = False
    try:
        if devices.midi is not None:         # opened before the audio starts
            forwarder = RtMidiRingInput(devices.midi, args.midi_in, args.virtual_midi,
                                        stream.state, on_lost=_midi_lost)
        stream.start()
        if forwarder:
            forwarder.start()
        print(f"playing {engine.instrument.name} on PortAudio: output {dev.index} "
              f"{dev.name!r} ({dev.host_api_name}, {stream.sample_rate:g} Hz, "
              f"{stream.block_size} frames, output latency "
              f"{1e3 * stream.output_latency_s:.1f} ms); Ctrl-C stops", flush=True)
        seconds = _wait_alive(stream.alive, stop, args.duration)
        lost = not stop.is_set() and not stream.alive()
    finally:
        if forwarder:
            forwarder.stop()
        stream.stop()
    stats = stream.stats()
    stats["seconds"] = seconds
    stats.update(_midi_port_stats(forwarder))
    from ..engine.adapters.jack_rt import C_STOP_STAGE
    stats["stopped_cleanly"] = bool(stream.state.ctr[C_STOP_STAGE] >= 2)
    if lost:
        stats["device_lost"] = True
        stats["device_lost_message"] = (
            f"audio output {dev.index} {dev.name!r} ({dev.host_api_name}) went away after "
            f"{seconds:.1f} s ({stats['callbacks']} callbacks); stopped")
    return stats
