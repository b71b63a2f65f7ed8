"""Live MIDI translation: mido messages in, engine events out.

The engine never sees raw MIDI (STYLE.md 5). This module absorbs MIDI's quirks
and turns each ``mido.Message`` into rows of an :class:`engine.events.EventBuffer`:

* note-on with velocity 0 is a note-off (release velocity 64/127, as MIDI 1.0
  says); running status is already undone by mido's parser;
* every note gets a host note id, assigned incrementally (0, 1, 2, ...) and
  tracked per (channel, key); the note-off carries the same id. A note-off for a
  note the translator does not know goes out with ``note_id=-1`` (the engine
  then matches channel + key). A second note-on for a key already sounding on
  its channel first ends the old note (note-off with its id), then starts a new
  one with a new id;
* controllers go through a table of :class:`MidiMapping` (source -> parameter
  of :mod:`engine.params`, or note expression), never bare numbers.

Message rules (channel ``ch`` is the message's channel, 0..15)
-------------------------------------------------------------
=====================  ========================================================
note_on v > 0          ``note_on(offset, key, v/127, channel=ch, note_id=new)``
note_off, note_on v=0  ``note_off(offset, key, channel=ch, note_id=id or -1)``
control change         through the mapping for ``cc:N``: a parameter target
                       gives ``param(offset, id, value, channel=ch)`` (channel
                       scope); an expression target gives one
                       ``expression(...)`` per note sounding on ``ch``
pitch bend             ``param(PITCH_BEND, bend * range_semitones, channel=ch)``
                       with bend in -1..+1 (-8192 -> -1, +8191 -> +1 exactly);
                       range per channel, default ``pitch_bend_range_semitones``,
                       changed by RPN 0
channel pressure       through the ``channel_pressure`` mapping (default:
                       pressure expression of every note sounding on ``ch``)
poly pressure          through the ``poly_pressure`` mapping, for that note only
                       (a parameter target becomes a note-scoped param); ignored
                       when the note is not sounding
CC 120 all sound off   ``all_sound_off(channel=ch)``; notes on ``ch`` forgotten
CC 123 all notes off   ``all_notes_off(channel=ch)``; also CC 124..127 (omni /
                       mono / poly mode), which imply all notes off in MIDI 1.0
CC 121 reset all ctrl  bend back to 0 (``PITCH_BEND = 0``, or tuning 0 in MPE),
                       RPN selection back to null. Notes keep sounding (MIDI 1.0
                       RP-015: reset-all-controllers is not a notes-off)
RPN 0 (CC 101/100 = 0/0 then CC 6 / CC 38)
                       pitch-bend sensitivity: CC 6 sets the semitones (and
                       clears the cents, as an MSB does), CC 38 the cents. The
                       range is capped at the PITCH_BEND parameter's maximum
                       (48 semitones). A current non-zero bend is re-sent with
                       the new range. NRPN selection (CC 99/98) deselects the
                       RPN; data entry then does nothing
everything else        ignored (program change, sysex, clock, meta messages,
                       objects that are not MIDI messages): never an exception
=====================  ========================================================

Bow direction (CC 20): the default mapping is ``min = +1, max = -1`` (linear),
so CC 0..63 give positive values and CC 64..127 negative ones; for the
``bow_direction`` target the translator sends the *sign* (+1.0 if the mapped
value is >= 0, else -1.0), so the engine only ever sees +1 (down-bow) or -1
(up-bow).

A ``pitch_bend`` mapping in the table replaces the built-in pitch-bend handling
on every channel (then the bend is a 0..1 source like any other, 0 at -8192).

MPE (``mpe=True``; lower zone, master channel index 0, member channels 1..15)
---------------------------------------------------------------------------
* master channel: every message is global - parameters with ``channel=-1``,
  expression targets for every sounding note, pitch bend as global
  ``PITCH_BEND`` with the master range (``pitch_bend_range_semitones``), CC
  120/123 with ``channel=-1``;
* member channel: pitch bend -> ``expression(EXPR_TUNING, bend *
  mpe_bend_range_semitones)`` for the note(s) on that channel only; controllers
  and channel pressure are per note: an expression target gives an expression,
  a parameter target (CC 74 -> bow_beta by default) a note-scoped
  ``param(..., note_id=...)``. The latest value of each is remembered per member
  channel and re-sent right after the next note-on on it (MPE senders set bend,
  pressure and timbre just before the note). RPN 0 on any member channel sets
  the bend range of all member channels. The MIDI configuration message (RPN 6)
  is ignored: the zone is always the full lower zone.

Threading: [any-thread]; one translator belongs to one MIDI input thread (it is
not locked). It allocates (Python objects) but does no I/O.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from ..runtime import events as E
from ..model import params as P
from ..errors import ParameterError, PresetError
from ..kernels import midi_layout as _K

# --- MIDI numbers, named once -------------------------------------------------
# Those the compiled real-time twin reads are defined with it (kernels/midi_layout.py).
from ..kernels.midi_layout import (  # noqa: E402,F401
    CC_ALL_NOTES_OFF, CC_ALL_SOUND_OFF, CC_DATA_ENTRY_LSB, CC_DATA_ENTRY_MSB, CC_NRPN_LSB,
    CC_NRPN_MSB, CC_OMNI_OFF, CC_POLY_ON, CC_RESET_ALL_CONTROLLERS, CC_RPN_LSB, CC_RPN_MSB,
    MPE_MASTER_CHANNEL, N_CHANNELS, N_KEYS, PITCH_BEND_MAX, PITCH_BEND_MIN,
    RELEASE_VELOCITY_DEFAULT)

CC_BANK_SELECT = 0
CC_MOD_WHEEL = 1
CC_BREATH = 2
CC_EXPRESSION = 11
CC_BOW_DIRECTION = 20          # general-purpose controller 5 (CC 20 is undefined in GM)
CC_BRIGHTNESS = 74             # sound controller 5; MPE "timbre"
CC_LOCAL_CONTROL = 122
CC_OMNI_ON = 125
CC_MONO_ON = 126
CC_MAPPABLE_MAX = 119          # 120..127 are channel-mode messages
# Controllers the translator interprets itself (RPN/NRPN selection and data entry).
CC_RESERVED = (CC_DATA_ENTRY_MSB, CC_DATA_ENTRY_LSB, CC_NRPN_LSB, CC_NRPN_MSB,
               CC_RPN_LSB, CC_RPN_MSB)
CC_NOTES_OFF = (CC_ALL_NOTES_OFF, CC_OMNI_OFF, CC_OMNI_ON, CC_MONO_ON, CC_POLY_ON)

RPN_PITCH_BEND_SENSITIVITY = (_K.RPN_PBS_MSB, _K.RPN_PBS_LSB)      # (MSB, LSB)
RPN_NULL = (_K.RPN_NULL_MSB, _K.RPN_NULL_LSB)

MIDI_DATA_MAX = int(_K.MIDI_DATA_MAX)    # 7-bit data byte
MPE_BEND_RANGE_MAX_SEMITONES = _K.MPE_BEND_RANGE_MAX

PITCH_BEND_RANGE_MAX_SEMITONES = P.param("pitch_bend_semitones").max

# --- mapping table ------------------------------------------------------------
SOURCES = ("channel_pressure", "poly_pressure", "pitch_bend")     # besides cc:N
CURVES = ("linear", "exponential", "squared")
MAPPING_KEYS = ("source", "target", "min", "max", "curve", "invert")
EXPRESSION_PREFIX = "expression:"
# Value ranges of the note expressions (engine/events.py gives their meaning).
EXPRESSION_RANGES = {
    "pressure": (0.0, 1.0, ""),
    "brightness": (0.0, 1.0, ""),
    "tuning": (-MPE_BEND_RANGE_MAX_SEMITONES, MPE_BEND_RANGE_MAX_SEMITONES, "semitones"),
}

_CC_RE = re.compile(r"cc:(\d{1,3})\Z")
_SOURCE_RULE = (f"allowed: cc:0..{CC_MAPPABLE_MAX} (except "
                f"{', '.join(str(c) for c in CC_RESERVED)}: RPN/NRPN), "
                f"{', '.join(SOURCES)}")


def _target_rule() -> str:
    exprs = ", ".join(EXPRESSION_PREFIX + name for name in EXPRESSION_RANGES)
    return f"allowed: {', '.join(P.BY_KEY)}, {exprs}"


def check_source(value) -> tuple[str, int]:
    """Return (kind, cc number or -1) for a source string; TypeError / ValueError."""
    if not isinstance(value, str):
        raise TypeError(f"source must be a string, got {value!r}; {_SOURCE_RULE}")
    if value in SOURCES:
        return value, -1
    m = _CC_RE.match(value)
    if m:
        cc = int(m.group(1))
        if cc > CC_MAPPABLE_MAX:
            raise ValueError(f"source = {value!r}: controller {cc} is out of range; "
                             f"{_SOURCE_RULE}")
        if cc in CC_RESERVED:
            raise ValueError(f"source = {value!r}: controller {cc} is reserved for RPN / "
                             f"data entry; {_SOURCE_RULE}")
        return "cc", cc
    raise ValueError(f"source = {value!r} is not a MIDI source; {_SOURCE_RULE}")


def check_target(value) -> tuple[int, int, float, float, str]:
    """Return (param id or -1, expression id or -1, lo, hi, unit) for a target."""
    if not isinstance(value, str):
        raise TypeError(f"target must be a string, got {value!r}; {_target_rule()}")
    if value.startswith(EXPRESSION_PREFIX):
        name = value[len(EXPRESSION_PREFIX):]
        if name in EXPRESSION_RANGES:
            lo, hi, unit = EXPRESSION_RANGES[name]
            return -1, E.EXPRESSIONS[name], lo, hi, unit
    elif value in P.BY_KEY:
        p = P.BY_KEY[value]
        return p.id, -1, p.min, p.max, p.unit
    raise ValueError(f"target = {value!r} is not a parameter or expression; {_target_rule()}")


def check_bound(name: str, value, target: str, lo: float, hi: float, unit: str) -> float:
    """Return a min/max bound as a float inside the target's range [lo, hi]."""
    rng = f"{lo:g} .. {hi:g} {unit}".rstrip()
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{name} must be a number in {rng} ({target}), got {value!r}")
    value = float(value)
    if not math.isfinite(value) or not (lo <= value <= hi):
        raise ValueError(f"{name} = {value:g} is out of range for {target}; allowed {rng}")
    return value


