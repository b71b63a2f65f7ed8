"""Real-time playing through JACK: a GIL-free process callback that runs the engine.

Callback rules (the audio thread; everything in ``_process`` and what it calls):

* no allocation, no I/O, no logging, no blocking locks, no Python objects, no GIL;
* always fill the whole buffer of every output port, every period, whatever
  happens (stopping, no voices, more frames than the engine's max_block);
* state crosses threads only through preallocated arrays: single-writer
  counters, and one single-producer/single-consumer ring with fences.

Why it is built this way (measured facts in shared/REALTIME.md): a Python audio
callback waits for the GIL whenever another Python thread runs, and loses
thousands of periods per 20 s; a compiled callback registered with libjack
directly does not. So the callback is an ``@njit`` kernel behind a C entry point
(``_native.CEntryPoint``), called by JACK's own thread. Its state reaches it
through the ``void*`` argument as one int64 table of array addresses and shapes
(numba freezes global arrays as constants, so state cannot live in globals), and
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

Steps 1 and 3 are ``_begin_period`` and ``_render_period``, which the PortAudio
callback (engine/adapters/portaudio_rt.py) runs too, on the same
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
from numba import carray, njit, types
from numba.extending import overload

from ..runtime import events as E
from ..errors import DeviceError, ParameterError
from ..kernels import engine_block as EB
from ..kernels import midi_kernel as MK
from ..midi import rt_tables as midi_rt
from ..kernels._flags import KERNEL, helper
from ..midi.translator import DEFAULT_MAPPINGS
from ..runtime.string_setup import BODY_FULL_SCALE_N, BRIDGE_FULL_SCALE_N
from . import _native as N
from .callback_stream import CallbackStream

log = logging.getLogger(__name__)

NO_SERVER_MESSAGE = N.NO_SERVER_MESSAGE

# The layout (sizes, counters, table slots, arrays) is defined once, in callback_layout;
# every name is also reachable as jack_rt.NAME.
from .callback_layout import *  # noqa: E402,F401,F403
from .callback_layout import _SLOT  # noqa: E402

# The C signatures JACK calls (jack/types.h): process int(uint32_t, void*), xrun int(void*),
# shutdown void(void*).
PROCESS_ARGS = (types.uint32, types.voidptr)
ARG_ONLY = (types.voidptr,)
# The callbacks are reached only through their C entries (_native.CEntryPoint), so
# numba generates neither its CPython wrapper nor its cfunc wrapper for them (the
# latter takes the GIL on its error path): their compiled code has no call into
# the Python C API at all.
CALLBACK = dict(KERNEL, no_cpython_wrapper=True, no_cfunc_wrapper=True)


# --- array views from the table (the callback's only way to its state) -------------------------
@helper
def _i64_1(tab, s):
    return carray(N.voidptr(tab[s]), (tab[s + 1],), np.int64)


@helper
def _i64_2(tab, s):
    return carray(N.voidptr(tab[s]), (tab[s + 1], tab[s + 2]), np.int64)


@helper
def _u8_2(tab, s):
    return carray(N.voidptr(tab[s]), (tab[s + 1], tab[s + 2]), np.uint8)


@helper
def _f32_2(tab, s):
    return carray(N.voidptr(tab[s]), (tab[s + 1], tab[s + 2]), np.float32)


@helper
def _f64_1(tab, s):
    return carray(N.voidptr(tab[s]), (tab[s + 1],), np.float64)


@helper
def _f64_2(tab, s):
    return carray(N.voidptr(tab[s]), (tab[s + 1], tab[s + 2]), np.float64)


@helper
def _f64_3(tab, s):
    return carray(N.voidptr(tab[s]), (tab[s + 1], tab[s + 2], tab[s + 3]), np.float64)


@helper
def _push_row(events, n, ctr, kind, channel):
    """Append an engine event at offset 0 (the period's start); count it if it does not fit."""
    if n >= events.shape[0]:
        ctr[C_DROPPED] += 1
        return n
    events[n, E.EV_OFFSET] = 0.0
    events[n, E.EV_KIND] = kind
    events[n, E.EV_CHANNEL] = channel
    events[n, E.EV_KEY] = -1.0
    events[n, E.EV_NOTE_ID] = -1.0
    events[n, E.EV_PARAM] = -1.0
    events[n, E.EV_VALUE] = 0.0
    return n + 1


def _lanes(tab, marker):
    """The engine's modal lanes from the table, of ``marker``'s float type (compiled only)."""
    raise NotImplementedError


@overload(_lanes, jit_options=dict(nogil=True, error_model="numpy"))
def _lanes_view(tab, marker):
    as_2d = _f32_2 if marker == types.float32 else _f64_2

    def view(tab, marker):
        return as_2d(tab, S_LANES)
    return view


@njit(**KERNEL)
def _run_engine(tab, frames, out, events, n_events, marker):
    """engine_block.engine_process on the engine's arrays (the same call as Engine.process);
    ``marker`` is a scalar of the lanes' float type (np.float64 or np.float32, passed
    down from the callback's entry): it picks the float64 or float32 lanes kernels."""
    fconst = _f64_1(tab, S_FCONST)
    EB.engine_process(
        frames, out, events, n_events, _i64_1(tab, S_ORDER), _f64_2(tab, S_PHYS),
        _f64_3(tab, S_COEF), _lanes(tab, marker), _i64_2(tab, S_LANE_I),
        _f64_2(tab, S_LANE_F), _i64_2(tab, S_IST), _f64_2(tab, S_FST),
        _f64_2(tab, S_CTL), _f64_2(tab, S_TGT), _f64_1(tab, S_ALPHA),
        _f64_2(tab, S_BODY_LANES), fconst[FC_BODY_SCALE], fconst[FC_BRIDGE_SCALE],
        _i64_2(tab, S_VINFO), _f64_2(tab, S_VFLT), _f64_2(tab, S_VPARAM),
        _f64_2(tab, S_CHPARAM), _f64_1(tab, S_GPARAM), _i64_1(tab, S_ENG), _f64_1(tab, S_EFL),
        _f64_1(tab, S_PMIN), _f64_1(tab, S_PMAX), _f64_1(tab, S_MIX_BODY),
        _f64_1(tab, S_MIX_BRIDGE), _f64_2(tab, S_PROBE_V), _u8_2(tab, S_PROBE_STICK))


@helper
def _clock_ns(tab):
    """[audio-thread] The ring's clock (_native.ring_clock) in nanoseconds, through the
    clock function's raw address in the table (0 without one)."""
    if tab[T_FN_CLOCK] == 0:
        return np.int64(0)
    ts = tab.ctypes.data + 8 * T_TIMESPEC
    if tab[T_CLOCK_KIND] == N.QPC:
        N.call_u32_ptr(tab[T_FN_CLOCK], ts)
        return qpc_ns(tab[T_TIMESPEC], tab[T_CLOCK_ID])
    N.call_i32_i32_ptr(tab[T_FN_CLOCK], tab[T_CLOCK_ID], ts)
    return tab[T_TIMESPEC] * 1_000_000_000 + tab[T_TIMESPEC + 1]


@helper
def qpc_ns(count, freq):
    """A performance-counter reading in ns, as Python's perf_counter_ns converts it
    (whole seconds and the remainder apart: count * 1e9 would overflow int64; exact
    for frequencies up to 9.2 GHz, Windows' being 10 MHz or the TSC's)."""
    return (count // freq) * 1_000_000_000 + (count % freq) * 1_000_000_000 // freq


@helper
def _keeps_notes(msg, size):
    """A message the ring never drops: note on/off, and the controllers that end notes
    (sustain 64, sostenuto 66, channel mode 120..127)."""
    if size < 1:
        return False
    kind = np.int64(msg[0]) & 0xF0
    if kind == MK.STATUS_NOTE_ON or kind == MK.STATUS_NOTE_OFF:
        return True
    if kind == MK.STATUS_CONTROL_CHANGE and size >= 2:
        cc = np.int64(msg[1])
        return cc == 64 or cc == 66 or cc >= 120
    return False


@helper
def _ring_period(tab, ctr, events, n_ev, n, now_ns):
    """[audio-thread] The rtmidi messages due in this period, at their frames.

    The period's start is the ring clock (_native.ring_clock) at the callback,
    smoothed: a callback can only be late, so the start follows an earlier one at
    once and a later one by MR_DRIFT_NS per period (clock drift), and resynchronises
    after a gap. A message that arrived at ``a`` sounds one period later, at frame
    ``(a + period - start) * rate`` of the period beginning at ``start`` (a constant
    latency of one period, as a hardware synth schedules incoming MIDI); older ones
    at frame 0; later ones wait for the next period.

    More messages due than the period's event rows can hold: the oldest note-less
    ones are dropped first (counted in C_MR_DROPPED); note messages are never
    dropped -- what does not fit waits for the next period (C_MR_DEFERRED)."""
    rate = tab[T_RATE_HZ]
    if rate <= 0 or n <= 0:
        return n_ev
    period_ns = n * 1_000_000_000 // rate
    last = ctr[C_MR_START_NS]
    start = now_ns
    if last != 0:
        d = now_ns - (last + period_ns)
        if 0 <= d <= period_ns:
            start = last + period_ns + min(d, MR_DRIFT_NS)
    if now_ns == 0:              # no clock (no clock_gettime): every message now, at frame 0
        start = np.int64(1) << 62
    ctr[C_MR_START_NS] = start
    head = ctr[C_MR_HEAD]
    N.fence_acquire()                # the messages were written before head was published
    tail = ctr[C_MR_TAIL]
    if head == tail:
        return n_ev
    mt = _i64_2(tab, S_MRING_T)
    mb = _u8_2(tab, S_MRING_B)
    cap = mt.shape[0]
    end = tail
    notes = 0
    while end < head and mt[end % cap, MR_TIME] < start:
        row = end % cap
        if _keeps_notes(mb[row], mt[row, MR_SIZE]):
            notes += 1
        end += 1
    due = end - tail
    room = (events.shape[0] - n_ev) // MR_ROWS_PER_MSG
    drop = 0
    if due > room:
        drop = (due - notes) - max(room - notes, 0)
    tstate = _i64_1(tab, S_TSTATE)
    tfloat = _f64_1(tab, S_TFLOAT)
    maps = _f64_2(tab, S_MAPS)
    kept = 0
    i = tail
    while i < end:
        row = i % cap
        size = mt[row, MR_SIZE]
        if not _keeps_notes(mb[row], size):
            if drop > 0:
                drop -= 1
                ctr[C_MR_DROPPED] += 1
                i += 1
                continue
        if kept >= room:
            ctr[C_MR_DEFERRED] += 1
            break
        a = mt[row, MR_TIME]
        off = (a + period_ns - start) * rate // 1_000_000_000
        off = min(max(off, 0), n - 1)
        n_ev = MK.translate_bytes(mb[row], size, off, tstate, tfloat, maps, events, n_ev)
        ctr[C_MR_MESSAGES] += 1
        kept += 1
        i += 1
    N.fence_release()                # done reading before the producer may reuse the rows
    ctr[C_MR_TAIL] = i
    return n_ev


@helper
def _sort_rows(events, lo, n_ev):
    """Stable insertion sort of events[lo:n_ev] by offset (rows from two MIDI sources)."""
    for i in range(lo + 1, n_ev):
        j = i
        while j > lo and events[j - 1, E.EV_OFFSET] > events[j, E.EV_OFFSET]:
            for f in range(E.EV_FIELDS):
                tmp = events[j - 1, f]
                events[j - 1, f] = events[j, f]
                events[j, f] = tmp
            j -= 1


@njit(**KERNEL)
def _mring_push(ctr, mt, mb, t_ns, msg, size):
    """[MIDI-thread] Publish one message that arrived at ``t_ns`` (the ring clock);
    1 if it went in, 0 if the ring is full (lock-free, never blocks)."""
    cap = mt.shape[0]
    head = ctr[C_MR_HEAD]
    N.fence_acquire()                # see the callback's latest tail
    if head - ctr[C_MR_TAIL] >= cap:
        return 0
    row = head % cap
    k = min(size, mb.shape[1])
    mt[row, MR_TIME] = t_ns
    mt[row, MR_SIZE] = k
    for b in range(k):
        mb[row, b] = msg[b]
    N.fence_release()                # the message is visible before the new head
    ctr[C_MR_HEAD] = head + 1
    return 1


@helper
def _begin_period(tab, ctr, events, offline):
    """[audio-thread] The start of every period, whatever the driver: the stop request
    (an all-notes-off row) and the rows the main thread posted, at offset 0.
    Returns (stop stage for this period, rows in ``events``)."""
    n_ev = 0
    # Stopping: an all-notes-off and a fade in one period, then silence.
    stage = ctr[C_STOP_STAGE]
    if stage == 0 and ctr[C_STOP_REQ] != 0:
        stage = 1
        n_ev = _push_row(events, n_ev, ctr, E.ALL_NOTES_OFF, -1.0)

    # Events posted by the main thread: rows [tail, head) of the ring, at offset 0.
    # (Not in an offline period: rows posted before start() wait for the first real one.)
    head = ctr[C_POST_HEAD]
    N.fence_acquire()            # the rows were written before head was published
    tail = ctr[C_POST_TAIL]
    if head != tail and not offline:
        post = _f64_2(tab, S_POST)
        cap = post.shape[0]
        while tail < head:
            row = tail % cap
            if n_ev < events.shape[0]:
                for f in range(E.EV_FIELDS):
                    events[n_ev, f] = post[row, f]
                events[n_ev, E.EV_OFFSET] = 0.0
                n_ev += 1
            else:
                ctr[C_DROPPED] += 1
            tail += 1
        N.fence_release()        # done reading the rows before the writer may reuse them
        ctr[C_POST_TAIL] = tail
    return stage, n_ev


@helper
def _offline_midi(tab, ctr, events, n_ev):
    """[main-thread, offline period] The queued (frame, bytes) messages, translated."""
    tstate = _i64_1(tab, S_TSTATE)
    tfloat = _f64_1(tab, S_TFLOAT)
    maps = _f64_2(tab, S_MAPS)
    lens = _i64_2(tab, S_OMIDI_LEN)
    msgs = _u8_2(tab, S_OMIDI)
    count = min(ctr[C_OFFLINE_MIDI], lens.shape[0])
    for i in range(count):
        n_ev = MK.translate_bytes(msgs[i], lens[i, OM_SIZE], lens[i, OM_TIME], tstate,
                                  tfloat, maps, events, n_ev)
        ctr[C_MIDI_EVENTS] += 1
    return n_ev


@helper
def _render_period(tab, ctr, n, events, n_ev, stage, offline, interleaved, marker):
    """[audio-thread] Run the engine over the period's ``n`` frames and fill the whole
    output: the offline buffer, else the interleaved float32 buffer at address
    ``interleaved`` (n x T_N_OUT, PortAudio), else (0) every JACK output port.

    The engine runs in chunks of at most max_block, events moved to their chunk.
    The rows are in time order: stop and posted rows at 0 first, then the MIDI
    events in time order. ``stage`` 1 fades the period out, 2 writes silence;
    the stage reached is stored in C_STOP_STAGE."""
    tstate = _i64_1(tab, S_TSTATE)
    dropped = tstate[MK.T_DROPPED]       # the translator counts what did not fit
    if dropped != 0:
        ctr[C_DROPPED] += dropped
        tstate[MK.T_DROPPED] = 0
    n_out = tab[T_N_OUT]
    out = _f32_2(tab, S_OUT)
    max_block = tab[T_MAX_BLOCK]
    chunk = _f64_2(tab, S_CHUNK)
    if n > max_block:
        ctr[C_CHUNKED] += 1
    start = 0
    i_ev = 0
    while start < n:
        frames = min(max_block, n - start)
        end = start + frames
        k = 0
        while i_ev < n_ev and (events[i_ev, E.EV_OFFSET] < end or end == n):
            for f in range(E.EV_FIELDS):
                chunk[k, f] = events[i_ev, f]
            chunk[k, E.EV_OFFSET] = max(events[i_ev, E.EV_OFFSET] - start, 0.0)
            k += 1
            i_ev += 1
        if stage >= 2:
            for i in range(frames):
                for c in range(out.shape[1]):
                    out[i, c] = 0.0
        else:
            _run_engine(tab, frames, out, chunk, k, marker)
        if stage == 1:               # fade to silence over this period: no click at stop
            for i in range(frames):
                g = np.float32(1.0 - (start + i + 1) / n)
                for c in range(out.shape[1]):
                    out[i, c] *= g
        if offline:
            oout = _f32_2(tab, S_OOUT)
            for i in range(min(frames, oout.shape[0] - start)):
                for c in range(out.shape[1]):
                    oout[start + i, c] = out[i, c]
        elif interleaved != 0:
            dst = carray(N.voidptr(interleaved), (n, n_out), np.float32)
            for i in range(frames):
                for c in range(n_out):
                    dst[start + i, c] = out[i, min(c, out.shape[1] - 1)]
        else:
            for c in range(n_out):
                buf = N.call_ptr_ptr_u32(tab[T_FN_PORT_GET_BUFFER], tab[T_OUT_PORT + c], n)
                if buf == 0:
                    continue
                dst = carray(N.voidptr(buf), (n,), np.float32)
                src_c = min(c, out.shape[1] - 1)
                for i in range(frames):
                    dst[start + i] = out[i, src_c]
        start = end
    if stage == 1:
        stage = 2
    ctr[C_STOP_STAGE] = stage


@njit(**CALLBACK)
def _process(nframes, arg):
    """[audio-thread] JACK's process callback, float64 lanes."""
    return _jack_period(nframes, arg, np.float64(0.0))


@njit(**CALLBACK)
def _process32(nframes, arg):
    """[audio-thread] JACK's process callback, float32 lanes."""
    return _jack_period(nframes, arg, np.float32(0.0))


@helper
def _jack_period(nframes, arg, marker):
    """[audio-thread] One JACK period in, every port buffer filled (``marker``: the
    lanes' float type)."""
    tab = carray(arg, (TABLE_SIZE,), np.int64)
    ctr = _i64_1(tab, S_CTR)
    offline = ctr[C_OFFLINE] != 0
    t0 = 0
    if not offline:
        t0 = N.call_u64(tab[T_FN_GET_TIME])
    n = np.int64(nframes)
    events = _f64_2(tab, S_EVENTS)

    # Missed periods: the cycle's frame time advances by exactly one period per call.
    # A cycle JACK ran without us is time the engine never saw: everything still
    # sounding is a period late from then on (until it is silenced), so log where.
    if not offline:
        frame = N.call_u32_ptr(tab[T_FN_LAST_FRAME_TIME], tab[T_CLIENT])
        if ctr[C_CALLBACKS] == 0:
            ctr[C_FIRST_FRAME] = frame
        elif n > 0:
            step = (frame - ctr[C_LAST_FRAME]) & U32_MASK
            if step != n:
                lost = max(step // n - 1, 0)
                ctr[C_MISSED] += lost
                misses = _i64_2(tab, S_MISSES)
                row = ctr[C_MISS_EVENTS] % misses.shape[0]
                misses[row, 0] = frame
                misses[row, 1] = lost
                ctr[C_MISS_EVENTS] += 1
        ctr[C_LAST_FRAME] = frame

    stage, n_ev = _begin_period(tab, ctr, events, offline)

    # MIDI from the rtmidi ring (arrival time + one period), then the port's (at its
    # own frame); both in time order, merged if both had some.
    ring_lo = n_ev
    if not offline:
        n_ev = _ring_period(tab, ctr, events, n_ev, n, _clock_ns(tab))
    port_lo = n_ev
    if offline:
        n_ev = _offline_midi(tab, ctr, events, n_ev)
    elif tab[T_MIDI_PORT] != 0:
        tstate = _i64_1(tab, S_TSTATE)
        tfloat = _f64_1(tab, S_TFLOAT)
        maps = _f64_2(tab, S_MAPS)
        mbuf = N.call_ptr_ptr_u32(tab[T_FN_PORT_GET_BUFFER], tab[T_MIDI_PORT], nframes)
        if mbuf != 0:
            midi_ev = _i64_1(tab, S_MIDI_EV)
            ev_addr = tab[S_MIDI_EV]
            count = N.call_u32_ptr(tab[T_FN_MIDI_EVENT_COUNT], mbuf)
            for i in range(count):
                if N.call_i32_ptr_ptr_u32(tab[T_FN_MIDI_EVENT_GET], ev_addr, mbuf, i) != 0:
                    continue
                t = midi_ev[N.MIDI_EVENT_TIME] & U32_MASK
                size = midi_ev[N.MIDI_EVENT_SIZE]
                data = midi_ev[N.MIDI_EVENT_BUFFER]
                if data == 0 or size <= 0:
                    continue
                msg = carray(N.voidptr(data), (size,), np.uint8)
                n_ev = MK.translate_bytes(msg, size, t, tstate, tfloat, maps, events, n_ev)
                ctr[C_MIDI_EVENTS] += 1
    if port_lo > ring_lo and n_ev > port_lo:
        _sort_rows(events, ring_lo, n_ev)

    # Audio: the engine in chunks of at most max_block, into every port buffer.
    _render_period(tab, ctr, n, events, n_ev, stage, offline, 0, marker)

    # Timing: this period's duration into the ring.
    if not offline:
        dt = N.call_u64(tab[T_FN_GET_TIME]) - t0
        ring = _i64_1(tab, S_RING)
        ring[ctr[C_CALLBACKS] % ring.shape[0]] = dt
        if dt > ctr[C_BLOCK_MAX_US]:
            ctr[C_BLOCK_MAX_US] = dt
        ctr[C_CALLBACKS] += 1
    return np.int32(0)


@njit(**CALLBACK)
def _xrun(arg):
    """[xrun-thread] JACK's xrun callback: count it."""
    ctr = carray(arg, (N_COUNTERS,), np.int64)
    ctr[C_XRUNS] += 1
    return np.int32(0)


@njit(**CALLBACK)
def _shutdown(arg):
    """[any-thread] JACK's on-shutdown callback: the server is gone; remember it."""
    ctr = carray(arg, (N_COUNTERS,), np.int64)
    ctr[C_SHUTDOWN] = 1


@njit(**CALLBACK)
def _silent(msg):
    """[any-thread] libjack's error and info function once the client runs: say nothing.
    What can go wrong then (the server going away) is ours to report, in one line."""
    return


@njit(**KERNEL)
def _post(ctr, post, rows, n):
    """[main-thread] Publish ``rows[:n]`` to the callback; return how many fitted."""
    cap = post.shape[0]
    head = ctr[C_POST_HEAD]
    N.fence_acquire()                # see the callback's latest tail
    room = cap - (head - ctr[C_POST_TAIL])
    k = min(n, room)
    for i in range(k):
        row = (head + i) % cap
        for f in range(E.EV_FIELDS):
            post[row, f] = rows[i, f]
    N.fence_release()                # the rows are visible before the new head
    ctr[C_POST_HEAD] = head + k
    return k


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
        self.tstate, self.tfloat, self.maps = midi_rt.build_translator(
            mappings if mappings is not None else (inst.midi_map or DEFAULT_MAPPINGS),
            pitch_bend_range_semitones=inst.pitch_bend_range_semitones, mpe=inst.mpe)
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
        ``entry`` is the process CEntryPoint (its address is called through ctypes,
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
            fn = N.PROCESS_CALLBACK(entry.address)
            fn(nframes, self.address)
        finally:
            self.ctr[C_OFFLINE] = 0
            self.ctr[C_OFFLINE_MIDI] = 0
        return self.oout[:nframes].copy()

    def post_rows(self, rows: np.ndarray) -> int:
        """[main-thread] Queue event rows for the next period; returns how many fitted."""
        rows = np.ascontiguousarray(rows, dtype=np.float64).reshape(-1, E.EV_FIELDS)
        return int(_post(self.ctr, self.post, rows, rows.shape[0]))

    def reset_counters(self) -> None:
        """[main-thread, not running]"""
        keep = [(c, self.ctr[c]) for c in (C_POST_HEAD, C_POST_TAIL, C_MR_HEAD, C_MR_TAIL)]
        self.ctr[:] = 0
        for c, v in keep:
            self.ctr[c] = v
        self.ring[:] = 0
        self.misses[:] = 0


_ENTRIES: dict = {}
_PROCESS = {"float64": (_process, "undertone_jack_process"),
            "float32": (_process32, "undertone_jack_process_f32")}


def entry_points(precision: str = "float64") -> dict:
    """[main-thread] The C entries of the callbacks, compiled (or loaded) once per process.

    Keys: "process" int(uint32_t, void*) for an engine of ``precision`` (its lanes'
    float type), "xrun" int(void*), "shutdown" void(void*), "silent" void(const
    char*) (libjack's error and info function while running).
    """
    if precision not in _ENTRIES:
        fn, name = _PROCESS[precision]
        _ENTRIES[precision] = dict(common_entries(), process=N.CEntryPoint(fn, PROCESS_ARGS,
                                                                            name))
    return _ENTRIES[precision]


def _starts_warm(engine) -> bool:
    """Whether activating ``engine`` and loading its callback compile nothing: an engine
    library runs its block (no numba kernels, so no helper forks once libjack's
    threads exist) and numba's cache holds the callback. Then compile_kernels, whose
    only use is to compile before the client opens, is skipped (~0.4 s of a start)."""
    from ..runtime import aot, prebuild

    if aot.find(engine.lane_dtype) is None:
        return False
    return prebuild.is_cached(_PROCESS[engine.precision][0], PROCESS_ARGS) is True


def common_entries() -> dict:
    if "common" not in _ENTRIES:
        common = {}
        common["xrun"] = N.CEntryPoint(_xrun, ARG_ONLY, "undertone_jack_xrun")
        common["shutdown"] = N.CEntryPoint(_shutdown, ARG_ONLY, "undertone_jack_shutdown",
                                           void_return=True)
        common["silent"] = N.CEntryPoint(_silent, ARG_ONLY, "undertone_jack_silent",
                                         void_return=True)
        # the main-thread side of the post ring, compiled before the audio starts
        _post.compile((types.int64[::1], types.float64[:, ::1], types.float64[:, ::1],
                       types.int64))
        _mring_push.compile((types.int64[::1], types.int64[:, ::1], types.uint8[:, ::1],
                             types.int64, types.uint8[::1], types.int64))
        _ENTRIES["common"] = common
    return _ENTRIES["common"]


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
        entries = entry_points(self.engine.precision)
        self._entries = entries
        # Lock every page of the process in memory: a page fault in the callback
        # (a page swapped out or being compacted) stalls it for milliseconds.
        N.lock_memory()
        # Warm: one full-size period through the C entry, with a MIDI message the
        # translator handles (reset-all-controllers) -- then forget it all.
        warm_frames = min(self.buffer_size, self.state.oout.shape[0])
        self.state.run_offline(entries["process"], warm_frames, [(0, bytes((0xB0, 121, 0)))])
        self.state.post_rows(np.zeros((0, E.EV_FIELDS)))
        self.engine.reset()
        MK.reset_translator(self.state.tstate, self.state.tfloat)
        self.state.tstate[MK.T_DROPPED] = 0
        self.state.reset_counters()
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
