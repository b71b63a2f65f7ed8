"""Every legal control setting, any sample rate, abrupt jumps: finite, and no energy from nowhere.

Hypothesis draws control values over each parameter's whole legal range (from
the parameter table) and jumps between them at arbitrary samples. The engine
must keep every sample finite and must never need its safety reset (which would
mean the physics itself blew up).

The outputs pass a tanh soft limiter, so bounding them bounds nothing. What is
bounded instead is the energy stored in the string (BowedString.energy_j, the
modal recursion's invariant) against the work the bow can have done on it. The
friction force never exceeds mu_s times the normal force, so over any stretch
the bow's work is at most

    W_max = sum over samples of mu_s * F_n * |v| * dt,

F_n the normal force the kernel applies (bow_force_n times bow_contact, each
through its one-pole smoother: a force target that drops is still pressing
until the smoother follows) and v the string's velocity at the bow (the probe).
The body filter is outside the string (the bridge force drives it; it does not
act back), so only the string is bounded; the outputs are checked to be finite.

* Bowed from rest, the string never holds more than the W_max of everything
  since the start. Not per block: while the bow grips the string (above all a
  stationary bow near the bridge) the modal string and the bow's ideal contact
  (v = v_h + F / 2 Z0, the McIntyre-Woodhouse split) trade energy back and forth:
  a block can gain a few per cent of the stored energy while the probe's
  velocity is below 1e-5 m/s (measured: violin-e, a stationary bow at beta 0.013
  pressing 5.7 N: +7 % in one 256-sample block, then down again). Over the whole
  record the bound holds.
* With the bow lifted (contact 0: no force at all) every block must lose energy
  at least as fast as the string's slowest partial decays (its loss rate
  sigma(f_1) from the preset's two T60s): E_end <= exp(-2 sigma(f_1) t) E_start.
  That is the tight form, which a string gaining energy by itself (a negative
  loss, a recursion that is not damped as the preset says) fails in its first
  block.

The finger is held in both (the pitch is drawn over its whole range once per
example): stopping the string elsewhere does work on it that is not the bow's
(a shorter string with the same modal amplitudes holds more energy).
"""

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from undertone.engine.kernels import modal_layout as K
from undertone.engine.model import params as P
from undertone.engine.model import presets
from undertone.engine.runtime.voice import BowedString

RATES = (44100.0, 48000.0, 96000.0)
PRESETS = ("violin-g", "violin-e", "cello-c", "paper-steel-g")
BLOCK = 256
SECONDS = 0.15
# Rounding of the energy's sum over modes: far below any physical energy change.
ENERGY_ROUNDING = 1e-12
PLUCK_BETA = 0.2
PLUCK_AMPLITUDE_M = 1e-3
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


def pitch_values():
    return st.floats(P.CONTROLS[P.PITCH].min, P.CONTROLS[P.PITCH].max, allow_nan=False)


def block_targets(rows, done, n, jump_every):
    idx = ((done + np.arange(n)) // jump_every) % len(rows)
    return np.asarray(rows)[idx]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(PRESETS), rate=st.sampled_from(RATES),
       rows=st.lists(control_rows(), min_size=2, max_size=5),
       jump_every=st.integers(1, 4000))
def test_any_legal_controls_stay_finite_and_bounded(name, rate, rows, jump_every):
    v = voice(name, rate)
    v.set_controls(rows[0])
    v.reset()
    resets_before = v.safety_resets
    n_total = int(SECONDS * rate)
    peak_v = 0.0
    done = 0
    while done < n_total:
        n = min(BLOCK, n_total - done)
        v.targets[:n] = block_targets(rows, done, n, jump_every)
        v.process(n)
        for out in (v.out_body[:n], v.out_bridge[:n], v.probe_v[:n]):
            assert np.all(np.isfinite(out))
        peak_v = max(peak_v, float(np.max(np.abs(v.probe_v[:n]))))
        done += n
    assert v.safety_resets == resets_before
    # The bow-point velocity of a real string stays within a few times the bow speed
    # over beta; 50 m/s is far beyond anything physical at these controls.
    assert peak_v < 50.0
    assert np.isfinite(v.energy_j())


def applied_normal_force(v, targets, rate):
    """The normal force (N) the kernel applies at each of ``targets``' samples.

    The kernel moves each control toward its target with a one-pole smoother
    (time constants from the parameter table) and presses with
    force * clamp(contact, 0, 1): the same recursion, from the voice's smoothed
    controls at the start of the block. Returns it with the force and contact
    it ends on (to be compared with the kernel's)."""
    def coefficient(p):
        return 1.0 if p.smoothing_ms <= 0.0 else 1.0 - math.exp(-1000.0 / (p.smoothing_ms * rate))

    af = coefficient(P.CONTROLS[P.BOW_FORCE])
    ac = coefficient(P.CONTROLS[P.BOW_CONTACT])
    force, contact = float(v.ctl[P.BOW_FORCE]), float(v.ctl[P.BOW_CONTACT])
    out = np.empty(len(targets))
    for i, (f_target, c_target) in enumerate(zip(targets[:, P.BOW_FORCE].tolist(),
                                                 targets[:, P.BOW_CONTACT].tolist())):
        # the kernel's smoother: one pole, or the target once within CTL_SNAP of it
        d = f_target - force
        force = f_target if abs(d) < K.CTL_SNAP else force + af * d
        d = c_target - contact
        contact = c_target if abs(d) < K.CTL_SNAP else contact + ac * d
        out[i] = force * min(max(contact, 0.0), 1.0)
    return out, force, contact


