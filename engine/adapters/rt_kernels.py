"""The real-time callbacks' compiled code: JACK's and PortAudio's, and their rings.

Callback rules (the audio thread; every ``[audio-thread]`` function here):

* no allocation, no I/O, no logging, no blocking locks, no Python objects, no GIL;
* always fill the whole output buffer, every period, whatever happens (stopping,
  no voices, more frames than the engine's max_block);
* state crosses threads only through preallocated arrays: single-writer
  counters, and single-producer/single-consumer rings with fences.

Everything the callbacks reach comes through one int64 table of array addresses
and shapes (``callback_layout``), passed as their ``void*``; libjack and the clock
are called through raw addresses in it. The streams (``jack_rt``, ``portaudio_rt``)
and the MIDI ring (``midi_ring``) never call this module directly: they take C
addresses from ``callback_entries``, which has them from numba (this module,
behind ``_native_jit.CEntryPoint``) or from the engine library, where
``adapters/engine_lib`` compiled :data:`LIBRARY_ENTRIES` ahead of time. So the
main-thread sides (the post ring, the MIDI ring's producer, the translator's
reset) are C entries here too: one call for both back ends.
"""

from __future__ import annotations

import ctypes

import numpy as np
from numba import carray, njit, types
from numba.extending import overload

from ..runtime import events as E
from ..kernels import engine_block as EB
from ..kernels import midi_kernel as MK
from ..kernels._flags import KERNEL, helper
from . import _native as N
from . import _native_jit as NJ
from . import _portaudio as P
from .callback_layout import *  # noqa: F401,F403
from .callback_layout import ENTRY_NAMES, ENTRY_SIGNATURES, library_entry

_ULONG = types.uint64 if ctypes.sizeof(ctypes.c_ulong) == 8 else types.uint32
_NUMBA_TYPES = {"i32": types.int32, "u32": types.uint32, "i64": types.int64, "ulong": _ULONG,
                "ptr": types.voidptr}


def argument_types(key: str) -> tuple:
    """numba's argument types of entry ``key`` (callback_layout.ENTRY_SIGNATURES)."""
    return tuple(_NUMBA_TYPES[code] for code in ENTRY_SIGNATURES[key][1])


# The C signatures JACK calls: process int(uint32_t, void*); xrun, shutdown and silent
# take one pointer.
PROCESS_ARGS = argument_types("jack_process")
ARG_ONLY = argument_types("jack_xrun")
# The callbacks are reached only through their C entries (_native_jit.CEntryPoint, or
# the engine library's exports), so numba generates neither its CPython wrapper nor
# its cfunc wrapper for them (the latter takes the GIL on its error path): their
# compiled code has no call into the Python C API at all.
CALLBACK = dict(KERNEL, no_cpython_wrapper=True, no_cfunc_wrapper=True)


# --- array views from the table (the callback's only way to its state) -------------------------
@helper
def _i64_1(tab, s):
    return carray(NJ.voidptr(tab[s]), (tab[s + 1],), np.int64)


@helper
def _i64_2(tab, s):
    return carray(NJ.voidptr(tab[s]), (tab[s + 1], tab[s + 2]), np.int64)


@helper
def _u8_2(tab, s):
    return carray(NJ.voidptr(tab[s]), (tab[s + 1], tab[s + 2]), np.uint8)


@helper
def _f32_2(tab, s):
    return carray(NJ.voidptr(tab[s]), (tab[s + 1], tab[s + 2]), np.float32)


@helper
def _f64_1(tab, s):
    return carray(NJ.voidptr(tab[s]), (tab[s + 1],), np.float64)


@helper
def _f64_2(tab, s):
    return carray(NJ.voidptr(tab[s]), (tab[s + 1], tab[s + 2]), np.float64)


