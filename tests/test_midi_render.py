"""Rendering MIDI files through Engine.process: timing, the song's end and the ring-out,
block-size independence, errors."""

import os
import subprocess
import sys

import mido
import numpy as np
import pytest
from console import UNDERTONE

from undertone.engine.model import presets
from undertone.engine.midi.render import DEFAULT_TAIL_S, quiet_window, render_midi

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RATE = 48000.0
TPB = 480
# (beat, bpm) tempo changes in track 0; notes (beat, key, length in beats) in track 1.
TEMPI = [(0, 120.0), (4, 90.0), (8, 150.0)]
NOTES = [(0.5, 67, 1.0), (2.5, 62, 1.0), (5.0, 69, 1.0), (6.5, 74, 0.75), (9.0, 60, 1.0),
         (11.0, 76, 1.0)]
END_BEAT = 13.0
FLOOR = 10.0 ** (-90.0 / 20.0)       # -90 dBFS
WINDOW = quiet_window(RATE)          # the render's quiet window, in samples


def beat_to_s(beat):
    t, last_beat, bpm = 0.0, 0.0, TEMPI[0][1]
    for b, new_bpm in TEMPI[1:]:
        if beat <= b:
            break
        t += (b - last_beat) * 60.0 / bpm
        last_beat, bpm = b, new_bpm
    return t + (beat - last_beat) * 60.0 / bpm


def write_song(path):
    mid = mido.MidiFile(ticks_per_beat=TPB)
    tempo = mido.MidiTrack()
    now = 0
    for beat, bpm in TEMPI:
        tick = int(beat * TPB)
        tempo.append(mido.MetaMessage("set_tempo", tempo=mido.bpm2tempo(bpm), time=tick - now))
        now = tick
    notes = mido.MidiTrack()
    msgs = []
    for beat, key, length in NOTES:
        # Silence the strings just before each note, so its onset is the first sound.
        msgs.append((int((beat - 0.25) * TPB), mido.Message("control_change", control=120)))
        msgs.append((int(beat * TPB), mido.Message("note_on", note=key, velocity=90)))
        msgs.append((int((beat + 0.1) * TPB), mido.Message("control_change", control=1,
                                                            value=50)))
        msgs.append((int((beat + 0.2) * TPB), mido.Message("pitchwheel", pitch=1200)))
        msgs.append((int((beat + length) * TPB), mido.Message("note_on", note=key, velocity=0)))
        msgs.append((int((beat + length) * TPB) + 1, mido.Message("pitchwheel", pitch=0)))
    msgs.append((int(END_BEAT * TPB), mido.Message("control_change", control=120)))
    msgs.sort(key=lambda x: x[0])
    now = 0
    for tick, msg in msgs:
        notes.append(msg.copy(time=tick - now))
        now = tick
    mid.tracks += [tempo, notes]
    mid.save(path)
    return path


@pytest.fixture(scope="module")
def song(tmp_path_factory):
    return str(write_song(tmp_path_factory.mktemp("midi") / "song.mid"))


@pytest.fixture(scope="module")
def violin():
    return presets.load_instrument("violin")


@pytest.fixture(scope="module")
def reference(song, violin):
    return render_midi(violin, song, block_size=128, tail_s=0.5)


def first_sound(x, start):
    """The first sample from ``start`` on that is not exactly 0."""
    return start + int(np.flatnonzero(x[start:])[0])


def test_notes_start_at_the_files_times(reference):
    # Every note follows a CC120 (all sound off), so its first sample is the first sound.
    x = reference[:, 0]
    for beat, key, _ in NOTES:
        t = beat_to_s(beat)
        silenced = round(beat_to_s(beat - 0.25) * RATE)
        assert first_sound(x, silenced) == round(t * RATE), (beat, key)


def test_a_song_silenced_at_its_end_ends_there(song, violin, reference):
    # The last message (a CC120 at END_BEAT, the file's end_of_track too) silences
    # the note still ringing: the render ends one quiet window after it...
    cc120 = round(beat_to_s(END_BEAT) * RATE)
    assert np.max(np.abs(reference[cc120 - WINDOW:cc120])) > 10 * FLOOR
    assert reference.shape[0] == cc120 + WINDOW
    assert not np.any(reference[cc120:])
    # ... or, with no tail, one sample after it (the song's end).
    assert render_midi(violin, song, block_size=128, tail_s=0.0).shape[0] == cc120 + 1