def bowed_energy_record(v, rows, jump_every, rate):
    """From rest, bowed as ``rows`` say: per block the string's energy (J) and the
    bow's largest possible work since the start (J)."""
    v.set_controls(rows[0])
    v.reset()
    resets_before = v.safety_resets
    mu_s = v.preset.friction.mu_s
    n_total = int(SECONDS * rate)
    energy, work = [], []
    work_max = v.energy_j()              # 0: a string at rest holds nothing
    assert work_max == 0.0
    done = 0
    while done < n_total:
        n = min(BLOCK, n_total - done)
        v.targets[:n] = block_targets(rows, done, n, jump_every)
        force, f_end, c_end = applied_normal_force(v, v.targets[:n], rate)
        v.process(n)
        assert math.isclose(f_end, v.ctl[P.BOW_FORCE], rel_tol=1e-12, abs_tol=1e-300)
        assert math.isclose(c_end, v.ctl[P.BOW_CONTACT], rel_tol=1e-12, abs_tol=1e-300)
        for out in (v.out_body[:n], v.out_bridge[:n], v.probe_v[:n]):
            assert np.all(np.isfinite(out))
        work_max += float(np.sum(mu_s * force * np.abs(v.probe_v[:n]))) / rate
        energy.append(v.energy_j())
        work.append(work_max)
        done += n
    assert v.safety_resets == resets_before
    return np.array(energy), np.array(work)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(PRESETS), rate=st.sampled_from(RATES), pitch=pitch_values(),
       rows=st.lists(control_rows(), min_size=2, max_size=5),
       jump_every=st.integers(1, 4000))
def test_string_holds_no_more_energy_than_the_bow_can_have_given_it(name, rate, pitch, rows,
                                                                    jump_every):
    rows = np.array(rows)
    rows[:, P.PITCH] = pitch
    energy, work = bowed_energy_record(voice(name, rate), rows, jump_every, rate)
    over = np.flatnonzero(energy > work * (1.0 + ENERGY_ROUNDING))
    assert over.size == 0, (f"block {over[0]}: the string holds {energy[over[0]]:.6g} J, the "
                            f"bow can have given it at most {work[over[0]]:.6g} J")


def lifted_energy_record(v, rows, jump_every, rate):
    """Plucked, then the bow lifted (contact exactly 0) while every other control
    jumps as ``rows`` say: per block (energy at its start, at its end, seconds)."""
    rows = np.array(rows)
    rows[:, P.BOW_CONTACT] = 0.0
    v.set_controls(rows[0])
    v.reset()
    resets_before = v.safety_resets
    v.pluck(PLUCK_BETA, PLUCK_AMPLITUDE_M)
    n_total = int(SECONDS * rate)
    record = []
    done = 0
    while done < n_total:
        n = min(BLOCK, n_total - done)
        v.targets[:n] = block_targets(rows, done, n, jump_every)
        start = v.energy_j()
        v.process(n)
        for out in (v.out_body[:n], v.out_bridge[:n], v.probe_v[:n]):
            assert np.all(np.isfinite(out))
        record.append((start, v.energy_j(), n / rate))
        done += n
    assert v.safety_resets == resets_before
    return np.array(record)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(PRESETS), rate=st.sampled_from(RATES), pitch=pitch_values(),
       rows=st.lists(control_rows(), min_size=2, max_size=5),
       jump_every=st.integers(1, 4000))
def test_with_the_bow_lifted_the_string_loses_energy_at_least_at_its_slowest_t60(
        name, rate, pitch, rows, jump_every):
    rows = np.array(rows)
    rows[:, P.PITCH] = pitch
    v = voice(name, rate)
    s = v.preset.string
    sigma0, sigma1 = s.loss_rates()
    sigma = sigma0 + sigma1 * s.partial_hz(1, pitch) ** 2     # the slowest partial's loss
    assert sigma > 0.0
    record = lifted_energy_record(v, rows, jump_every, rate)
    assert record[0, 0] > 0.0, "the pluck put no energy into the string"
    start, end, seconds = record.T
    limit = np.exp(-2.0 * sigma * seconds) * start
    over = np.flatnonzero(end > limit * (1.0 + ENERGY_ROUNDING))
    assert over.size == 0, (f"block {over[0]}: with no bow on it the string went from "
                            f"{start[over[0]]:.6g} J to {end[over[0]]:.6g} J; its slowest partial "
                            f"alone would leave {limit[over[0]]:.6g} J")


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
