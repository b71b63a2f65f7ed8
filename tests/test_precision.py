"""float32 modal lanes keep what the modal design promises (issue 14, point 2).

The float32 engine runs its modes in the difference form (``lanes_simd``): the
two-step recursion would resolve only 2.4 cents per ulp at 50 Hz / 48 kHz in
float32 and 38 cents at 192 kHz. Checked here:

* every partial from 30 Hz to 0.9 Nyquist, at 44.1 to 192 kHz, rings at the
  float64 engine's frequency within 0.1 cent and decays with its T60 within 1 %
  (the engine's own coefficient loader and modal pass, a free decay after one
  kick, the pole fitted to the output);
* the same regimes and pitches as the float64 engine for the notes of
  tests/lane_width_run.py (Helmholtz violin strings, the ALF-2 preset, a poly
  chord) at 48 and 192 kHz;
* block-size invariance: tests/test_block_invariance.py runs both precisions.
"""

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from undertone.engine.kernels import string_lanes as SL
from undertone.engine.kernels import string_modal as S
from undertone.engine.studies import analysis as A

sys.path.insert(0, str(Path(__file__).parent))
import lane_width_run as W  # noqa: E402

RATES = (44100.0, 48000.0, 96000.0, 192000.0)
PARTIALS = 16
LOWEST_HZ = 30.0
T60_LOW_S, T60_HIGH_S = 6.0, 0.005     # a low partial rings long, the top one briefly
RECORD_S = 1.0


def _design(fs):
    """(frequency Hz, T60 s) of each test partial: log-spaced 30 Hz .. 0.9 Nyquist,
    the T60 falling log-linearly with frequency."""
    f = np.geomspace(LOWEST_HZ, 0.45 * fs, PARTIALS)
    t60 = T60_LOW_S * (T60_HIGH_S / T60_LOW_S) ** (np.log(f / f[0]) / np.log(f[-1] / f[0]))
    return f, t60


@njit
def _free_decay(lanes, lane_f, n, out):
    """One kick, then ``n`` samples of the modal pass; out[c * L + l, i] = sum w q+."""
    width = SL.lanes_of(lanes)
    for c in range(lanes.shape[0]):
        x_off = c * lanes.shape[1]
        f_off = c * lane_f.shape[1]
        par = 0
        for lane in range(width):
            lane_f[c, SL.LF_KICK * width + lane] = 1.0
        for i in range(n):
            SL.modal_pass(1, lanes, x_off, par, lane_f, f_off + SL.LF_KICK * width,
                          f_off + SL.LF_VF * width)
            par = 1 - par
            for lane in range(width):
                lane_f[c, SL.LF_KICK * width + lane] = 0.0
                out[c * width + lane, i] = lane_f[c, SL.LF_BR * width + lane]