# --- the song's end and the ring-out ------------------------------------------------

RING_BPM = 97.0            # a tick is 61.86 samples at 48 kHz: onsets fall between samples


def ring_ticks(beats, extra=0):
    return int(beats * TPB) + extra


# Two parts (tracks 1 and 2, channels 0 and 1): (tick, part, message). The first two
# notes follow silence; the last two are a chord released and left to ring, with no
# CC120 after it, and the file's end_of_track comes a beat after the releases.
RING_EVENTS = [
    (ring_ticks(0.5), 1, mido.Message("note_on", channel=0, note=67, velocity=90)),
    (ring_ticks(1.5), 1, mido.Message("note_off", channel=0, note=67)),
    (ring_ticks(2), 1, mido.Message("control_change", channel=0, control=120)),
    (ring_ticks(2), 2, mido.Message("control_change", channel=1, control=120)),
    (ring_ticks(2, 137), 2, mido.Message("note_on", channel=1, note=62, velocity=90)),
    (ring_ticks(2, 300), 2, mido.Message("control_change", channel=1, control=1, value=50)),
    (ring_ticks(2, 350), 2, mido.Message("pitchwheel", channel=1, pitch=1200)),
    (ring_ticks(3, 200), 2, mido.Message("note_off", channel=1, note=62)),
    (ring_ticks(4), 1, mido.Message("control_change", channel=0, control=120)),
    (ring_ticks(4), 2, mido.Message("control_change", channel=1, control=120)),
    (ring_ticks(4, 91), 1, mido.Message("note_on", channel=0, note=62, velocity=90)),
    (ring_ticks(4, 104), 2, mido.Message("note_on", channel=1, note=69, velocity=90)),
    (ring_ticks(6), 1, mido.Message("note_off", channel=0, note=62)),
    (ring_ticks(6, 7), 2, mido.Message("note_off", channel=1, note=69)),
]
RING_END_TICK = ring_ticks(7, 33)
RING_BLOCKS = (1, 32, 128, 1000)


def ring_s(tick):
    return tick * 60.0 / (RING_BPM * TPB)


def write_ring_song(path):
    mid = mido.MidiFile(type=1, ticks_per_beat=TPB)
    conductor = mido.MidiTrack([mido.MetaMessage("set_tempo", tempo=mido.bpm2tempo(RING_BPM))])
    conductor.append(mido.MetaMessage("end_of_track", time=RING_END_TICK))
    mid.tracks.append(conductor)
    for part in (1, 2):
        track, now = mido.MidiTrack(), 0
        for tick, _, msg in sorted((e for e in RING_EVENTS if e[1] == part), key=lambda e: e[0]):
            track.append(msg.copy(time=tick - now))
            now = tick
        track.append(mido.MetaMessage("end_of_track", time=RING_END_TICK - now))
        mid.tracks.append(track)
    mid.save(path)
    return str(path)


def write_one_note(path, *, off_s=0.5, end_s=1.5):
    """One D4, note-off at ``off_s``, end_of_track at ``end_s`` (120 bpm: 0.5 s a beat)."""
    mid = mido.MidiFile(ticks_per_beat=TPB)
    off, end = round(off_s * 2 * TPB), round(end_s * 2 * TPB)
    mid.tracks.append(mido.MidiTrack([
        mido.Message("note_on", note=62, velocity=80, time=0),
        mido.Message("note_on", note=62, velocity=0, time=off),
        mido.MetaMessage("end_of_track", time=end - off)]))
    mid.save(path)
    return str(path)


def assert_ends_at_the_first_quiet_window(x, end):
    """``x`` ends at the first sample t >= end with [t - WINDOW, t) all below -90 dBFS."""
    loud = np.concatenate(([0], np.cumsum(np.max(np.abs(x), axis=1) >= FLOOR)))
    n = x.shape[0]
    assert n >= end
    assert loud[n] - loud[max(n - WINDOW, 0)] == 0          # the last window is quiet
    t = np.arange(end, n)
    assert np.all(loud[t] - loud[np.maximum(t - WINDOW, 0)] > 0)   # no quiet window before


