"""Bowed strings a chunk at a time: the engine's block kernel (strings in SIMD lanes).

The physics is ``string_modal``'s, step for step: the same modal recursion,
the same implicit friction solve, bridge force, body bank, gain and limiter,
and the same per-string control tick (``update_modes`` writes each string's
coefficients, copied here into its lane). What differs is the order of work:

* the strings of a chunk advance together, one sample at a time, so the
  modal pass (``lanes_simd.modal_pass``) runs L-wide over strings (the
  target's vector width for the modal data's precision) and the friction
  solves of a sample are independent (the CPU overlaps them, where one string
  alone waits on its own solve every sample);
* the friction kick of sample n is added inside the modal pass of sample n+1
  (one pass over the modes instead of two). The state stored between samples
  is therefore the displacement before that kick; the kick is pending in
  ``lane_f[c, KICK + l]`` and is applied with the old coefficients before a
  control tick changes them, so the result equals ``string_modal``'s.

Arrays (all owned by ``engine.engine.Engine``): ``lanes[c]`` the chunk's modal
data (layout in ``lanes_simd``), ``lane_i[c]`` its parity, mode groups and
which lanes sound, ``lane_f[c]`` the pending kicks, the passes' inputs and sums,
``body_lanes[c]`` the chunk's body resonators (coefficients and state). Voice
``v`` is lane ``v % L`` of chunk ``v // L``, where the chunk width ``L`` is
``lanes_of(lanes)`` (``width_of(dtype)`` in Python): float64 modal data runs
the two-step recursion, float32 the difference form (``lanes_simd``), the rest
is float64 either way. Per-voice arrays (phys, coef, ist, fst, ctl) are indexed
by ``v`` as in ``string_modal``.
"""

import math

import numpy as np
from numba import njit, types

from ._flags import KERNEL, PART, helper
from . import string_modal as S
from .part_table import by_address
from .lanes_layout import *  # noqa: F401,F403  (the layout: one definition, numba-free)
from .lanes_simd import (  # noqa: F401  (LANES, LANES32 and width_of: re-exported)
    LANES, LANES32, body_pass, bow_pass, fir_pass, flush_pass, is_single, lanes_of, modal_pass,
    output_pass, push_pass, smooth_pass, width_of)


@helper
def _at(j, row, lane, L):
    return (j * ROWS + row) * L + lane


@njit(**KERNEL)
def load_coefficients(c, lane, upto, coef_v, lanes):
    """Copy one string's recursion coefficients (modes < upto) into its lane; for
    float32 lanes the difference form's g = 1 - b and c = 1 + b - a, formed in
    float64 (their cancellation costs ~1e-10 relative, far below float32's 6e-8)."""
    L = lanes_of(lanes)
    single = is_single(lanes)
    for j in range(upto):
        a = coef_v[S.C_A, j]
        b = coef_v[S.C_B, j]
        if single:
            lanes[c, _at(j, R_A, lane, L)] = 1.0 - b
            lanes[c, _at(j, R_B, lane, L)] = (1.0 + b) - a
        else:
            lanes[c, _at(j, R_A, lane, L)] = a
            lanes[c, _at(j, R_B, lane, L)] = b
        lanes[c, _at(j, R_PHI, lane, L)] = coef_v[S.C_PHI, j]
        lanes[c, _at(j, R_W, lane, L)] = coef_v[S.C_W, j]




@njit(**KERNEL)
def update_groups(c, lanes, lane_i, ist, nvoices):
    """Mode groups the chunk's pass must run: enough for its widest sounding string.

    Idle lanes do not count: their state is zero (``clear_lane``) and stays zero,
    and a lane that starts again is retuned before its first sample.
    """
    L = lanes_of(lanes)
    widest = 0
    for lane in range(L):
        v = c * L + lane
        if v < nvoices and lane_i[c, LI_ON + lane] == 1:
            if ist[v, S.I_MACT] > widest:
                widest = ist[v, S.I_MACT]
    groups = (widest + GROUP - 1) // GROUP
    room = lanes.shape[1] // (GROUP * ROWS * L)
    lane_i[c, LI_GROUPS] = room if room < groups else groups


@helper
def _zero_modes(c, lane, lo, hi, lanes):
    L = lanes_of(lanes)
    for j in range(lo, hi):
        lanes[c, _at(j, R_STATE0, lane, L)] = 0.0
        lanes[c, _at(j, R_STATE1, lane, L)] = 0.0


