"""The engine's strings-in-lanes kernel against the single-string kernel.

``string_lanes`` (the engine, a vector's width of strings per chunk, the friction kick fused
into the next sample's modal pass) must compute what ``string_modal`` (the
offline render, one string) computes: the same bow-point velocity sample for
sample, the same stick/slip sequence and the same output, through note starts,
stick/slip events placed between samples, control ticks that change the
coefficients (bow position, pitch bend) and voices in more than one chunk.

The two kernels sum the modes in different orders (LLVM vectorises the single
string's loop; the lanes pass keeps four accumulators per lane), so they agree
to rounding, and a bowed string amplifies rounding (PHYSICS.md 6: waveforms
from different arithmetic part after about 50 ms, most in the attack). So the
samples are compared over the first EXACT_S, through every change above, and
the rest of the run by what a listener gets: each string's level and stick
fraction, and the mix.
"""

import dataclasses

import numpy as np
import pytest

from undertone.engine.model import presets
from undertone.engine.runtime.engine import Engine
from undertone.engine.runtime.events import EventBuffer
from undertone.engine.kernels import engine_block as EB
from undertone.engine.kernels import string_lanes as SL
from undertone.engine.kernels import string_modal as S
from undertone.engine.model.params import param
from undertone.engine.runtime.voice import BowedString

FS = 48000.0
BLOCK = 64
VOICES = SL.LANES + 3       # more than one chunk (the target's width), the last part full
KEYS = (55, 62, 59, 67, 57, 64, 60, 71, 56, 66, 58, 63, 61, 69, 65, 68, 70, 54, 72)[:VOICES]
EXACT_S = 0.1            # samples must agree to 1e-9 this long


def _engine():
    inst = dataclasses.replace(presets.load_instrument("violin-g"), mode="poly", voices=VOICES)
    eng = Engine(inst)
    eng.activate(FS, BLOCK, 1)
    return eng


def _block_events(b):
    """Notes start in block 0; later, all bows move (beta) and the pitch bends."""
    ev = EventBuffer()
    if b == 0:
        for key in KEYS:
            ev.note_on(0, key, 0.7)
    elif b == 20:
        ev.param(0, param("bow_beta").id, 0.13)
    elif b == 40:
        ev.param(0, param("pitch_bend_semitones").id, 0.5)
    return ev


def _set_law(phys, law):
    phys[S.P_LAW] = law


@pytest.fixture(scope="module", params=["hyperbolic", "mixed laws", "limiter", "ear"])
def paired_runs(request):
    """Both kernels through the same 0.32 s. "mixed laws": every other string on the
    exponential friction law, which the lanes kernel solves apart from the 8-wide
    hyperbolic bow pass. "limiter": +12 dB output gain, so strings go past the soft
    limiter's knee, which the lanes kernel leaves to scalar code. "ear": every string
    corrects its own intonation (string_modal.ear_update), which retunes it."""
    mixed = request.param == "mixed laws"
    ear = request.param == "ear"
    eng = _engine()
    if ear:
        eng.phys[:, S.P_EAR] = 1.0
    if request.param == "limiter":
        eng.set_param("output_gain_db", 12.0)
    if mixed:
        for v in range(1, VOICES, 2):
            _set_law(eng.phys[v], S.LAW_EXPONENTIAL)
    string = presets.load_instrument("violin-g").voice_strings()[0]
    singles = []
    out = np.zeros((BLOCK, 1), dtype=np.float32)
    n_blocks = 240                                  # 0.32 s
    vel = np.zeros((2, VOICES, n_blocks * BLOCK))
    stick = np.zeros((2, VOICES, n_blocks * BLOCK), dtype=np.uint8)
    mix = np.zeros((2, 2, n_blocks * BLOCK))         # [lanes, single][body, bridge][sample]
    peak = np.zeros(VOICES)                          # each string's largest |output|
    gain0 = eng.fst[:VOICES, S.F_GAIN].copy()        # the engine's gain glides from here
    for b in range(n_blocks):
        eng.process(out, _block_events(b))
        peak = np.maximum(peak, eng.vflt[:VOICES, EB.VF_PEAK])
        sl = slice(b * BLOCK, (b + 1) * BLOCK)
        if b == 0:
            for v in range(VOICES):
                s = BowedString(string)
                s.activate(FS, BLOCK)
                if mixed and v % 2 == 1:
                    _set_law(s.phys, S.LAW_EXPONENTIAL)
                s.phys[S.P_EAR] = eng.phys[v, S.P_EAR]
                start = eng.tgt[v].copy()
                start[EB.P_CONTACT] = 0.0           # a note starts with the bow landing
                s.set_controls(start)
                s.fst[S.F_GAIN] = gain0[v]
                singles.append(s)
        total = np.zeros((2, BLOCK))
        for v, s in enumerate(singles):
            s.targets[:BLOCK] = eng.tgt[v]
            s.process(BLOCK)
            vel[0, v, sl] = eng.probe_v[v, :BLOCK]
            vel[1, v, sl] = s.probe_v[:BLOCK]
            stick[0, v, sl] = eng.probe_stick[v, :BLOCK]
            stick[1, v, sl] = s.probe_stick[:BLOCK]
            total[0] += s.out_body[:BLOCK]
            total[1] += s.out_bridge[:BLOCK]
        mix[0, 0, sl] = eng.mix_body[:BLOCK]
        mix[0, 1, sl] = eng.mix_bridge[:BLOCK]
        mix[1, :, sl] = total
    return eng, vel, stick, mix, peak


