"""Send scheduled MIDI to a JACK port at exact frame times; report the frames used.

    python sender.py SCHEDULE.json OUT.json --to undertone:midi_in
                     [--clock-to ut_recorder:clock] [--lead-s 0.5]

SCHEDULE.json: {"events": [[frame, [byte, ...]], ...]} with frames relative to the
start, which is the frame time of the first period after the connections are made,
plus the lead. Every event goes
out in the period that holds its frame, at offset ``frame - period start``
(JACK MIDI is sample-accurate). OUT.json: {"start_frame": F, "events": [[absolute frame,
[bytes]], ...], "late": n} -- what was actually written, and how many events
came too late for their period (the callback missed it; they are sent at
offset 0 of the next one and reported), and "repeatable": the events written in
a period just before one the callback missed (the port then keeps its old buffer,
so a reader may get them twice).

A second port, the audio output ``clock``, carries the sender's frame time of
every sample (``frame % 2**24``, exact in float32). A recorder that records it
beside the synthesizer's output gets, in the same period buffer, the frame
each sample belongs to on the sender's timeline, where the MIDI frames are
counted too. That stays right when a client runs late for a cycle: JACK's
``last_frame_time`` is then the next cycle's, for the late client, but the MIDI
and the clock written in one callback travel through the graph together.

Prints "ready" once connected and "done" when every event is out, then exits
(its ports disappear: the receiver must keep running).

The process callback is compiled (a numba cfunc: tests/rt_tools/compiled.py)
and never takes the GIL; it writes the MIDI due in its period and the clock
from preallocated arrays. A separate process on purpose: nothing in it shares
a GIL with the process under test.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from numba import carray, cfunc, njit, types

from undertone.engine.adapters import _native_jit as N

from compiled import Client, call_midi_write, call_void_ptr

U32 = 1 << 32
CLOCK_WRAP = 1 << 24             # float32 holds every integer below 2**24 exactly
MAX_BYTES = 16                   # per scheduled message

# the callback's state: one int64 row of addresses, sizes and progress
(S_CLIENT, S_MIDI, S_CLOCK, S_GET_BUFFER, S_LAST_FRAME, S_CLEAR, S_WRITE, S_TIMES, S_BYTES,
 S_SIZES, S_SENT, S_COUNT, S_NEXT, S_START, S_LEAD, S_LATE, S_GO, S_PREV_FRAME, S_PREV_WROTE,
 S_REPEATABLE) = range(20)
N_STATE = 20


@njit(cache=True, nogil=True)
def _send(nframes, st):
    """[audio-thread] The clock of this period and the MIDI events due in it."""
    n = st[S_COUNT]
    times = carray(N.voidptr(st[S_TIMES]), (max(n, 1),), dtype=np.int64)
    sizes = carray(N.voidptr(st[S_SIZES]), (max(n, 1),), dtype=np.int64)
    sent = carray(N.voidptr(st[S_SENT]), (max(n, 1),), dtype=np.int64)
    buf = N.call_ptr_ptr_u32(st[S_GET_BUFFER], st[S_MIDI], nframes)
    call_void_ptr(st[S_CLEAR], buf)
    c0 = N.call_u32_ptr(st[S_LAST_FRAME], st[S_CLIENT])
    clock = carray(N.voidptr(N.call_ptr_ptr_u32(st[S_GET_BUFFER], st[S_CLOCK], nframes)),
                   (nframes,), dtype=np.float32)
    for i in range(nframes):
        clock[i] = np.float32((c0 + i) % CLOCK_WRAP)
    if st[S_START] < 0:
        if st[S_GO] == 0:            # not connected yet: what it wrote would be lost
            return 0
        st[S_START] = (c0 + st[S_LEAD]) % U32
    # A period this callback did not run in: the port kept the buffer of the one before,
    # so a reader that ran then may have read those events a second time.
    if st[S_PREV_FRAME] >= 0 and (c0 - st[S_PREV_FRAME]) % U32 > nframes:
        st[S_REPEATABLE] += st[S_PREV_WROTE]
    st[S_PREV_FRAME] = c0
    i = st[S_NEXT]
    first = i
    while i < n:
        rel = (st[S_START] + times[i] - c0) % U32     # frames from this period's start
        if rel >= U32 // 2:                          # in the past: we missed its period
            rel = 0
            st[S_LATE] += 1
        if rel >= nframes:
            break
        call_midi_write(st[S_WRITE], buf, rel, st[S_BYTES] + i * MAX_BYTES, sizes[i])
        sent[i] = (c0 + rel) % U32
        i += 1
    N.fence_release()
    st[S_PREV_WROTE] = i - first
    st[S_NEXT] = i
    return 0


@cfunc(types.int32(types.uint32, types.voidptr), nopython=True, cache=True)
def _process(nframes, arg):
    st = carray(arg, (N_STATE,), dtype=np.int64)
    return _send(nframes, st)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("schedule")
    ap.add_argument("out")
    ap.add_argument("--to", required=True, help="destination MIDI port")
    ap.add_argument("--clock-to", help="audio port to connect the clock output to")
    ap.add_argument("--lead-s", type=float, default=0.5)
    ap.add_argument("--name", default="ut_sender")
    args = ap.parse_args(argv)
    with open(args.schedule) as f:
        schedule = sorted(((int(t), bytes(b)) for t, b in json.load(f)["events"]),
                          key=lambda e: e[0])
    n = len(schedule)
    times = np.array([t for t, _ in schedule] or [0], dtype=np.int64)
    data = np.zeros((max(n, 1), MAX_BYTES), dtype=np.uint8)
    sizes = np.zeros(max(n, 1), dtype=np.int64)
    for i, (_, b) in enumerate(schedule):
        if len(b) > MAX_BYTES:
            raise SystemExit(f"event {i}: {len(b)} bytes; at most {MAX_BYTES}")
        data[i, : len(b)] = np.frombuffer(b, dtype=np.uint8)
        sizes[i] = len(b)
    sent = np.zeros(max(n, 1), dtype=np.int64)

    c = Client(args.name)
    midi, clock = c.port("out", midi=True, output=True), c.port("clock", output=True)
    st = np.zeros(N_STATE, dtype=np.int64)
    st[S_CLIENT], st[S_MIDI], st[S_CLOCK] = c.client, midi, clock
    st[S_GET_BUFFER] = c.jack.address("jack_port_get_buffer")
    st[S_LAST_FRAME] = c.jack.address("jack_last_frame_time")
    st[S_CLEAR] = c.jack.address("jack_midi_clear_buffer")
    st[S_WRITE] = c.jack.address("jack_midi_event_write")
    st[S_TIMES], st[S_BYTES], st[S_SIZES], st[S_SENT] = (
        a.ctypes.data for a in (times, data, sizes, sent))
    st[S_COUNT], st[S_START], st[S_LEAD] = n, -1, int(args.lead_s * c.rate)
    st[S_PREV_FRAME] = -1
    try:
        c.activate(_process, st)
        c.connect(f"{c.name}:out", args.to)
        if args.clock_to:
            c.connect(f"{c.name}:clock", args.clock_to)
        st[S_GO] = 1                 # the schedule starts a lead after the connections
        print("ready", flush=True)
        deadline = time.monotonic() + 3600
        while st[S_NEXT] < n:
            if time.monotonic() > deadline:
                return 1
            time.sleep(0.01)
        # a few more periods so the last events leave the buffer before the port goes
        time.sleep(4 * c.period / c.rate)
    finally:
        c.close()
    with open(args.out, "w") as f:
        json.dump({"start_frame": int(st[S_START]),
                   "events": [[int(sent[i]), list(b)] for i, (_, b) in enumerate(schedule)],
                   "late": int(st[S_LATE]), "repeatable": int(st[S_REPEATABLE]),
                   "sample_rate": c.rate, "period": c.period}, f)
    print("done", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