def check_curve(value) -> str:
    if not isinstance(value, str):
        raise TypeError(f"curve must be a string, got {value!r}; allowed: {', '.join(CURVES)}")
    if value not in CURVES:
        raise ValueError(f"curve = {value!r} is not a curve; allowed: {', '.join(CURVES)}")
    return value


def check_invert(value) -> bool:
    if not isinstance(value, bool):
        raise TypeError(f"invert must be true or false, got {value!r}")
    return value


@dataclass(frozen=True)
class MidiMapping:
    """One controller route: a MIDI source drives a parameter or a note expression.

    ``source``: ``"cc:N"`` (N 0..119, except the RPN / data-entry controllers 6,
    38, 98..101), ``"channel_pressure"``, ``"poly_pressure"`` or ``"pitch_bend"``.
    ``target``: a parameter key of :mod:`engine.params` (e.g. ``"bow_force_n"``)
    or ``"expression:pressure" | "expression:brightness" | "expression:tuning"``.
    ``min`` / ``max``: the target values (in the target's unit) at source 0 and
    full scale; default the target's full range; both must lie inside it;
    ``min > max`` is allowed (a falling control). ``curve``: ``"linear"``,
    ``"squared"`` (x**2 between min and max) or ``"exponential"`` (geometric:
    min * (max/min)**x; needs min > 0 and max > 0). ``invert``: use 1 - x.

    Invalid fields raise ParameterError; :func:`parse_mappings` reports them with
    the file and field instead.
    """

    source: str
    target: str
    min: float | None = None
    max: float | None = None
    curve: str = "linear"
    invert: bool = False
    # Derived (not compared, not shown): resolved once so translation is cheap.
    kind: str = field(init=False, repr=False, compare=False, default="")
    cc: int = field(init=False, repr=False, compare=False, default=-1)
    param_id: int = field(init=False, repr=False, compare=False, default=-1)
    expression_id: int = field(init=False, repr=False, compare=False, default=-1)

    def __post_init__(self):
        try:
            fields = _check_fields(self.source, self.target, self.min, self.max,
                                   self.curve, self.invert)
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"MidiMapping: {exc}") from None
        for name, value in fields.items():
            object.__setattr__(self, name, value)

    @property
    def is_sign(self) -> bool:
        """True for the bow-direction target, which the translator sends as +1 / -1."""
        return self.param_id == P.BOW_DIRECTION

    def value(self, x01: float) -> float:
        """Target value for a source position ``x01`` in 0..1 (clamped; NaN -> 0)."""
        x = float(x01)
        if not (x > 0.0):            # also NaN
            x = 0.0
        elif x > 1.0:
            x = 1.0
        if self.invert:
            x = 1.0 - x
        lo, hi = self.min, self.max
        if x == 0.0:
            return lo
        if x == 1.0:
            return hi
        if self.curve == "squared":
            x = x * x
        elif self.curve == "exponential":
            y = lo * (hi / lo) ** x
            return min(max(y, min(lo, hi)), max(lo, hi))
        # Clamped like the exponential branch: the blend can round one bit outside.
        return min(max(lo * (1.0 - x) + hi * x, min(lo, hi)), max(lo, hi))