@helper
def _f64_3(tab, s):
    return carray(NJ.voidptr(tab[s]), (tab[s + 1], tab[s + 2], tab[s + 3]), np.float64)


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
        NJ.call_u32_ptr(tab[T_FN_CLOCK], ts)
        return qpc_ns(tab[T_TIMESPEC], tab[T_CLOCK_ID])
    NJ.call_i32_i32_ptr(tab[T_FN_CLOCK], tab[T_CLOCK_ID], ts)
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
        return cc == MK.CC_SUSTAIN or cc == MK.CC_SOSTENUTO or cc >= MK.CC_ALL_SOUND_OFF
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
    NJ.fence_acquire()                # the messages were written before head was published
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
    NJ.fence_release()                # done reading before the producer may reuse the rows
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
    NJ.fence_acquire()                # see the callback's latest tail
    if head - ctr[C_MR_TAIL] >= cap:
        return 0
    row = head % cap
    k = min(size, mb.shape[1])
    mt[row, MR_TIME] = t_ns
    mt[row, MR_SIZE] = k
    for b in range(k):
        mb[row, b] = msg[b]
    NJ.fence_release()                # the message is visible before the new head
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
    NJ.fence_acquire()            # the rows were written before head was published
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
        NJ.fence_release()        # done reading the rows before the writer may reuse them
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
            dst = carray(NJ.voidptr(interleaved), (n, n_out), np.float32)
            for i in range(frames):
                for c in range(n_out):
                    dst[start + i, c] = out[i, min(c, out.shape[1] - 1)]
        else:
            for c in range(n_out):
                buf = NJ.call_ptr_ptr_u32(tab[T_FN_PORT_GET_BUFFER], tab[T_OUT_PORT + c], n)
                if buf == 0:
                    continue
                dst = carray(NJ.voidptr(buf), (n,), np.float32)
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
        t0 = NJ.call_u64(tab[T_FN_GET_TIME])
    n = np.int64(nframes)
    events = _f64_2(tab, S_EVENTS)

    # Missed periods: the cycle's frame time advances by exactly one period per call.
    # A cycle JACK ran without us is time the engine never saw: everything still
    # sounding is a period late from then on (until it is silenced), so log where.
    if not offline:
        frame = NJ.call_u32_ptr(tab[T_FN_LAST_FRAME_TIME], tab[T_CLIENT])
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
        mbuf = NJ.call_ptr_ptr_u32(tab[T_FN_PORT_GET_BUFFER], tab[T_MIDI_PORT], nframes)
        if mbuf != 0:
            midi_ev = _i64_1(tab, S_MIDI_EV)
            ev_addr = tab[S_MIDI_EV]
            count = NJ.call_u32_ptr(tab[T_FN_MIDI_EVENT_COUNT], mbuf)
            for i in range(count):
                if NJ.call_i32_ptr_ptr_u32(tab[T_FN_MIDI_EVENT_GET], ev_addr, mbuf, i) != 0:
                    continue
                t = midi_ev[N.MIDI_EVENT_TIME] & U32_MASK
                size = midi_ev[N.MIDI_EVENT_SIZE]
                data = midi_ev[N.MIDI_EVENT_BUFFER]
                if data == 0 or size <= 0:
                    continue
                msg = carray(NJ.voidptr(data), (size,), np.uint8)
                n_ev = MK.translate_bytes(msg, size, t, tstate, tfloat, maps, events, n_ev)
                ctr[C_MIDI_EVENTS] += 1
    if port_lo > ring_lo and n_ev > port_lo:
        _sort_rows(events, ring_lo, n_ev)

    # Audio: the engine in chunks of at most max_block, into every port buffer.
    _render_period(tab, ctr, n, events, n_ev, stage, offline, 0, marker)

    # Timing: this period's duration into the ring.
    if not offline:
        dt = NJ.call_u64(tab[T_FN_GET_TIME]) - t0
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
    NJ.fence_acquire()                # see the callback's latest tail
    room = cap - (head - ctr[C_POST_TAIL])
    k = min(n, room)
    for i in range(k):
        row = (head + i) % cap
        for f in range(E.EV_FIELDS):
            post[row, f] = rows[i, f]
    NJ.fence_release()                # the rows are visible before the new head
    ctr[C_POST_HEAD] = head + k
    return k


