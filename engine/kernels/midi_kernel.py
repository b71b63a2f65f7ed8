"""MIDI bytes -> engine events inside a real-time callback: the numba twin of MidiTranslator.

The audio callback is a ``numba.cfunc`` that never takes the GIL
(shared/REALTIME.md); it reads raw MIDI from a JACK MIDI port and must turn each
message into engine events itself. :func:`translate_bytes` does that with no
allocation, no Python objects and no exceptions.

**The specification is** :class:`engine.midi.MidiTranslator` (its module
docstring states the rules). For the same message stream this kernel appends the
same event rows, in the same order, with the same values (tests/test_midi_kernel.py
compares them on generated streams), so live playing and offline MIDI rendering
behave the same. Where the two could differ:

* the kernel parses bytes itself: a message whose first byte is not a channel
  status byte (0x80..0xEF), whose length is not that message's length, or that
  has a data byte >= 0x80 is ignored (``mido.Message.from_bytes`` rejects these);
  system messages (0xF0..0xFF) are ignored, as the translator ignores them;
* a full event array drops events (counted in ``tstate[T_DROPPED]``) where
  ``EventBuffer`` raises; translator state (note ids, bends) still advances;
* a mapped value is kept between the mapping's min and max for every curve
  (MidiMapping.value does so only for the exponential one; a linear or squared
  curve with min == max can round one bit outside, e.g. bow_beta 0.01 .. 0.01
  gives 0.009999999999999998, below the parameter's minimum), then clamped to
  the target's range.

Note order: the translator keeps the notes of a channel in a dict (insertion
order) and sends per-note events in that order. A note is inserted when it gets
a new id, and ids only grow, so that order is ascending note id; the kernel keeps
it as a doubly linked list of keys per channel. The MPE member-channel state (a
dict keyed by (kind, id), re-sent after each note-on in insertion order) is a
per-channel list of slot codes in first-insertion order plus a value per slot.

Arrays (made by :func:`engine.midi_rt.build_translator`; the caller owns them)
---------------------------------------------------------------
``tstate`` int64, ``T_SIZE`` long:

==========================  ===================================================
T_LAYOUT                    ``LAYOUT_MAGIC`` (a translate call with any other
                            value does nothing: wrong array)
T_MPE                       1 in MPE mode (lower zone), else 0
T_N_MAPS                    rows of ``maps`` (checked on every call)
T_NEXT_NOTE_ID              next host note id (never reset)
T_DROPPED                   events dropped because ``events`` was full (the
                            caller may read and zero it; reset keeps it)
T_ROW_CHANNEL_PRESSURE      ``maps`` row of the channel_pressure source, or -1
T_ROW_POLY_PRESSURE         ``maps`` row of the poly_pressure source, or -1
T_ROW_PITCH_BEND            ``maps`` row of the pitch_bend source, or -1
T_BY_CC + cc                ``maps`` row of source ``cc:N``, or -1 (128 entries)
T_RPN_MSB + ch, T_RPN_LSB   selected RPN per channel (127/127: null)
T_BEND_SEMIS + ch           last RPN-0 data-entry MSB (semitones) per channel
T_NOTE_ID + ch*128 + key    host note id of the sounding note, or -1
T_NOTE_NEXT / T_NOTE_PREV   linked list of the sounding keys of a channel, in
  + ch*128 + key            note-id order (-1 ends it)
T_NOTE_HEAD/T_NOTE_TAIL+ch  first / last sounding key of a channel, or -1
T_MEMBER_COUNT + ch         MPE member state entries of a channel
T_MEMBER_ORDER + ch*N_SLOTS slot codes in first-insertion order
T_MEMBER_PRESENT + ...      1 if the slot code is in the list
==========================  ===================================================

A slot code is the expression id (0..N_EXPRESSIONS-1) for an expression, or
``N_EXPRESSIONS + param id`` for a note-scoped parameter.

``tfloat`` float64, ``F_SIZE`` long: ``F_BEND_RANGE_DEFAULT`` and
``F_MPE_BEND_RANGE_DEFAULT`` (the constructor's ranges, for reset),
``F_BEND + ch`` (last bend, -1..1), ``F_BEND_RANGE + ch`` (semitones),
``F_MEMBER_VALUE + ch*N_SLOTS + code`` (remembered member-channel values).

``maps`` float64 ``(n_mappings, N_MAP_FIELDS)``, one row per MidiMapping in the
given order: ``MAP_SOURCE`` (SRC_*), ``MAP_CC`` (or -1), ``MAP_TARGET_KIND``
(engine.events PARAM or EXPRESSION), ``MAP_TARGET_ID`` (param or expression id),
``MAP_MIN``, ``MAP_MAX``, ``MAP_CURVE`` (CURVE_*), ``MAP_INVERT`` (0/1),
``MAP_IS_SIGN`` (1 for bow_direction: the sign is sent), ``MAP_TARGET_LO``,
``MAP_TARGET_HI`` (the target's allowed range).

Threading: [audio-thread] for translate_bytes / reset_translator (one state per
MIDI input, not locked); [main-thread] for engine.midi_rt.build_translator (allocates).
"""

