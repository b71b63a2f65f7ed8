"""Real-time playing through PortAudio: a GIL-free stream callback that runs the engine.

Callback rules (the audio thread; everything in ``_pa_process`` and what it calls):

* no allocation, no I/O, no logging, no blocking locks, no Python objects, no GIL;
* always fill the whole interleaved output buffer, every callback, whatever
  happens (stopping, no voices, more frames than the engine's max_block);
* state crosses threads only through preallocated arrays: single-writer
  counters, and the single-producer/single-consumer post ring with fences.

The same design as the JACK client (engine/adapters/jack_rt.py; measured facts in
shared/REALTIME.md): a Python PortAudio callback (sounddevice) waits for the GIL
whenever another Python thread runs and loses a third of its periods; a
compiled callback registered with PortAudio directly does not. So the
``PaStreamCallback`` is an ``@njit`` kernel (``rt_kernels._pa_process``; this module
imports no numba) behind a C entry point (``_native_jit.CEntryPoint``, no numba
cfunc wrapper: its error path takes the GIL; or the engine library's export),
and its state is jack_rt's :class:`~engine.adapters.jack_rt.CallbackState`: one
int64 table of array addresses, passed as PortAudio's ``userData``. The period
itself is the JACK callback's: ``rt_kernels._begin_period`` (stop request, posted rows) and
``_render_period`` (the engine in chunks of max_block, the fade at stop), here
writing PortAudio's interleaved float32 buffer instead of JACK ports. The
compiled callback contains no call into the Python C API;
tests/test_portaudio_rt.py checks the IR.

Per callback:

1. count PortAudio's output-underflow flag (``xruns``) and how many periods the
   buffer's ``timeInfo->outputBufferDacTime`` is ahead of the callbacks counted
   (``missed_periods``: the host ran periods without us; an estimate, as hosts
   compute that time from a clock read at call time);
2. apply events posted by the main thread (``post_events``) at offset 0;
3. run the engine and fill every frame of every channel;
4. record its own duration (``clock_gettime(CLOCK_MONOTONIC)`` through its raw
   address, microseconds) and count the callback.

Device loss: PortAudio stops calling (its stream turns inactive, or the host
just stops). ``PortAudioStream.alive()`` says so -- Pa_IsStreamActive, the
stream-finished callback (``_pa_finished``, compiled the same way) without a
stop request, or no callback for ``STALL_S`` -- so ``play`` ends with one line
instead of hanging.

Lifecycle (CLAP-style): ``PortAudioStream(engine, ...)`` [main-thread] picks and
checks the device and builds the state; ``start()`` [main-thread] compiles or
loads and warms every kernel, opens and starts the stream; ``stop()``
[main-thread] fades out through an all-notes-off in the callback, stops and
closes. While started, the engine belongs to the audio thread: change it with
``post_events``.
"""

from __future__ import annotations

import ctypes
import logging
import threading
import time

import numpy as np

from ..errors import DeviceError, ParameterError
from ..runtime import events as E
from . import _native as N
from . import _portaudio as P
from . import callback_entries
from . import jack_rt as J
from .callback_stream import CallbackStream

log = logging.getLogger(__name__)

STALL_S = 1.0            # no callback for this long while started: the device is gone
CLOSE_TIMEOUT_S = 0.5    # Pa_AbortStream + Pa_CloseStream, at most (see _close_stream)
CHANNELS = 2

PA_CALLBACK = callback_entries.c_type("pa_process")


def entry_points(precision: str = "float64", lane_width: int | None = None) -> dict:
    """[main-thread] The C entries for an engine of ``precision`` and ``lane_width``
    (the engine library's, which serves its own width only, else numba's; see
    callback_entries): "process" (a PaStreamCallback) and "finished"
    (a PaStreamFinishedCallback)."""
    calls = callback_entries.entries(precision, lane_width)
    return {"process": calls.get("pa_process"), "finished": calls.get("pa_finished")}


def bind_portaudio(state: J.CallbackState, channels: int, sample_rate_hz: float) -> None:
    """[main-thread, inactive] Fill the PortAudio slots of the callback's table: the
    interleaved output's channel count, the clock, the stream's rate."""
    if not (1 <= channels <= J.MAX_OUTPUTS):
        raise ParameterError(f"channels {channels} is out of range; allowed 1 .. "
                             f"{J.MAX_OUTPUTS}")
    t = state.table
    t[J.T_N_OUT] = channels
    t[J.T_CLOCK_KIND], t[J.T_FN_CLOCK], t[J.T_CLOCK_ID] = N.ring_clock()[:3]
    t[J.T_RATE_HZ] = int(round(sample_rate_hz))