def _ring(precision, fs):
    """The test partials through the engine's loader and pass: their outputs."""
    dtype = np.dtype(precision)
    width = SL.width_of(dtype)
    f, t60 = _design(fs)
    chunks = SL.chunk_count(PARTIALS, width)
    lanes = SL.aligned_zeros((chunks, SL.padded_modes(1) * SL.mode_stride(width)), dtype=dtype)
    lane_f = SL.aligned_zeros((chunks, SL.lane_f_size(width)))
    for p in range(PARTIALS):
        coef = np.zeros((S.N_COEF, 1))
        decay = math.exp(-math.log(1000.0) / (t60[p] * fs))
        coef[S.C_A, 0] = 2.0 * decay * math.cos(2.0 * math.pi * f[p] / fs)
        coef[S.C_B, 0] = decay * decay
        coef[S.C_PHI, 0] = 1.0
        coef[S.C_W, 0] = 1.0
        SL.load_coefficients(p // width, p % width, 1, coef, lanes)
    out = np.zeros((chunks * width, int(RECORD_S * fs)))
    _free_decay(lanes, lane_f, out.shape[1], out)
    return out[:PARTIALS]


def _pole(x, fs, t60_s):
    """Frequency (Hz) and T60 (s) of a damped sinusoid: the two-step recursion fitted
    by least squares over its first 1.5 T60 (where it is well above rounding)."""
    n = max(64, min(x.size, int(1.5 * t60_s * fs)))
    x = x[:n]
    m = np.stack([x[1:-1], -x[:-2]], axis=1)
    a, b = np.linalg.lstsq(m, x[2:], rcond=None)[0]
    r = math.sqrt(b)
    return math.acos(a / (2.0 * r)) * fs / (2.0 * math.pi), math.log(1000.0) / (-math.log(r) * fs)


@pytest.mark.parametrize("fs", RATES)
def test_float32_partials_ring_at_the_float64_pitch_and_decay(fs):
    f, t60 = _design(fs)
    ref, single = _ring("float64", fs), _ring("float32", fs)
    assert single.dtype == np.float64 and np.all(np.isfinite(single))
    for p in range(PARTIALS):
        f64, t64 = _pole(ref[p], fs, t60[p])
        f32, t32 = _pole(single[p], fs, t60[p])
        # the float64 engine is the design (so this compares against the right thing)
        assert abs(1200 * math.log2(f64 / f[p])) < 1e-3 and abs(t64 / t60[p] - 1) < 1e-4
        cents = 1200 * math.log2(f32 / f64)
        assert abs(cents) < 0.1, (fs, f[p], cents)
        assert abs(t32 / t64 - 1.0) < 0.01, (fs, f[p], t32, t64)


def test_float32_chunks_are_twice_as_wide():
    assert SL.width_of(np.float32) == 2 * SL.width_of(np.float64) == 2 * SL.LANES
    with pytest.raises(ValueError, match="float64 or float32"):
        SL.width_of(np.float16)


@pytest.fixture(scope="module", params=[48000.0, 192000.0])
def both(request):
    fs = request.param
    return fs, {prec: {name: W.play(name, keys, prec, fs) for name, keys in W.CASES}
                for prec in ("float64", "float32")}


@pytest.mark.parametrize("case, keys", W.CASES)
def test_float32_engine_keeps_the_regimes_and_pitches(both, case, keys):
    fs, runs = both
    labels = []
    for i, key in enumerate(keys):
        f0 = 440.0 * 2.0 ** ((key - 69) / 12)
        found = [A.classify(runs[p][case]["vel"][i], runs[p][case]["stick"][i], fs, f0)
                 for p in ("float64", "float32")]
        assert found[0].label == found[1].label, (fs, key, found)
        cents = 1200 * np.log2(found[0].period_s / found[1].period_s)
        assert abs(cents) < 0.1, (fs, key, cents)
        labels.append(found[0].label)
    assert runs["float32"][case]["lanes"] == 2 * runs["float64"][case]["lanes"]
    if case == "kimura-octave":
        assert labels == ["ALF-2"]
    if case == "violin":
        assert labels == ["Helmholtz"] * 4


def test_a_float32_preset_and_a_bad_precision():
    from undertone.engine.errors import ParameterError
    from undertone.engine.model import presets
    from undertone.engine.runtime.engine import Engine
    import dataclasses

    inst = dataclasses.replace(presets.load_instrument("violin"), precision="float32")
    assert Engine(inst).precision == "float32"
    assert Engine(inst, "float64").lane_width == SL.LANES
    with pytest.raises(ParameterError, match="precision 'half' is not allowed"):
        Engine(inst, "half")


def test_precision_is_a_preset_field(tmp_path):
    """``[instrument] precision`` is read, written back and checked like the other
    choices; a wrong value names what is allowed."""
    import dataclasses
    from undertone.engine.errors import PresetError
    from undertone.engine.model import presets
    from undertone.engine.model.preset_writer import dump_instrument

    inst = dataclasses.replace(presets.load_instrument("violin"), precision="float32")
    path = tmp_path / "v32.toml"
    path.write_text(dump_instrument(inst))
    assert presets.load_instrument(str(path)).precision == "float32"
    assert presets.load_instrument("violin").precision == "float64"
    path.write_text(path.read_text().replace('precision = "float32"', 'precision = "float16"'))
    with pytest.raises(PresetError, match="instrument.precision = 'float16'; allowed: "
                                          "float64, float32"):
        presets.load_instrument(str(path))


class _HeldWithoutForce:
    """violin-e (fixed bowing: the raw SI controls, so a bow force of 0 N takes the bow's
    grip off) bowed for 0.2 s, then held with the force at 0: the string decays for ever
    (no release, so the idle check never silences it) while the force's one-pole
    smoother only approaches 0 N."""

    def __init__(self, precision):
        import dataclasses
        from undertone.engine.model import params as P
        from undertone.engine.model import presets
        from undertone.engine.runtime.engine import Engine
        from undertone.engine.runtime.events import EventBuffer

        inst = dataclasses.replace(presets.load_instrument("violin-e"), precision=precision)
        self.eng = eng = Engine(inst)
        eng.activate(48000.0, 256, 1)
        self.out = np.zeros((256, 1), dtype=np.float32)
        ev = EventBuffer()
        ev.note_on(0, 76, 0.8)
        eng.process(self.out, ev)
        for _ in range(40):
            eng.process(self.out, None)
        assert np.max(np.abs(eng.lanes)) > 1e-9                  # it was really bowed
        ev.clear()
        ev.param(0, P.BOW_FORCE, 0.0)
        eng.process(self.out, ev)
        self.states = np.zeros(eng.lanes.shape, dtype=bool)
        for j in range(eng.lanes.shape[1] // SL.mode_stride(eng.lane_width)):
            base = j * SL.mode_stride(eng.lane_width)
            self.states[:, base:base + 2 * eng.lane_width] = True   # the state rows of mode j
        self.tiny = np.finfo(eng.lanes.dtype).tiny

    def no_subnormals(self, blocks):
        for b in range(blocks):
            self.eng.process(self.out, None)
            x = np.abs(self.eng.lanes[self.states])
            assert not np.any((x > 0) & (x < self.tiny)), \
                f"{self.eng.precision} subnormal modal states after {b + 1} blocks"


def test_float32_lanes_decay_to_exact_zero_not_subnormals():
    """The float32 modes of a string held with no bow force are flushed at
    DENORMAL_FLOOR32, never crawl through float32 subnormals (below 1.2e-38: ~85x
    slower), and reach 0."""
    held = _HeldWithoutForce("float32")
    eng, states = held.eng, held.states
    # 0.5 s: the force's smoother fades through 1e-30 N and below (a fast mode, long
    # decayed, is still driven by it) ...
    held.no_subnormals(100)
    # ... then the decay is skipped to just above the flush floor (3e-30 at most)
    eng.lanes[states] *= np.float32(3e-30 / np.max(np.abs(eng.lanes[states])))
    held.no_subnormals(400)
    left = eng.lanes[states][eng.lanes[states] != 0]
    assert eng.sounding_voices() == 1 and left.size == 0, (left.size, np.abs(left).max())


def test_float64_lanes_held_without_bow_force_stay_clear_of_subnormals():
    """The same held string in float64 lanes, for 4 s (1e-200 is float64's flush floor;
    its subnormals start below 2.2e-308)."""
    _HeldWithoutForce("float64").no_subnormals(750)