import numpy as np
from numba import njit

from ._flags import KERNEL, helper

# The shared kernel flags (cache, nogil, error_model="numpy"), but IEEE arithmetic: with
# FMA contraction a linear curve (lo*(1-x) + hi*x) differs from MidiTranslator's in the
# last bit. Nothing here is worth vectorising, and bit-identical rows let a live
# performance and its offline render be compared exactly.
MIDI_KERNEL = dict(KERNEL, fastmath=False)
# translate_bytes' pieces: compiled into it (one compilation each, however many
# constants its call sites pass; see _flags.helper).
_piece = helper(fastmath=False)

# The numbers and layouts: one definition, numba-free (midi_layout).
from .midi_layout import *  # noqa: E402,F401,F403


# --- kernels ------------------------------------------------------------------------------------
@njit(**MIDI_KERNEL)
def reset_translator(tstate, tfloat):
    """Forget sounding notes, bends, RPN selections, bend ranges and MPE member state
    (MidiTranslator.reset). Note ids keep counting; T_DROPPED is kept. Emits nothing."""
    if tstate.shape[0] < T_SIZE or tfloat.shape[0] < F_SIZE:
        return
    mpe = tstate[T_MPE] != 0
    for ch in range(N_CHANNELS):
        tstate[T_RPN_MSB + ch] = RPN_NULL_MSB
        tstate[T_RPN_LSB + ch] = RPN_NULL_LSB
        tstate[T_BEND_SEMIS + ch] = 0
        tstate[T_NOTE_HEAD + ch] = NONE
        tstate[T_NOTE_TAIL + ch] = NONE
        tstate[T_MEMBER_COUNT + ch] = 0
        tfloat[F_BEND + ch] = 0.0
        if mpe and ch != MPE_MASTER_CHANNEL:
            tfloat[F_BEND_RANGE + ch] = tfloat[F_MPE_BEND_RANGE_DEFAULT]
        else:
            tfloat[F_BEND_RANGE + ch] = tfloat[F_BEND_RANGE_DEFAULT]
    for i in range(N_NOTE_CELLS):
        tstate[T_NOTE_ID + i] = NONE
        tstate[T_NOTE_NEXT + i] = NONE
        tstate[T_NOTE_PREV + i] = NONE
    for i in range(N_CHANNELS * N_SLOTS):
        tstate[T_MEMBER_ORDER + i] = 0
        tstate[T_MEMBER_PRESENT + i] = 0
        tfloat[F_MEMBER_VALUE + i] = 0.0


@_piece
def _push(events, n, tstate, offset, kind, channel, key, note_id, param, value):
    """Append one event row; drop (and count) it when ``events`` is full."""
    if n >= events.shape[0]:
        tstate[T_DROPPED] += 1
        return n
    events[n, EV_OFFSET] = offset
    events[n, EV_KIND] = kind
    events[n, EV_CHANNEL] = channel
    events[n, EV_KEY] = key
    events[n, EV_NOTE_ID] = note_id
    events[n, EV_PARAM] = param
    events[n, EV_VALUE] = value
    return n + 1