class PortAudioStream(CallbackStream):
    """The engine as a PortAudio output stream, its callback compiled.

    ``device`` and ``host_api``: a name or an index as ``undertone devices`` lists
    them (None: the default output, of the host API if given). ``sample_rate_hz``:
    None for the device's default rate. ``block_size``: frames per callback
    (PortAudio adapts the host's buffers to it). If ``engine`` is active, its rate
    must be the stream's; if not, it is activated with that rate, max_block =
    ``block_size`` and 2 channels. ``client_name``: the JACK client name when
    PortAudio's JACK host API is the first to start PortAudio in this process.

    Raises DeviceError (one line) when PortAudio is missing, the device does not
    exist or refuses the settings.
    """

    def __init__(self, engine, *, device=None, host_api=None, sample_rate_hz=None,
                 block_size: int = 128, client_name: str = "undertone", mappings=None):
        """[main-thread] Find and check the device; build the callback's state."""
        self._stream = None
        self._started = False
        self._closed = False
        self._leaked = []            # streams PortAudio would not close (device lost)
        if not isinstance(block_size, int) or not (1 <= block_size <= 8192):
            raise ParameterError(f"block_size {block_size!r} is out of range; allowed "
                                 f"1 .. 8192 frames")
        self.engine = engine
        self.block_size = block_size
        self._pa = P.load(client_name)
        self.device = P.find_output(self._pa, None if device is None else str(device),
                                    None if host_api is None else str(host_api))
        rate = self.device.default_sample_rate_hz if sample_rate_hz is None else sample_rate_hz
        self.sample_rate = float(rate)
        self.channels = min(CHANNELS, self.device.max_output_channels)
        P.check_output(self._pa, self.device, self.channels, self.sample_rate)
        if engine.active:
            if engine.sample_rate_hz != self.sample_rate:
                raise DeviceError(f"the stream runs at {self.sample_rate:g} Hz but the engine "
                                  f"is active at {engine.sample_rate_hz:g} Hz")
        else:
            engine.activate(self.sample_rate, block_size, channels=2)
        self.state = J.CallbackState(engine, mappings=mappings)
        bind_portaudio(self.state, self.channels, self.sample_rate)
        self.output_latency_s = float("nan")
        self.jack_client_name = self._pa.jack_client_name()

    # --- lifecycle ---------------------------------------------------------------------
    def start(self) -> None:
        """[main-thread, inactive] Compile or load and warm the callback, then open and
        start the stream. Nothing is compiled once PortAudio calls us."""
        if self._closed:
            raise DeviceError("this PortAudio stream is closed; open a new PortAudioStream")
        if self._started:
            return
        entries = entry_points(self.engine.precision, self.engine.lane_width)
        self._entries = entries
        N.lock_memory()
        warm = min(self.block_size, self.state.oout.shape[0])
        self.run_offline(warm, [(0, bytes((0xB0, 121, 0)))])
        self.state.post_rows(np.zeros((0, E.EV_FIELDS)))
        self.state.reset_after_warm()
        pa = self._pa
        params = P.output_parameters(self.device, self.channels)
        stream = ctypes.c_void_p()
        with N.quiet_stderr():
            err = pa.Pa_OpenStream(ctypes.byref(stream), None, ctypes.byref(params),
                                   self.sample_rate, self.block_size, P.PA_DITHER_OFF,
                                   entries["process"].address, self.state.address)
        if err != P.PA_NO_ERROR:
            raise DeviceError(f"cannot open audio output {self.device.index} "
                              f"{self.device.name!r} ({self.device.host_api_name}) at "
                              f"{self.sample_rate:g} Hz, {self.block_size} frames: "
                              f"{pa.error_text(err)}")
        self._stream = stream
        pa.Pa_SetStreamFinishedCallback(stream, entries["finished"].address)
        info = pa.Pa_GetStreamInfo(stream)
        if info:
            self.output_latency_s = float(info.contents.outputLatency)
        with N.quiet_stderr():
            err = pa.Pa_StartStream(stream)
        if err != P.PA_NO_ERROR:
            self._close_stream()
            raise DeviceError(f"cannot start audio output {self.device.name!r}: "
                              f"{pa.error_text(err)}")
        self._started = True
        self._last_progress = (0, time.monotonic())

    def alive(self) -> bool:
        """[main-thread, started] False once the device is gone: the stream turned
        inactive, finished without a stop request, or no callback for STALL_S."""
        if not self._started:
            return False
        ctr = self.state.ctr
        if ctr[J.C_SHUTDOWN] or self._pa.Pa_IsStreamActive(self._stream) != 1:
            return False
        done, since = self._last_progress
        now = time.monotonic()
        if ctr[J.C_CALLBACKS] != done:
            self._last_progress = (int(ctr[J.C_CALLBACKS]), now)
            return True
        return now - since < STALL_S

    # --- what CallbackStream asks of a driver ---------------------------------------------
    def _period_frames(self) -> int:
        return self.block_size

    def _can_fade(self) -> bool:
        return self.alive()

    def _release(self) -> None:
        self._close_stream()

    def _close_stream(self) -> None:
        """Abort and close the stream on a helper thread, waited for CLOSE_TIMEOUT_S: after
        a device loss some host APIs never return from it (the JACK host API waits for
        a process cycle that a dead server will not run). Then the stream is left
        behind, so ``stop`` never hangs."""
        if not self._stream:
            return
        stream, self._stream = self._stream, None
        self.state.ctr[J.C_STOP_REQ] = 1       # the finished callback: not a loss
        pa = self._pa

        def close():
            pa.Pa_AbortStream(stream)
            pa.Pa_CloseStream(stream)

        worker = threading.Thread(target=close, name="pa-close", daemon=True)
        worker.start()
        worker.join(CLOSE_TIMEOUT_S)
        if worker.is_alive():
            log.debug("PortAudio did not close the stream within %.1f s; left open",
                        CLOSE_TIMEOUT_S)
            self._leaked.append((stream, worker))

    # --- offline -----------------------------------------------------------------------
    def run_offline(self, nframes: int, midi=()) -> np.ndarray:
        """[main-thread, not running] One callback period through the C entry, as
        PortAudio calls it, without a stream; returns nframes x channels float32."""
        return run_offline(self.state, nframes, midi)

    # --- measurements ------------------------------------------------------------------
    def stats(self) -> dict:
        """[main-thread] Counters since start, block-time percentiles, and the output
        latency PortAudio reports for the stream (Pa_GetStreamInfo)."""
        ctr, common = self._counter_stats()
        return {
            "driver": "portaudio",
            "device": self.device.name,
            "device_index": self.device.index,
            "host_api": self.device.host_api_name,
            "jack_client_name": self.jack_client_name,
            **common,
            "buffer_size": self.block_size,
            "sample_rate": self.sample_rate,
            "output_latency_s": self.output_latency_s,
            "device_lost": bool(ctr[J.C_SHUTDOWN]),
        }

    def __repr__(self) -> str:
        state = "closed" if self._closed else ("running" if self._started else "open")
        dev = getattr(self, "device", None)
        return (f"PortAudioStream(device={getattr(dev, 'index', None)} "
                f"{getattr(dev, 'name', '?')!r}, host_api={getattr(dev, 'host_api_name', '?')!r}"
                f", {state}, sample_rate={getattr(self, 'sample_rate', 0):g}, "
                f"block_size={getattr(self, 'block_size', 0)}, "
                f"channels={getattr(self, 'channels', 0)}, "
                f"output_latency_s={getattr(self, 'output_latency_s', float('nan')):.4f})")