def _check_fields(source, target, lo, hi, curve, invert) -> dict:
    """Validate every field of a mapping; messages start with the field's name."""
    kind, cc = check_source(source)
    param_id, expr_id, t_lo, t_hi, unit = check_target(target)
    curve = check_curve(curve)
    invert = check_invert(invert)
    lo = t_lo if lo is None else check_bound("min", lo, target, t_lo, t_hi, unit)
    hi = t_hi if hi is None else check_bound("max", hi, target, t_lo, t_hi, unit)
    if curve == "exponential" and not (lo > 0.0 and hi > 0.0):
        raise ValueError(f"curve = 'exponential' needs min > 0 and max > 0; "
                         f"got min = {lo:g}, max = {hi:g}")
    return {"source": source, "target": target, "min": lo, "max": hi, "curve": curve,
            "invert": invert, "kind": kind, "cc": cc, "param_id": param_id,
            "expression_id": expr_id}


def parse_mappings(entries, source_name: str) -> tuple[MidiMapping, ...]:
    """Validate a ``midi.map`` list (of dicts, e.g. from TOML) into mappings.

    Raises PresetError naming the file and the field, e.g.
    ``my.toml: midi.map[2].source 'cc:1' is mapped twice (first at midi.map[0])``.
    """
    where = "midi.map"
    if not isinstance(entries, (list, tuple)):
        raise PresetError(f"{source_name}: {where} must be a list of tables "
                          f"{{{', '.join(MAPPING_KEYS)}}}, got {entries!r}")
    out: list[MidiMapping] = []
    seen: dict[str, int] = {}
    for i, entry in enumerate(entries):
        here = f"{where}[{i}]"
        if not isinstance(entry, dict):
            raise PresetError(f"{source_name}: {here} must be a table "
                              f"{{{', '.join(MAPPING_KEYS)}}}, got {entry!r}")
        for key in entry:
            if key not in MAPPING_KEYS:
                raise PresetError(f"{source_name}: unknown field {here}.{key}; "
                                  f"allowed: {', '.join(MAPPING_KEYS)}")
        if "source" not in entry:
            raise PresetError(f"{source_name}: missing field {here}.source ({_SOURCE_RULE})")
        if "target" not in entry:
            raise PresetError(f"{source_name}: missing field {here}.target ({_target_rule()})")
        try:
            fields = _check_fields(entry["source"], entry["target"], entry.get("min"),
                                   entry.get("max"), entry.get("curve", "linear"),
                                   entry.get("invert", False))
        except (TypeError, ValueError) as exc:
            raise PresetError(f"{source_name}: {here}.{exc}") from None
        src = fields["source"]
        if src in seen:
            raise PresetError(f"{source_name}: {here}.source {src!r} is mapped twice "
                              f"(first at {where}[{seen[src]}])")
        seen[src] = i
        out.append(MidiMapping(src, fields["target"], fields["min"], fields["max"],
                               fields["curve"], fields["invert"]))
    return tuple(out)


