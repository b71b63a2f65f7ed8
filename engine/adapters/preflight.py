"""What ``undertone play`` checks before it compiles anything: fail fast, say it once.

Compiling and warming the kernels takes seconds (5-15 s with a cold numba cache),
so every device the command needs is checked first, in well under a second, and
each failure is one :class:`DeviceError` with one line to say:

* :func:`jack_server` -- a JACK server answers (a probe client is opened and
  closed, never activated), and what ``--midi-in`` names there: a JACK MIDI
  output to connect to, some other JACK port (an error), or nothing (then it is
  an rtmidi port);
* :func:`rtmidi_input` -- python-rtmidi imports, one of its MIDI APIs works, and
  the ``--midi-in`` port exists (``--virtual-midi`` needs only the API);
* :func:`portaudio_output` -- PortAudio loads (engine/adapters/_portaudio.py,
  ctypes), and the output device exists (by name or index, of the host API if
  one is named) and takes 2 float32 channels at the sample rate.

libjack, ALSA and PortAudio print their own diagnostics on stderr while they
look for a server or a device ("Cannot connect to server socket", "ALSA lib
seq_hw.c: ..."); the probes run with C-level stderr silenced
(``_native.quiet_stderr``), so the user reads our line and nothing else.

Everything here is [main-thread], before any audio thread exists; nothing is
left open (no threads stay behind: the engine's compile helpers fork only from a
process with one thread). No numba kernel is imported.
"""

from __future__ import annotations

import ctypes
import dataclasses
import sys

from ..errors import DeviceError
from . import _native as N

INSTALL_RTMIDI = "pip install 'undertone-engine[realtime]'"
PROBE_CLIENT = b"undertone-probe"
# rtmidi's APIs in the order they are tried: the platform's own first, JACK last
# (on Linux without ALSA's sequencer, e.g. a container, JACK is what works).
RTMIDI_APIS = ("LINUX_ALSA", "MACOSX_CORE", "WINDOWS_MM", "UNIX_JACK")
LIST_MAX = 12            # names listed in a message, at most


def _names(names) -> str:
    names = list(names)
    more = f", ... ({len(names) - LIST_MAX} more)" if len(names) > LIST_MAX else ""
    return ", ".join(names[:LIST_MAX]) + more if names else "(none)"


# --- JACK ----------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class JackServer:
    """What the probe client saw. ``midi_source``: the JACK MIDI output port that
    ``--midi-in`` names (its full name, to connect to our input), or None when it
    names no JACK port (or was not given). ``midi_outputs``: every JACK MIDI
    output port, for messages."""

    sample_rate: int
    buffer_size: int
    midi_source: str | None
    midi_outputs: tuple[str, ...]


def jack_server(midi_in: str | None = None) -> JackServer:
    """[main-thread] Open and close a probe client (never starting a server).

    Raises DeviceError: no libjack, no server (``_native.NO_SERVER_MESSAGE``), or
    ``midi_in`` names a JACK port that is not a MIDI output.
    """
    jack = N.load_libjack()
    status = ctypes.c_int(0)
    client = N.open_client(jack, PROBE_CLIENT, N.JACK_NO_START_SERVER, ctypes.byref(status))
    if not client:
        raise N.open_error(PROBE_CLIENT.decode(), status.value)
    try:
        rate = int(jack.jack_get_sample_rate(client))
        size = int(jack.jack_get_buffer_size(client))
        outputs = tuple(jack.get_ports(client, None, N.JACK_DEFAULT_MIDI_TYPE,
                                       N.JACK_PORT_IS_OUTPUT))
        source = None
        if midi_in:
            port = jack.jack_port_by_name(client, midi_in.encode())
            if port:
                flags = int(jack.jack_port_flags(port))
                kind = (jack.jack_port_type(port) or b"?").decode(errors="replace")
                name = jack.jack_port_name(port).decode(errors="replace")
                if kind != N.JACK_DEFAULT_MIDI_TYPE.decode() or not flags & N.JACK_PORT_IS_OUTPUT:
                    direction = "output" if flags & N.JACK_PORT_IS_OUTPUT else "input"
                    raise DeviceError(f"--midi-in {midi_in!r} is a JACK {kind!r} {direction}, "
                                      f"not a MIDI output; JACK MIDI outputs: {_names(outputs)}")
                source = name
    finally:
        with N.quiet_stderr():
            jack.jack_client_close(client)
    return JackServer(rate, size, source, outputs)


# --- rtmidi ----------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class RtMidi:
    """A working rtmidi API: ``backend`` is mido's backend on it (open ports with
    it), ``api`` its name (e.g. "LINUX_ALSA"), ``inputs`` the input ports seen."""

    backend: object
    api: str
    inputs: tuple[str, ...]


