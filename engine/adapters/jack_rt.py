"""Real-time playing through JACK: a GIL-free process callback that runs the engine.

This module is the main-thread side (no numba): the callback's state, the client,
its lifecycle. The callback itself is compiled code, ``rt_kernels._process``, taken
from the engine library when one is built (then a start never imports numba) or from
numba (``callback_entries``). Callback rules (the audio thread; everything in
``_process`` and what it calls):

* no allocation, no I/O, no logging, no blocking locks, no Python objects, no GIL;
* always fill the whole buffer of every output port, every period, whatever
  happens (stopping, no voices, more frames than the engine's max_block);
* state crosses threads only through preallocated arrays: single-writer
  counters, and one single-producer/single-consumer ring with fences.

Why it is built this way (measured facts in shared/REALTIME.md): a Python audio
callback waits for the GIL whenever another Python thread runs, and loses
thousands of periods per 20 s; a compiled callback registered with libjack
directly does not. So the callback is an ``@njit`` kernel behind a C entry point
(``_native_jit.CEntryPoint``, or the engine library's export of the same code),
called by JACK's own thread. Its state reaches it through the ``void*`` argument as
one int64 table of array addresses and shapes (``callback_layout``; numba freezes
global arrays as constants, so state cannot live in globals), and
the libjack functions it needs are called through their raw addresses (which
keeps the kernel cacheable). The compiled callback contains no call into the
Python C API (no ``numba_gil_ensure``); tests/test_realtime_jack.py checks the
IR.

Per period the callback

1. applies events posted by the main thread (``post_events``) at offset 0;
2. reads every JACK MIDI event of the period (lock-free, sample-accurate:
   ``event.time`` is the frame inside this period) and turns it into engine
   events with ``midi_kernel.translate_bytes`` at that offset, so the
   MIDI-to-audio delay is constant: a note starts at its event's own frame of
   the same cycle (JACK timestamps hardware MIDI one period after capture; the
   outputs then reach the DAC after the playback latency JACK reports);
3. runs ``engine_block.engine_process`` (in chunks of the engine's max_block if
   JACK's buffer is larger) and copies the float32 output into the port buffers;
4. records its own duration (``jack_get_time``, microseconds) into a ring, and
   counts callbacks, missed periods, MIDI events and dropped events.

Steps 1 and 3 are ``rt_kernels._begin_period`` and ``_render_period``, which the
PortAudio callback (engine/adapters/portaudio_rt.py) runs too, on the same
:class:`CallbackState`; it writes PortAudio's interleaved buffer instead of ports.

Lifecycle (CLAP-style): ``JackStream(engine)`` [main-thread] opens the client and
registers the ports; ``start()`` [main-thread] compiles or loads and warms every
kernel, then activates; ``stop()`` [main-thread] fades out through an all-notes-off
in the callback, deactivates and closes. While started, the engine belongs to the
audio thread: change it with ``post_events``, not with its methods.
"""

from __future__ import annotations

import ctypes
import logging

import numpy as np

from ..runtime import backend
from ..runtime import events as E
from ..errors import DeviceError, ParameterError
from ..midi import rt_tables as midi_rt
from ..midi.translator import DEFAULT_MAPPINGS
from ..runtime.string_setup import BODY_FULL_SCALE_N, BRIDGE_FULL_SCALE_N
from . import _native as N
from . import callback_entries
from .callback_stream import CallbackStream

log = logging.getLogger(__name__)
_PROCESS_CALLBACK = callback_entries.c_type("jack_process")

NO_SERVER_MESSAGE = N.NO_SERVER_MESSAGE

# The layout (sizes, counters, table slots, arrays) is defined once, in callback_layout;
# every name is also reachable as jack_rt.NAME.
from .callback_layout import *  # noqa: E402,F401,F403
from .callback_layout import _SLOT  # noqa: E402


