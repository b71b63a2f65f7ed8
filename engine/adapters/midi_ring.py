"""MIDI from an rtmidi port into the audio callback's lock-free ring, with arrival times.

The producer side of jack_rt's MIDI ring (``CallbackState.mring_t``/``mring_b``,
counters ``C_MR_*``): one Python thread polls python-rtmidi's ``get_message()``
(never ``set_callback``: that runs Python inside RtMidi's own JACK process thread,
shared/REALTIME.md) and publishes each message with its arrival time on the clock
the callback reads (``_native.ring_clock``: CLOCK_MONOTONIC on Linux) through the
compiled ``rt_kernels._mring_push`` (a fenced single-producer/single-consumer ring,
called through its C entry: ``CallbackState.calls``). The audio callback (JACK or
PortAudio) places each message one period after its arrival, at its frame
(``rt_kernels._ring_period``).

Arrival times: RtMidi stamps every message with the time since the previous one
(its own clock, read when the message came in); the thread turns those deltas
into absolute times with an anchor on that clock, the earliest that every
poll allows (a poll can only be later than the arrival), so how long the thread
waited for the GIL does not move a message.

Ring full: a note-less message is dropped and counted (``C_MR_FULL``); a note
message (note on/off, sustain, sostenuto, channel mode) waits until there is room:
no note-off is ever lost.

Port loss: an input opened by name (``--midi-in``) can vanish with its owner (a
keyboard unplugged, the program that owned the JACK port gone). RtMidi does not
say so (its own port just stays unconnected), so the thread looks for the name
in the port list at most once a second (PORT_CHECK_S; never on the audio thread)
and, the first time it is missing (or reading the input fails), sets ``lost``
and ``lost_after_s`` and calls ``on_lost`` with one line. The audio keeps
playing; what the ring holds still sounds (note-offs included).

[main-thread] open/start/stop; the polling loop is [MIDI-thread].
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np

from ..errors import DeviceError
from . import _native as N
from . import jack_rt as J

log = logging.getLogger(__name__)

POLL_S = 0.0003          # idle poll interval
STALE_MAX = 100_000      # messages dropped at most when the thread starts
PORT_CHECK_S = 1.0       # the port list is read at most this often (port loss)


class RingWriter:
    """The producer of one CallbackState's MIDI ring. [MIDI-thread], one thread only."""

    def __init__(self, state: J.CallbackState):
        self.state = state
        self._buf = np.zeros(J.MIDI_RING_BYTES, dtype=np.uint8)

    def push(self, data, arrival_ns: int, *, stop: threading.Event | None = None) -> bool:
        """Publish one message; a note-less one is dropped (False, counted) when the ring
        is full, a note message waits for room (until ``stop`` is set)."""
        data = bytes(data)[: J.MIDI_RING_BYTES]
        self._buf[: len(data)] = np.frombuffer(data, dtype=np.uint8)
        st = self.state
        while True:
            done = st.calls.mring_push(st.ctr, st.mring_t, st.mring_b, int(arrival_ns),
                                       self._buf, len(data))
            if done != J.MR_WAIT:
                return done == J.MR_PUSHED
            if stop is not None and stop.is_set():
                return False
            time.sleep(0.0005)