@njit(**KERNEL)
def clear_lane(v, lanes, lane_f, body_lanes, ist, fst):
    """Silence one string: its modal state, pending kick, bow memory and body ring-down."""
    L = lanes_of(lanes)
    c = v // L
    lane = v % L
    _zero_modes(c, lane, 0, lanes.shape[1] // (ROWS * L), lanes)
    for col in (LF_KICK, LF_SLIP, LF_STICK, LF_STICK1, LF_FPREV, LF_DV0, LF_DV1, LF_DV2, LF_Y1,
                LF_Y2, LF_FN0, LF_FN1, LF_FN2, LF_EVENT):
        lane_f[c, col * L + lane] = 0.0
    for slot in range(2 * S.FIR_MAX):
        lane_f[c, (LF_HIST + slot) * L + lane] = 0.0
    lane_f[c, LF_GAIN_DB * L + lane] = math.nan      # the next tick recomputes the gain target
    stride = BODY_ROWS * L
    for r in range(body_lanes.shape[1] // stride):
        body_lanes[c, r * stride + B_S0 * L + lane] = 0.0
        body_lanes[c, r * stride + B_S1 * L + lane] = 0.0
    ist[v, S.I_SLIPPING] = 0
    ist[v, S.I_STICK] = 0
    S.ear_reset(ist[v], fst[v])


@helper
def _flush_kick(c, lane, par, mact, lanes, lane_f):
    L = lanes_of(lanes)
    g = lane_f[c, LF_KICK * L + lane]
    if g != 0.0:
        for j in range(mact):
            x = g * lanes[c, _at(j, R_PHI, lane, L)]
            if is_single(lanes):            # q and d = q - q- alike
                lanes[c, _at(j, R_STATE0, lane, L)] += x
                lanes[c, _at(j, R_STATE1, lane, L)] += x
            else:
                lanes[c, _at(j, R_STATE0 + par, lane, L)] += x
        lane_f[c, LF_KICK * L + lane] = 0.0


@njit(**PART)
def retune(v, c, lane, phys, coef, lanes, lane_i, lane_f, ist, fst, nvoices):
    """New coefficients for one lane: its pitch or bow position moved, or a new note."""
    L = lanes_of(lanes)
    old_mact = ist[v, S.I_MACT]
    # The pending kick belongs to the old mode shapes.
    _flush_kick(c, lane, lane_i[c, LI_PARITY], old_mact, lanes, lane_f)
    S.update_modes(phys[v], coef[v], ist[v], fst[v],
                   lane_f[c, (LF_CTL + S.K_PITCH) * L + lane] + fst[v, S.F_EAR_SET],
                   lane_f[c, (LF_CTL + S.K_BETA) * L + lane])
    mact = ist[v, S.I_MACT]
    load_coefficients(c, lane, old_mact if old_mact > mact else mact, coef[v], lanes)
    for j in range(mact):       # each mode keeps its physical amplitude (d is linear in q)
        lanes[c, _at(j, R_STATE0, lane, L)] *= coef[v, S.C_RATIO, j]
        lanes[c, _at(j, R_STATE1, lane, L)] *= coef[v, S.C_RATIO, j]
    _zero_modes(c, lane, mact, old_mact, lanes)      # modes a rising note drops
    ist[v, S.I_DIRTY] = 0
    if mact != old_mact:
        update_groups(c, lanes, lane_i, ist, nvoices)
    _lane_constants(v, c, lane, phys, fst, lane_f, L)


@helper
def _flush_lane(c, lane, mact, lanes, body_lanes):
    L = lanes_of(lanes)
    floor = DENORMAL_FLOOR32 if is_single(lanes) else S.DENORMAL_FLOOR
    for j in range(mact):
        for r in range(2):
            k = _at(j, R_STATE0 + r, lane, L)
            if abs(lanes[c, k]) < floor:
                lanes[c, k] = 0.0
    stride = BODY_ROWS * L
    for r in range(body_lanes.shape[1] // stride):
        for row in (B_S0, B_S1):
            k = r * stride + row * L + lane
            if abs(body_lanes[c, k]) < S.DENORMAL_FLOOR:
                body_lanes[c, k] = 0.0


@helper
def _chunk_tick(c, every, phys, coef, lanes, lane_i, lane_f, ist, fst, body_lanes, nvoices):
    """string_modal._control_tick for the chunk's strings: coefficients, gain target,
    denormals. Every CONTROL_TICK samples of the engine's clock (``every``) for all its
    sounding strings, in one call (a call with array arguments costs atomic
    reference counts: one per chunk, not one per string); a string marked dirty (a
    new note, a changed parameter) at once.
    """
    L = lanes_of(lanes)
    for lane in range(L):
        v = c * L + lane
        if lane_i[c, LI_ON + lane] == 0 or not (every or ist[v, S.I_DIRTY] == 1):
            continue
        pitch = lane_f[c, (LF_CTL + S.K_PITCH) * L + lane] + fst[v, S.F_EAR_SET]
        beta = lane_f[c, (LF_CTL + S.K_BETA) * L + lane]
        if (ist[v, S.I_DIRTY] == 1 or abs(pitch - fst[v, S.F_PITCH]) > S.PITCH_EPS
                or abs(beta - fst[v, S.F_BETA]) > S.BETA_EPS):
            retune_by_address(v, c, lane, phys, coef, lanes, lane_i, lane_f, ist, fst,
                              nvoices)
        # dB -> linear costs a pow: only when the gain moved.
        db = lane_f[c, (LF_CTL + S.K_GAIN_DB) * L + lane]
        if db != lane_f[c, LF_GAIN_DB * L + lane]:
            fst[v, S.F_GAIN_TGT] = math.pow(10.0, db / 20.0)
            lane_f[c, LF_GAIN_TGT * L + lane] = fst[v, S.F_GAIN_TGT]
            lane_f[c, LF_GAIN_DB * L + lane] = db
        if not every:
            _flush_lane(c, lane, ist[v, S.I_MACT], lanes, body_lanes)
    lane_i[c, LI_DIRTY] = 0
    if every:
        flush_pass(lane_i[c, LI_GROUPS], lanes, c * lanes.shape[1],
                   body_lanes.shape[1] // (BODY_ROWS * L), body_lanes, c * body_lanes.shape[1])


@helper
def _lane_constants(v, c, lane, phys, fst, lane_f, L):
    """The per-string values the bow pass reads, into the chunk's lane (after a tick)."""
    lane_f[c, LF_Y * L + lane] = fst[v, S.F_Y]
    lane_f[c, LF_SWPHI * L + lane] = fst[v, S.F_SWPHI]
    lane_f[c, LF_SAWPHI * L + lane] = fst[v, S.F_SAWPHI]
    lane_f[c, LF_INV_Z0 * L + lane] = phys[v, S.P_INV_Z0]
    lane_f[c, LF_MUS * L + lane] = phys[v, S.P_MUS]
    lane_f[c, LF_MUD * L + lane] = phys[v, S.P_MUD]
    lane_f[c, LF_V0 * L + lane] = phys[v, S.P_V0]


@helper
def _enter_chunk(c, phys, lanes, lane_i, lane_f, ist, fst, ctl, alpha, tgt, peak, peak_col,
                 nvoices):
    """Copy the chunk's per-string controls, constants, gains and peaks into its lanes
    (structure of arrays, so the per-sample work runs L-wide); count
    exponential-law lanes and note whether a sounding lane is dirty."""
    L = lanes_of(lanes)
    n_exp = 0
    dirty = 0
    for lane in range(L):
        v = c * L + lane
        on = lane_i[c, LI_ON + lane]
        lane_f[c, LF_SOLVE * L + lane] = 0.0
        lane_f[c, LF_ON * L + lane] = float(on)
        if v >= nvoices:
            continue
        for k in range(S.N_CTL):
            lane_f[c, (LF_CTL + k) * L + lane] = ctl[v, k]
            lane_f[c, (LF_TGT + k) * L + lane] = tgt[v, k]
            lane_f[c, (LF_ALPHA + k) * L + lane] = alpha[k]
        _lane_constants(v, c, lane, phys, fst, lane_f, L)
        for m in range(np.int64(phys[v, S.P_NFIR])):
            lane_f[c, (LF_TAPS + m) * L + lane] = phys[v, S.P_FIR0 + m]
        lane_f[c, LF_SLIP * L + lane] = float(ist[v, S.I_SLIPPING])
        lane_f[c, LF_STICK1 * L + lane] = float(ist[v, S.I_STICK])
        lane_f[c, LF_GAIN * L + lane] = fst[v, S.F_GAIN]
        lane_f[c, LF_GAIN_TGT * L + lane] = fst[v, S.F_GAIN_TGT]
        lane_f[c, LF_PEAK * L + lane] = peak[v, peak_col]
        if on == 1:
            if ist[v, S.I_DIRTY] == 1:
                dirty = 1
            if np.int64(phys[v, S.P_LAW]) == S.LAW_EXPONENTIAL:
                n_exp += 1
            else:
                lane_f[c, LF_SOLVE * L + lane] = 1.0
    lane_i[c, LI_EXP] = n_exp
    lane_i[c, LI_DIRTY] = dirty
    update_groups(c, lanes, lane_i, ist, nvoices)


@helper
def _sync_controls(v, c, lane, lane_f, ctl, L):
    for k in range(S.N_CTL):
        ctl[v, k] = lane_f[c, (LF_CTL + k) * L + lane]


@helper
def _leave_chunk(c, lanes, lane_i, lane_f, ist, fst, ctl, peak, peak_col):
    L = lanes_of(lanes)
    for lane in range(L):
        if lane_i[c, LI_ON + lane] == 1:
            v = c * L + lane
            _sync_controls(v, c, lane, lane_f, ctl, L)
            ist[v, S.I_SLIPPING] = np.int64(lane_f[c, LF_SLIP * L + lane])
            ist[v, S.I_STICK] = np.int64(lane_f[c, LF_STICK1 * L + lane])
            fst[v, S.F_GAIN] = lane_f[c, LF_GAIN * L + lane]
            peak[v, peak_col] = lane_f[c, LF_PEAK * L + lane]


@njit(**PART)
def output_lanes(c, o, lanes, lane_i, lane_f, body_lanes, ist, fst, bridge_scale, body_scale,
                  mix_body, mix_bridge):
    """The output of one sample lane by lane: what output_pass leaves to scalar code
    (the soft limiter above its knee, a broken state)."""
    L = lanes_of(lanes)
    for lane in range(L):
        if lane_i[c, LI_ON + lane] == 0:
            continue
        v = c * L + lane
        bridge = lane_f[c, LF_BRIDGE * L + lane]
        yb = lane_f[c, LF_YB * L + lane]
        if not (abs(bridge) < S.STATE_LIMIT and abs(yb) < S.STATE_LIMIT):
            # Never let a broken state reach the output (kernels clamp, never raise).
            clear_lane(v, lanes, lane_f, body_lanes, ist, fst)
            ist[v, S.I_RESETS] += 1
            bridge = 0.0
            yb = 0.0
            lane_f[c, LF_VEL * L + lane] = lane_f[c, (LF_CTL + S.K_SPEED) * L + lane]
        g = lane_f[c, LF_GAIN * L + lane]
        gain = g + S.GAIN_ALPHA * (lane_f[c, LF_GAIN_TGT * L + lane] - g)
        lane_f[c, LF_GAIN * L + lane] = gain
        ob = S.soft_limit(gain * bridge_scale * bridge)
        oy = S.soft_limit(gain * body_scale * yb)
        mix_bridge[o] += ob
        mix_body[o] += oy
        lane_f[c, LF_PEAK * L + lane] = S.peak_of(lane_f[c, LF_PEAK * L + lane], ob, oy)


@njit(**PART)
def exponential_lanes(c, phys, lanes, lane_i, lane_f):
    """The scalar friction solve for lanes on the exponential law (the bow pass does
    the hyperbolic law only), overwriting what the bow pass wrote for them; marks
    their events as the bow pass does. Returns 1 if any lane had an event.
    (``lanes`` only for the chunk width.)"""
    L = lanes_of(lanes)
    any_event = 0
    for lane in range(L):
        v = c * L + lane
        if lane_i[c, LI_ON + lane] == 0 or np.int64(phys[v, S.P_LAW]) != S.LAW_EXPONENTIAL:
            continue
        vfree = lane_f[c, LF_VH * L + lane]
        contact = S.clamp(lane_f[c, (LF_CTL + S.K_CONTACT) * L + lane], 0.0, 1.0)
        force = lane_f[c, (LF_CTL + S.K_FORCE) * L + lane] * contact
        y = lane_f[c, LF_Y * L + lane]
        was_slipping = np.int64(lane_f[c, LF_SLIP * L + lane])
        f_str, sticking, slipping = S.friction_force(
            vfree - lane_f[c, (LF_CTL + S.K_SPEED) * L + lane], y, force,
            lane_f[c, LF_MUS * L + lane], lane_f[c, LF_MUD * L + lane],
            lane_f[c, LF_V0 * L + lane], np.int64(phys[v, S.P_LAW]), was_slipping)
        lane_f[c, LF_KICK * L + lane] = f_str
        lane_f[c, LF_BRIDGE * L + lane] = (lane_f[c, LF_BR * L + lane]
                                           + f_str * lane_f[c, LF_SWPHI * L + lane])
        lane_f[c, LF_VEL * L + lane] = vfree + y * f_str
        lane_f[c, LF_STICK * L + lane] = float(sticking)
        lane_f[c, LF_SLIP * L + lane] = float(slipping)
        event = ((lane_f[c, LF_STICK1 * L + lane] > 0.0 and slipping == 1)
                 or (was_slipping == 1 and sticking == 1))
        lane_f[c, LF_EVENT * L + lane] = 1.0 if event else 0.0
        if event:
            any_event = 1
    return any_event


@njit(**PART)
def transition_lanes(c, phys, lanes, lane_i, lane_f, ist, fst):
    """The lanes whose stick state changed this sample: string_modal.event_forces
    places the event between the samples (the kick now, a retro kick into the
    previous sample) and the ear hears a release. Scalar: events are rare (two
    per period)."""
    L = lanes_of(lanes)
    nxt = lane_i[c, LI_PARITY]            # the modal pass has flipped the parity
    cur = 1 - nxt
    ntaps = np.int64(phys[c * L, S.P_NFIR])
    pos = lane_i[c, LI_HPOS]
    last = pos - 1 if pos > 0 else ntaps - 1
    for lane in range(L):
        if lane_f[c, LF_EVENT * L + lane] == 0.0:
            continue
        v = c * L + lane
        release = lane_f[c, LF_STICK1 * L + lane] > 0.0 and lane_f[c, LF_SLIP * L + lane] > 0.0
        kick, retro, tau = S.event_forces(
            release, lane_f[c, LF_DV0 * L + lane], lane_f[c, LF_DV1 * L + lane],
            lane_f[c, LF_DV2 * L + lane], lane_f[c, LF_Y * L + lane],
            lane_f[c, LF_Y1 * L + lane], lane_f[c, LF_Y2 * L + lane],
            lane_f[c, LF_FN0 * L + lane], lane_f[c, LF_FN1 * L + lane],
            lane_f[c, LF_FN2 * L + lane], phys[v, S.P_MUS], phys[v, S.P_MUD], phys[v, S.P_V0],
            np.int64(phys[v, S.P_LAW]), lane_f[c, LF_KICK * L + lane],
            lane_f[c, LF_FPREV * L + lane])
        lane_f[c, LF_KICK * L + lane] = kick
        if retro != 0.0:
            _retro_lane(c, lane, cur, nxt, ist[v, S.I_MACT], retro, lanes)
            k = (LF_HIST + last) * L + lane
            S.add_retro_force(lane_f[c], k, k + ntaps * L, lane_f[c, LF_INV_Z0 * L + lane],
                              retro)
        lane_f[c, LF_BRIDGE * L + lane] = (lane_f[c, LF_BR * L + lane]
                                           + kick * lane_f[c, LF_SWPHI * L + lane]
                                           + retro * lane_f[c, LF_SAWPHI * L + lane])
        if release and phys[v, S.P_EAR] > 0.5:
            if S.ear_update(phys[v], ist[v], fst[v],
                            lane_f[c, (LF_CTL + S.K_PITCH) * L + lane],
                            lane_i[c, LI_CLOCK], tau) == 1:
                ist[v, S.I_DIRTY] = 1
                lane_i[c, LI_DIRTY] = 1


@helper(fastmath=False)
def _retro_lane(c, lane, cur, nxt, mact, retro, lanes):
    """string_modal.apply_retro for one lane of a chunk: x into q_n, a x into q_n+1.
    In the difference form q holds q_n+1 and d = q_n+1 - q_n, so q gains a x and d
    (a - 1) x, with a - 1 = 1 - g - c from the stored coefficients."""
    L = lanes_of(lanes)
    for j in range(mact):
        x = retro * lanes[c, _at(j, R_PHI, lane, L)]
        if is_single(lanes):
            am1 = 1.0 - np.float64(lanes[c, _at(j, R_A, lane, L)]) \
                - np.float64(lanes[c, _at(j, R_B, lane, L)])
            lanes[c, _at(j, R_STATE0, lane, L)] += (am1 + 1.0) * x
            lanes[c, _at(j, R_STATE1, lane, L)] += am1 * x
        else:
            lanes[c, _at(j, R_STATE0 + cur, lane, L)] += x
            lanes[c, _at(j, R_STATE0 + nxt, lane, L)] += lanes[c, _at(j, R_A, lane, L)] * x


# process_chunk reaches its rare parts through the part table (part_table): not
# linked into it, so a cold start neither waits for them nor optimises them twice.
retune_by_address = by_address(retune)
exponential_lanes_by_address = by_address(exponential_lanes, types.int64)
transition_lanes_by_address = by_address(transition_lanes)
output_lanes_by_address = by_address(output_lanes)


@njit(**PART)
def process_chunk(n, start, c, phys, coef, lanes, lane_i, lane_f, ist, fst, ctl, alpha, tgt,
                  body_lanes, body_scale, bridge_scale, mix_body, mix_bridge,
                  probe_v, probe_stick, peak, peak_col, nvoices):
    """Advance the sounding strings of chunk ``c`` by ``n`` samples.

    Adds each string's body and bridge outputs (full scale, soft-limited per
    string as in ``string_modal``) to ``mix_body`` / ``mix_bridge`` and writes
    its probes at ``start .. start + n - 1``; ``peak[v, peak_col]`` rises to the
    string's largest |output|. Controls move toward ``tgt[v]``.

    While the chunk runs, its strings' controls, friction constants, stick/slip
    states, gains and peaks live in its lanes of ``lane_f`` (``_enter_chunk``,
    written back by ``_leave_chunk``), so every step of a sample is an L-wide
    pass; scalar code runs only for what is rare (a control tick, the
    exponential law, the limiter above its knee, a broken state). No per-string
    call per sample: passing an array to a compiled call costs two atomic
    reference-count updates per array.
    """
    L = lanes_of(lanes)
    base = c * L
    x_off = c * lanes.shape[1]
    f_off = c * lane_f.shape[1]
    b_off = c * body_lanes.shape[1]
    n_res = body_lanes.shape[1] // (BODY_ROWS * L)
    ntaps = np.int64(phys[base, S.P_NFIR])
    _enter_chunk(c, phys, lanes, lane_i, lane_f, ist, fst, ctl, alpha, tgt, peak, peak_col,
                 nvoices)
    for i in range(n):
        o = start + i
        smooth_pass(lanes, lane_f, f_off)
        every = lane_i[c, LI_CLOCK] % S.CONTROL_TICK == 0
        if every or lane_i[c, LI_DIRTY] == 1:
            _chunk_tick(c, every, phys, coef, lanes, lane_i, lane_f, ist, fst, body_lanes,
                        nvoices)
        lane_i[c, LI_CLOCK] += 1
        par = lane_i[c, LI_PARITY]
        modal_pass(lane_i[c, LI_GROUPS], lanes, x_off, par, lane_f, f_off + LF_KICK * L,
                   f_off + LF_VF * L)
        lane_i[c, LI_PARITY] = 1 - par
        # From here on string_modal.process_block's sample: bow, bridge, body, output.
        fir_pass(lanes, ntaps, lane_f, f_off, lane_i[c, LI_HPOS])
        events = bow_pass(lanes, lane_f, f_off)
        if lane_i[c, LI_EXP] > 0:
            events |= exponential_lanes_by_address(c, phys, lanes, lane_i, lane_f)
        if events:
            transition_lanes_by_address(c, phys, lanes, lane_i, lane_f, ist, fst)
        push_pass(lanes, lane_f, f_off, lane_i[c, LI_HPOS], ntaps)
        lane_i[c, LI_HPOS] = lane_i[c, LI_HPOS] + 1 if lane_i[c, LI_HPOS] + 1 < ntaps else 0
        body_pass(lanes, n_res, body_lanes, b_off, lane_f, f_off + LF_BRIDGE * L,
                  f_off + LF_DIRECT * L, f_off + LF_YB * L)
        lane_f[c, LF_MIX * L] = mix_bridge[o]
        lane_f[c, LF_MIX * L + 1] = mix_body[o]
        if output_pass(lanes, lane_f, f_off, bridge_scale, body_scale) == 0:
            mix_bridge[o] = lane_f[c, LF_MIX * L]
            mix_body[o] = lane_f[c, LF_MIX * L + 1]
        else:
            output_lanes_by_address(c, o, lanes, lane_i, lane_f, body_lanes, ist, fst,
                                    bridge_scale, body_scale, mix_body, mix_bridge)
        for lane in range(L):
            if lane_i[c, LI_ON + lane] == 1:
                probe_v[base + lane, o] = lane_f[c, LF_VEL * L + lane]
                probe_stick[base + lane, o] = np.int64(lane_f[c, LF_STICK * L + lane])
    _leave_chunk(c, lanes, lane_i, lane_f, ist, fst, ctl, peak, peak_col)