# int PaStreamCallback(const void *input, void *output, unsigned long frameCount,
#                      const PaStreamCallbackTimeInfo *timeInfo,
#                      PaStreamCallbackFlags statusFlags, void *userData)   (portaudio.h)
PA_PROCESS_ARGS = argument_types("pa_process")
# void PaStreamFinishedCallback(void *userData)
PA_FINISHED_ARGS = argument_types("pa_finished")
TI_OUTPUT_DAC = 2        # PaStreamCallbackTimeInfo: inputBufferAdcTime, currentTime, outputBufferDacTime
MISS_THRESHOLD = 0.75     # a call this many periods late counts as a missed period
NS_PER_US = 1000


@njit(**CALLBACK)
def _pa_process(inp, outp, frames, time_info, flags, arg):
    """[audio-thread] PortAudio's stream callback, float64 lanes."""
    return _pa_period(outp, frames, time_info, flags, arg, np.float64(0.0))


@njit(**CALLBACK)
def _pa_process32(inp, outp, frames, time_info, flags, arg):
    """[audio-thread] PortAudio's stream callback, float32 lanes."""
    return _pa_period(outp, frames, time_info, flags, arg, np.float32(0.0))


@helper
def _pa_period(outp, frames, time_info, flags, arg, marker):
    """[audio-thread] ``frames`` interleaved frames filled (``marker``: the lanes' float
    type)."""
    tab = carray(arg, (TABLE_SIZE,), np.int64)
    ctr = _i64_1(tab, S_CTR)
    offline = ctr[C_OFFLINE] != 0
    t0 = 0
    n = np.int64(frames)
    events = _f64_2(tab, S_EVENTS)
    now_ns = np.int64(0)
    if not offline:
        now_ns = _clock_ns(tab)
        t0 = now_ns // NS_PER_US
        if np.int64(flags) & P.PA_OUTPUT_UNDERFLOW:
            ctr[C_XRUNS] += 1
        # Missed periods: the DAC time of buffer k is the first one's plus k periods
        # (the block size is fixed), unless the host ran periods without us. Hosts
        # compute these times from a clock read at call time, so a late call looks
        # like a jump and the next one like a step back: count how far behind the
        # stream is at most (a running maximum, so a late call is not counted twice),
        # from MISS_THRESHOLD periods late on.
        ti = carray(time_info, (3,), np.float64)
        frame = np.int64(ti[TI_OUTPUT_DAC] * tab[T_RATE_HZ] + 0.5)
        if ctr[C_CALLBACKS] == 0:
            ctr[C_FIRST_FRAME] = frame
        elif n > 0:
            periods = np.int64(np.floor((frame - ctr[C_FIRST_FRAME]) / n
                                        + (1.0 - MISS_THRESHOLD)))
            behind = periods - ctr[C_CALLBACKS]
            if behind > ctr[C_MISSED]:
                lost = behind - ctr[C_MISSED]
                ctr[C_MISSED] = behind
                misses = _i64_2(tab, S_MISSES)
                row = ctr[C_MISS_EVENTS] % misses.shape[0]
                misses[row, 0] = frame
                misses[row, 1] = lost
                ctr[C_MISS_EVENTS] += 1
        ctr[C_LAST_FRAME] = frame

    stage, n_ev = _begin_period(tab, ctr, events, offline)
    if offline:
        n_ev = _offline_midi(tab, ctr, events, n_ev)
    else:
        n_ev = _ring_period(tab, ctr, events, n_ev, n, now_ns)
    _render_period(tab, ctr, n, events, n_ev, stage, offline, NJ.address_of(outp), marker)

    if not offline:
        dt = _clock_ns(tab) // NS_PER_US - t0
        ring = _i64_1(tab, S_RING)
        ring[ctr[C_CALLBACKS] % ring.shape[0]] = dt
        if dt > ctr[C_BLOCK_MAX_US]:
            ctr[C_BLOCK_MAX_US] = dt
        ctr[C_CALLBACKS] += 1
    return np.int32(P.PA_CONTINUE)


