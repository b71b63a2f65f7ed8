"""Record a JACK audio port with frame timestamps, from a compiled callback.

    python recorder.py OUT.npy --from undertone:out_1 [--max-s 120] [--name ut_recorder]

Two inputs, recorded in the same callback: ``in`` (connected to ``--from``) and
``clock``, to which tests/rt_tools/sender.py connects its frame clock (the sender's frame
time of each sample, mod 2**24). Records until a line arrives on stdin (or stdin
closes), then writes OUT.npy (float32, frames x 3: the recorded port, the
clock, every period in callback order, and this recorder's own frame time of
each sample, ``(last_frame_time + i) % 2**24``) and OUT.json ({"first_frame":
JACK frame time of the first recorded period, "sample_rate", "period",
"periods", "irregular_steps": how often the frame time did not advance by one
period, "frame_times": each period's ``last_frame_time``, "late_frames": how far
into its cycle this recorder's callback began, in frames; a graph that ran late
(the VM's noise) shows in these two}).

The process callback is compiled (numba, through undertone's libjack plumbing:
engine/adapters/_native.py) and never takes the GIL, so the recorder is no
later than a C client would be; it only copies the two port buffers into
preallocated arrays. (A Python callback, as python-jack gives, waits for the
GIL and for the interpreter every cycle: on this VM it was the late client in
most of the latency benchmark's lost notes.)

Why a clock beside the audio: a client can be late for a cycle (JACK logs "was
not finished": a few times per 20 s on this VM, for C clients too); a late
callback can read the next cycle's ``last_frame_time`` and stay one cycle behind
for a while, so this recorder's own timestamps can be a period off. The clock
samples come through the graph with the audio, so the analysis times everything
by them, and trusts only samples where the clock counts on by one and agrees with
this recorder's own frame time (then the recorder ran in the cycle it thinks).

Prints "ready" once connected. A separate process on purpose: nothing in it
shares a GIL or a CPU cache with the process under test's Python.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
from numba import carray, cfunc, njit, types

from undertone.engine.adapters import _native_jit as N

from compiled import Client

U32 = 1 << 32
CLOCK_WRAP = 1 << 24             # as tests/rt_tools/sender.py

# the callback's state: one int64 row of addresses, sizes and the period count
S_CLIENT, S_IN, S_CLOCK, S_GET_BUFFER, S_LAST_FRAME, S_SINCE_START = range(6)
S_DATA, S_FRAMES, S_LATE, S_COUNT, S_MAX, S_N = range(6, 12)
N_STATE = 12


@njit(cache=True, nogil=True)
def _record(nframes, st):
    """[audio-thread] Copy this period's two inputs, its frame time and lateness."""
    k = st[S_COUNT]
    n = st[S_N]
    if k >= st[S_MAX] or nframes != n:
        return 0
    data = carray(N.voidptr(st[S_DATA]), (st[S_MAX], n, 3), dtype=np.float32)
    frames = carray(N.voidptr(st[S_FRAMES]), (st[S_MAX],), dtype=np.int64)
    late = carray(N.voidptr(st[S_LATE]), (st[S_MAX],), dtype=np.int64)
    late[k] = N.call_u32_ptr(st[S_SINCE_START], st[S_CLIENT])
    audio = carray(N.voidptr(N.call_ptr_ptr_u32(st[S_GET_BUFFER], st[S_IN], nframes)),
                   (n,), dtype=np.float32)
    clock = carray(N.voidptr(N.call_ptr_ptr_u32(st[S_GET_BUFFER], st[S_CLOCK], nframes)),
                   (n,), dtype=np.float32)
    f0 = N.call_u32_ptr(st[S_LAST_FRAME], st[S_CLIENT])
    frames[k] = f0
    for i in range(n):
        data[k, i, 0] = audio[i]
        data[k, i, 1] = clock[i]
        data[k, i, 2] = np.float32((f0 + i) % CLOCK_WRAP)
    N.fence_release()
    st[S_COUNT] = k + 1
    return 0


@cfunc(types.int32(types.uint32, types.voidptr), nopython=True, cache=True)
def _process(nframes, arg):
    st = carray(arg, (N_STATE,), dtype=np.int64)
    return _record(nframes, st)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--from", dest="source", required=True, help="audio port to record")
    ap.add_argument("--max-s", type=float, default=120.0)
    ap.add_argument("--name", default="ut_recorder")
    args = ap.parse_args(argv)

    c = Client(args.name)
    ports = [c.port("in"), c.port("clock")]
    n, rate = c.period, c.rate
    max_periods = int(args.max_s * rate / n) + 1
    data = np.zeros((max_periods, n, 3), dtype=np.float32)   # preallocated: the callback
    frames = np.zeros(max_periods, dtype=np.int64)           # only copies into them
    late = np.zeros(max_periods, dtype=np.int64)
    st = np.zeros(N_STATE, dtype=np.int64)
    st[S_CLIENT], st[S_IN], st[S_CLOCK] = c.client, ports[0], ports[1]
    st[S_GET_BUFFER] = c.jack.address("jack_port_get_buffer")
    st[S_LAST_FRAME] = c.jack.address("jack_last_frame_time")
    st[S_SINCE_START] = c.jack.address("jack_frames_since_cycle_start")
    st[S_DATA], st[S_FRAMES], st[S_LATE] = (a.ctypes.data for a in (data, frames, late))
    st[S_MAX], st[S_N] = max_periods, n
    try:
        c.activate(_process, st)
        c.connect(args.source, f"{c.name}:in")
        print("ready", flush=True)
        sys.stdin.readline()
    finally:
        c.close()
    k = int(st[S_COUNT])
    np.save(args.out, data[:k].reshape(-1, 3))
    steps = (np.diff(frames[:k]) % U32) if k > 1 else np.zeros(0, dtype=np.int64)
    meta = {"first_frame": int(frames[0]) if k else 0, "periods": k,
            "irregular_steps": int(np.count_nonzero(steps != n)),
            "frame_times": frames[:k].tolist(), "late_frames": late[:k].tolist(),
            "sample_rate": rate, "period": n}
    with open(args.out.rsplit(".", 1)[0] + ".json", "w") as f:
        json.dump(meta, f)
    print("done", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
