"""The plugin-style engine: sample-accurate events, string assignment, scopes, state."""

import math

import numpy as np
import pytest

from undertone.engine.studies import analysis as A
from undertone.engine.model import params as P
from undertone.engine.model import presets
from undertone.engine.runtime.engine import Engine
from undertone.engine.runtime.events import EXPR_PRESSURE, EventBuffer
from undertone.engine.kernels import engine_block as EB

RATE = 48000.0
STRINGS = {"G": 0, "D": 1, "A": 2, "E": 3}


@pytest.fixture(scope="module")
def violin():
    e = Engine(presets.load_instrument("violin"))
    e.activate(RATE, 1024, 1)
    return e


def play(engine, schedule, seconds, block=128):
    """Render ``schedule`` [(sample, callable(events, offset))] for ``seconds``."""
    engine.reset()
    n = int(seconds * RATE)
    out = np.zeros((n, engine.channels), dtype=np.float32)
    ev = EventBuffer()
    states = []
    schedule = sorted(schedule, key=lambda x: x[0])
    i = 0
    for pos in range(0, n, block):
        m = min(block, n - pos)
        ev.clear()
        while i < len(schedule) and schedule[i][0] < pos + m:
            schedule[i][1](ev, schedule[i][0] - pos)
            i += 1
        engine.process(out[pos:pos + m], ev)
        states.append(engine.voice_states)
    return out[:, 0], states


@pytest.mark.parametrize("block", [16, 64, 128, 1000])
@pytest.mark.parametrize("offset", [0, 5, 15])
def test_note_on_sounds_at_its_sample(violin, block, offset):
    violin.reset()
    out = np.zeros((block, 1), dtype=np.float32)
    ev = EventBuffer()
    ev.note_on(offset, 69, 0.7)
    violin.process(out, ev)
    nz = np.flatnonzero(out[:, 0])
    assert nz.size and nz[0] == offset


def test_unsorted_and_late_events_are_deterministic(violin):
    def render(order):
        violin.reset()
        violin.set_param("bow_speed_mps", 0.15)
        violin.set_param("bow_force_n", 0.5)
        out = np.zeros((256, 1), dtype=np.float32)
        ev = EventBuffer()
        for kind in order:
            if kind == "on":
                ev.note_on(100, 62, 0.6, note_id=7)
            elif kind == "force":
                ev.param(40, P.BOW_FORCE, 0.8)
            elif kind == "late":
                ev.param(999, P.BOW_SPEED, 0.3)      # past the block end: at its last sample
        violin.process(out, ev)
        return out.copy(), violin.tgt.copy()

    a, ta = render(["on", "force", "late"])
    b, tb = render(["late", "force", "on"])
    assert np.array_equal(a, b)
    assert np.array_equal(ta, tb)
    assert np.flatnonzero(a[:, 0])[0] == 100
    assert violin.param("bow_speed_mps") == pytest.approx(0.3)
    violin.set_param("bow_speed_mps", 0.15)
    violin.set_param("bow_force_n", 0.5)


def _strings_used(engine, notes):
    engine.reset()
    used = []
    for key in notes:
        out = np.zeros((64, 1), dtype=np.float32)
        ev = EventBuffer()
        ev.note_on(0, key, 0.6)
        engine.process(out, ev)
        held = np.flatnonzero(engine.voice_states == EB.HELD)
        used.append(int(held[0]))
        ev.clear()
        ev.note_off(0, key)
        engine.process(np.zeros((2400, 1), dtype=np.float32)[:1024], ev)  # a gap: not legato
    return used


def test_a_rising_scale_changes_strings_where_a_violinist_would(violin):
    # G major from G3 to G5 in first position.
    scale = [55, 57, 59, 60, 62, 64, 66, 67, 69, 71, 72, 74, 76, 78, 79]
    expect = "G G G G D D D D A A A A E E E".split()
    assert _strings_used(violin, scale) == [STRINGS[s] for s in expect]