class CallbackState:
    """Every array the callback reaches, and the table of their addresses.

    Built on the main thread from an active engine and a translator; nothing is
    allocated afterwards. ``run_offline`` runs one period of the callback without
    JACK (warm-up, and tests that compare it with ``Engine.process``).

    [main-thread] for everything; the arrays then belong to the audio thread.
    """

    def __init__(self, engine, *, mappings=None, max_events: int | None = None):
        if not engine.active:
            raise ParameterError("the engine is not active; activate() it first")
        inst = engine.instrument
        self.engine = engine
        self.calls = callback_entries.entries(engine.precision, engine.lane_width)
        if self.calls.backend == "numba" and engine.kernels.name != "numba":
            # numba's callback runs numba's block, which reaches its parts through this
            # process's table (kernels.part_table), even where the engine itself runs
            # the engine library: filled here, in this process (no compile helpers:
            # libjack's threads may exist by now)
            backend.fill_parts(engine)
        self.tstate, self.tfloat, self.maps = midi_rt.build_translator(
            mappings if mappings is not None else (inst.midi_map or DEFAULT_MAPPINGS),
            pitch_bend_range_semitones=inst.pitch_bend_range_semitones, mpe=inst.mpe,
            reset=self.calls.reset_translator)
        cap = int(max_events or engine.order.shape[0])
        if cap > engine.order.shape[0]:
            raise ParameterError(f"max_events {cap} is more than the engine's "
                                 f"{engine.order.shape[0]} events per block")
        self.ctr = np.zeros(N_COUNTERS, dtype=np.int64)
        self.ring = np.zeros(BLOCK_RING, dtype=np.int64)
        self.misses = np.zeros((MISS_LOG, 2), dtype=np.int64)
        self.fconst = np.zeros(N_FCONST)
        self.fconst[FC_BODY_SCALE] = 1.0 / BODY_FULL_SCALE_N
        self.fconst[FC_BRIDGE_SCALE] = 1.0 / BRIDGE_FULL_SCALE_N
        self.out = np.zeros((engine.max_block, engine.channels), dtype=np.float32)
        self.events = np.zeros((cap, E.EV_FIELDS))
        self.chunk = np.zeros((cap, E.EV_FIELDS))
        self.post = np.zeros((POST_RING, E.EV_FIELDS))
        self.midi_ev = np.zeros(N.MIDI_EVENT_WORDS, dtype=np.int64)
        self.omidi_len = np.zeros((OFFLINE_MIDI, 2), dtype=np.int64)
        self.omidi = np.zeros((OFFLINE_MIDI, OFFLINE_MIDI_BYTES), dtype=np.uint8)
        self.oout = np.zeros((OFFLINE_BLOCKS * engine.max_block, engine.channels),
                             dtype=np.float32)
        self.mring_t = np.zeros((MIDI_RING, MR_FIELDS), dtype=np.int64)
        self.mring_b = np.zeros((MIDI_RING, MIDI_RING_BYTES), dtype=np.uint8)
        self.table = np.zeros(TABLE_SIZE, dtype=np.int64)
        self.table[T_MAX_BLOCK] = engine.max_block
        self.table[T_BLOCK_RING] = BLOCK_RING
        self.table[T_POST_RING] = POST_RING
        self._arrays = {}
        for name, dtype, ndim in ARRAYS:
            arr = getattr(engine, name) if name in ENGINE_ARRAYS else getattr(self, name)
            if name == "lanes":
                dtype = engine.lane_dtype   # float64, or float32 (its own callback)
            if arr.dtype != dtype or arr.ndim != ndim or not arr.flags.c_contiguous:
                raise ParameterError(f"callback array {name}: {arr.dtype} {arr.ndim}-d "
                                     f"{'C' if arr.flags.c_contiguous else 'strided'}; "
                                     f"expected C-contiguous {np.dtype(dtype)} {ndim}-d")
            s = _SLOT[name]
            self.table[s] = arr.ctypes.data
            self.table[s + 1: s + 1 + ndim] = arr.shape
            self._arrays[name] = arr      # the table holds raw addresses: keep them alive

    @property
    def address(self) -> int:
        """The ``void*`` JACK passes to the process callback."""
        return self.table.ctypes.data

    @property
    def counters_address(self) -> int:
        return self.ctr.ctypes.data

    def bind_jack(self, jack: N.LibJack, client, midi_port, out_ports) -> None:
        """[main-thread, inactive] Store the client, ports and libjack addresses."""
        t = self.table
        t[T_FN_PORT_GET_BUFFER] = jack.address("jack_port_get_buffer")
        t[T_FN_MIDI_EVENT_COUNT] = jack.address("jack_midi_get_event_count")
        t[T_FN_MIDI_EVENT_GET] = jack.address("jack_midi_event_get")
        t[T_FN_GET_TIME] = jack.address("jack_get_time")
        t[T_FN_LAST_FRAME_TIME] = jack.address("jack_last_frame_time")
        t[T_CLOCK_KIND], t[T_FN_CLOCK], t[T_CLOCK_ID] = N.ring_clock()[:3]
        t[T_RATE_HZ] = int(jack.jack_get_sample_rate(client)) if client else 0
        t[T_CLIENT] = client or 0
        t[T_MIDI_PORT] = midi_port or 0
        t[T_N_OUT] = len(out_ports)
        for c, p in enumerate(out_ports):
            t[T_OUT_PORT + c] = p

    def run_offline(self, entry, nframes: int, midi=()) -> np.ndarray:
        """[main-thread, not running] One callback period without JACK; returns the output
        (nframes x channels float32, a copy).

        ``midi``: (frame, bytes) pairs, translated like the port's events. Rows
        posted with ``post_rows`` stay queued for the first period JACK runs.
        ``entry`` is the process entry (``entry_points()["process"]``: numba's
        CEntryPoint or the library's export; its address is called through ctypes,
        exactly as JACK calls it). ``nframes`` may be up to OFFLINE_BLOCKS *
        max_block (a period longer than max_block runs in chunks, as with JACK).
        """
        if not (0 <= nframes <= self.oout.shape[0]):
            raise ParameterError(f"nframes {nframes} is out of range; allowed 0 .. "
                                 f"{self.oout.shape[0]} frames")
        midi = list(midi)
        if len(midi) > OFFLINE_MIDI:
            raise ParameterError(f"{len(midi)} MIDI messages; at most {OFFLINE_MIDI} offline")
        for i, (frame, data) in enumerate(midi):
            data = bytes(data)[:OFFLINE_MIDI_BYTES]
            self.omidi_len[i] = (frame, len(data))
            self.omidi[i, : len(data)] = np.frombuffer(data, dtype=np.uint8)
        self.ctr[C_OFFLINE_MIDI] = len(midi)
        self.ctr[C_OFFLINE] = 1
        try:
            fn = _PROCESS_CALLBACK(entry.address)
            fn(nframes, self.address)
        finally:
            self.ctr[C_OFFLINE] = 0
            self.ctr[C_OFFLINE_MIDI] = 0
        return self.oout[:nframes].copy()

    def post_rows(self, rows: np.ndarray) -> int:
        """[main-thread] Queue event rows for the next period; returns how many fitted."""
        rows = np.ascontiguousarray(rows, dtype=np.float64).reshape(-1, E.EV_FIELDS)
        return self.calls.post(self.ctr, self.post, rows)

    def reset_after_warm(self) -> None:
        """[main-thread, not running] Forget a warm-up period: the engine, the MIDI
        translator (and what it dropped), the counters."""
        self.engine.reset()
        self.calls.reset_translator(self.tstate, self.tfloat)
        self.reset_counters()

    def reset_counters(self) -> None:
        """[main-thread, not running]"""
        keep = [(c, self.ctr[c]) for c in (C_POST_HEAD, C_POST_TAIL, C_MR_HEAD, C_MR_TAIL)]
        self.ctr[:] = 0
        for c, v in keep:
            self.ctr[c] = v
        self.ring[:] = 0
        self.misses[:] = 0


