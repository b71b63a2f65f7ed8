"""Issue 12 point 8: a bad value from a host never poisons the engine.

``Engine.process`` is fuzzed with host-like event streams from a seeded generator:
every preset, 44.1 / 48 / 96 kHz, block sizes 1..512 changing from call to call,
parameter values inside, at and beyond their ranges, NaN and +-inf, at global,
channel and note scope, with note on / off, note expressions and all-notes /
all-sound off. Every output sample must be finite and within [-1, 1], and after
every stream ``reset()`` (with the parameters set again) and one note must give
the note a fresh engine gives: as loud and at the same pitch.

``UNDERTONE_FUZZ_STREAMS`` sets the streams per preset and rate (default 10: 510
streams); ``UNDERTONE_FUZZ_SEED`` moves every seed (default 0). A failure names the
seed of its stream and shows the stream's events.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from numba import njit

from undertone.engine.kernels import _flags
from undertone.engine.kernels import engine_block as EB
from undertone.engine.model import params as P
from undertone.engine.model import presets
from undertone.engine.runtime.engine import Engine
from undertone.engine.runtime.events import (EXPR_BRIGHTNESS, EXPR_PRESSURE, EXPR_TUNING,
                                             EventBuffer)
from undertone.engine.studies import analysis as A

PRESETS = presets.available()
RATES = (44100.0, 48000.0, 96000.0)
MAX_BLOCK = 512
CHANNELS = 2
STREAMS = int(os.environ.get("UNDERTONE_FUZZ_STREAMS", "10"))
SEED = int(os.environ.get("UNDERTONE_FUZZ_SEED", "0"))
NAN, INF = math.nan, math.inf

# The note after a stream: NOTE_S long, measured after SETTLE_S, against a fresh engine's.
NOTE_S = 0.45
SETTLE_S = 0.2
NOTE_BLOCK = 256
NOTE_VELOCITY = 0.6
LEVEL_TOL_DB = 3.0
PITCH_TOL_CENTS = 35.0
MIN_LEVEL_DBFS = -50.0

_ENGINES: dict = {}
_PRESET_PARAMS: dict = {}       # id(engine) -> its parameters as the preset sets them


def engine(name: str, rate: float, precision: str = "float64") -> Engine:
    """One active engine per preset, rate and lanes precision, shared by the tests
    (activate compiles or loads the kernels once per process; later engines only
    allocate)."""
    key = (name, rate, precision)
    if key not in _ENGINES:
        e = Engine(presets.load_instrument(name), precision)
        e.activate(rate, MAX_BLOCK, CHANNELS)
        _PRESET_PARAMS[id(e)] = e.params()
        _ENGINES[key] = e
    return _ENGINES[key]


def restore(e: Engine) -> None:
    """Set every parameter again to the preset's value (reset() keeps parameters)."""
    for key, value in _PRESET_PARAMS[id(e)].items():
        e.set_param(key, value)


def probe_key(e: Engine) -> int:
    """The lowest open string: every preset plays it as it was designed (the research
    presets bow a fixed place of the open string, some for an undertone)."""
    return int(round(float(e.vflt[0, EB.VF_OPEN_KEY])))


def level_db(x: np.ndarray) -> float:
    rms = float(np.sqrt(np.mean(np.square(x, dtype=np.float64))))
    return 20.0 * math.log10(rms) if rms > 0.0 else -math.inf


def play_note(e: Engine):
    """reset(), one note, NOTE_S of audio: (samples of the first channel, dBFS, pitch Hz)."""
    e.reset()
    fs = e.sample_rate_hz
    n = int(NOTE_S * fs)
    out = np.zeros((n, CHANNELS), dtype=np.float32)
    ev = EventBuffer(4)
    key = probe_key(e)
    for pos in range(0, n, NOTE_BLOCK):
        ev.clear()
        if pos == 0:
            ev.note_on(0, key, NOTE_VELOCITY, channel=0, note_id=1)
        e.process(out[pos:pos + NOTE_BLOCK], ev)
    x = out[int(SETTLE_S * fs):, 0]
    pitch = A.pitch_hz(x, fs, min_period_s=1 / 2500, max_period_s=1 / 12)
    return out, level_db(x), pitch


