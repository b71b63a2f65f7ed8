"""Engine events: what reaches ``Engine.process`` besides the audio buffer.

An event is one row of a float64 array (so it crosses into a numba kernel, or
a C callback, without conversion); columns:

=========  ==================================================================
offset     sample index inside the block where it applies
kind       NOTE_ON, NOTE_OFF, PARAM, EXPRESSION, ALL_NOTES_OFF, ALL_SOUND_OFF
channel    MIDI channel 0..15, or -1 (any / global)
key        MIDI key 0..127, or -1
note_id    host note id >= 0, or -1 (then notes are matched by channel + key)
param      parameter id (PARAM) or expression id (EXPRESSION)
value      velocity 0..1 (notes), parameter value in its unit, expression value
=========  ==================================================================

Ordering (deterministic, documented): events apply in order of offset; events
with the same offset apply in the order they were added. An offset below 0
applies at 0; an offset at or past the block end applies at the block's last
sample (a host should not send them; nothing is dropped).

Scope of PARAM: note_id >= 0 -> that note only; else channel >= 0 -> every
note on that channel, and later notes on it; else global.

Values the engine cannot use are sanitised by the kernel when the event applies
(``kernels.engine_block``), never refused here: this is the audio thread's side,
where nothing may raise but a full buffer, and raw event arrays, the MIDI
translators and the JACK callback reach the kernel without passing here. So:

- a parameter value of NaN is ignored (the scope keeps its last good value), +-inf
  is the range's end, any other value is clamped into the parameter's range;
- a note-on whose key is not a MIDI key 0..127 (NaN, +-inf) starts no note; a NaN
  velocity is 0.5 (the controls as set), other velocities are clamped to 0..1;
- an expression value of NaN is ignored, others are clamped (pressure and
  brightness 0..1, tuning -48..48 semitones);
- kinds, channels, keys, note and parameter ids that are NaN, infinite or beyond
  2**53 count as -1; an unknown kind, parameter or expression does nothing; a NaN
  offset applies at 0.

``Engine.set_param`` (main thread) refuses such values with ``ParameterError``.
"""

from __future__ import annotations

import numpy as np

from ..errors import ParameterError

# The numbers live with the kernel that reads them (one definition; the engine
# layer imports from the kernel layer, never the other way round).
from ..kernels.block_layout import (  # noqa: E402,F401
    ALL_NOTES_OFF, ALL_SOUND_OFF, EV_CHANNEL, EV_FIELDS, EV_KEY, EV_KIND, EV_NOTE_ID, EV_OFFSET,
    EV_PARAM, EV_VALUE, EXPR_BRIGHTNESS, EXPR_PRESSURE, EXPR_TUNING, EXPRESSION, NOTE_OFF,
    NOTE_ON, PARAM)

# Note expressions (CLAP's names); values: pressure 0..1 (scales the bow force up
# to the pressure_force_n parameter), brightness 0..1 (moves the bow from the
# fingerboard end of its range toward the bridge), tuning in semitones.
EXPRESSIONS = {"pressure": EXPR_PRESSURE, "brightness": EXPR_BRIGHTNESS, "tuning": EXPR_TUNING}


class EventBuffer:
    """A preallocated list of events for one block; adding never allocates.

    [audio-thread] Values are stored as given and never refused (only a full buffer
    raises): the kernel sanitises them when they apply (see the module docstring).
    """

    def __init__(self, capacity: int = 1024):
        self.data = np.zeros((capacity, EV_FIELDS))
        self.count = 0

    def clear(self) -> None:
        self.count = 0

    def _add(self, offset, kind, channel=-1, key=-1, note_id=-1, param=-1, value=0.0) -> None:
        if self.count >= self.data.shape[0]:
            raise ParameterError(f"event buffer full ({self.data.shape[0]} events per block)")
        row = self.data[self.count]
        row[EV_OFFSET] = offset
        row[EV_KIND] = kind
        row[EV_CHANNEL] = channel
        row[EV_KEY] = key
        row[EV_NOTE_ID] = note_id
        row[EV_PARAM] = param
        row[EV_VALUE] = value
        self.count += 1

    def note_on(self, offset, key, velocity, *, channel=0, note_id=-1):
        self._add(offset, NOTE_ON, channel, key, note_id, -1, velocity)

    def note_off(self, offset, key, *, channel=0, note_id=-1, velocity=0.0):
        self._add(offset, NOTE_OFF, channel, key, note_id, -1, velocity)

    def param(self, offset, param_id, value, *, channel=-1, note_id=-1, key=-1):
        self._add(offset, PARAM, channel, key, note_id, param_id, value)

    def expression(self, offset, expression_id, value, *, channel=0, key=-1, note_id=-1):
        self._add(offset, EXPRESSION, channel, key, note_id, expression_id, value)

    def all_notes_off(self, offset, *, channel=-1):
        self._add(offset, ALL_NOTES_OFF, channel)

    def all_sound_off(self, offset, *, channel=-1):
        self._add(offset, ALL_SOUND_OFF, channel)

    def rows(self) -> np.ndarray:
        return self.data[: self.count]
