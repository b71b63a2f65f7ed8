"""Every legal control setting, any sample rate, abrupt jumps: finite and bounded.

Hypothesis draws control values over each parameter's whole legal range (from
the parameter table) and jumps between them at arbitrary samples. The engine
must keep every sample finite, its outputs within full scale, and must never
need its safety reset (which would mean the physics itself blew up).
"""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from engine import params as P
from engine import presets
from engine.voice import BowedString

RATES = (44100.0, 48000.0, 96000.0)
PRESETS = ("violin-g", "violin-e", "cello-c", "paper-steel-g")
BLOCK = 256
_voices = {}


def voice(name, rate):
    key = (name, rate)
    if key not in _voices:
        v = BowedString(presets.load(name))
        v.activate(rate, BLOCK)
        _voices[key] = v
    return _voices[key]


def control_rows():
    return st.tuples(*[st.floats(p.min, p.max, allow_nan=False) for p in P.CONTROLS])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(PRESETS), rate=st.sampled_from(RATES),
       rows=st.lists(control_rows(), min_size=2, max_size=5),
       jump_every=st.integers(1, 4000))
def test_any_legal_controls_stay_finite_and_bounded(name, rate, rows, jump_every):
    v = voice(name, rate)
    v.set_controls(rows[0])
    v.reset()
    resets_before = v.safety_resets
    n_total = int(0.15 * rate)
    peak_v = 0.0
    done = 0
    while done < n_total:
        n = min(BLOCK, n_total - done)
        idx = ((done + np.arange(n)) // jump_every) % len(rows)
        v.targets[:n] = np.asarray(rows)[idx]
        v.process(n)
        for out in (v.out_body[:n], v.out_bridge[:n], v.probe_v[:n]):
            assert np.all(np.isfinite(out))
        assert np.max(np.abs(v.out_body[:n])) <= 1.0
        assert np.max(np.abs(v.out_bridge[:n])) <= 1.0
        peak_v = max(peak_v, float(np.max(np.abs(v.probe_v[:n]))))
        done += n
    assert v.safety_resets == resets_before
    # The bow-point velocity of a real string stays within a few times the bow speed
    # over beta; 50 m/s is far beyond anything physical at these controls.
    assert peak_v < 50.0
    assert np.isfinite(v.energy_j())


def test_silent_string_reaches_exact_zero_not_subnormals():
    # A decaying string must not crawl through subnormal numbers (85x slower).
    v = voice("violin-e", 48000.0)
    row = np.array(P.defaults())
    row[P.BOW_CONTACT] = 0.0
    v.set_controls(row)
    v.reset()
    v.pluck(0.2, 1e-3)
    v.targets[:] = row
    tiny = np.finfo(np.float64).tiny
    # Shrink the state to just above the flush floor and let it decay a little.
    v.q[:, :] *= 1e-196
    for _ in range(2000):
        v.process(BLOCK)
    q = np.abs(v.q)
    assert not np.any((q > 0) & (q < tiny)), "subnormal modal amplitudes"