def state_is_clean(e: Engine) -> bool:
    """No infinite value anywhere and no NaN but the 'not set' of channel and note values."""
    finite = all(np.all(np.isfinite(a)) for a in (e.gparam, e.tgt, e.ctl, e.vflt, e.fst,
                                                   e.lanes))
    unset_or_finite = all(np.all(np.isnan(a) | np.isfinite(a)) for a in (e.chparam, e.vparam))
    return finite and unset_or_finite


def cents(a: float, b: float) -> float:
    return 1200.0 * math.log2(a / b)


_REFERENCES: dict = {}


def reference_note(e: Engine):
    """The probe note of this engine before any stream (parameters as the preset sets them)."""
    key = id(e)
    if key not in _REFERENCES:
        restore(e)
        out, db, pitch = play_note(e)
        assert np.all(np.isfinite(out)), "a fresh engine's note is not finite"
        assert db > MIN_LEVEL_DBFS, f"a fresh engine's note is too quiet: {db:.1f} dBFS"
        assert math.isfinite(pitch), "a fresh engine's note has no pitch"
        # It is the note, or an undertone of it: the ALF presets sound about an octave or
        # a twelfth below (flat of the exact ratio: 1.92 and 2.83 here).
        nominal = 440.0 * 2.0 ** ((probe_key(e) - 69) / 12.0)
        ratio = nominal / pitch
        assert abs(ratio - round(ratio)) < 0.2 and 1 <= round(ratio) <= 3, (nominal, pitch)
        _REFERENCES[key] = (db, pitch)
    return _REFERENCES[key]


# --- the generator ------------------------------------------------------------------------

EXPR_RANGES = {EXPR_PRESSURE: (0.0, 1.0), EXPR_BRIGHTNESS: (0.0, 1.0),
               EXPR_TUNING: (-48.0, 48.0)}
ODD_FINITE = (1e308, -1e308, 5e-324, -0.0, 1e-300)


def bad_or_good(rng, lo: float, hi: float) -> float:
    """A value inside [lo, hi], at an end, beyond it, huge, or not finite."""
    r = rng.random()
    span = hi - lo
    if r < 0.40:
        return float(rng.uniform(lo, hi))
    if r < 0.48:
        return lo
    if r < 0.56:
        return hi
    if r < 0.64:
        return hi + span * float(rng.uniform(1e-3, 20.0))
    if r < 0.72:
        return lo - span * float(rng.uniform(1e-3, 20.0))
    if r < 0.77:
        return ODD_FINITE[rng.integers(len(ODD_FINITE))]
    if r < 0.89:
        return NAN
    return INF if rng.random() < 0.5 else -INF