DEFAULT_MAPPINGS: tuple[MidiMapping, ...] = (
    MidiMapping(f"cc:{CC_MOD_WHEEL}", "bow_force_n", 0.0, 3.0),
    MidiMapping(f"cc:{CC_EXPRESSION}", "bow_speed_mps", 0.0, 0.6),
    # Brighter (CC74 up) moves the bow toward the bridge, like the brightness expression.
    MidiMapping(f"cc:{CC_BRIGHTNESS}", "bow_beta", 0.3, 0.02),
    MidiMapping(f"cc:{CC_BOW_DIRECTION}", "bow_direction", 1.0, -1.0),
    MidiMapping("channel_pressure", "expression:pressure", 0.0, 1.0),
    MidiMapping("poly_pressure", "expression:pressure", 0.0, 1.0),
)


def mappings_with_force_source(source: str = f"cc:{CC_BREATH}",
                               mappings=DEFAULT_MAPPINGS) -> tuple[MidiMapping, ...]:
    """``mappings`` with ``source`` driving bow_force_n (e.g. breath, CC 2, for a wind
    controller) in place of the force mapping's own source.

    A mapping that already used ``source`` for another target is dropped (the new
    force route wins). Raises ParameterError for a bad source, or when
    ``mappings`` has no bow_force_n mapping.
    """
    try:
        check_source(source)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"force source: {exc}") from None
    force = [m for m in mappings if m.param_id == P.BOW_FORCE]
    if not force:
        raise ParameterError("force source: the mappings have no bow_force_n target to re-route")
    out = []
    for m in mappings:
        if m.param_id == P.BOW_FORCE:
            out.append(MidiMapping(source, m.target, m.min, m.max, m.curve, m.invert))
        elif m.source != source:
            out.append(m)
    return tuple(out)