class RtMidiRingInput:
    """An rtmidi input port feeding a callback's MIDI ring from its own thread.

    ``rtmidi``: a preflight.RtMidi (the API that works); ``port`` an input name, or
    ``virtual`` the name of a virtual input to open. ``on_lost(message)``: called
    once, from the MIDI thread, when the named input vanishes (one line).
    """

    def __init__(self, rtmidi, port, virtual, state: J.CallbackState, *, on_lost=None):
        """[main-thread, before the audio starts] Open the input."""
        import rtmidi as rt

        name = virtual or port
        api = getattr(rt, f"API_{rtmidi.api}", rt.API_UNSPECIFIED)
        try:
            with N.quiet_stderr():
                self.midi_in = rt.MidiIn(api, name="undertone")
                self.midi_in.ignore_types(sysex=True, timing=True, active_sense=True)
                if virtual:
                    self.midi_in.open_virtual_port(virtual)
                else:
                    names = self.midi_in.get_ports()
                    if port not in names:
                        raise DeviceError(f"no MIDI input {port!r} ({rtmidi.api}); inputs: "
                                          f"{', '.join(names) or '(none)'}")
                    self.midi_in.open_port(names.index(port))
        except DeviceError:
            raise
        except Exception as exc:
            text = " ".join(str(exc).split()) or type(exc).__name__
            raise DeviceError(f"cannot open MIDI input {name!r} ({rtmidi.api}): {text}") from None
        self.writer = RingWriter(state)
        self.count = 0
        self.api = rtmidi.api
        self.port = None if virtual else port      # a virtual port cannot vanish
        self.on_lost = on_lost
        self.lost = False                          # set once, by the MIDI thread
        self.lost_after_s = None
        self.lost_message = None
        self._t0 = time.monotonic()
        self._clock_ns = N.ring_clock()[3]          # the clock the callback reads
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="midi-ring", daemon=True)

    def start(self) -> None:
        """[main-thread, audio running] Forward from now on; what arrived while the
        audio was starting is dropped (it would all sound at once)."""
        for _ in range(STALE_MAX):
            if self.midi_in.get_message() is None:
                break
        self._t0 = time.monotonic()
        self._thread.start()

    def _port_gone(self) -> bool:
        """[MIDI-thread] True when the named input is no longer in the port list (a
        failing list read counts as present: only a missing name is a loss)."""
        try:
            with N.quiet_stderr():
                names = self.midi_in.get_ports()
        except Exception:
            return False
        return self.port not in names

    def _report_lost(self, why: str) -> None:
        """[MIDI-thread] Once: the flag, the time, and one line through ``on_lost``."""
        if self.lost:
            return
        self.lost_after_s = time.monotonic() - self._t0
        self.lost_message = (f"MIDI input {self.port or 'port'!r} ({self.api}) {why} after "
                             f"{self.lost_after_s:.1f} s; audio continues without it")
        self.lost = True
        if self.on_lost is not None:
            try:
                self.on_lost(self.lost_message)
            except Exception:
                log.exception("on_lost failed")
        else:
            log.warning("%s", self.lost_message)

    def _run(self) -> None:
        anchor = None            # the ring clock's ns at RtMidi's time 0
        since = 0                # RtMidi's time of the latest message, ns
        next_check = time.monotonic() + PORT_CHECK_S
        while not self._stop.is_set():
            if self.port is not None and not self.lost:
                now_s = time.monotonic()
                if now_s >= next_check:
                    next_check = now_s + PORT_CHECK_S
                    if self._port_gone():
                        self._report_lost("went away")
            try:
                got = self.midi_in.get_message()
            except Exception as exc:          # the port went away: keep the audio running
                self._report_lost(f"failed ({' '.join(str(exc).split()) or type(exc).__name__})")
                self._stop.wait(0.5)
                continue
            if got is None:
                self._stop.wait(POLL_S)
                continue
            now = self._clock_ns()
            data, delta_s = got
            since += int(round(delta_s * 1e9))
            if anchor is None or now - since < anchor:
                anchor = now - since
            self.writer.push(data, anchor + since, stop=self._stop)
            self.count += 1

    def port_stats(self) -> dict:
        """[main-thread] The --stats fields of port loss (one read of what the MIDI
        thread set; ``lost`` is written last)."""
        lost = self.lost
        return {"midi_port": self.port, "midi_port_lost": lost,
                "midi_port_lost_after_s": self.lost_after_s if lost else None}

    def stop(self) -> None:
        self._stop.set()
        if self._thread.ident is not None:
            self._thread.join(timeout=1.0)
        try:
            self.midi_in.close_port()
        except Exception:
            pass