def test_a_legato_line_stays_on_its_string(violin):
    violin.reset()
    ev = EventBuffer()
    out = np.zeros((1024, 1), dtype=np.float32)
    gap = np.zeros((4800, 1), dtype=np.float32)
    used = []
    prev = None
    for key in (55, 57, 59, 60, 62, 64):          # each note starts before the last ends
        ev.clear()
        ev.note_on(0, key, 0.6)
        if prev is not None:
            ev.note_off(10, prev)
        violin.process(out, ev)
        used.append(int(np.flatnonzero(violin.voice_states == EB.HELD)[0]))
        for _ in range(4):
            violin.process(gap[:1024], None)      # ~100 ms: a line, not a chord
        prev = key
    assert used == [STRINGS["G"]] * 6      # D4 and E4 stay on G: no string crossing


def test_double_stop_sounds_on_two_strings(violin):
    violin.reset()
    a4, c5 = 69, 72        # both prefer the A string; the double stop takes the D string too
    out, states = play(violin, [(0, lambda ev, o: (ev.note_on(o, a4, 0.6),
                                                   ev.note_on(o, c5, 0.6)))], 2.0)
    held = np.flatnonzero(states[-1] == EB.HELD)
    assert sorted(held) == [STRINGS["D"], STRINGS["A"]]
    x = out[int(RATE):]
    freqs, db = A.spectrum_db(x, RATE)
    peaks = A.spectral_peaks(freqs, db, min_level_db=-30)
    for f in (440.0, 440.0 * 2 ** (3 / 12)):
        assert any(abs(pf / f - 1) < 0.01 for pf, _ in peaks), (f, peaks[:8])


def test_a_note_on_an_occupied_string_is_a_finger_change(violin):
    violin.reset()
    sched = [(0, lambda ev, o: ev.note_on(o, 55, 0.6)),
             (int(0.5 * RATE), lambda ev, o: ev.note_on(o, 57, 0.6))]   # legato: G string
    out, states = play(violin, sched, 1.0)
    assert np.count_nonzero(states[-1] == EB.HELD) == 1
    assert violin.vinfo[STRINGS["G"], EB.V_KEY] == 57
    # the bow never left the string: no silent gap at the change
    k = int(0.5 * RATE)
    assert np.max(np.abs(out[k - 480:k + 480])) > 0.1 * np.max(np.abs(out))


def test_glissando_by_pitch_bend_is_continuous(violin):
    violin.reset()
    start, end = int(1.0 * RATE), int(1.5 * RATE)
    sched = [(0, lambda ev, o: ev.note_on(o, 62, 0.6))]
    for pos in range(start, end, 128):
        bend = 2.0 * (pos - start) / (end - start)
        sched.append((pos, lambda ev, o, b=bend: ev.param(o, P.PITCH_BEND, b, channel=0)))
    sched.append((end, lambda ev, o: ev.param(o, P.PITCH_BEND, 2.0, channel=0)))
    out, _ = play(violin, sched, 2.5)
    steady = np.max(np.abs(np.diff(out[int(0.5 * RATE):start])))
    glide = np.max(np.abs(np.diff(out[start:end + 4800])))
    # The stated bound: a glide's largest sample-to-sample step stays within 1.5x of
    # steady bowing's (a click would be a step far above the waveform's own slope).
    assert glide <= 1.5 * steady, (glide, steady)
    pitch = A.pitch_hz(out[int(1.8 * RATE):], RATE)
    target = 440.0 * 2 ** ((62 + 2 - 69) / 12)
    assert abs(1200 * math.log2(pitch / target)) < 10


def test_per_note_pressure_changes_only_its_own_note(violin):
    violin.reset()
    ev = EventBuffer()
    ev.note_on(0, 55, 0.5, channel=1, note_id=11)
    ev.note_on(0, 74, 0.5, channel=2, note_id=12)
    violin.process(np.zeros((256, 1), dtype=np.float32), ev)
    g, e = STRINGS["G"], STRINGS["A"]
    e = int(np.flatnonzero(violin.vinfo[:, EB.V_NOTE_ID] == 12)[0])
    before = violin.tgt.copy()
    ev.clear()
    ev.expression(0, EXPR_PRESSURE, 0.9, channel=2, note_id=12)
    violin.process(np.zeros((256, 1), dtype=np.float32), ev)
    # The player's bowing: the force lands at the same place of the A string's diagram as
    # the pressure would put the G string, so it scales with the strings' impedances.
    z = [s.string.impedance_kg_s for s in violin.instrument.strings]
    scale = z[violin.instrument.string_names.index("A")] / z[0]
    assert violin.tgt[e, P.BOW_FORCE] == pytest.approx(0.9 * violin.param("pressure_force_n")
                                                       * scale)
    assert violin.tgt[g, P.BOW_FORCE] == before[g, P.BOW_FORCE]