def test_every_string_sounds_and_moves(paired_runs):
    eng, vel, stick, _, _ = paired_runs
    assert eng.sounding_voices() == VOICES
    late = vel[0, :, -4800:]
    assert np.all(np.sqrt(np.mean(late ** 2, axis=1)) > 0.05)     # m/s: every string bowed
    assert np.all(stick[0, :, -4800:].mean(axis=1) > 0.3)          # and mostly sticking


EXACT = int(EXACT_S * FS)


def test_bow_point_velocity_matches_the_single_string_kernel(paired_runs):
    _, vel, _, _, _ = paired_runs
    err = np.max(np.abs(vel[0, :, :EXACT] - vel[1, :, :EXACT]), axis=1)
    assert np.all(err < 1e-9), err                                  # m/s
    # Afterwards the same motion: level within 2 %.
    late = np.sqrt(np.mean(vel[:, :, EXACT:] ** 2, axis=2))
    assert np.all(np.abs(late[0] / late[1] - 1.0) < 0.02), late


def test_stick_slip_sequence_is_identical(paired_runs):
    _, _, stick, _, _ = paired_runs
    assert np.array_equal(stick[0, :, :EXACT], stick[1, :, :EXACT])
    frac = stick[:, :, EXACT:].mean(axis=2)
    assert np.all(np.abs(frac[0] - frac[1]) < 0.02), frac


def test_the_ear_moved_the_fingers_in_both_kernels(paired_runs):
    eng, _, _, _, _ = paired_runs
    if eng.phys[0, S.P_EAR] == 0.0:
        assert np.all(eng.fst[:VOICES, S.F_EAR] == 0.0)
        return
    assert np.count_nonzero(eng.fst[:VOICES, S.F_EAR]) >= VOICES // 2


def test_mixed_output_matches_the_sum_of_single_strings(paired_runs):
    eng, _, _, mix, peak = paired_runs
    assert np.all(np.max(np.abs(mix[0]), axis=1) > 0.05)          # body and bridge outputs
    if eng.params()["output_gain_db"] > 0:
        assert np.sum(peak > S.LIMIT_KNEE) >= 3        # strings past the limiter's knee
    assert np.max(np.abs(mix[0, :, :EXACT] - mix[1, :, :EXACT])) < 1e-9
    late = np.sqrt(np.mean(mix[:, :, EXACT:] ** 2, axis=2))
    assert np.all(np.abs(late[0] / late[1] - 1.0) < 0.02), late


def test_lane_state_is_cache_line_aligned():
    eng = _engine()
    assert eng.lanes.ctypes.data % 64 == 0 and eng.lane_f.ctypes.data % 64 == 0
    assert eng.lanes.shape == (SL.chunk_count(VOICES, SL.LANES),
                               SL.padded_modes(eng.coef.shape[2]) * SL.mode_stride(SL.LANES))


def test_a_broken_string_is_silenced_not_output():
    """A non-finite state in one lane (forced here) resets that string; the block's
    output stays finite and the other strings play on."""
    from undertone.engine.kernels import string_modal as S
    eng = _engine()
    out = np.zeros((BLOCK, 1), dtype=np.float32)
    for b in range(40):
        eng.process(out, _block_events(b))
    before = eng.probe_v[:VOICES, :BLOCK].copy()
    c, lane = divmod(3, SL.LANES)                            # voice 3's first mode, both rows
    eng.lanes[c, SL.R_STATE0 * SL.LANES + lane] = np.nan
    eng.lanes[c, SL.R_STATE1 * SL.LANES + lane] = np.nan
    eng.process(out, None)
    assert np.all(np.isfinite(out)) and np.all(np.isfinite(eng.mix_body[:BLOCK]))
    assert eng.ist[3, S.I_RESETS] == 1 and eng.ist[:VOICES, S.I_RESETS].sum() == 1
    for b in range(40):
        eng.process(out, None)
    assert np.all(np.isfinite(out))
    late = eng.probe_v[:VOICES, :BLOCK]
    others = [v for v in range(VOICES) if v != 3]
    assert np.all(np.sqrt(np.mean(late[others] ** 2, axis=1)) > 0.05)   # still bowed
    assert np.all(np.isfinite(before))