@_piece
def _is_member(tstate, ch):
    return tstate[T_MPE] != 0 and ch != MPE_MASTER_CHANNEL


@_piece
def _is_master(tstate, ch):
    return tstate[T_MPE] != 0 and ch == MPE_MASTER_CHANNEL


@_piece
def _unlink(tstate, ch, key):
    """Remove a sounding key from its channel's list (its note id is cleared)."""
    cell = ch * N_KEYS + key
    nxt = tstate[T_NOTE_NEXT + cell]
    prv = tstate[T_NOTE_PREV + cell]
    if prv >= 0:
        tstate[T_NOTE_NEXT + ch * N_KEYS + prv] = nxt
    else:
        tstate[T_NOTE_HEAD + ch] = nxt
    if nxt >= 0:
        tstate[T_NOTE_PREV + ch * N_KEYS + nxt] = prv
    else:
        tstate[T_NOTE_TAIL + ch] = prv
    tstate[T_NOTE_NEXT + cell] = NONE
    tstate[T_NOTE_PREV + cell] = NONE
    tstate[T_NOTE_ID + cell] = NONE


@_piece
def _link(tstate, ch, key, note_id):
    """Append a key (not sounding) at the end of its channel's list."""
    cell = ch * N_KEYS + key
    tail = tstate[T_NOTE_TAIL + ch]
    tstate[T_NOTE_ID + cell] = note_id
    tstate[T_NOTE_PREV + cell] = tail
    tstate[T_NOTE_NEXT + cell] = NONE
    if tail >= 0:
        tstate[T_NOTE_NEXT + ch * N_KEYS + tail] = key
    else:
        tstate[T_NOTE_HEAD + ch] = key
    tstate[T_NOTE_TAIL + ch] = key


@_piece
def _push_to_notes(events, n, tstate, offset, kind, ch, ident, value):
    """One event per sounding note on channel ch, in note-on order."""
    key = tstate[T_NOTE_HEAD + ch]
    while key >= 0:
        cell = ch * N_KEYS + key
        n = _push(events, n, tstate, offset, kind, ch, key, tstate[T_NOTE_ID + cell],
                  ident, value)
        key = tstate[T_NOTE_NEXT + cell]
    return n


@_piece
def _clear_channel_notes(tstate, ch):
    key = tstate[T_NOTE_HEAD + ch]
    while key >= 0:
        cell = ch * N_KEYS + key
        nxt = tstate[T_NOTE_NEXT + cell]
        tstate[T_NOTE_ID + cell] = NONE
        tstate[T_NOTE_NEXT + cell] = NONE
        tstate[T_NOTE_PREV + cell] = NONE
        key = nxt
    tstate[T_NOTE_HEAD + ch] = NONE
    tstate[T_NOTE_TAIL + ch] = NONE


@_piece
def _forget_notes(tstate, ch):
    """Forget the notes an all-notes/sound-off ends; return the event channel."""
    if _is_master(tstate, ch):
        for c in range(N_CHANNELS):
            _clear_channel_notes(tstate, c)
        return NONE
    _clear_channel_notes(tstate, ch)
    return ch


@_piece
def _release(tstate, events, n, ch, key, velocity, offset):
    cell = ch * N_KEYS + key
    nid = tstate[T_NOTE_ID + cell]
    if nid >= 0:
        _unlink(tstate, ch, key)
    return _push(events, n, tstate, offset, NOTE_OFF, ch, key, nid, NONE,
                 velocity / MIDI_DATA_MAX)


@_piece
def _member_store(tstate, tfloat, ch, code, value):
    """Remember a member-channel value (dict assignment: a new code goes last)."""
    if code < 0 or code >= N_SLOTS:
        return
    slot = ch * N_SLOTS + code
    if tstate[T_MEMBER_PRESENT + slot] == 0:
        count = tstate[T_MEMBER_COUNT + ch]
        tstate[T_MEMBER_ORDER + ch * N_SLOTS + count] = code
        tstate[T_MEMBER_COUNT + ch] = count + 1
        tstate[T_MEMBER_PRESENT + slot] = 1
    tfloat[F_MEMBER_VALUE + slot] = value