class Stream:
    """Host-like blocks of events for one engine, from one seed."""

    def __init__(self, e: Engine, seed: int):
        self.rng = np.random.default_rng(seed)
        self.e = e
        self.seed = seed
        self.low_key = probe_key(e)
        self.held = []           # (key, channel, note_id) of notes the host thinks are on
        self.next_id = 100
        self.log = []

    def block_size(self) -> int:
        r = self.rng.random()
        if r < 0.06:
            return 1
        if r < 0.20:
            return int(self.rng.integers(2, 17))
        if r < 0.82:
            return int(self.rng.integers(1, MAX_BLOCK + 1))
        return MAX_BLOCK

    def offset(self, frames: int) -> float:
        r = self.rng.random()
        if r < 0.90:
            return float(self.rng.integers(0, frames))
        if r < 0.94:
            return float(self.rng.integers(-8, 0))
        if r < 0.98:
            return float(frames + self.rng.integers(0, 64))
        return NAN

    def scope(self) -> dict:
        r = self.rng.random()
        if r < 0.4:
            return {}
        if r < 0.7:
            return {"channel": int(self.rng.integers(0, 16))}
        if self.held and self.rng.random() < 0.8:
            nid = self.held[self.rng.integers(len(self.held))][2]
            if nid >= 0:
                return {"note_id": nid}
        return {"note_id": int(self.rng.integers(0, 200))}

    def key(self) -> float:
        r = self.rng.random()
        if r < 0.9:
            return float(self.rng.integers(self.low_key - 3, self.low_key + 52))
        return (0.0, 127.0, -1.0, 128.0, 1e12, NAN, INF, -INF)[self.rng.integers(8)]

    def add_param(self, ev, frames, pid=None, value=None, **scope):
        rng = self.rng
        if pid is None:
            pid = int(rng.integers(0, P.N_PARAMS)) if rng.random() < 0.97 else \
                (-1, P.N_PARAMS, 99)[rng.integers(3)]
        if value is None:
            p = P.PARAMS[pid] if 0 <= pid < P.N_PARAMS else P.PARAMS[0]
            value = bad_or_good(rng, p.min, p.max)
        scope = scope or self.scope()
        off = self.offset(frames)
        ev.param(off, pid, value, **scope)
        self.log.append(("param", off, pid, value, scope))

    def add_event(self, ev, frames):
        rng = self.rng
        r = rng.random()
        off = self.offset(frames)
        if r < 0.25:
            key = self.key()
            vel = float(rng.uniform(0, 1)) if rng.random() < 0.8 else \
                bad_or_good(rng, 0.0, 1.0)
            ch = int(rng.integers(0, 16))
            nid = -1 if rng.random() < 0.3 else self.next_id
            self.next_id += 1
            ev.note_on(off, key, vel, channel=ch, note_id=nid)
            self.held.append((key, ch, nid))
            self.log.append(("note_on", off, key, vel, ch, nid))
        elif r < 0.40 and self.held:
            key, ch, nid = self.held.pop(rng.integers(len(self.held)))
            if rng.random() < 0.5:
                ev.note_off(off, key, channel=ch)
            else:
                ev.note_off(off, key, channel=ch, note_id=nid)
            self.log.append(("note_off", off, key, ch, nid))
        elif r < 0.75:
            self.add_param(ev, frames)
        elif r < 0.97:
            eid = int(rng.integers(0, 3)) if rng.random() < 0.95 else (-1, 3, 7)[rng.integers(3)]
            lo, hi = EXPR_RANGES.get(eid, (0.0, 1.0))
            value = bad_or_good(rng, lo, hi)
            if self.held and rng.random() < 0.85:
                key, ch, nid = self.held[rng.integers(len(self.held))]
            else:
                key, ch, nid = self.key(), int(rng.integers(0, 16)), -1
            ev.expression(off, eid, value, channel=ch, key=key, note_id=nid)
            self.log.append(("expression", off, eid, value, ch, key, nid))
        elif r < 0.985:
            ch = -1 if rng.random() < 0.5 else int(rng.integers(0, 16))
            ev.all_notes_off(off, channel=ch)
            self.held = [h for h in self.held if ch >= 0 and h[1] != ch]
            self.log.append(("all_notes_off", off, ch))
        else:
            ch = -1 if rng.random() < 0.5 else int(rng.integers(0, 16))
            ev.all_sound_off(off, channel=ch)
            self.held = [h for h in self.held if ch >= 0 and h[1] != ch]
            self.log.append(("all_sound_off", off, ch))

    def run(self, out: np.ndarray, ev: EventBuffer) -> int:
        """Play the stream; returns how many blocks had sound. Every block is checked."""
        rng = self.rng
        n_blocks = int(rng.integers(6, 25))
        # Every stream has a NaN at global scope and a non-finite value at channel and
        # at note scope somewhere, besides what the dice give.
        forced = [(int(rng.integers(0, n_blocks)), kind)
                  for kind in ("global", "channel", "note")]
        sounding = 0
        for b in range(n_blocks):
            frames = self.block_size()
            ev.clear()
            self.log.append(("block", b, frames))
            if b == 0 or rng.random() < 0.15:
                key = float(rng.integers(self.low_key, self.low_key + 30))
                ch = int(rng.integers(0, 16))
                ev.note_on(0, key, 0.7, channel=ch, note_id=self.next_id)
                self.held.append((key, ch, self.next_id))
                self.log.append(("note_on", 0, key, 0.7, ch, self.next_id))
                self.next_id += 1
            for _ in range(min(int(rng.poisson(1.6)), 12)):
                self.add_event(ev, frames)
            for kind in (k for at, k in forced if at == b):
                pid = int(rng.integers(0, P.N_PARAMS))
                if kind == "global":
                    self.add_param(ev, frames, pid, NAN, channel=-1)
                elif kind == "channel":
                    self.add_param(ev, frames, pid, (NAN, INF, -INF)[rng.integers(3)],
                                   channel=int(rng.integers(0, 16)))
                else:
                    nid = self.held[-1][2] if self.held else 0
                    self.add_param(ev, frames, pid, (NAN, INF, -INF)[rng.integers(3)],
                                   note_id=max(nid, 0))
            block = out[:frames]
            self.e.process(block, ev)
            if not (np.all(np.isfinite(block)) and np.max(np.abs(block), initial=0.0) <= 1.0):
                bad = np.flatnonzero(~np.isfinite(block[:, 0]) | (np.abs(block[:, 0]) > 1.0))
                raise AssertionError(
                    f"stream seed {self.seed}, block {b} ({frames} frames): output not finite "
                    f"or beyond full scale at sample {bad[:1]}: {block[bad[:3], 0]}\n"
                    + self.describe())
            if np.max(np.abs(block), initial=0.0) > 1e-4:
                sounding += 1
        return sounding

    def describe(self) -> str:
        return "events:\n" + "\n".join(f"  {item}" for item in self.log)