def test_channel_scope_reaches_only_that_channel(violin):
    violin.reset()
    ev = EventBuffer()
    ev.note_on(0, 55, 0.5, channel=3)
    ev.note_on(0, 76, 0.5, channel=4)
    ev.param(10, P.BOW_BETA, 0.05, channel=3)
    violin.process(np.zeros((256, 1), dtype=np.float32), ev)
    assert violin.tgt[STRINGS["G"], P.BOW_BETA] == pytest.approx(0.05)
    assert violin.tgt[STRINGS["E"], P.BOW_BETA] == pytest.approx(violin.param("bow_beta"))


def test_reset_silences_and_keeps_parameters(violin):
    violin.set_param("bow_force_n", 0.7)
    play(violin, [(0, lambda ev, o: ev.note_on(o, 60, 0.5))], 0.2)
    violin.reset()
    out = np.zeros((512, 1), dtype=np.float32)
    violin.process(out, None)
    assert not np.any(out) and violin.sounding_voices() == 0
    assert violin.param("bow_force_n") == pytest.approx(0.7)
    violin.set_param("bow_force_n", 0.5)


def test_state_round_trip_renders_identical_samples(tmp_path, violin):
    violin.set_param("bow_force_n", 0.62)
    violin.set_param("bow_beta", 0.07)
    path = tmp_path / "mine.toml"
    path.write_text(violin.save_state(name="mine"))
    sched = [(0, lambda ev, o: ev.note_on(o, 64, 0.6)), (30000, lambda ev, o: ev.note_off(o, 64))]
    a, _ = play(violin, sched, 1.0)
    other = Engine(presets.load_instrument(str(path)))
    other.activate(RATE, 1024, 1)
    assert other.params() == violin.params()
    b, _ = play(other, sched, 1.0)
    assert np.array_equal(a, b)
    violin.set_param("bow_force_n", 0.5)
    violin.set_param("bow_beta", 0.08)


def test_poly_mode_steals_the_oldest_released_voice():
    inst = presets.load_instrument("violin-g")
    from dataclasses import replace
    poly = replace(inst, mode="poly", voices=3)
    e = Engine(poly)
    e.activate(RATE, 256, 1)
    ev = EventBuffer()
    out = np.zeros((64, 1), dtype=np.float32)
    for key in (60, 62, 64):
        ev.clear()
        ev.note_on(0, key, 0.5)
        e.process(out, ev)
    ev.clear()
    ev.note_off(0, 62)          # the middle voice is released ...
    e.process(out, ev)
    ev.clear()
    ev.note_on(0, 67, 0.5)      # ... and is the one taken
    e.process(out, ev)
    keys = sorted(int(k) for k in e.vinfo[:, EB.V_KEY])
    assert keys == [60, 64, 67]


