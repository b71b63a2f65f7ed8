"""Record a JACK audio port with frame timestamps.

    python recorder.py OUT.npy --from undertone:out_1 [--max-s 120]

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

Why a clock beside the audio: a client can be late for a cycle (JACK logs "was
not finished": a few times per 20 s on this VM, for C clients too); a late
callback can read the next cycle's ``last_frame_time`` and stay one cycle behind
for a while, so this recorder's own timestamps can be a period off. The clock
samples come through the graph with the audio, so the analysis times everything
by them, and trusts only samples where the clock counts on by one and agrees with
this recorder's own frame time (then the recorder ran in the cycle it thinks).

Prints "ready" once connected. A separate process on purpose: its Python
callback must not share a GIL with the process under test.
"""

from __future__ import annotations

import argparse
import json
import sys

import jack
import numpy as np

U32 = 1 << 32
CLOCK_WRAP = 1 << 24             # as tests/rt_tools/sender.py


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--from", dest="source", required=True, help="audio port to record")
    ap.add_argument("--max-s", type=float, default=120.0)
    ap.add_argument("--name", default="ut_recorder")
    args = ap.parse_args(argv)

    client = jack.Client(args.name, no_start_server=True)
    port = client.inports.register("in")
    clock = client.inports.register("clock")
    n = client.blocksize
    max_periods = int(args.max_s * client.samplerate / n) + 1
    data = np.zeros((max_periods, n, 3), dtype=np.float32)  # preallocated: the callback
    frames = np.zeros(max_periods, dtype=np.int64)          # only copies into it
    late = np.zeros(max_periods, dtype=np.int64)
    count = [0]
    ramp = np.arange(n, dtype=np.int64)

    @client.set_process_callback
    def process(nframes):
        k = count[0]
        if k < max_periods and nframes == n:
            late[k] = client.frames_since_cycle_start
            data[k, :, 0] = port.get_array()
            data[k, :, 1] = clock.get_array()
            frames[k] = client.last_frame_time
            data[k, :, 2] = (ramp + frames[k]) % CLOCK_WRAP
            count[0] = k + 1

    with client:
        client.connect(args.source, port)
        print("ready", flush=True)
        sys.stdin.readline()
    k = count[0]
    np.save(args.out, data[:k].reshape(-1, 3))
    steps = (np.diff(frames[:k]) % U32) if k > 1 else np.zeros(0, dtype=np.int64)
    meta = {"first_frame": int(frames[0]) if k else 0, "periods": k,
            "irregular_steps": int(np.count_nonzero(steps != n)),
            "frame_times": frames[:k].tolist(), "late_frames": late[:k].tolist(),
            "sample_rate": client.samplerate, "period": n}
    with open(args.out.rsplit(".", 1)[0] + ".json", "w") as f:
        json.dump(meta, f)
    print("done", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
