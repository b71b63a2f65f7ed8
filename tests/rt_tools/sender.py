"""Send scheduled MIDI to a JACK port at exact frame times; report the frames used.

    python sender.py SCHEDULE.json OUT.json --to undertone:midi_in
                     [--clock-to ut_recorder:clock] [--lead-s 0.5]

SCHEDULE.json: {"events": [[frame, [byte, ...]], ...]} with frames relative to the
start, which is the first period's frame time plus the lead. Every event goes
out in the period that holds its frame, at offset ``frame - period start``
(JACK MIDI is sample-accurate). OUT.json: {"start_frame": F, "events": [[absolute frame,
[bytes]], ...], "late": n} -- what was actually written, and how many events
came too late for their period (the callback missed it; they are sent at
offset 0 of the next one and reported).

A second port, the audio output ``clock``, carries the sender's frame time of
every sample (``frame % 2**24``, exact in float32). A recorder that records it
beside the synthesizer's output gets, in the same period buffer, the frame
each sample belongs to on the sender's timeline, where the MIDI frames are
counted too. That stays right when a client runs late for a cycle: JACK's
``last_frame_time`` is then the next cycle's, for the late client, but the MIDI
and the clock written in one callback travel through the graph together.

Prints "ready" once connected and "done" when every event is out, then exits
(its ports disappear: the receiver must keep running).

A separate process on purpose: its Python callback must not share a GIL with
the process under test.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading

import jack
import numpy as np

U32 = 1 << 32
CLOCK_WRAP = 1 << 24             # float32 holds every integer below 2**24 exactly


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

    client = jack.Client(args.name, no_start_server=True)
    port = client.midi_outports.register("out")
    clock = client.outports.register("clock")
    sent = []
    state = {"start": None, "i": 0, "late": 0}
    done = threading.Event()
    lead = int(args.lead_s * client.samplerate)
    ramp = np.arange(client.blocksize, dtype=np.int64)

    @client.set_process_callback
    def process(frames):
        port.clear_buffer()
        c0 = client.last_frame_time
        clock.get_array()[:] = (ramp[:frames] + c0) % CLOCK_WRAP
        if state["start"] is None:
            state["start"] = (c0 + lead) % U32
        start = state["start"]
        i = state["i"]
        while i < len(schedule):
            t, data = schedule[i]
            rel = (start + t - c0) % U32         # frames from this period's start
            if rel >= U32 // 2:                  # in the past: we missed its period
                rel = 0
                state["late"] += 1
            if rel >= frames:
                break
            port.write_midi_event(rel, data)
            sent.append([(c0 + rel) % U32, list(data)])
            i += 1
        state["i"] = i
        if i >= len(schedule):
            done.set()

    with client:
        client.connect(port, args.to)
        if args.clock_to:
            client.connect(clock, args.clock_to)
        print("ready", flush=True)
        if not done.wait(timeout=3600):
            return 1
        # one more period so the last events leave the buffer before the port goes
        threading.Event().wait(4 * client.blocksize / client.samplerate)
    with open(args.out, "w") as f:
        json.dump({"start_frame": state["start"], "events": sent, "late": state["late"],
                   "sample_rate": client.samplerate, "period": client.blocksize}, f)
    print("done", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
