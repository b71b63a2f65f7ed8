"""Helmholtz motion on the violin G string, open and stopped, across two octaves."""

import math

import numpy as np

import pytest

from engine import presets
from engine.bow import schelleng_fmax_n

# Open G3, then D4, G4, D5, G5 stopped on the same string.
STOPS = (0, 7, 12, 19, 24)
SPEED = 0.15
BETA_EFF = 0.1


@pytest.mark.parametrize("pitch", STOPS)
def test_one_slip_per_period_and_in_tune(render_bowed, pitch):
    pre = presets.load("violin-g")
    s = pre.string
    # The bow stays BETA_EFF of the *stopped* length from the bridge, as a player's does.
    bow_beta = BETA_EFF * 2.0 ** (-pitch / 12.0)
    fmax = schelleng_fmax_n(s.impedance_kg_s, SPEED, BETA_EFF, pre.friction)
    force = 0.2 * fmax   # a normal bowing point, well inside Schelleng's range
    res, regime, audio, _ = render_bowed("violin-g", force_n=force, speed_mps=SPEED,
                                         beta=bow_beta, pitch=pitch)
    assert abs(res.beta_effective - BETA_EFF) < 1e-9
    nominal = s.f0_hz * 2.0 ** (pitch / 12.0)
    assert res.nominal_f0_hz == pytest.approx(nominal, rel=1e-12)
    assert regime.label == "Helmholtz", regime
    assert regime.slips_per_period == pytest.approx(1.0, abs=0.01)
    cents = 1200.0 * math.log2(audio["pitch_hz"] / nominal)
    assert abs(cents) <= 5.0, f"{audio['pitch_hz']:.3f} Hz is {cents:+.2f} cents off {nominal:.3f}"
    assert audio["subharmonic_level_db"] < -40.0


def test_stopping_moves_the_effective_bow_position(render_bowed):
    # Same bow distance from the bridge, an octave higher: beta doubles.
    res_open, *_ = render_bowed("violin-g", force_n=0.5, speed_mps=SPEED, beta=0.1, pitch=0)
    res_oct, *_ = render_bowed("violin-g", force_n=0.5, speed_mps=SPEED, beta=0.1, pitch=12)
    assert res_open.beta_effective == pytest.approx(0.1)
    assert res_oct.beta_effective == pytest.approx(0.2)


def test_the_exponential_friction_law_also_bows_in_tune():
    import dataclasses

    from engine import render as R
    from engine.bow import FrictionSpec
    from engine import analysis as A

    pre = presets.load("violin-g")
    f = pre.friction
    exp_pre = dataclasses.replace(pre, friction=FrictionSpec("exponential", f.mu_s, f.mu_d,
                                                             f.v0_mps))
    controls = R.constant_controls(exp_pre, force_n=0.4, speed_mps=SPEED, beta=BETA_EFF)
    res = R.render(exp_pre, controls, 2.5, keep_probe=True)
    a = 48000
    regime = A.classify(res.bow_velocity_mps[a:], res.stick[a:], 48000.0, pre.string.f0_hz,
                        settle_s=0.0)
    assert regime.label == "Helmholtz", regime
    cents = 1200.0 * math.log2(A.pitch_hz(res.body[a:], 48000.0) / pre.string.f0_hz)
    assert abs(cents) <= 5.0
    # and it is a different law: the same bowing with the hyperbolic law differs
    hyp = R.render(pre, R.constant_controls(pre, force_n=0.4, speed_mps=SPEED, beta=BETA_EFF),
                   0.1)
    assert not np.array_equal(hyp.body, res.body[: hyp.body.size])