@_piece
def _member_clear(tstate, ch):
    count = tstate[T_MEMBER_COUNT + ch]
    for i in range(count):
        code = tstate[T_MEMBER_ORDER + ch * N_SLOTS + i]
        tstate[T_MEMBER_PRESENT + ch * N_SLOTS + code] = 0
    tstate[T_MEMBER_COUNT + ch] = 0


@_piece
def _send_bend(tstate, tfloat, events, n, ch, offset):
    semis = tfloat[F_BEND + ch] * tfloat[F_BEND_RANGE + ch]
    if _is_member(tstate, ch):
        semis = min(max(semis, TUNING_MIN), TUNING_MAX)
        _member_store(tstate, tfloat, ch, EXPR_TUNING, semis)
        return _push_to_notes(events, n, tstate, offset, EXPRESSION, ch, EXPR_TUNING, semis)
    semis = min(max(semis, PITCH_BEND_PARAM_MIN), PITCH_BEND_PARAM_MAX)
    channel = NONE if _is_master(tstate, ch) else ch
    return _push(events, n, tstate, offset, PARAM, channel, NONE, NONE, P_PITCH_BEND, semis)


@_piece
def _set_bend_range(tstate, tfloat, events, n, ch, semitones, offset):
    if _is_member(tstate, ch):
        semitones = min(semitones, MPE_BEND_RANGE_MAX)
        for c in range(N_CHANNELS):
            if c != MPE_MASTER_CHANNEL:
                tfloat[F_BEND_RANGE + c] = semitones
                if tfloat[F_BEND + c] != 0.0:
                    n = _send_bend(tstate, tfloat, events, n, c, offset)
        return n
    tfloat[F_BEND_RANGE + ch] = min(semitones, PITCH_BEND_RANGE_MAX)
    if tfloat[F_BEND + ch] != 0.0:
        n = _send_bend(tstate, tfloat, events, n, ch, offset)
    return n


@_piece
def _mapped_value(maps, row, x01):
    """MidiMapping.value (kept between min and max), then the bow-direction sign,
    clamped to the target's range."""
    x = x01
    if not (x > 0.0):
        x = 0.0
    elif x > 1.0:
        x = 1.0
    if maps[row, MAP_INVERT] != 0.0:
        x = 1.0 - x
    lo = maps[row, MAP_MIN]
    hi = maps[row, MAP_MAX]
    curve = maps[row, MAP_CURVE]
    if x == 0.0:
        v = lo
    elif x == 1.0:
        v = hi
    else:
        if curve == CURVE_EXPONENTIAL:
            v = lo * (hi / lo) ** x
        else:
            if curve == CURVE_SQUARED:
                x = x * x
            v = lo * (1.0 - x) + hi * x
        # between min and max (MidiMapping.value does this for the exponential curve;
        # a linear one with min == max can round one bit outside, even out of range)
        v = min(max(v, min(lo, hi)), max(lo, hi))
    if maps[row, MAP_IS_SIGN] != 0.0:
        v = 1.0 if v >= 0.0 else -1.0
    t_lo = maps[row, MAP_TARGET_LO]
    t_hi = maps[row, MAP_TARGET_HI]
    if v < t_lo:
        v = t_lo
    elif v > t_hi:
        v = t_hi
    return v