def entry_points(precision: str = "float64", lane_width: int | None = None) -> dict:
    """[main-thread] The C entries of the JACK callbacks for an engine of ``precision``
    and ``lane_width`` strings per chunk (from the engine library, which serves its own
    width only, else numba's; see callback_entries).

    Keys: "process" int(uint32_t, void*) (its lanes' float type), "xrun" int(void*),
    "shutdown" void(void*), "silent" void(const char*) (libjack's error and info
    function while running).
    """
    calls = callback_entries.entries(precision, lane_width)
    return {"process": calls.get("jack_process"), "xrun": calls.get("jack_xrun"),
            "shutdown": calls.get("jack_shutdown"), "silent": calls.get("jack_silent")}


def _starts_warm(engine) -> bool:
    """Whether activating ``engine`` and loading its callback compile nothing: the engine
    library runs its block and holds the callbacks (no numba at all, so no helper forks
    once libjack's threads exist). Then compile_kernels, whose only use is to compile
    before the client opens, is skipped."""
    from ..runtime import aot

    if aot.find(engine.lane_dtype) is None:
        return False
    return callback_entries.entries(engine.precision).backend == "aot"


class JackStream(CallbackStream):
    """The engine as a JACK client: audio out, MIDI in, the callback compiled.

    ``engine``: an :class:`engine.engine.Engine`. If it is active, its sample rate
    must be JACK's; if not, it is activated with JACK's rate, max_block = JACK's
    buffer size and 2 channels. One output port per engine channel
    (``out_1``, ``out_2``, ...), and a MIDI input ``midi_in`` if ``midi_port``.
    ``connect_to_system``: connect the outputs to the physical playback ports at
    start. ``mappings``: the MIDI controller table (default: the instrument's, else
    ``engine.midi.DEFAULT_MAPPINGS``).

    Raises DeviceError (one line) when no JACK server runs or the client cannot
    be opened.
    """

    def __init__(self, engine, *, client_name: str = "undertone", midi_port: bool = True,
                 connect_to_system: bool = True, mappings=None):
        """[main-thread] Open the client and register the ports; no audio runs yet."""
        if not isinstance(client_name, str) or not client_name:
            raise ParameterError(f"client_name must be a non-empty string, got {client_name!r}")
        self._client = None
        self._started = False
        self._closed = True          # until the client is open: stop() has nothing to do
        self.engine = engine
        self.connect_to_system = bool(connect_to_system)
        self._jack = N.load_libjack()
        if not engine.active and not _starts_warm(engine):
            engine.compile_kernels(channels=2)     # before the client's threads exist
        status = ctypes.c_int(0)
        client = N.open_client(self._jack, client_name.encode(), N.JACK_NO_START_SERVER,
                                             ctypes.byref(status))
        if not client:
            raise N.open_error(client_name, status.value)
        self._client = client
        self._closed = False
        try:
            self.client_name = self._jack.jack_get_client_name(client).decode()
            self.sample_rate = int(self._jack.jack_get_sample_rate(client))
            self.buffer_size = int(self._jack.jack_get_buffer_size(client))
            if engine.active:
                if engine.sample_rate_hz != self.sample_rate:
                    raise DeviceError(f"JACK runs at {self.sample_rate} Hz but the engine is "
                                      f"active at {engine.sample_rate_hz:g} Hz; activate it at "
                                      f"{self.sample_rate} Hz")
                if engine.max_block < self.buffer_size:
                    log.info("JACK buffer %d > engine max_block %d: periods run in chunks",
                             self.buffer_size, engine.max_block)
            else:
                engine.activate(float(self.sample_rate), self.buffer_size, channels=2)
            self.state = CallbackState(engine, mappings=mappings)
            self._out_ports = []
            for c in range(engine.channels):
                port = self._register(f"out_{c + 1}", N.JACK_DEFAULT_AUDIO_TYPE,
                                      N.JACK_PORT_IS_OUTPUT | N.JACK_PORT_IS_TERMINAL)
                self._out_ports.append(port)
            self._midi_port = None
            if midi_port:
                self._midi_port = self._register("midi_in", N.JACK_DEFAULT_MIDI_TYPE,
                                                 N.JACK_PORT_IS_INPUT | N.JACK_PORT_IS_TERMINAL)
            self.state.bind_jack(self._jack, client, self._midi_port, self._out_ports)
        except BaseException:
            self._jack.jack_client_close(client)
            self._client = None
            self._closed = True
            raise

    def _register(self, name: str, port_type: bytes, flags: int):
        port = self._jack.jack_port_register(self._client, name.encode(), port_type, flags, 0)
        if not port:
            raise DeviceError(f"cannot register JACK port {self.client_name}:{name}")
        return port

    # --- names ---------------------------------------------------------------------
    @property
    def output_port_names(self) -> list[str]:
        """Full names of the audio outputs, e.g. ["undertone:out_1", "undertone:out_2"]."""
        return [self._jack.jack_port_name(p).decode() for p in self._out_ports]

    @property
    def midi_port_name(self) -> str | None:
        """Full name of the MIDI input, e.g. "undertone:midi_in" (None without one)."""
        if self._midi_port is None:
            return None
        return self._jack.jack_port_name(self._midi_port).decode()

    def playback_latency_frames(self) -> tuple[int, int]:
        """[main-thread, active] (min, max) frames from our outputs to the playback
        hardware, as JACK reports them (measured here, dummy driver in JACK2's default
        asynchronous mode: 256 frames, two periods of 128)."""
        rng = (ctypes.c_uint32 * 2)()
        self._jack.jack_port_get_latency_range(self._out_ports[0], N.JACK_PLAYBACK_LATENCY,
                                               ctypes.byref(rng))
        return int(rng[0]), int(rng[1])

    # --- lifecycle ---------------------------------------------------------------------
    def start(self) -> None:
        """[main-thread, inactive] Compile or load and warm the callbacks, then activate.

        Nothing is compiled once JACK calls us: every kernel runs once offline first.
        """
        if self._closed:
            raise DeviceError("this JACK stream is closed; open a new JackStream")
        if self._started:
            return
        entries = entry_points(self.engine.precision, self.engine.lane_width)
        self._entries = entries
        # Lock every page of the process in memory: a page fault in the callback
        # (a page swapped out or being compacted) stalls it for milliseconds.
        N.lock_memory()
        # Warm: one full-size period through the C entry, with a MIDI message the
        # translator handles (reset-all-controllers) -- then forget it all.
        warm_frames = min(self.buffer_size, self.state.oout.shape[0])
        self.state.run_offline(entries["process"], warm_frames, [(0, bytes((0xB0, 121, 0)))])
        self.state.post_rows(np.zeros((0, E.EV_FIELDS)))
        self.state.reset_after_warm()
        j, c = self._jack, self._client
        if j.jack_set_process_callback(c, entries["process"].address, self.state.address):
            raise DeviceError("jack_set_process_callback failed")
        if j.jack_set_xrun_callback(c, entries["xrun"].address, self.state.counters_address):
            raise DeviceError("jack_set_xrun_callback failed")
        j.jack_on_shutdown(c, entries["shutdown"].address, self.state.counters_address)
        if j.jack_activate(c):
            raise DeviceError(f"cannot activate JACK client {self.client_name}")
        self._started = True
        # From here on libjack's own stderr lines (e.g. six of them when the server
        # dies) would only repeat what play reports in one line.
        j.jack_set_error_function(entries["silent"].address)
        j.jack_set_info_function(entries["silent"].address)
        if self.connect_to_system:
            self._connect_system()

    def _connect_system(self) -> None:
        playback = self._jack.get_ports(self._client, None, N.JACK_DEFAULT_AUDIO_TYPE,
                                        N.JACK_PORT_IS_PHYSICAL | N.JACK_PORT_IS_INPUT)
        names = self.output_port_names
        if not playback:
            log.warning("no physical playback ports to connect %s to", ", ".join(names))
            return
        pairs = list(zip(names, playback))
        if len(names) == 1 and len(playback) > 1:     # mono: both speakers
            pairs.append((names[0], playback[1]))
        for src, dst in pairs:
            if self.connect(src, dst):
                log.warning("cannot connect %s to %s", src, dst)

    def connect(self, source: str, destination: str) -> int:
        """[main-thread, active] jack_connect; returns 0 on success (or already connected)."""
        rc = self._jack.jack_connect(self._client, source.encode(), destination.encode())
        return 0 if rc in (0, 17) else rc      # 17: EEXIST

    # --- what CallbackStream asks of a driver ---------------------------------------------
    def _period_frames(self) -> int:
        return self.buffer_size

    def _can_fade(self) -> bool:
        return not self.state.ctr[C_SHUTDOWN]

    def _after_fade(self) -> None:
        self._jack.jack_deactivate(self._client)

    def _release(self) -> None:
        if self._client:
            self._jack.jack_client_close(self._client)
            self._client = None

    def missed_periods_log(self) -> list[tuple[int, int]]:
        """[main-thread] The latest MISS_LOG irregular steps of the frame time, oldest
        first: (JACK frame time of the period after the gap, periods lost)."""
        k = int(self.state.ctr[C_MISS_EVENTS])
        rows = [(k - i - 1) % MISS_LOG for i in range(min(k, MISS_LOG))][::-1]
        return [(int(self.state.misses[r, 0]), int(self.state.misses[r, 1])) for r in rows]

    def stats(self) -> dict:
        """[main-thread] Counters since start, and block-time percentiles of the
        latest BLOCK_RING periods."""
        ctr, common = self._counter_stats()
        return {
            "client_name": self.client_name,
            **common,
            "buffer_size": self.buffer_size,
            "sample_rate": self.sample_rate,
            "first_frame": int(ctr[C_FIRST_FRAME]),
            "server_shutdown": bool(ctr[C_SHUTDOWN]),
        }

    def __repr__(self) -> str:
        state = "closed" if self._closed else ("running" if self._started else "open")
        return (f"JackStream(client_name={getattr(self, 'client_name', '?')!r}, {state}, "
                f"sample_rate={getattr(self, 'sample_rate', 0)}, "
                f"buffer_size={getattr(self, 'buffer_size', 0)}, "
                f"midi_port={getattr(self, '_midi_port', None) is not None}, "
                f"connect_to_system={self.connect_to_system})")
