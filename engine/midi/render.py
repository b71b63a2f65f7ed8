"""Rendering a MIDI file through ``Engine.process``, exactly as a host would play it.

Each message becomes engine events at its own sample (time in the file, with
its tempo map, times the sample rate), so the output does not depend on the
block size.

The song lasts until its last message or its ``end_of_track``, whichever is
later (trailing time a composer wrote is kept). After that the strings ring on
until a whole quiet window (``QUIET_WINDOW_S``, a fixed number of samples)
stays below -90 dBFS: the render ends at the end of the first such window that
ends at or after the song's end, or at the tail limit. The window slides
sample by sample over the output, so where it ends depends on the signal only:
every block size gives the same samples and the same length. It lasts several
periods of the lowest note the instruments play (41 Hz, the double bass's E
string, and its ALF an octave below), so a zero crossing or a slow trough of a
sounding string never passes for silence.

(A released string goes idle, and a note on it is a fresh stroke again, on the
engine's own fixed grid of samples, not per call: ``engine_block.F_IDLE_WINDOW``.)
"""

from __future__ import annotations

import numpy as np

from . import smf as midifile
from ..runtime.engine import Engine
from ..errors import ParameterError
from ..runtime.events import EventBuffer
from ..model.instrument import Instrument
from ..kernels import block_layout as EB
from .translator import DEFAULT_MAPPINGS, MidiTranslator

TAIL_FLOOR_DBFS = -90.0
DEFAULT_TAIL_S = 5.0
MAX_TAIL_S = 60.0
# The quiet window: 100 ms is 4 periods of the lowest open string (41.2 Hz) and 2
# of an ALF an octave below it; at 48 kHz, 4800 samples.
QUIET_WINDOW_S = 0.1


def translator_for(instrument: Instrument) -> MidiTranslator:
    return MidiTranslator(instrument.midi_map or DEFAULT_MAPPINGS,
                          pitch_bend_range_semitones=instrument.pitch_bend_range_semitones,
                          mpe=instrument.mpe)


def quiet_window(sample_rate_hz: float) -> int:
    """Samples in the quiet window (``QUIET_WINDOW_S``) at this rate."""
    return max(1, int(round(QUIET_WINDOW_S * float(sample_rate_hz))))


class _RingOut:
    """Where the render ends: the first sample ``t >= end`` such that no output
    sample in ``[t - window, t)`` reaches the floor (samples before 0 are silent).

    Fed the output in order, any chunks; ``cut`` is None until it is known.
    Only samples from ``end - window`` on can matter, so earlier ones are skipped.
    """

    def __init__(self, end: int, window: int, floor: float):
        self.end, self.window, self.floor = end, window, floor
        self.last_loud = end - window - 1        # no loud sample in the first window yet
        self.cut = None
        self.check(0)                            # an empty song (end 0) ends at once

    def check(self, upto: int) -> None:
        """All samples before ``upto`` are known (and none of them loud since last_loud)."""
        if self.cut is None:
            t = max(self.end, self.last_loud + 1 + self.window)
            if t <= upto:
                self.cut = t

    def feed(self, x: np.ndarray, start: int) -> None:
        """``x``: output frames x channels, its first frame at sample ``start``."""
        if self.cut is not None:
            return
        skip = max(0, self.end - self.window - start)
        if skip < x.shape[0]:
            level = np.max(np.abs(x[skip:]), axis=1)
            loud = np.flatnonzero(~(level < self.floor)) + (start + skip)   # NaN is loud
            if loud.size:
                # The quiet run before each loud sample: does a window fit in it?
                before = np.concatenate(([self.last_loud], loud[:-1]))
                ends = np.maximum(self.end, before + 1 + self.window)
                hit = np.flatnonzero(ends <= loud)
                if hit.size:
                    self.cut = int(ends[hit[0]])
                    return
                self.last_loud = int(loud[-1])
        self.check(start + x.shape[0])