@pytest.fixture(scope="module")
def ring_song(tmp_path_factory):
    return write_ring_song(tmp_path_factory.mktemp("ring") / "ring.mid")


@pytest.fixture(scope="module")
def ring_renders(ring_song, violin):
    return {b: render_midi(violin, ring_song, block_size=b, probe=True) for b in RING_BLOCKS}


def test_the_window_outlasts_the_lowest_note():
    # Two periods of the double bass's E string (41.2 Hz) at least, so a zero
    # crossing or a trough never passes for silence.
    assert WINDOW >= 2 * RATE / 41.2


@pytest.mark.parametrize("block", RING_BLOCKS)
def test_same_samples_and_length_for_every_block_size(ring_renders, block):
    ref, ref_probe = ring_renders[1]
    x, probe = ring_renders[block]
    assert x.shape == ref.shape
    assert np.array_equal(x, ref)
    for name in ("bow_velocity_mps", "stick"):
        assert np.array_equal(probe[name], ref_probe[name]), name
    assert np.max(np.abs(ref)) > 0.01


def test_ring_out_runs_past_end_of_track_to_the_first_quiet_window(ring_renders):
    x = ring_renders[1000][0]
    end = round(ring_s(RING_END_TICK) * RATE)
    # The chord still rings at the end_of_track, and stops by itself before the tail.
    assert np.max(np.abs(x[end - WINDOW:end])) > 100 * FLOOR
    assert end < x.shape[0] < end + round(DEFAULT_TAIL_S * RATE)
    assert_ends_at_the_first_quiet_window(x, end)


def test_ring_song_onsets_to_the_sample(ring_renders):
    x, probe = ring_renders[1]
    notes = [(round(ring_s(tick) * RATE), msg.note) for tick, _, msg in RING_EVENTS
             if msg.type == "note_on"]
    # The notes after a silence are the first sound.
    for tick, _, msg in RING_EVENTS:
        if msg.type == "control_change" and msg.control == 120 and msg.channel == 0:
            silenced = round(ring_s(tick) * RATE)
            onset = min(o for o, _ in notes if o > silenced)
            assert first_sound(x[:, 0], silenced) == onset
    assert first_sound(x[:, 0], 0) == notes[0][0]
    # Every note starts a string from rest (bow velocity 0 before it) at its own sample;
    # at block size 1 the key probe changes there too.
    vel, key = probe["bow_velocity_mps"], probe["key"]
    starts = sorted((int(j) + 1, int(key[v, j + 1]))
                    for v in range(vel.shape[0])
                    for j in np.flatnonzero((vel[v, :-1] == 0.0) & (vel[v, 1:] != 0.0)))
    assert starts == sorted(notes)
    for onset, note in notes:
        assert note in key[:, onset] and note not in key[:, onset - 1]


@pytest.fixture(scope="module")
def one_note(tmp_path_factory):
    return write_one_note(tmp_path_factory.mktemp("one") / "one.mid")


@pytest.fixture(scope="module")
def one_note_reference(one_note, violin):
    return render_midi(violin, one_note, block_size=128)


@pytest.mark.parametrize("block", [1, 16, 128, 1024])
def test_one_note_rings_out_whole_for_every_block_size(one_note, one_note_reference, violin,
                                                        block):
    # Issue 12: this ended at the first block under -90 dBFS, ignoring the end_of_track:
    # at block size 1 at 0.54 s, mid-sound (the first zero crossing after the note-off),
    # and at 1.85 / 2.14 / 2.18 s with blocks of 16 / 128 / 1024.
    x = render_midi(violin, one_note, block_size=block)
    assert x.shape == one_note_reference.shape and np.array_equal(x, one_note_reference)
    end = round(1.5 * RATE)
    assert x.shape[0] >= end
    assert np.max(np.abs(x[-64:])) < FLOOR
    assert x.shape[0] < end + round(DEFAULT_TAIL_S * RATE)
    assert_ends_at_the_first_quiet_window(x, end)


def test_end_of_track_after_the_ring_out_is_the_end(tmp_path, violin):
    path = write_one_note(tmp_path / "late.mid", end_s=4.0)
    for block in (7, 1000):
        x = render_midi(violin, path, block_size=block)
        assert x.shape[0] == round(4.0 * RATE)
        assert np.max(np.abs(x[-WINDOW:])) < FLOOR
        assert np.max(np.abs(x[: round(0.5 * RATE)])) > 0.01