def run_offline(state: J.CallbackState, nframes: int, midi=()) -> np.ndarray:
    """[main-thread] One period of the PortAudio callback through its C entry, without
    a stream (warm-up, and tests that compare it with ``Engine.process``)."""
    if not (0 <= nframes <= state.oout.shape[0]):
        raise ParameterError(f"nframes {nframes} is out of range; allowed 0 .. "
                             f"{state.oout.shape[0]} frames")
    midi = list(midi)
    if len(midi) > J.OFFLINE_MIDI:
        raise ParameterError(f"{len(midi)} MIDI messages; at most {J.OFFLINE_MIDI} offline")
    for i, (frame, data) in enumerate(midi):
        data = bytes(data)[:J.OFFLINE_MIDI_BYTES]
        state.omidi_len[i] = (frame, len(data))
        state.omidi[i, : len(data)] = np.frombuffer(data, dtype=np.uint8)
    state.ctr[J.C_OFFLINE_MIDI] = len(midi)
    state.ctr[J.C_OFFLINE] = 1
    try:
        fn = PA_CALLBACK(state.calls.get("pa_process").address)
        fn(None, None, nframes, None, 0, state.address)
    finally:
        state.ctr[J.C_OFFLINE] = 0
        state.ctr[J.C_OFFLINE_MIDI] = 0
    return state.oout[:nframes].copy()