def render_midi(instrument: Instrument, path: str, *, sample_rate_hz: float = 48000.0,
                block_size: int = 128, tail_s: float = DEFAULT_TAIL_S, channels: int = 1,
                progress=None, engine: Engine | None = None, probe: bool = False,
                precision: str | None = None):
    """Render a Standard MIDI File; returns float32 samples (frames x channels).

    The result lasts from 0 to the song's end (its last message or its
    ``end_of_track``, whichever is later) and then until the output has stayed
    below -90 dBFS for ``QUIET_WINDOW_S`` (the window may start before the
    song's end), at most ``tail_s`` after the song's end. Samples and length
    are the same for every ``block_size`` (the most frames per engine call).

    ``probe``: returns ``(samples, arrays)`` instead, ``arrays`` holding every
    voice's bow-point velocity (``bow_velocity_mps``, m/s; 0 while idle) and
    stick state (``stick``, 1 = sticking), voices x frames, and each voice's
    MIDI key per frame (``key``, -1 while idle; every frame of an engine call
    gets the key at the call's end, so a note's start and end are exact only
    with ``block_size=1``): what a researcher measures a performance by.
    ``precision``: the engine's modal lanes (Engine's argument; default the
    instrument's).
    """
    if not (0.0 <= tail_s <= MAX_TAIL_S):
        raise ParameterError(f"tail {tail_s:g} s is out of range; allowed 0 .. {MAX_TAIL_S:g} s")
    song = midifile.load(path)
    offsets = midifile.sample_offsets(song, sample_rate_hz)
    if engine is None:
        engine = Engine(instrument, precision)
        engine.activate(sample_rate_hz, block_size, channels)
    engine.reset()
    translator = translator_for(instrument)
    events = EventBuffer(max(4096, 4 * block_size))
    end_of_song = midifile.end_sample(song, sample_rate_hz, offsets)
    limit = end_of_song + int(round(tail_s * sample_rate_hz))
    window = quiet_window(sample_rate_hz)
    out = np.zeros((limit, channels), dtype=np.float32)
    voices = engine.vinfo.shape[0]
    if probe:
        vel = np.zeros((voices, limit))
        stick = np.zeros((voices, limit), dtype=np.uint8)
        keys = np.full((voices, limit), -1, dtype=np.int16)
    ring = _RingOut(end_of_song, window, 10.0 ** (TAIL_FLOOR_DBFS / 20.0))
    pos = fed = 0
    i = 0
    n_msgs = len(song.messages)
    while ring.cut is None and pos < limit:
        cell_end = (pos // window + 1) * window     # the ring-out is checked per window
        n = min(block_size, limit - pos, cell_end - pos)
        events.clear()
        while i < n_msgs and offsets[i] < pos + n:
            translator.translate(song.messages[i][1], int(offsets[i]) - pos, events)
            i += 1
        block = out[pos:pos + n]
        if probe:
            engine.probe_v[:, :n] = 0.0      # the engine writes sounding strings only
            engine.probe_stick[:, :n] = 0
        engine.process(block, events)
        if probe:
            vel[:, pos:pos + n] = engine.probe_v[:, :n]
            stick[:, pos:pos + n] = engine.probe_stick[:, :n]
            sounding = engine.vinfo[:, EB.V_STATE] != EB.IDLE
            keys[:, pos:pos + n] = np.where(sounding, engine.vinfo[:, EB.V_KEY], -1)[:, None]
        pos += n
        if pos == cell_end or pos == limit:
            ring.feed(out[fed:pos], fed)         # once a window: cheap at any block size
            fed = pos
        if progress is not None:
            progress(min(pos, end_of_song), max(end_of_song, 1))
    n = limit if ring.cut is None else min(ring.cut, limit)
    if probe:
        return out[:n], {"bow_velocity_mps": vel[:, :n], "stick": stick[:, :n],
                         "key": keys[:, :n], "sample_rate_hz": np.float64(sample_rate_hz)}
    return out[:n]