def test_poly_notes_share_a_chunk_with_notes_near_their_pitch():
    """Strings run LANES to a chunk, at the mode count of the chunk's lowest string:
    low and high notes played alternately must land in separate chunks."""
    from dataclasses import replace
    from undertone.engine.kernels import string_lanes as SL
    from undertone.engine.kernels import string_modal as S
    lanes = SL.LANES
    inst = replace(presets.load_instrument("violin-g"), mode="poly", voices=2 * lanes)
    e = Engine(inst)
    e.activate(RATE, 256, 1)
    ev = EventBuffer()
    for i in range(lanes):
        ev.note_on(0, 55 + i % 3, 0.5)        # low: G3..A3
        ev.note_on(0, 79 + i % 3, 0.5)        # high: two octaves up
    e.process(np.zeros((64, 1), dtype=np.float32), ev)
    keys = e.vinfo[:2 * lanes, EB.V_KEY].reshape(2, lanes)
    assert {tuple(sorted(set(row))) for row in keys.tolist()} == {(55, 56, 57), (79, 80, 81)}
    # The high chunk's pass is as short as its own strings need.
    modes = e.ist[:2 * lanes, S.I_MACT].reshape(2, lanes)
    groups = e.lane_i[:2, SL.LI_GROUPS]
    for c in range(2):
        assert groups[c] == -(-modes[c].max() // SL.GROUP)
    assert groups.min() * 3 < groups.max()


def test_a_chunk_runs_only_the_modes_its_sounding_strings_need():
    """Idle lanes do not widen the pass: high notes alone run few mode groups, also
    after a low note in the same chunk has been silenced."""
    from dataclasses import replace
    from undertone.engine.kernels import string_lanes as SL
    from undertone.engine.kernels import string_modal as S
    inst = replace(presets.load_instrument("violin-g"), mode="poly", voices=2 * SL.LANES)
    e = Engine(inst)
    e.activate(RATE, 256, 1)
    out = np.zeros((64, 1), dtype=np.float32)

    def groups_for_sounding():
        on = e.vinfo[:2 * SL.LANES, EB.V_STATE] != EB.IDLE
        chunks = sorted({v // SL.LANES for v in np.flatnonzero(on)})
        need = [-(-max(e.ist[v, S.I_MACT] for v in np.flatnonzero(on) if v // SL.LANES == c)
                  // SL.GROUP) for c in chunks]
        return [int(e.lane_i[c, SL.LI_GROUPS]) for c in chunks], need

    ev = EventBuffer()
    ev.note_on(0, 55, 0.5)                      # a low note first ...
    e.process(out, ev)
    ev.clear()
    ev.all_sound_off(0)                          # ... silenced
    e.process(out, ev)
    ev.clear()
    for key in (84, 86, 88):
        ev.note_on(0, key, 0.5)
    e.process(out, ev)
    e.process(out, None)
    got, need = groups_for_sounding()
    assert got == need and max(got) * 3 < -(-100 // SL.GROUP)     # G3 would need 25 groups


def test_buffer_larger_than_max_block_is_refused(violin):
    with pytest.raises(Exception, match="expected"):
        violin.process(np.zeros((2048, 1), dtype=np.float32), None)


def test_the_parameter_table_covers_the_kernel_ids_in_order():
    # The ids have one definition (engine_block); the table adds names, ranges and units.
    assert [p.id for p in P.PARAMS] == list(range(EB.N_PARAMS))
    assert P.N_CONTROLS == EB.S.N_CTL
    assert P.param("intonation").id == EB.P_INTONATION


def test_engine_arrays_have_one_order_everywhere(violin):
    """engine_process's array parameters, Engine's attributes and the JACK callback's
    argument table name the same arrays in the same order, with the same types."""
    import inspect
    from undertone.engine.adapters import jack_rt as J
    params = list(inspect.signature(EB.engine_process.py_func).parameters)
    arrays = [p for p in params[4:] if p not in ("body_scale", "bridge_scale")]
    assert arrays == list(J.ENGINE_ARRAYS)
    for name, dtype, ndim in J.ARRAYS:
        if name in J.ENGINE_ARRAYS:
            a = getattr(violin, name)
            assert a.dtype == dtype and a.ndim == ndim and a.flags.c_contiguous, name


# --- bad values at the main thread's edge (issue 12, point 8) ------------------------------
# The audio-thread side (events) is sanitised by the kernel: tests/test_fuzz.py.

@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, 12.5, -61.0, "loud", None])
def test_set_param_refuses_a_value_it_cannot_use_and_changes_nothing(violin, value):
    from undertone.engine.errors import ParameterError
    before = violin.params()
    with pytest.raises(ParameterError) as info:
        violin.set_param("output_gain_db", value)
    message = str(info.value)
    assert "\n" not in message and "output_gain_db" in message and "-60 .. 12 dB" in message
    assert violin.params() == before
    assert np.all(np.isfinite(violin.gparam))


def _rows(kind):
    """One note-on row as float64 C rows, or laid out as the kernels do not take it."""
    ev = EventBuffer(4)
    ev.note_on(0, 67, 0.8)
    rows = ev.data[:ev.count].copy()
    if kind == "fortran":
        return np.asfortranarray(np.vstack([rows, rows]))
    if kind == "float32":
        return rows.astype(np.float32)
    if kind == "read-only":
        rows.flags.writeable = False
        return rows
    if kind == "one-dimensional":
        return rows[0]
    return rows


@pytest.mark.parametrize("kind", ["fortran", "float32", "read-only", "one-dimensional"])
def test_event_rows_the_kernels_do_not_take_are_refused_before_they_run(violin, kind):
    """Another layout would compile another block on the audio thread, whose parts'
    table (kernels.part_table) holds the parts for C-ordered float64 rows."""
    from undertone.engine.errors import ParameterError
    violin.reset()
    out = np.zeros((128, 1), np.float32)
    with pytest.raises(ParameterError) as info:
        violin.process(out, _rows(kind))
    message = str(info.value)
    assert "\n" not in message and "C-ordered" in message and "float64" in message
    assert not np.any(out) and violin.sounding_voices() == 0
    violin.process(out, _rows("c"))             # the same note as rows it takes
    for _ in range(20):
        violin.process(out, None)
    assert violin.sounding_voices() == 1 and np.any(out)


def test_an_output_buffer_of_another_dtype_is_refused(violin):
    from undertone.engine.errors import ParameterError
    with pytest.raises(ParameterError, match="float32"):
        violin.process(np.zeros((128, 1), np.float64), None)


@pytest.mark.parametrize("key", [P.N_PARAMS, -1, 2.5, True, "loudness", None])
def test_an_unknown_parameter_is_refused_with_the_engines_error(violin, key):
    from undertone.engine.errors import ParameterError
    with pytest.raises(ParameterError, match="unknown parameter"):
        violin.set_param(key, 0.0)
    with pytest.raises(ParameterError, match="unknown parameter"):
        violin.param(key)


def test_set_param_accepts_an_id_and_the_range_ends(violin):
    violin.set_param(P.OUTPUT_GAIN, 12.0)
    assert violin.param("output_gain_db") == 12.0
    violin.set_param(np.int64(P.OUTPUT_GAIN), -60.0)
    assert violin.param(P.OUTPUT_GAIN) == -60.0
    violin.set_param("output_gain_db", violin.instrument.params.get("output_gain_db", 0.0))


def test_an_instrument_with_a_bad_parameter_value_is_refused():
    from dataclasses import replace
    from undertone.engine.errors import ParameterError
    inst = presets.load_instrument("violin")
    for value in (math.nan, math.inf, 99.0):
        with pytest.raises(ParameterError, match="output_gain_db"):
            Engine(replace(inst, params={**inst.params, "output_gain_db": value}))


@pytest.mark.parametrize("text", ["nan", "inf", "-inf", "40.0"])
def test_a_saved_state_with_a_bad_value_does_not_load(tmp_path, violin, text):
    from undertone.engine.errors import UndertoneError
    state = violin.save_state(name="bad")
    line = f"output_gain_db = {violin.param('output_gain_db')!r}"
    assert line in state
    path = tmp_path / "bad.toml"
    path.write_text(state.replace(line, f"output_gain_db = {text}"))
    with pytest.raises(UndertoneError, match="output_gain_db"):
        presets.load_instrument(str(path))


def test_the_kernel_gets_the_parameter_tables_ranges_and_defaults(violin):
    """One table: the arrays the kernel clamps and falls back with are built from it."""
    assert violin.pmin.tolist() == [p.min for p in P.PARAMS]
    assert violin.pmax.tolist() == [p.max for p in P.PARAMS]
    assert violin.efl[EB.F_DEFAULT:EB.F_DEFAULT + P.N_PARAMS].tolist() == P.all_defaults()
    assert violin.efl.shape == (EB.N_EFL,)