@_piece
def _emit(tstate, tfloat, maps, events, n, row, x01, ch, key, offset):
    """Send a mapped value (MidiTranslator._emit); ``key >= 0`` for poly pressure."""
    if row >= maps.shape[0]:
        return n
    v = _mapped_value(maps, row, x01)
    kind = PARAM
    if maps[row, MAP_TARGET_KIND] == EXPRESSION:
        kind = EXPRESSION
    ident = np.int64(maps[row, MAP_TARGET_ID])
    if key >= 0:                                     # one note only
        nid = tstate[T_NOTE_ID + ch * N_KEYS + key]
        if nid < 0:
            return n
        return _push(events, n, tstate, offset, kind, ch, key, nid, ident, v)
    if _is_member(tstate, ch):                       # MPE member: per note, remembered
        code = ident if kind == EXPRESSION else N_EXPRESSIONS + ident
        _member_store(tstate, tfloat, ch, code, v)
        return _push_to_notes(events, n, tstate, offset, kind, ch, ident, v)
    if kind == EXPRESSION:                           # each note in scope
        first = ch
        last = ch
        if _is_master(tstate, ch):
            first = 0
            last = N_CHANNELS - 1
        for c in range(first, last + 1):
            n = _push_to_notes(events, n, tstate, offset, EXPRESSION, c, ident, v)
        return n
    channel = NONE if _is_master(tstate, ch) else ch
    return _push(events, n, tstate, offset, PARAM, channel, NONE, NONE, ident, v)


@_piece
def _note_on(tstate, tfloat, events, n, ch, key, velocity, offset):
    if velocity == 0:
        return _release(tstate, events, n, ch, key, RELEASE_VELOCITY_DEFAULT, offset)
    if tstate[T_NOTE_ID + ch * N_KEYS + key] >= 0:   # retrigger: end the old note first
        n = _release(tstate, events, n, ch, key, RETRIGGER_RELEASE_VELOCITY, offset)
    nid = tstate[T_NEXT_NOTE_ID]
    tstate[T_NEXT_NOTE_ID] = nid + 1
    _link(tstate, ch, key, nid)
    n = _push(events, n, tstate, offset, NOTE_ON, ch, key, nid, NONE, velocity / MIDI_DATA_MAX)
    if _is_member(tstate, ch):
        for i in range(tstate[T_MEMBER_COUNT + ch]):
            code = tstate[T_MEMBER_ORDER + ch * N_SLOTS + i]
            value = tfloat[F_MEMBER_VALUE + ch * N_SLOTS + code]
            if code < N_EXPRESSIONS:
                n = _push(events, n, tstate, offset, EXPRESSION, ch, key, nid, code, value)
            else:
                n = _push(events, n, tstate, offset, PARAM, ch, key, nid,
                          code - N_EXPRESSIONS, value)
    return n


@_piece
def _control_change(tstate, tfloat, maps, events, n, ch, cc, value, offset):
    if cc == CC_ALL_SOUND_OFF:
        channel = _forget_notes(tstate, ch)
        return _push(events, n, tstate, offset, ALL_SOUND_OFF, channel, NONE, NONE, NONE, 0.0)
    if cc == CC_ALL_NOTES_OFF or (cc >= CC_OMNI_OFF and cc <= CC_POLY_ON):
        channel = _forget_notes(tstate, ch)
        return _push(events, n, tstate, offset, ALL_NOTES_OFF, channel, NONE, NONE, NONE, 0.0)
    if cc == CC_RESET_ALL_CONTROLLERS:
        tstate[T_RPN_MSB + ch] = RPN_NULL_MSB
        tstate[T_RPN_LSB + ch] = RPN_NULL_LSB
        tfloat[F_BEND + ch] = 0.0
        n = _send_bend(tstate, tfloat, events, n, ch, offset)
        _member_clear(tstate, ch)
        return n
    if cc == CC_RPN_MSB:
        tstate[T_RPN_MSB + ch] = value
        return n
    if cc == CC_RPN_LSB:
        tstate[T_RPN_LSB + ch] = value
        return n
    if cc == CC_NRPN_MSB or cc == CC_NRPN_LSB:
        tstate[T_RPN_MSB + ch] = RPN_NULL_MSB
        tstate[T_RPN_LSB + ch] = RPN_NULL_LSB
        return n
    if cc == CC_DATA_ENTRY_MSB or cc == CC_DATA_ENTRY_LSB:
        if tstate[T_RPN_MSB + ch] == RPN_PBS_MSB and tstate[T_RPN_LSB + ch] == RPN_PBS_LSB:
            cents = 0
            if cc == CC_DATA_ENTRY_MSB:
                tstate[T_BEND_SEMIS + ch] = value
            else:
                cents = value
            semitones = float(tstate[T_BEND_SEMIS + ch]) + cents / CENTS_PER_SEMITONE
            n = _set_bend_range(tstate, tfloat, events, n, ch, semitones, offset)
        return n
    row = tstate[T_BY_CC + cc]
    if row >= 0:
        n = _emit(tstate, tfloat, maps, events, n, row, value / MIDI_DATA_MAX, ch, NONE, offset)
    return n