# --- the fuzz test -------------------------------------------------------------------------

@pytest.mark.parametrize("rate", RATES)
@pytest.mark.parametrize("name", PRESETS)
def test_host_streams_never_poison_the_engine(name, rate):
    _fuzz(engine(name, rate), name, rate)


@pytest.mark.parametrize("name", PRESETS)
def test_host_streams_never_poison_a_float32_engine(name):
    """The same streams into an engine with float32 lanes (its own denormal floor and
    recursion), at 96 kHz where float32 is tightest of the rates fuzzed."""
    _fuzz(engine(name, 96000.0, "float32"), name, 96000.0)


def _fuzz(e: Engine, name: str, rate: float) -> None:
    ref_db, ref_pitch = reference_note(e)
    out = np.zeros((MAX_BLOCK, CHANNELS), dtype=np.float32)
    ev = EventBuffer(64)
    base = SEED * 1_000_003 + PRESETS.index(name) * 1009 + RATES.index(rate) * 101
    sounding = 0
    for k in range(STREAMS):
        restore(e)
        e.reset()
        stream = Stream(e, base + k)
        sounding += stream.run(out, ev)
        # After the stream: the parameters set again, reset(), one note: the note a fresh
        # engine plays (a poisoned engine gives NaN, silence or a wrong note).
        restore(e)
        note, db, pitch = play_note(e)
        where = f"{name} at {rate:g} Hz, after stream seed {base + k}"
        assert np.all(np.isfinite(note)) and np.max(np.abs(note)) <= 1.0, \
            f"{where}: the note is not finite\n{stream.describe()}"
        assert abs(db - ref_db) < LEVEL_TOL_DB, \
            f"{where}: the note is {db:.1f} dBFS, a fresh engine's {ref_db:.1f}\n" \
            + stream.describe()
        assert math.isfinite(pitch) and abs(cents(pitch, ref_pitch)) < PITCH_TOL_CENTS, \
            f"{where}: the note sounds at {pitch:.2f} Hz, a fresh engine's at " \
            f"{ref_pitch:.2f} Hz\n{stream.describe()}"
        assert state_is_clean(e), f"{where}: non-finite engine state"
    # The streams really played (guard against a fuzz that only ever hears silence).
    assert sounding > 0


# --- the regression of the issue: one NaN gain made every later sample NaN, for good ----------

def _gain_render(e: Engine, nan_at=None, scope=None):
    """A note at -6 dB for 1 s in 256-frame blocks; optionally param(output_gain_db, NaN)
    at sample ``nan_at`` (global scope unless ``scope`` says otherwise)."""
    restore(e)
    e.reset()
    fs = e.sample_rate_hz
    n = int(1.0 * fs)
    out = np.zeros((n, CHANNELS), dtype=np.float32)
    ev = EventBuffer(8)
    for pos in range(0, n, 256):
        ev.clear()
        if pos == 0:
            ev.note_on(0, 62, 0.7, channel=0, note_id=5)
            ev.param(0, P.OUTPUT_GAIN, -6.0)
        if nan_at is not None and pos <= nan_at < pos + 256:
            ev.param(nan_at - pos, P.OUTPUT_GAIN, NAN, **(scope or {}))
        e.process(out[pos:pos + 256], ev)
    return out[:, 0]


@pytest.mark.parametrize("scope", [None, {"channel": 0}, {"note_id": 5}],
                         ids=["global", "channel", "note"])