def rtmidi_backend(needed_by: str = "rtmidi MIDI input", *,
                   install_hint: bool = True) -> RtMidi:
    """[main-thread] mido's rtmidi backend on the first API that works.

    ``needed_by`` is the subject of the message ("--virtual-midi 'keys'" ->
    "--virtual-midi 'keys' needs python-rtmidi, ..."). Raises DeviceError when
    python-rtmidi is missing (saying how to install it, unless not
    ``install_hint``) or none of its APIs works.
    """
    hint = f"; install it: {INSTALL_RTMIDI}" if install_hint else ""
    try:
        with N.quiet_stderr():
            import rtmidi
    except ImportError:
        raise DeviceError(f"{needed_by} needs python-rtmidi, which is not installed"
                          f"{hint}") from None
    except OSError as exc:          # the extension is there, a library it needs is not
        raise DeviceError(f"{needed_by} needs python-rtmidi, which does not load "
                          f"({_one_line(exc)}){hint}") from None
    import mido

    try:
        compiled = set(rtmidi.get_compiled_api())
    except Exception:
        compiled = None
    failures = []
    for api in RTMIDI_APIS:
        if compiled is not None and getattr(rtmidi, f"API_{api}", None) not in compiled:
            continue
        try:
            # ALSA says "ALSA lib seq_hw.c: ... /dev/snd/seq failed" and libjack
            # "Cannot connect to server socket" when they are not there.
            with N.quiet_stderr():
                backend = mido.Backend(f"mido.backends.rtmidi/{api}", load=True)
                inputs = tuple(backend.get_input_names())
            return RtMidi(backend, api, inputs)
        except Exception as exc:
            failures.append(f"{api}: {_one_line(exc)}")
    if not failures:
        raise DeviceError(f"{needed_by} needs an rtmidi MIDI API, and this python-rtmidi "
                          f"has none compiled in")
    raise DeviceError(f"{needed_by} needs an rtmidi MIDI API, and none works here "
                      f"({'; '.join(failures)}); start a JACK server"
                      + (", or load the ALSA sequencer (snd-seq)"
                         if sys.platform.startswith("linux") else ""))


def rtmidi_input(port: str | None, virtual: str | None, *,
                 jack_midi_outputs: tuple[str, ...] | None = None) -> RtMidi:
    """[main-thread] The backend for ``--midi-in PORT`` (an rtmidi input that must
    exist) or ``--virtual-midi NAME``. ``jack_midi_outputs``: the JACK MIDI
    outputs, when JACK was probed and PORT is none of them (for the messages)."""
    if virtual:
        return rtmidi_backend(f"--virtual-midi {virtual!r}")
    if jack_midi_outputs is None:
        rt = rtmidi_backend(f"--midi-in {port!r}")
        jack = ""
    else:
        jack = f"not a JACK port (JACK MIDI outputs: {_names(jack_midi_outputs)})"
        rt = rtmidi_backend(f"--midi-in {port!r} is {jack}; as an rtmidi port it")
        jack += ", "
    if port not in rt.inputs:
        raise DeviceError(f"no MIDI input {port!r}: {jack}not an rtmidi ({rt.api}) input "
                          f"(inputs: {_names(rt.inputs)})")
    return rt


# --- PortAudio -----------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class PortAudioOutput:
    """The output to open: ``device`` (a _portaudio.Device: PortAudio's index, name and
    host API), ``sample_rate`` (the rate asked for, or the device's default),
    ``outputs`` every output's label, for messages."""

    device: object
    sample_rate: float
    outputs: tuple[str, ...]


def portaudio_output(device: str | None, sample_rate_hz: float | None, *,
                     host_api: str | None = None, channels: int = 2,
                     client_name: str = "undertone") -> PortAudioOutput:
    """[main-thread] The PortAudio output ``device`` (a name, a unique part of one, an
    index, or None for the default) of ``host_api`` (the same, or None for any)
    that plays ``channels`` float32 channels at ``sample_rate_hz`` (None: the
    device's default rate). PortAudio is initialised here, with ``client_name``
    as the JACK host API's client name.

    Raises DeviceError: PortAudio missing, no such output or host API, or the
    settings refused.
    """
    from . import _portaudio as PA

    pa = PA.load(client_name)
    dev = PA.find_output(pa, device, host_api)
    rate = dev.default_sample_rate_hz if sample_rate_hz is None else float(sample_rate_hz)
    PA.check_output(pa, dev, min(channels, dev.max_output_channels), rate)
    return PortAudioOutput(dev, rate, tuple(d.label() for d in PA.output_devices(pa)))


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


__all__ = ["JackServer", "jack_server", "RtMidi", "rtmidi_backend", "rtmidi_input",
           "PortAudioOutput", "portaudio_output"]