@_piece
def _pitch_bend(tstate, tfloat, maps, events, n, ch, pitch, offset):
    row = tstate[T_ROW_PITCH_BEND]
    if row >= 0:
        x = (pitch - PITCH_BEND_MIN) / float(PITCH_BEND_MAX - PITCH_BEND_MIN)
        return _emit(tstate, tfloat, maps, events, n, row, x, ch, NONE, offset)
    if pitch < 0:
        tfloat[F_BEND + ch] = pitch / float(-PITCH_BEND_MIN)
    else:
        tfloat[F_BEND + ch] = pitch / float(PITCH_BEND_MAX)
    return _send_bend(tstate, tfloat, events, n, ch, offset)


@njit(**MIDI_KERNEL)
def translate_bytes(msg, length, offset, tstate, tfloat, maps, events, n_events):
    """Append the events of one raw MIDI message at sample ``offset``; return the new
    event count. Malformed, system and unhandled messages append nothing; rows past
    ``events``' capacity are dropped and counted in ``tstate[T_DROPPED]``. Never
    allocates or raises. [audio-thread]"""
    n = n_events
    if n < 0:
        n = 0
    # wrong arrays: do nothing rather than write out of bounds
    if (tstate.shape[0] < T_SIZE or tfloat.shape[0] < F_SIZE
            or tstate[T_LAYOUT] != LAYOUT_MAGIC or tstate[T_N_MAPS] != maps.shape[0]
            or maps.shape[1] < N_MAP_FIELDS or events.shape[1] < EV_FIELDS):
        return n
    size = length
    if size > msg.shape[0]:
        size = msg.shape[0]
    if size < 1:
        return n
    status = np.int64(msg[0])
    if (status & STATUS_BIT) == 0 or status >= STATUS_SYSTEM:
        return n                                  # no status byte (running status) / system
    kind = status & STATUS_TYPE_MASK
    ch = status & STATUS_CHANNEL_MASK
    need = MSG_LEN_LONG
    if kind == STATUS_PROGRAM_CHANGE or kind == STATUS_CHANNEL_PRESSURE:
        need = MSG_LEN_SHORT
    if length != need or size != need:
        return n
    d1 = np.int64(msg[1])
    d2 = 0
    if need == MSG_LEN_LONG:
        d2 = np.int64(msg[2])
    if (d1 & STATUS_BIT) != 0 or (d2 & STATUS_BIT) != 0:
        return n
    if kind == STATUS_NOTE_ON:
        return _note_on(tstate, tfloat, events, n, ch, d1, d2, offset)
    if kind == STATUS_NOTE_OFF:
        return _release(tstate, events, n, ch, d1, d2, offset)
    if kind == STATUS_CONTROL_CHANGE:
        return _control_change(tstate, tfloat, maps, events, n, ch, d1, d2, offset)
    if kind == STATUS_PITCH_BEND:
        pitch = (d1 | (d2 << DATA_BITS)) - PITCH_BEND_OFFSET
        return _pitch_bend(tstate, tfloat, maps, events, n, ch, pitch, offset)
    if kind == STATUS_CHANNEL_PRESSURE:
        row = tstate[T_ROW_CHANNEL_PRESSURE]
        if row >= 0:
            n = _emit(tstate, tfloat, maps, events, n, row, d1 / MIDI_DATA_MAX, ch, NONE,
                      offset)
        return n
    if kind == STATUS_POLY_PRESSURE:
        row = tstate[T_ROW_POLY_PRESSURE]
        if row >= 0:
            n = _emit(tstate, tfloat, maps, events, n, row, d2 / MIDI_DATA_MAX, ch, d1,
                      offset)
        return n
    return n                                      # program change