def test_a_nan_output_gain_keeps_the_last_good_gain(scope):
    e = engine("violin", 48000.0)
    fs = e.sample_rate_hz
    nan_at = int(0.5 * fs) + 37
    _gain_render(e)                 # the gain's smoother then starts where every later run does
    clean = _gain_render(e)
    x = _gain_render(e, nan_at, scope)
    assert np.all(np.isfinite(x)), f"{np.count_nonzero(~np.isfinite(x))} samples are not finite"
    assert e.param("output_gain_db") == -6.0
    before = level_db(x[int(0.3 * fs):int(0.5 * fs)])
    after = level_db(x[int(0.8 * fs):])
    assert before > MIN_LEVEL_DBFS
    assert after == pytest.approx(before, abs=1.0)
    # The NaN changed nothing at all: the same samples as without it.
    assert np.max(np.abs(x - clean)) <= 1e-6
    # And the engine is clean afterwards: reset() and a note give the preset's note.
    restore(e)
    ref_db, ref_pitch = reference_note(e)
    _, db, pitch = play_note(e)
    assert abs(db - ref_db) < LEVEL_TOL_DB and abs(cents(pitch, ref_pitch)) < PITCH_TOL_CENTS


# --- the kernel's rules, event by event --------------------------------------------------------

def _held_voice(e: Engine, note_id: int) -> int:
    v = np.flatnonzero((e.vinfo[:, EB.V_NOTE_ID] == note_id) & (e.vinfo[:, EB.V_STATE] != EB.IDLE))
    assert v.size == 1
    return int(v[0])


def test_non_finite_parameter_values_keep_the_last_good_value_or_go_to_the_range_end():
    """At every scope and for every parameter: NaN keeps the value the scope had, +inf
    and -inf are the range's ends, finite values beyond the range are clamped."""
    e = engine("violin", 48000.0)
    restore(e)
    e.reset()
    out = np.zeros((16, CHANNELS), dtype=np.float32)
    ev = EventBuffer(16)
    ev.note_on(0, 69, 0.6, channel=3, note_id=9)
    e.process(out, ev)
    v = _held_voice(e, 9)

    def send(pid, value, **scope):
        ev.clear()
        ev.param(0, pid, value, **scope)
        e.process(out, ev)
        assert np.all(np.isfinite(out))

    for p in P.PARAMS:
        good = p.min + 0.25 * (p.max - p.min)
        for scope, read in (({}, lambda: e.gparam[p.id]),
                            ({"channel": 3}, lambda: e.chparam[3, p.id]),
                            ({"note_id": 9}, lambda: e.vparam[v, p.id])):
            send(p.id, good, **scope)
            assert read() == good, (p.key, scope)
            send(p.id, NAN, **scope)
            assert read() == good, (p.key, scope, "NaN must keep the last good value")
            send(p.id, INF, **scope)
            assert read() == p.max, (p.key, scope)
            send(p.id, -INF, **scope)
            assert read() == p.min, (p.key, scope)
            send(p.id, p.max + 1e6, **scope)
            assert read() == p.max, (p.key, scope)
        assert np.all(np.isfinite(e.tgt)), p.key
    restore(e)
    e.reset()


def test_non_finite_note_fields_never_reach_the_strings():
    e = engine("violin", 48000.0)
    restore(e)
    e.reset()
    out = np.zeros((64, CHANNELS), dtype=np.float32)
    ev = EventBuffer(16)
    # A note-on with a key that is no MIDI key starts nothing.
    for key in (NAN, INF, -INF, 1e300, -1.0, 128.0):
        ev.clear()
        ev.note_on(0, key, 0.6)
        e.process(out, ev)
        assert e.sounding_voices() == 0, key
    # A NaN velocity plays the controls as set (0.5), +-inf the velocity's ends.
    for vel, want in ((NAN, 0.5), (INF, 1.0), (-INF, 0.0)):
        e.reset()
        ev.clear()
        ev.note_on(0, 69, vel, channel=2, note_id=4)
        e.process(out, ev)
        assert e.vflt[_held_voice(e, 4), EB.VF_VELOCITY] == want
    # Expressions: NaN keeps the last good value, +-inf the range's ends.
    v = _held_voice(e, 4)
    for eid, col, good, lo, hi in ((EXPR_PRESSURE, EB.VF_PRESSURE, 0.7, 0.0, 1.0),
                                   (EXPR_BRIGHTNESS, EB.VF_BRIGHT, 0.3, 0.0, 1.0),
                                   (EXPR_TUNING, EB.VF_TUNING, 0.25, -48.0, 48.0)):
        for value, want in ((good, good), (NAN, good), (INF, hi), (NAN, hi), (-INF, lo)):
            ev.clear()
            ev.expression(0, eid, value, channel=2, note_id=4)
            e.process(out, ev)
            assert e.vflt[v, col] == want, (eid, value)
    # Rows a host should never send: NaN or infinite kinds, offsets, channels, ids.
    rows = np.zeros((6, EB.EV_FIELDS))
    rows[:, EB.EV_KIND] = [NAN, EB.PARAM, EB.NOTE_OFF, EB.EXPRESSION, EB.ALL_NOTES_OFF, INF]
    rows[:, EB.EV_OFFSET] = [NAN, INF, -INF, 3, NAN, 1e300]
    rows[:, EB.EV_CHANNEL] = [NAN, INF, NAN, -INF, NAN, 0]
    rows[:, EB.EV_KEY] = NAN
    rows[:, EB.EV_NOTE_ID] = [NAN, -INF, INF, NAN, 0, NAN]
    rows[:, EB.EV_PARAM] = [NAN, NAN, 0, INF, 0, 0]
    rows[:, EB.EV_VALUE] = NAN
    for _ in range(200):
        e.process(out, rows)
        assert np.all(np.isfinite(out)) and np.max(np.abs(out)) <= 1.0
    assert np.max(np.abs(out)) > 1e-4           # the note plays on
    assert state_is_clean(e)
    restore(e)
    e.reset()


