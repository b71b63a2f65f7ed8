"""The block kernel against slow numpy references.

The friction solve is checked against the friction law itself (the returned
force must satisfy it), and the whole per-sample step against a plain numpy
transcription of the model in the string_modal docstring.
"""

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from engine import params as P
from engine import presets
from engine.kernels import string_modal as K
from engine.voice import BowedString

LAWS = {K.LAW_HYPERBOLIC: "hyperbolic", K.LAW_EXPONENTIAL: "exponential"}


def mu_of(law, x, mu_s, mu_d, v0):
    if law == K.LAW_HYPERBOLIC:
        return mu_d + (mu_s - mu_d) * v0 / (v0 + x)
    return mu_d + (mu_s - mu_d) * math.exp(-x / v0)


def slip_roots(law, w, a, mu_s, mu_d, v0):
    """Brute force: is there an x > 0 with x = w - a mu(x)? (Sign changes on a grid.)

    x = 0 is sticking (no relative velocity), not a slip solution.
    """
    xs = np.linspace(0.0, max(w, 1e-9), 2001)
    g = np.array([x - w + a * mu_of(law, x, mu_s, mu_d, v0) for x in xs])
    pos = g[1:]
    return bool(np.any(np.sign(g[:-1]) * np.sign(pos) < 0) or np.any(pos == 0))


@settings(max_examples=300, deadline=None)
# Forces: exactly 0 (bow lifted) or physical ones; a subnormal force (5e-324 N) made the
# law's own bound round below the kernel's result.
@given(law=st.sampled_from(sorted(LAWS)), dv=st.floats(-3, 3), admittance=st.floats(0.2, 2.0),
       force=st.one_of(st.just(0.0), st.floats(1e-9, 10.0)), mu_s=st.floats(0.3, 1.2),
       dmu=st.floats(0.05, 0.6), v0=st.floats(0.02, 0.5), slipping=st.integers(0, 1))
@example(law=0, dv=0.5, admittance=1.0, force=0.5, mu_s=1.0, dmu=0.6, v0=0.5, slipping=1)
def test_friction_force_satisfies_the_law(law, dv, admittance, force, mu_s, dmu, v0, slipping):
    mu_d = max(mu_s - dmu, 0.0)
    f, sticking, slip_next = K.friction_force(dv, admittance, force, mu_s, mu_d, v0, law,
                                              slipping)
    assert math.isfinite(f)
    rel = dv + admittance * f       # relative velocity after this sample's force
    if force == 0.0:
        assert f == 0.0 and sticking == 0
        return
    if sticking:
        assert abs(rel) < 1e-12
        assert abs(f) <= mu_s * force * (1 + 1e-12)
    else:
        assert math.copysign(1.0, rel) == math.copysign(1.0, dv) or abs(rel) < 1e-12
        expected = -math.copysign(1.0, dv) * mu_of(law, abs(rel), mu_s, mu_d, v0) * force
        assert f == pytest.approx(expected, rel=1e-7, abs=1e-9)
    can_stick = abs(dv) <= admittance * mu_s * force
    if not can_stick:
        assert not sticking
    elif slipping == 0:
        assert sticking, "from stick, a possible stick must be kept"
    # Hysteresis: while slipping, stay slipping exactly when a slip solution exists.
    if slipping == 1 and can_stick:
        exists = slip_roots(law, abs(dv), admittance * force, mu_s, mu_d, v0)
        # At |dv| = Y F mu_s the slip root is x = 0 up to rounding: slipping at zero
        # relative velocity is sticking, either answer is the same force (found by
        # hypothesis: dv 0.5, Y 1, F 0.5, mu_s 1, mu_d 0.4, v0 0.5).
        on_boundary = abs(abs(dv) - admittance * force * mu_s) <= 1e-12 * max(abs(dv), 1.0)
        assert (not sticking) == exists or on_boundary


def reference_render(voice, rows):
    """Plain numpy transcription of process_block (no body, no limiter)."""
    pre = voice.preset
    fr = pre.friction
    fs = voice.sample_rate_hz
    k = 1.0 / fs
    a, b, phi = voice.coef[K.C_A].copy(), voice.coef[K.C_B].copy(), voice.coef[K.C_PHI].copy()
    w = voice.coef[K.C_W].copy()
    y = voice.fst[K.F_Y]
    cgain = voice.fst[K.F_CGAIN]
    cur = np.zeros_like(a)
    prev = np.zeros_like(a)
    slipping = 0
    vel, bridge = [], []
    ctl = np.array(rows[0], dtype=float)
    for row in rows:
        ctl += voice.alpha * (np.asarray(row) - ctl)
        t = a * cur - b * prev
        vfree = np.dot(phi, t - prev) / (2 * k)
        force = ctl[P.BOW_FORCE] * ctl[P.BOW_CONTACT]
        f, _, slipping = K.friction_force(vfree - ctl[P.BOW_SPEED], y, force, fr.mu_s, fr.mu_d,
                                          fr.v0_mps, fr.law_index, slipping)
        new = t + cgain * f * phi
        prev, cur = cur, new
        vel.append(vfree + y * f)
        bridge.append(np.dot(w, new))
    return np.array(vel), np.array(bridge)


def test_block_kernel_matches_numpy_reference():
    pre = presets.load("violin-g")
    v = BowedString(pre)
    v.activate(48000.0, 4096)
    row = np.array(P.defaults())
    row[P.BOW_FORCE], row[P.BOW_SPEED], row[P.BOW_BETA] = 0.8, 0.12, 0.11
    v.set_controls(row)
    v.reset()
    n = 3000
    rows = np.tile(row, (n, 1))
    rows[1500:, P.BOW_FORCE] = 1.4        # a step, smoothed by the control smoother
    v.targets[:n] = rows
    v.process(n)
    ref_v, ref_bridge = reference_render(v, rows)
    assert np.max(np.abs(v.probe_v[:n] - ref_v)) < 1e-9 * max(1.0, np.max(np.abs(ref_v)))
    # The kernel writes the bridge force in full-scale units (gain 0 dB, below the knee).
    kernel_bridge_n = v.out_bridge[:n] * 2.0
    assert np.max(np.abs(ref_bridge)) * 0.5 < K.LIMIT_KNEE
    assert np.max(np.abs(kernel_bridge_n - ref_bridge)) < 1e-9 * np.max(np.abs(ref_bridge))
    assert np.count_nonzero(v.probe_stick[:n]) > n // 4     # it really was bowing


def test_modal_frequencies_and_admittance():
    pre = presets.load("paper-steel-g")
    v = BowedString(pre)
    v.activate(48000.0, 16)
    s = pre.string
    m = np.arange(1, v.mode_count + 1)
    expected = m * s.f0_hz * np.sqrt(1 + s.inharmonicity * m ** 2)
    assert np.allclose(v.coef[K.C_F, : v.mode_count], expected, rtol=1e-12)
    assert expected[-1] < 0.45 * 48000 <= s.partial_hz(v.mode_count + 1)
    # The bow sees the ideal string's admittance 1/(2 Z0).
    assert v.admittance_s_kg == pytest.approx(1.0 / (2.0 * s.impedance_kg_s), rel=1e-12)