def test_a_file_of_silence_lasts_until_its_end_of_track(tmp_path, violin):
    mid = mido.MidiFile(ticks_per_beat=TPB)
    mid.tracks.append(mido.MidiTrack([mido.MetaMessage("end_of_track", time=3 * TPB)]))
    path = tmp_path / "rest.mid"
    mid.save(path)
    for block in (7, 1000):
        x = render_midi(violin, str(path), block_size=block)
        assert x.shape[0] == round(1.5 * RATE) and not np.any(x)


def test_tail_bounds_the_ring_out(one_note, violin):
    end = round(1.5 * RATE)
    assert render_midi(violin, one_note, tail_s=0.25).shape[0] == end + round(0.25 * RATE)
    assert render_midi(violin, one_note, tail_s=0.0).shape[0] == end
    assert np.array_equal(render_midi(violin, one_note, tail_s=30.0),
                          render_midi(violin, one_note, tail_s=5.0))


def test_progress_reaches_the_end_of_the_song(one_note, violin):
    calls = []
    render_midi(violin, one_note, block_size=1000, progress=lambda done, total: calls.append(
        (done, total)))
    assert calls and all(total == round(1.5 * RATE) for _, total in calls)
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)
    assert calls[-1][0] == round(1.5 * RATE)


def undertone(*args):
    return subprocess.run([UNDERTONE, *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": ROOT})


def test_cli_renders_a_midi_file(song, tmp_path):
    import soundfile as sf

    out = tmp_path / "song.wav"
    proc = undertone("render", song, "-o", str(out), "--preset", "violin", "--block-size", "64",
                     "--tail", "1")
    assert proc.returncode == 0, proc.stderr
    info = sf.info(str(out))
    assert info.samplerate == RATE and info.frames == round(beat_to_s(END_BEAT) * RATE) + WINDOW


def test_cli_render_does_not_depend_on_the_block_size(ring_song, ring_renders, tmp_path):
    import soundfile as sf

    outs = []
    for block in ("16", "1000"):
        out = tmp_path / f"ring{block}.wav"
        proc = undertone("render", ring_song, "-o", str(out), "--preset", "violin",
                         "--block-size", block, "--float32", "--quiet")
        assert proc.returncode == 0, proc.stderr
        outs.append(sf.read(str(out), dtype="float32")[0])
    assert np.array_equal(outs[0], outs[1])
    assert np.array_equal(outs[0], ring_renders[1][0][:, 0])      # the default tail: 5 s


def test_cli_render_runs_the_engine_at_the_precision_asked(ring_song, ring_renders, violin,
                                                          tmp_path):
    """--precision float32: the samples of an engine with float32 lanes, which are not the
    float64 engine's but as loud; --precision with constant bowing is refused."""
    import soundfile as sf

    out = tmp_path / "ring32.wav"
    proc = undertone("render", ring_song, "-o", str(out), "--preset", "violin",
                     "--precision", "float32", "--float32", "--quiet")
    assert proc.returncode == 0, proc.stderr
    got = sf.read(str(out), dtype="float32")[0]
    assert np.array_equal(got, render_midi(violin, ring_song, precision="float32")[:, 0])
    ref = ring_renders[1][0][:, 0]
    assert got.shape == ref.shape and not np.array_equal(got, ref)
    assert abs(20 * np.log10(np.sqrt(np.mean(got ** 2)) / np.sqrt(np.mean(ref ** 2)))) < 0.1
    bad = undertone("render", "--preset", "violin-g", "--precision", "float32",
                    "-o", str(tmp_path / "x.wav"))
    assert bad.returncode == 2 and "--precision is for a MIDI file" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and not (tmp_path / "x.wav").exists()


@pytest.mark.parametrize("damage", ["truncate", "garbage"])
def test_corrupt_midi_is_a_clean_error(song, tmp_path, damage):
    data = open(song, "rb").read()
    bad = tmp_path / "bad.mid"
    bad.write_bytes(data[: len(data) // 2] if damage == "truncate" else b"MThd" + os.urandom(64))
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    proc = undertone("render", str(bad), "-o", str(out_dir / "x.wav"))
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    assert str(bad) in proc.stderr
    assert os.listdir(out_dir) == []
