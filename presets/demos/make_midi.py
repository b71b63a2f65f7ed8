"""Write the preset library's MIDI demo files (presets/demos/*.mid).

Every instrument preset (version 2) names one of these files in its [demo]
table; tests/test_library.py renders it and checks the pitch it declares.
The files are generated, never edited by hand: change the note lists below and
run this script again.

Usage (from the repository root)::

    python presets/demos/make_midi.py            # (re)write the .mid files
    python presets/demos/make_midi.py --check    # exit 1 if a committed file differs

Times are in seconds: the files run at 60 bpm with 480 ticks per beat, so a
tick is 1/480 s and every time below is exact in ticks. Each file is type 0
(one track): a tempo, a track name, then the notes and controllers. At one
tick, controllers and note-offs come before note-ons, so a repeated or legato
note is released before the next one starts and starts with the new controls.
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

import mido

HERE = Path(__file__).resolve().parent
TICKS_PER_BEAT = 480
TEMPO_US_PER_BEAT = 1_000_000          # 60 bpm: one beat is one second
VELOCITY = 64                          # "as set": gain 1 - s + 2 s v is ~1 at v = 64/127


def note(start_s: float, dur_s: float, key: int, velocity: int = VELOCITY):
    return (start_s, dur_s, key, velocity)


def line(start_s: float, dur_s: float, keys, velocity: int = VELOCITY):
    """Notes one after another, each ``dur_s`` long (legato: no gap)."""
    return [note(start_s + i * dur_s, dur_s, k, velocity) for i, k in enumerate(keys)]


def chord(start_s: float, dur_s: float, keys, velocity: int = VELOCITY):
    return [note(start_s, dur_s, k, velocity) for k in keys]


def cc(time_s: float, control: int, value: int):
    return ("cc", time_s, control, value)


def cc_ramp(start_s: float, end_s: float, control: int, first: int, last: int,
            step_s: float = 0.05):
    """A controller moving linearly from ``first`` to ``last``, one message per step."""
    steps = round((end_s - start_s) / step_s)
    return [cc(start_s + i * step_s, control, round(first + (last - first) * i / steps))
            for i in range(steps + 1)]


# name -> (track name, notes). The first note of each file is the one the
# preset's [demo] measures (start_s .. end_s lie inside it); what follows shows
# the instrument off and is not measured.
DEMOS = {
    # violin: a held A4 on the A string, then a G-major scale up from G3.
    "violin-scale.mid": ("violin: A4, then a G major scale",
                         [note(0.0, 2.75, 69)]
                         + line(3.0, 0.3, [55, 57, 59, 60, 62, 64, 66, 67])),
    # viola: a held D4 (open D), then a C-major scale up from C3.
    "viola-scale.mid": ("viola: D4, then a C major scale",
                        [note(0.0, 2.75, 62)]
                        + line(3.0, 0.3, [48, 50, 52, 53, 55, 57, 59, 60])),
    # cello: a held G2 (open G), then a C-major scale up from C2.
    "cello-scale.mid": ("cello: G2, then a C major scale",
                        [note(0.0, 2.75, 43)]
                        + line(3.0, 0.3, [36, 38, 40, 41, 43, 45, 47, 48])),
    # double bass: a held A1 (open A), then an E-minor arpeggio.
    "double-bass-line.mid": ("double bass: A1, then an E minor line",
                             [note(0.0, 2.75, 33)]
                             + line(3.0, 0.4, [28, 31, 35, 40, 38, 35])),
    # undertone instruments: one long note on the open G, held into its undertone.
    "undertone-g.mid": ("open G held into its undertone", [note(0.0, 4.0, 55)]),
    # sul ponticello / flautando / raucous: a held open D4, then a short phrase.
    "violin-d-phrase.mid": ("D4, then a short phrase",
                            [note(0.0, 2.75, 62)]
                            + line(3.0, 0.4, [64, 66, 67, 69, 67])),
    # raucous: a held D4 (measured), then a second D4 whose force the mod wheel
    # (CC 1 -> bow_force_n 0..3 N by default) pushes from the preset's 1.25 N
    # (CC 53) past Schelleng's maximum (about 2.6 N, CC 110): the aperiodic scrape.
    "raucous-scrape.mid": ("raucous: D4, then into the scrape",
                           [note(0.0, 2.75, 62), cc(2.9, 1, 53), note(3.0, 2.5, 62)]
                           + cc_ramp(3.5, 4.5, 1, 53, 110)),
    # poly pad: a single held D4 first (measured), then a D-major chord, then G-major over B.
    "poly-pad-chords.mid": ("poly pad: D4, then chords",
                            [note(0.0, 2.6, 62)]
                            + chord(2.75, 1.5, [50, 57, 62, 66])
                            + chord(4.25, 1.5, [47, 55, 59, 62, 67])),
    # drone: a long open C2.
    "drone-c.mid": ("drone: a long C2", [note(0.0, 5.0, 36)]),
}


def build(track_name: str, notes) -> mido.MidiFile:
    events = []                                # (tick, order, message)
    for item in notes:
        if item[0] == "cc":
            _, time_s, control, value = item
            msg = mido.Message("control_change", control=control, value=value)
            events.append((round(time_s * TICKS_PER_BEAT), 0, msg))
            continue
        start_s, dur_s, key, velocity = item
        on = round(start_s * TICKS_PER_BEAT)
        off = round((start_s + dur_s) * TICKS_PER_BEAT)
        if not (0 <= on < off):
            raise ValueError(f"note {key} at {start_s} s lasts {dur_s} s; must be > 0")
        events.append((on, 1, mido.Message("note_on", note=key, velocity=velocity)))
        events.append((off, 0, mido.Message("note_off", note=key, velocity=64)))
    # Same tick: controllers and note-offs before note-ons, each group by number.
    events.sort(key=lambda e: (e[0], e[1], e[2].type != "control_change",
                               getattr(e[2], "note", getattr(e[2], "control", 0))))
    track = mido.MidiTrack()
    track.append(mido.MetaMessage("set_tempo", tempo=TEMPO_US_PER_BEAT, time=0))
    track.append(mido.MetaMessage("track_name", name=track_name, time=0))
    now = 0
    for tick, _, msg in events:
        track.append(msg.copy(time=tick - now))
        now = tick
    track.append(mido.MetaMessage("end_of_track", time=0))
    mid = mido.MidiFile(type=0, ticks_per_beat=TICKS_PER_BEAT)
    mid.tracks.append(track)
    return mid


def render_bytes(name: str) -> bytes:
    track_name, notes = DEMOS[name]
    buf = io.BytesIO()
    build(track_name, notes).save(file=buf)
    return buf.getvalue()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true",
                    help="compare the committed files with what this script writes")
    ap.add_argument("--dir", type=Path, default=HERE, help="where the .mid files are")
    args = ap.parse_args(argv)
    bad = []
    for name in sorted(DEMOS):
        data = render_bytes(name)
        path = args.dir / name
        if args.check:
            if not path.is_file() or path.read_bytes() != data:
                bad.append(name)
        else:
            path.write_bytes(data)
            print(f"wrote {path} ({len(data)} bytes)")
    if bad:
        print(f"out of date (run {Path(__file__).name} again): {', '.join(bad)}",
              file=sys.stderr)
        return 1
    if args.check:
        print(f"{len(DEMOS)} MIDI demo files are up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