def _sanitise_probe(x, lo, hi, fallback):
    return EB.sanitise(x, lo, hi, fallback)


def test_the_nan_check_works_under_the_shipped_flags():
    """The kernels' flags never assume finite math (fastmath's nnan / ninf would let LLVM
    fold ``isnan`` to False), and the sanitiser compiled with them does its job."""
    fm = _flags.FASTMATH
    assert fm is False or (isinstance(fm, (set, frozenset)) and not fm & {"nnan", "ninf", "fast"})
    probe = njit(**dict(_flags.KERNEL, cache=False))(_sanitise_probe)
    assert probe(NAN, -2.0, 3.0, 0.5) == 0.5
    assert probe(INF, -2.0, 3.0, 0.5) == 3.0
    assert probe(-INF, -2.0, 3.0, 0.5) == -2.0
    assert probe(7.0, -2.0, 3.0, 0.5) == 3.0
    assert probe(1.25, -2.0, 3.0, 0.5) == 1.25
    # A NaN computed inside the kernel (not a constant the compiler can see) as well.
    probe_arr = njit(**dict(_flags.KERNEL, cache=False))(
        lambda a: EB.sanitise(a[0] * a[1], -1.0, 1.0, 0.25))
    assert probe_arr(np.array([INF, 0.0])) == 0.25


# --- the offline path: control sources refuse what the voice would play --------------------

def test_control_sources_refuse_values_that_are_not_finite_or_out_of_range():
    from undertone.engine.errors import GestureError, ParameterError
    from undertone.engine.runtime import gesture as G
    from undertone.engine.runtime import render as R

    pre = presets.load("violin-g")
    good = R.constant_controls(pre).values
    for bad in (NAN, INF, -INF, 1e9):
        values = good.copy()
        values[P.OUTPUT_GAIN] = bad
        with pytest.raises(ParameterError, match="output_gain_db"):
            G.ConstantControls(values)
    with pytest.raises(ParameterError, match="constant controls"):
        G.ConstantControls(good[:3])
    # A gesture file's values are checked when it is read ...
    point = {"time_s": 0.0, "bow_force_n": 0.5, "bow_speed_mps": 0.1, "bow_beta": 0.1}
    for bad in (NAN, INF, -INF):
        with pytest.raises(GestureError, match="bow_force_n"):
            G.from_dict({"point": [dict(point, bow_force_n=bad)], "duration_s": 0.1}, "<test>")
    # ... and again when it is played (a Gesture built in code), as are the defaults.
    g = G.from_dict({"point": [point, dict(point, time_s=0.1)]}, "<test>")
    g.values["bow_force_n"][1] = (1, NAN)
    with pytest.raises(GestureError, match="bow_force_n"):
        G.GestureControls(g, pre.string, 48000.0, pre.bow)
    g = G.from_dict({"point": [point], "duration_s": 0.1}, "<test>")
    with pytest.raises(ParameterError, match="output_gain_db"):
        G.GestureControls(g, pre.string, 48000.0, dict(pre.bow, output_gain_db=INF))
    controls = G.GestureControls(g, pre.string, 48000.0, pre.bow)
    row = np.zeros((4, P.N_CONTROLS))
    controls.fill(0, row)
    assert np.all(np.isfinite(row))