@njit(**CALLBACK)
def _pa_finished(arg):
    """[any-thread] PortAudio's stream-finished callback (``arg``: the stream's userData,
    the table): without our stop request, the device went away."""
    ctr = _i64_1(carray(arg, (TABLE_SIZE,), np.int64), S_CTR)
    if ctr[C_STOP_REQ] == 0:
        ctr[C_SHUTDOWN] = 1


# --- the main-thread sides, as C entries (ctypes calls them, whichever back end) -------------
@njit(**CALLBACK)
def _post_c(ctrp, postp, post_rows, rowsp, n):
    """[main-thread] ``_post`` on raw arrays: the counters, the post ring (post_rows x
    EV_FIELDS) and ``n`` rows to publish; how many fitted."""
    ctr = carray(ctrp, (N_COUNTERS,), np.int64)
    post = carray(postp, (post_rows, E.EV_FIELDS), np.float64)
    rows = carray(rowsp, (max(n, 0), E.EV_FIELDS), np.float64)
    return _post(ctr, post, rows, max(n, 0))


@njit(**CALLBACK)
def _mring_push_c(ctrp, mtp, mbp, rows, t_ns, msgp, size):
    """[MIDI-thread] ``_mring_push`` on raw arrays (a ring of ``rows`` messages). A full
    ring drops a note-less message (counted in C_MR_FULL) and never a note message (the
    caller waits and tries again): MR_PUSHED, MR_DROPPED or MR_WAIT."""
    ctr = carray(ctrp, (N_COUNTERS,), np.int64)
    mt = carray(mtp, (max(rows, 1), MR_FIELDS), np.int64)
    mb = carray(mbp, (max(rows, 1), MIDI_RING_BYTES), np.uint8)
    n = max(size, 0)
    msg = carray(msgp, (n,), np.uint8)
    if _mring_push(ctr, mt, mb, t_ns, msg, n):
        return MR_PUSHED
    if _keeps_notes(msg, n):
        return MR_WAIT
    ctr[C_MR_FULL] += 1
    return MR_DROPPED


@njit(**CALLBACK)
def _translator_reset_c(tstatep, n_tstate, tfloatp, n_tfloat):
    """[main-thread] midi_kernel.reset_translator on raw arrays, and its drop count
    cleared."""
    tstate = carray(tstatep, (n_tstate,), np.int64)
    tfloat = carray(tfloatp, (n_tfloat,), np.float64)
    MK.reset_translator(tstate, tfloat)
    if n_tstate > MK.T_DROPPED:
        tstate[MK.T_DROPPED] = 0


# Every C entry's kernel, by its key in callback_layout.ENTRY_NAMES (whose
# ENTRY_SIGNATURES give the types). The numba back end compiles one on first use; the
# engine library compiles the float64 ones ahead of time.
KERNELS = {
    "jack_process": _process,
    "jack_process_f32": _process32,
    "jack_xrun": _xrun,
    "jack_shutdown": _shutdown,
    "jack_silent": _silent,
    "pa_process": _pa_process,
    "pa_process_f32": _pa_process32,
    "pa_finished": _pa_finished,
    "post": _post_c,
    "mring_push": _mring_push_c,
    "translator_reset": _translator_reset_c,
}
assert set(KERNELS) == set(ENTRY_NAMES) == set(ENTRY_SIGNATURES)
# key: (kernel, numba argument types, returns void)
ENTRIES = {k: (fn, argument_types(k), ENTRY_SIGNATURES[k][0] == "void")
           for k, fn in KERNELS.items()}
# What the engine library holds.
LIBRARY_ENTRIES = tuple(k for k in ENTRIES if library_entry(k))