def _check_range(name: str, value, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{name} must be a number in 0 .. {hi:g} semitones, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or not (0.0 <= value <= hi):
        raise ParameterError(f"{name} = {value:g} is out of range; allowed 0 .. {hi:g} semitones")
    return value


class MidiTranslator:
    """Turns mido messages into engine events (rules in the module docstring).

    ``mappings``: the controller table (default :data:`DEFAULT_MAPPINGS`); one
    mapping per source. ``pitch_bend_range_semitones``: the initial pitch-bend
    range of every channel (the MPE master channel's in MPE mode), 0..48.
    ``mpe``: MPE lower zone. ``mpe_bend_range_semitones``: initial member-channel
    bend range, 0..96.

    [main-thread] to construct; [midi-thread] to translate.
    """

    def __init__(self, mappings=DEFAULT_MAPPINGS, *, pitch_bend_range_semitones: float = 2.0,
                 mpe: bool = False, mpe_bend_range_semitones: float = 48.0):
        self.pitch_bend_range_semitones = _check_range(
            "pitch_bend_range_semitones", pitch_bend_range_semitones,
            PITCH_BEND_RANGE_MAX_SEMITONES)
        self.mpe_bend_range_semitones = _check_range(
            "mpe_bend_range_semitones", mpe_bend_range_semitones, MPE_BEND_RANGE_MAX_SEMITONES)
        if not isinstance(mpe, bool):
            raise ParameterError(f"mpe must be true or false, got {mpe!r}")
        self.mpe = mpe
        mappings = tuple(mappings)
        self._by_cc: list[MidiMapping | None] = [None] * N_KEYS
        self._by_source: dict[str, MidiMapping] = {}
        for i, m in enumerate(mappings):
            if not isinstance(m, MidiMapping):
                raise ParameterError(f"mappings[{i}] must be a MidiMapping, got {m!r}")
            if m.source in self._by_source:
                raise ParameterError(f"mappings[{i}].source {m.source!r} is mapped twice")
            self._by_source[m.source] = m
            if m.kind == "cc":
                self._by_cc[m.cc] = m
        self.mappings = mappings
        self._channel_pressure = self._by_source.get("channel_pressure")
        self._poly_pressure = self._by_source.get("poly_pressure")
        self._bend_mapping = self._by_source.get("pitch_bend")
        self._next_note_id = 0
        self._dispatch = {
            "note_on": self._note_on,
            "note_off": self._note_off,
            "control_change": self._control_change,
            "pitchwheel": self._pitchwheel,
            "aftertouch": self._aftertouch,
            "polytouch": self._polytouch,
        }
        self.reset()

    def __repr__(self) -> str:
        return (f"MidiTranslator(mappings={self.mappings!r}, "
                f"pitch_bend_range_semitones={self.pitch_bend_range_semitones:g}, "
                f"mpe={self.mpe}, mpe_bend_range_semitones={self.mpe_bend_range_semitones:g})")

    # --- state ---------------------------------------------------------------
    def reset(self) -> None:
        """Forget sounding notes, bends, RPN selections and bend ranges. Note ids keep
        counting up, so an id is never reused. Emits nothing. [midi-thread]"""
        self._notes: list[dict[int, int]] = [{} for _ in range(N_CHANNELS)]
        self._bend = [0.0] * N_CHANNELS                  # last bend, -1..1
        self._rpn = [RPN_NULL] * N_CHANNELS
        self._bend_semis = [0] * N_CHANNELS
        self._bend_range = [self.pitch_bend_range_semitones] * N_CHANNELS
        if self.mpe:
            for ch in range(N_CHANNELS):
                if ch != MPE_MASTER_CHANNEL:
                    self._bend_range[ch] = self.mpe_bend_range_semitones
        # MPE member-channel state re-sent after a note-on: (kind, id) -> value
        self._member_state: list[dict[tuple[int, int], float]] = [{} for _ in range(N_CHANNELS)]

    def active_notes(self) -> list[tuple[int, int, int]]:
        """(channel, key, note_id) of every note the translator believes is sounding."""
        return [(ch, key, nid) for ch in range(N_CHANNELS)
                for key, nid in self._notes[ch].items()]

    def bend_range_semitones(self, channel: int) -> float:
        """Current pitch-bend range of ``channel`` (set by RPN 0)."""
        return self._bend_range[channel]

    # --- translation ---------------------------------------------------------
    def translate(self, msg, offset: int, events: E.EventBuffer) -> None:
        """Append the events for one MIDI message at sample ``offset``. [midi-thread]

        Unknown or malformed messages are ignored.
        """
        handler = self._dispatch.get(getattr(msg, "type", None))
        if handler is None:
            return
        try:
            ch = int(msg.channel)
        except (AttributeError, TypeError, ValueError):
            return
        if not 0 <= ch < N_CHANNELS:
            return
        handler(msg, ch, offset, events)

    def _is_master(self, ch: int) -> bool:
        return self.mpe and ch == MPE_MASTER_CHANNEL

    def _is_member(self, ch: int) -> bool:
        return self.mpe and ch != MPE_MASTER_CHANNEL

    def _note_on(self, msg, ch, offset, events):
        if msg.velocity == 0:
            self._release(ch, msg.note, RELEASE_VELOCITY_DEFAULT, offset, events)
            return
        key = msg.note
        notes = self._notes[ch]
        if key in notes:                     # retrigger: end the old note first
            self._release(ch, key, 0, offset, events)
        nid = self._next_note_id
        self._next_note_id += 1
        notes[key] = nid
        events.note_on(offset, key, msg.velocity / MIDI_DATA_MAX, channel=ch, note_id=nid)
        if self._is_member(ch):
            for (kind, ident), value in self._member_state[ch].items():
                if kind == E.EXPRESSION:
                    events.expression(offset, ident, value, channel=ch, key=key, note_id=nid)
                else:
                    events.param(offset, ident, value, channel=ch, key=key, note_id=nid)

    def _note_off(self, msg, ch, offset, events):
        self._release(ch, msg.note, msg.velocity, offset, events)

    def _release(self, ch, key, velocity, offset, events):
        nid = self._notes[ch].pop(key, -1)
        events.note_off(offset, key, channel=ch, note_id=nid,
                        velocity=velocity / MIDI_DATA_MAX)

    def _control_change(self, msg, ch, offset, events):
        cc = msg.control
        value = msg.value
        if cc == CC_ALL_SOUND_OFF:
            events.all_sound_off(offset, channel=self._forget_notes(ch))
        elif cc in CC_NOTES_OFF:
            events.all_notes_off(offset, channel=self._forget_notes(ch))
        elif cc == CC_RESET_ALL_CONTROLLERS:
            self._rpn[ch] = RPN_NULL
            self._bend[ch] = 0.0
            self._send_bend(ch, offset, events)
            self._member_state[ch].clear()
        elif cc == CC_RPN_MSB:
            self._rpn[ch] = (value, self._rpn[ch][1])
        elif cc == CC_RPN_LSB:
            self._rpn[ch] = (self._rpn[ch][0], value)
        elif cc == CC_NRPN_MSB or cc == CC_NRPN_LSB:
            self._rpn[ch] = RPN_NULL
        elif cc == CC_DATA_ENTRY_MSB or cc == CC_DATA_ENTRY_LSB:
            if self._rpn[ch] == RPN_PITCH_BEND_SENSITIVITY:
                if cc == CC_DATA_ENTRY_MSB:
                    self._bend_semis[ch] = value
                    cents = 0
                else:
                    cents = value
                self._set_bend_range(ch, self._bend_semis[ch] + cents / 100.0, offset, events)
        else:
            m = self._by_cc[cc]
            if m is not None:
                self._emit(m, value / MIDI_DATA_MAX, ch, -1, offset, events)

    def _forget_notes(self, ch) -> int:
        """Forget the notes an all-notes/sound-off ends; return the event channel."""
        if self._is_master(ch):
            for notes in self._notes:
                notes.clear()
            return -1
        self._notes[ch].clear()
        return ch

    def _set_bend_range(self, ch, semitones, offset, events):
        if self._is_member(ch):
            semitones = min(semitones, MPE_BEND_RANGE_MAX_SEMITONES)
            for c in range(N_CHANNELS):
                if c != MPE_MASTER_CHANNEL:
                    self._bend_range[c] = semitones
                    if self._bend[c] != 0.0:
                        self._send_bend(c, offset, events)
        else:
            self._bend_range[ch] = min(semitones, PITCH_BEND_RANGE_MAX_SEMITONES)
            if self._bend[ch] != 0.0:
                self._send_bend(ch, offset, events)

    def _pitchwheel(self, msg, ch, offset, events):
        pitch = msg.pitch
        if self._bend_mapping is not None:
            x = (pitch - PITCH_BEND_MIN) / (PITCH_BEND_MAX - PITCH_BEND_MIN)
            self._emit(self._bend_mapping, x, ch, -1, offset, events)
            return
        self._bend[ch] = pitch / -PITCH_BEND_MIN if pitch < 0 else pitch / PITCH_BEND_MAX
        self._send_bend(ch, offset, events)

    def _send_bend(self, ch, offset, events):
        semis = self._bend[ch] * self._bend_range[ch]
        if self._is_member(ch):
            self._member_state[ch][(E.EXPRESSION, E.EXPR_TUNING)] = semis
            for key, nid in self._notes[ch].items():
                events.expression(offset, E.EXPR_TUNING, semis, channel=ch, key=key,
                                  note_id=nid)
        else:
            events.param(offset, P.PITCH_BEND, semis,
                         channel=-1 if self._is_master(ch) else ch)

    def _aftertouch(self, msg, ch, offset, events):
        if self._channel_pressure is not None:
            self._emit(self._channel_pressure, msg.value / MIDI_DATA_MAX, ch, -1,
                       offset, events)

    def _polytouch(self, msg, ch, offset, events):
        if self._poly_pressure is not None:
            self._emit(self._poly_pressure, msg.value / MIDI_DATA_MAX, ch, msg.note,
                       offset, events)

    def _emit(self, m: MidiMapping, x01: float, ch: int, key: int, offset, events):
        """Send a mapped value; ``key >= 0`` for a per-key source (poly pressure)."""
        v = m.value(x01)
        if m.is_sign:
            v = 1.0 if v >= 0.0 else -1.0
        eid = m.expression_id
        if key >= 0:                                  # one note only
            nid = self._notes[ch].get(key)
            if nid is None:
                return
            if eid >= 0:
                events.expression(offset, eid, v, channel=ch, key=key, note_id=nid)
            else:
                events.param(offset, m.param_id, v, channel=ch, key=key, note_id=nid)
        elif self._is_member(ch):                     # MPE member: per note
            kind, ident = (E.EXPRESSION, eid) if eid >= 0 else (E.PARAM, m.param_id)
            self._member_state[ch][(kind, ident)] = v
            for k, nid in self._notes[ch].items():
                if eid >= 0:
                    events.expression(offset, eid, v, channel=ch, key=k, note_id=nid)
                else:
                    events.param(offset, m.param_id, v, channel=ch, key=k, note_id=nid)
        elif eid >= 0:                                # expression: each note in scope
            channels = range(N_CHANNELS) if self._is_master(ch) else (ch,)
            for c in channels:
                for k, nid in self._notes[c].items():
                    events.expression(offset, eid, v, channel=c, key=k, note_id=nid)
        else:
            events.param(offset, m.param_id, v, channel=-1 if self._is_master(ch) else ch)
