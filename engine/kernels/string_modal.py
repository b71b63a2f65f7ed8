"""Bowed stiff string, modal form, with an implicit stick-slip bow: the block kernel.

Model
-----
Transverse displacement of a string fixed at the bridge (x = 0) and at the
stopping finger (x = L), tension T, linear density mu, inharmonicity B::

    u(x, t) = sum_m phi_m(x) q_m(t),   phi_m(x) = sqrt(2 / (mu L)) sin(m pi x / L)
    q_m'' + 2 sigma_m q_m' + w_m^2 q_m = phi_m(x_bow) F_bow(t)

with mass-normalised shapes, ``f_m = m f_1 sqrt(1 + B m^2)`` (Fletcher's
stiff-string partials) and a decay rate ``sigma(f) = sigma0 + sigma1 f^2``
fitted to T60 at two frequencies.

Each mode advances with the exact two-step recursion of a damped oscillator,
``q+ = a q - b q-`` with ``a = 2 exp(-sigma k) cos(w k)``, ``b = exp(-2 sigma k)``,
so frequency and decay are exact at any sample rate. The modes fill a fixed band
(``P_FCUT``: 19 kHz, or 0.45 fs below 42 kHz), the same at every sample rate, so
the string itself does not change with the rate.

The bow (McIntyre-Woodhouse split). The bow-point velocity is

    v = v_h + Y F,   Y = 1 / (2 Z0)

the ideal string's local impedance (the force sends waves both ways), plus
``v_h``, everything that comes back: the modes' velocity minus their own local
response to the recent forces. That local response is a band-limited delta of
area 1 / (2 Z0) (the causal half of a raised-cosine pulse over the band,
``P_FIR0..``); subtracting it with a short FIR leaves the reflections. The
modes are driven by the force as physical impulses and read with their exact
velocity, each in scaled coordinates ``q~ = lambda q`` in which the kick and the
read-out share one row (``C_PHI``): the force in N is the kick, the sum is the
velocity in m/s. Their coupling rolls off over the top of the band
(``P_BOW_TAPER``) where the FIR's pulse rolls off, so the two cancel. Nothing
here depends on the sample rate beyond sampling: 44.1 and 192 kHz simulate the
same string (tests/test_convergence.py).

Friction is intersected with v = v_h + Y F in closed form (hyperbolic law) or
by a monotone Newton iteration (exponential law); while slipping, the slip
branch is kept as long as it exists (hysteresis), never a force from the
previous sample.

Events between samples. A stick-to-slip or slip-to-stick transition happens
between two samples; placed on the sample it would lock the period to the
grid. ``transition`` finds the instant (the root of the stick demand, or of the
slip branch's margin, through the last three samples) and gives the two
samples around it the force that each one's half-sample span really had:
the sample's own force is blended, or part of the new force is added to the
previous sample after the fact (``retro``: a kick at n-1 into q_n, propagated
to q_n+1). The slip instants are also what the player's ear hears
(``ear_update``).

Bridge force ``T du/dx (0)``, tapered over the top modes, drives a parallel
bank of body resonators.

References: McIntyre, Schumacher & Woodhouse, JASA 74 (1983); Woodhouse &
Galluzzo, Acta Acustica 90 (2004); Bilbao, Numerical Sound Synthesis (2009)
ch. 7; Schelleng, JASA 53 (1973); Kawano et al. (the seed).
"""

import math

from numba import njit

from ._flags import KERNEL, helper

# The layout and constants: one definition, numba-free (modal_layout).
from .modal_layout import *  # noqa: E402,F401,F403


@njit(**KERNEL)
def update_modes(phys, coef, ist, fst, pitch_st, beta_open):
    """Recompute modal coefficients for a stopped length and bow position.

    Sets the active mode count, the bow admittance and the bridge sums. Modes
    that drop out (a rising note) are zeroed by the caller's ``q`` handling; a
    caller that keeps the state multiplies each mode by ``C_RATIO`` so that its
    physical amplitude is unchanged (glides stay continuous).
    """
    length0 = phys[P_LEN]
    length = length0 * math.pow(2.0, -pitch_st / 12.0)
    f1 = phys[P_F1] * length0 / length
    inharm = phys[P_B] * (length0 / length) ** 2
    x_bow = beta_open * length0
    beta_eff = x_bow / length
    if phys[P_BETA_MAX] < beta_eff:
        beta_eff = phys[P_BETA_MAX]
    k = 1.0 / phys[P_FS]
    tension = phys[P_TENSION]
    mu = phys[P_MU]
    norm = math.sqrt(2.0 / (mu * length))
    fcut = phys[P_FCUT]
    taper0 = phys[P_TAPER] * fcut
    bow0 = phys[P_BOW_TAPER] * fcut
    mmax = coef.shape[1]
    mact = 0
    sum_phi2 = 0.0
    sum_wphi = 0.0
    sum_awphi = 0.0
    for j in range(mmax):
        m = j + 1.0
        f = m * f1 * math.sqrt(1.0 + inharm * m * m)
        if f >= fcut:
            break
        sigma = phys[P_SIG0] + phys[P_SIG1] * f * f
        w = 2.0 * math.pi * f
        decay = math.exp(-sigma * k)
        coef[C_A, j] = 2.0 * decay * math.cos(w * k)
        coef[C_B, j] = decay * decay
        # Physical kick per newton: k e^(-sigma k) sin(w k) / w (an impulse F k at the
        # sample); exact read-out: w (q+ - q-) / (2 sin(w k)). lambda makes both one row.
        lam = w / (math.sin(w * k) * math.sqrt(2.0 * k * decay))
        couple = math.sqrt(raised_cosine(f, bow0, fcut))
        coef[C_PHI, j] = norm * math.sin(m * math.pi * beta_eff) * couple * math.sqrt(0.5 * k * decay)
        coef[C_W, j] = tension * norm * m * math.pi / length * raised_cosine(f, taper0, fcut) / lam
        coef[C_F, j] = f
        coef[C_RATIO, j] = lam / coef[C_SCALE, j] if coef[C_SCALE, j] > 0.0 else 1.0
        coef[C_SCALE, j] = lam
        sum_phi2 += coef[C_PHI, j] * coef[C_PHI, j]
        sum_wphi += coef[C_W, j] * coef[C_PHI, j]
        sum_awphi += coef[C_A, j] * coef[C_W, j] * coef[C_PHI, j]
        mact = j + 1
    for j in range(mact, mmax):
        for r in range(N_COEF):
            coef[r, j] = 0.0
    ist[I_MACT] = mact
    # This sample's force sees the local impedance, plus the modes' lag-0 response,
    # minus the FIR's lag 0 that stands for it (the two are nearly equal).
    fst[F_Y] = 0.5 * phys[P_INV_Z0] + sum_phi2 - phys[P_FIR0] * phys[P_INV_Z0]
    fst[F_SWPHI] = sum_wphi
    fst[F_SAWPHI] = sum_awphi
    fst[F_PITCH] = pitch_st
    fst[F_BETA] = beta_open
    fst[F_LVIB] = length
    fst[F_BETA_EFF] = beta_eff
    fst[F_XB] = beta_eff * length


@helper
def raised_cosine(f, start, stop):
    """1 below ``start``, 0 at ``stop``, a raised cosine between."""
    if f <= start:
        return 1.0
    return 0.5 + 0.5 * math.cos(math.pi * (f - start) / (stop - start))


@njit(**KERNEL)
def friction_force(dv_free, admittance, force_n, mu_s, mu_d, v0, law, slipping):
    """Friction force on the string for one sample, solved implicitly.

    ``dv_free``: relative velocity (string minus bow) with no friction this sample.
    Returns (force_n_on_string, sticking, slipping_next).
    """
    if force_n <= 0.0 or admittance <= 0.0:
        return 0.0, 0, 0
    a = admittance * force_n
    w = abs(dv_free)
    s = 1.0 if dv_free >= 0.0 else -1.0
    dmu = mu_s - mu_d
    can_stick = w <= a * mu_s
    x = 0.0
    slip_ok = False
    if law == LAW_EXPONENTIAL:
        # g(x) = x - w + a mu(x) is convex; its largest root is the slip branch.
        ratio = a * dmu / v0
        xmin = v0 * math.log(ratio) if ratio > 1.0 else 0.0
        if xmin < 0.0:
            xmin = 0.0
        gmin = xmin - w + a * (mu_d + dmu * math.exp(-xmin / v0))
        slip_ok = gmin <= 0.0
        if slip_ok:
            x = w - a * mu_d
            if 0.0 > x:
                x = 0.0
            for _ in range(12):
                e = dmu * math.exp(-x / v0)
                g = x - w + a * (mu_d + e)
                dg = 1.0 - a * e / v0
                if dg < 1e-12:
                    dg = 1e-12
                x -= g / dg
            if x < 0.0:
                x = 0.0
        mu = mu_d + dmu * math.exp(-x / v0)
    else:
        # x^2 + (v0 - p) x + v0 (a dmu - p) = 0 with p = w - a mu_d; larger root.
        p = w - a * mu_d
        disc = (p + v0) * (p + v0) - 4.0 * v0 * a * dmu
        if disc >= 0.0:
            x = 0.5 * ((p - v0) + math.sqrt(disc))
            slip_ok = x > 0.0
        if x < 0.0:
            x = 0.0
        mu = mu_d + dmu * v0 / (v0 + x)
    if can_stick and not (slipping == 1 and slip_ok):
        return -dv_free / admittance, 1, 0
    return -s * mu * force_n, 0, 1


@helper(fastmath=False)
def slip_margin(dv_free, admittance, force_n, mu_s, mu_d, v0, law):
    """What the events are located with, for one sample: (demand, margin, fold).

    ``demand`` = |dv_free| - Y F mu_s: the string can stick while it is <= 0.
    ``margin``: while slipping, the slip branch exists while it is >= 0 (when
    the branch ends at a fold, a Y F (mu_s - mu_d) > v0, the distance of |dv_free|
    from the fold; the slip root itself when it ends at zero relative velocity;
    for the exponential law minus the minimum of its convex residual). ``fold``
    says which. All linear in |dv_free| near their zero, so that the event's
    instant is well conditioned.
    """
    a = admittance * force_n
    w = abs(dv_free)
    dmu = mu_s - mu_d
    demand = w - a * mu_s
    fold = a * dmu > v0
    if law == LAW_EXPONENTIAL:
        ratio = a * dmu / v0
        xmin = v0 * math.log(ratio) if ratio > 1.0 else 0.0
        if xmin < 0.0:
            xmin = 0.0
        return demand, -(xmin - w + a * (mu_d + dmu * math.exp(-xmin / v0))), fold
    p = w - a * mu_d
    if fold:
        # How far |dv| is above the fold, where the line touches the curve: the
        # discriminant's zero, (p + v0)^2 = 4 v0 a dmu, taken as a difference of
        # velocities (a difference of squares loses its digits near the fold).
        return demand, (p + v0) - 2.0 * math.sqrt(v0 * a * dmu), fold
    disc = (p + v0) * (p + v0) - 4.0 * v0 * a * dmu
    root = 0.5 * ((p - v0) + math.sqrt(disc)) if disc >= 0.0 else 0.5 * (p - v0)
    return demand, root, fold


@helper(fastmath=False)
def crossing(g2, g1, g0):
    """Where a quantity sampled g2, g1, g0 at -2, -1, 0 crosses zero in (-1, 0].

    Returns tau in [0, 1]: the crossing is tau samples before sample 0. The
    parabola through the three samples, g(-u) = g0 - c1 u + c2 u^2, has its
    roots computed in the numerically stable form (one of them becomes the
    straight line's root as the curvature goes to 0, the other goes off to
    infinity); a root inside the interval is taken (the one nearest the straight
    line's estimate if both are), else the nearest clamped into it, or the vertex
    where there is no root. That is a continuous function of the samples except
    where the choice between two roots flips, so two kernels that differ in the
    last bit almost never choose differently.
    """
    span = g0 - g1
    linear = clamp(g0 / span, 0.0, 1.0) if span != 0.0 else 0.0
    c1 = 0.5 * (3.0 * g0 - 4.0 * g1 + g2)
    c2 = 0.5 * (g0 - 2.0 * g1 + g2)
    dd = c1 * c1 - 4.0 * c2 * g0
    root = math.sqrt(dd) if dd > 0.0 else 0.0
    q = 0.5 * (c1 + root) if c1 >= 0.0 else 0.5 * (c1 - root)
    if q == 0.0:
        return linear
    best = g0 / q
    if c2 != 0.0:
        other = q / c2
        best_in = 0.0 <= best <= 1.0
        other_in = 0.0 <= other <= 1.0
        if (other_in and not best_in) or (other_in == best_in
                                          and abs(other - linear) < abs(best - linear)):
            best = other
    return clamp(best, 0.0, 1.0)


@helper(fastmath=False)
def release_force(sign, admittance, force_n, mu_s, mu_d, v0, law):
    """The slip force just after a release: the slip root where |dv| = Y F mu_s."""
    a = admittance * force_n
    dmu = mu_s - mu_d
    if law == LAW_EXPONENTIAL:
        x = a * dmu
        if a * dmu > v0:
            for _ in range(12):
                e = math.exp(-x / v0)
                g = x - a * dmu * (1.0 - e)
                dg = 1.0 - a * dmu * e / v0
                if dg < 1e-12:
                    dg = 1e-12
                x -= g / dg
        else:
            x = 0.0
        if x < 0.0:
            x = 0.0
        return -sign * (mu_d + dmu * math.exp(-x / v0)) * force_n
    x = a * dmu - v0
    if x < 0.0:
        x = 0.0
    return -sign * (mu_d + dmu * v0 / (v0 + x)) * force_n


@helper(fastmath=False)
def capture_force(sign, dv_free, admittance, force_n, mu_s, mu_d, v0, law, fold):
    """The slip force just before the slip branch ends (at its fold, or at zero)."""
    if not fold:
        return -sign * mu_s * force_n
    a = admittance * force_n
    dmu = mu_s - mu_d
    if law == LAW_EXPONENTIAL:
        ratio = a * dmu / v0
        x = v0 * math.log(ratio) if ratio > 1.0 else 0.0
        return -sign * (mu_d + dmu * math.exp(-x / v0)) * force_n
    x = 0.5 * (abs(dv_free) - a * mu_d - v0)
    if x < 0.0:
        x = 0.0
    return -sign * (mu_d + dmu * v0 / (v0 + x)) * force_n


@helper(fastmath=False)
def transition(release, dv_free, admittance, force_n, mu_s, mu_d, v0, law, f_now,
               f_prev, sign_prev, g2, g1, g0, fold):
    """Forces for the two samples around a stick/slip event between them.

    Each sample's force stands for the half-sample on either side of it. The
    event lies ``tau`` samples before this one (``crossing`` of the demand for a
    release, of the slip margin for a capture). If it lies in this sample's
    half (tau < 1/2) this sample's force is the blend of the old state's force
    (stick at its limit, or slip at the branch end) and the new one; else the
    previous sample should have carried the new force for its last
    (tau - 1/2): that share is returned as ``retro``, a kick at n-1.
    Returns (kick now, retro, tau).
    """
    tau = crossing(g2, g1, g0)
    sign = 1.0 if dv_free >= 0.0 else -1.0
    if release:
        old = -sign * mu_s * force_n
        new = release_force(sign, admittance, force_n, mu_s, mu_d, v0, law)
    else:
        old = capture_force(sign_prev, dv_free, admittance, force_n, mu_s, mu_d, v0, law,
                            fold)
        new = f_now
    if tau >= 0.5:
        return f_now, (tau - 0.5) * (new - f_prev), tau
    return (0.5 - tau) * old + (0.5 + tau) * f_now, 0.0, tau


@helper(fastmath=False)
def event_forces(release, dv0, dv1, dv2, y0, y1, y2, fn0, fn1, fn2, mu_s, mu_d, v0, law,
                 f_now, f_prev):
    """``transition`` for a sample whose stick state changed, from the solve's inputs
    of this and the two samples before (the demand for a release, the slip
    margin for a capture, located through ``crossing``). Strict IEEE arithmetic:
    both kernels call it and must agree to the last bit. Returns (kick, retro, tau).
    """
    d0, m0, fold = slip_margin(dv0, y0, fn0, mu_s, mu_d, v0, law)
    d1, m1, _ = slip_margin(dv1, y1, fn1, mu_s, mu_d, v0, law)
    d2, m2, _ = slip_margin(dv2, y2, fn2, mu_s, mu_d, v0, law)
    if release:
        g2, g1, g0 = d2, d1, d0
    else:
        g2, g1, g0 = m2, m1, m0
    sign_prev = 1.0 if dv1 >= 0.0 else -1.0
    return transition(release, dv0, y0, fn0, mu_s, mu_d, v0, law, f_now, f_prev, sign_prev,
                      g2, g1, g0, fold)


@helper(fastmath=False)
def ear_update(phys, ist, fst, intended_st, clock, tau):
    """One release of a string the ear listens to: move the finger a little.

    The interval since the last release (to a fraction of a sample) is
    compared with the period of the intended pitch (note, bend and tuning:
    ``intended_st`` above the open string). Inside EAR_GATE it is a period of
    Helmholtz motion and its error in semitones, weighted by its length over
    EAR_TIME_S, moves F_EAR; outside (ALF, multiple slips, a transient) nothing
    moves. The coefficients follow in EAR_STEP steps. Returns 1 when they must be
    recomputed.
    """
    interval = float(clock - ist[I_REL_N]) - tau + fst[F_REL_TAU]
    ist[I_REL_N] = clock
    fst[F_REL_TAU] = tau
    period = phys[P_FS] / (phys[P_F1] * math.pow(2.0, intended_st / 12.0))
    ratio = interval / period
    if not (abs(ratio - 1.0) < EAR_GATE):
        ist[I_EAR_OK] = 0
        return 0
    ist[I_EAR_OK] += 1
    if ist[I_EAR_OK] <= EAR_SETTLE:
        return 0
    error_st = 12.0 * math.log2(ratio)
    fst[F_EAR] = clamp(fst[F_EAR] + error_st * interval / (EAR_TIME_S * phys[P_FS]),
                       -EAR_RANGE, EAR_RANGE)
    if abs(fst[F_EAR] - fst[F_EAR_SET]) > EAR_STEP:
        fst[F_EAR_SET] = fst[F_EAR]
        return 1
    return 0


@helper
def ear_reset(ist, fst):
    """A fresh stroke: the finger starts where the note is written."""
    ist[I_EAR_OK] = 0
    ist[I_REL_N] = -(1 << 40)
    fst[F_REL_TAU] = 0.0
    fst[F_EAR] = 0.0
    fst[F_EAR_SET] = 0.0


@helper
def clamp(x, lo, hi):
    """min(max(x, lo), hi), with the builtins' comparisons. The engine's kernels write
    min and max out and convert with np.int64, not int: numba compiles those
    builtins anew for every argument type in every process, a tenth of a cold
    start's compile helpers' time."""
    x = lo if lo > x else x
    return hi if hi < x else x


@helper
def peak_of(peak, a, b):
    """max(peak, |a|, |b|), with the builtin's comparisons (see ``clamp``)."""
    if abs(a) > peak:
        peak = abs(a)
    if abs(b) > peak:
        peak = abs(b)
    return peak


@njit(**KERNEL)
def soft_limit(y):
    ay = abs(y)
    if ay <= LIMIT_KNEE:
        return y
    room = 1.0 - LIMIT_KNEE
    lim = LIMIT_KNEE + room * math.tanh((ay - LIMIT_KNEE) / room)
    return lim if y > 0.0 else -lim


@helper
def clear_bow(ist, fst, hist):
    """The bow's memory: stick state, event history, FIR history, the ear."""
    ist[I_SLIPPING] = 0
    ist[I_STICK] = 0
    ist[I_HPOS] = 0
    for r in (F_DV1, F_DV2, F_Y1, F_Y2, F_FN1, F_FN2, F_FPREV):
        fst[r] = 0.0
    hist[:] = 0.0
    ear_reset(ist, fst)


@njit(**KERNEL)
def clear_state(q, body_state, ist, fst, hist):
    q[:, :] = 0.0
    body_state[:, :] = 0.0
    clear_bow(ist, fst, hist)


@helper(fastmath=False)
def fir_velocity(phys, hist, pos, ntaps):
    """sum_m>=1 tap_m F_(n-m) / Z0: the modes' own recent local response, m/s.

    ``hist`` is a ring of 2 * FIR_MAX written twice (at pos and pos + ntaps), so
    the taps read one contiguous run backwards from pos + ntaps - 1.
    """
    # Four partial sums (taps m, m+1, m+2, m+3 each into their own), then a remainder
    # into the first, added pairwise: a 16-tap sum as one serial chain of adds is the
    # longest latency in a sample. lanes_simd.fir_pass sums in the same order.
    a0 = 0.0
    a1 = 0.0
    a2 = 0.0
    a3 = 0.0
    top = pos + ntaps
    m = 1
    while m + 3 < ntaps:
        a0 += phys[P_FIR0 + m] * hist[top - m]
        a1 += phys[P_FIR0 + m + 1] * hist[top - m - 1]
        a2 += phys[P_FIR0 + m + 2] * hist[top - m - 2]
        a3 += phys[P_FIR0 + m + 3] * hist[top - m - 3]
        m += 4
    while m < ntaps:
        a0 += phys[P_FIR0 + m] * hist[top - m]
        m += 1
    return (a0 + a1) + (a2 + a3)


@helper(fastmath=False)
def add_retro_force(buf, i, j, inv_z0, retro):
    """A retro kick into the FIR ring's slot i and its twin j (strict: both kernels)."""
    buf[i] += retro * inv_z0
    buf[j] = buf[i]


@helper(fastmath=False)
def push_force(hist, pos, ntaps, inv_z0, kick, retro):
    """Record this sample's kick (and a retro addition to the last one) in the ring;
    returns the next position."""
    last = pos - 1 if pos > 0 else ntaps - 1
    if retro != 0.0:
        add_retro_force(hist, last, last + ntaps, inv_z0, retro)
    hist[pos] = kick * inv_z0
    hist[pos + ntaps] = hist[pos]
    return pos + 1 if pos + 1 < ntaps else 0


@njit(**KERNEL)
def process_block(n, phys, coef, q, ist, fst, ctl, alpha, targets, t_base, t_stride,
                  body, body_state, body_scale, bridge_scale, hist,
                  out_body, out_bridge, out_start, accumulate, probe_v, probe_stick,
                  snap_every, snap, snap_len):
    """Advance one string ``n`` samples; returns the peak |output| (full scale).

    targets[t_base + i * t_stride, c]: the value control c moves toward at
    sample i (t_stride 0: one row for the whole call, as the engine does
    between events; 1: a row per sample, as gestures do). Writes (or, with
    ``accumulate``, adds to) ``out_body`` and ``out_bridge`` (full-scale
    floats), and writes ``probe_v`` (bow-point string velocity, m/s) and
    ``probe_stick`` (1 stick, 0 slip or bow off), at indices
    out_start..out_start+n-1. Whole arrays and offsets rather than slices, so
    that the engine and a single string call one compiled signature.
    ``hist`` (2 * FIR_MAX) is the bow's force history. Every ``snap_every``
    samples (0: never) the modal amplitudes (m) are copied into the next row of
    ``snap``, with the vibrating length and bow distance (m) in
    ``snap_len[row, 0:2]``.
    """
    mu_s = phys[P_MUS]
    mu_d = phys[P_MUD]
    v0 = phys[P_V0]
    law = int(phys[P_LAW])
    direct = phys[P_BODY_DIRECT]
    inv_z0 = phys[P_INV_Z0]
    ntaps = int(phys[P_NFIR])
    nbody = body.shape[0]
    peak = 0.0
    # The bow's kick along phi is added into the modes by the next sample's pass (one
    # sweep over the modes per sample, not two): ``pend`` is the kick still owed to
    # q[parity]. Whatever reads q between samples (the control tick's retune, a
    # snapshot, the block's end) gets it added first.
    pend = 0.0
    for i in range(n):
        row = t_base + i * t_stride
        for c in range(N_CTL):
            d = targets[row, c] - ctl[c]
            ctl[c] = targets[row, c] if abs(d) < CTL_SNAP else ctl[c] + alpha[c] * d
        if ist[I_COUNTER] % CONTROL_TICK == 0 or ist[I_DIRTY] == 1:
            pend = add_kick(q, coef, ist[I_PARITY], ist[I_MACT], pend)
            _control_tick(phys, coef, q, ist, fst, ctl, body_state)
        # 2-D indexing, not row views: a view made per sample costs two atomic
        # reference-count updates, which was half the per-sample time.
        par = ist[I_PARITY]
        old = 1 - par
        mact = ist[I_MACT]
        vf = 0.0
        br = 0.0
        for j in range(mact):
            cur = q[par, j] + pend * coef[C_PHI, j]
            q[par, j] = cur
            t = coef[C_A, j] * cur - coef[C_B, j] * q[old, j]
            vf += coef[C_PHI, j] * (t - q[old, j])
            br += coef[C_W, j] * t
            q[old, j] = t
        vh = vf - fir_velocity(phys, hist, ist[I_HPOS], ntaps)
        force = ctl[K_FORCE] * clamp(ctl[K_CONTACT], 0.0, 1.0)
        vbow = ctl[K_SPEED]
        y = fst[F_Y]
        dv = vh - vbow
        f_str, sticking, slipping = friction_force(dv, y, force, mu_s, mu_d, v0, law,
                                                   ist[I_SLIPPING])
        kick = f_str
        retro = 0.0
        release = ist[I_STICK] == 1 and slipping == 1
        if release or (ist[I_SLIPPING] == 1 and sticking == 1):
            kick, retro, tau = event_forces(release, dv, fst[F_DV1], fst[F_DV2], y, fst[F_Y1],
                                            fst[F_Y2], force, fst[F_FN1], fst[F_FN2], mu_s,
                                            mu_d, v0, law, f_str, fst[F_FPREV])
            if release and phys[P_EAR] > 0.5:
                if ear_update(phys, ist, fst, ctl[K_PITCH], ist[I_COUNTER], tau) == 1:
                    ist[I_DIRTY] = 1
        fst[F_DV2] = fst[F_DV1]
        fst[F_DV1] = dv
        fst[F_Y2] = fst[F_Y1]
        fst[F_Y1] = y
        fst[F_FN2] = fst[F_FN1]
        fst[F_FN1] = force
        fst[F_FPREV] = kick
        ist[I_SLIPPING] = slipping
        ist[I_STICK] = sticking
        if retro != 0.0:
            apply_retro(q, coef, par, old, mact, retro)
        pend = kick
        ist[I_HPOS] = push_force(hist, ist[I_HPOS], ntaps, inv_z0, kick, retro)
        bridge = br + kick * fst[F_SWPHI] + retro * fst[F_SAWPHI]
        ist[I_PARITY] = 1 - par
        # Body: parallel resonators driven by the bridge force.
        yb = direct * bridge
        for r in range(nbody):
            y = body[r, B_B0] * bridge + body_state[r, 0]
            body_state[r, 0] = body[r, B_B1] * bridge - body[r, B_A1] * y + body_state[r, 1]
            body_state[r, 1] = body[r, B_B2] * bridge - body[r, B_A2] * y
            yb += y
        vel = vh + fst[F_Y] * f_str
        if not (abs(bridge) < STATE_LIMIT and abs(yb) < STATE_LIMIT):
            # Never let a broken state reach the output (kernels clamp, never raise).
            clear_state(q, body_state, ist, fst, hist)
            pend = 0.0
            ist[I_RESETS] += 1
            bridge = 0.0
            yb = 0.0
            vel = vbow
        gain = fst[F_GAIN] + GAIN_ALPHA * (fst[F_GAIN_TGT] - fst[F_GAIN])
        fst[F_GAIN] = gain
        ob = soft_limit(gain * bridge_scale * bridge)
        oy = soft_limit(gain * body_scale * yb)
        o = out_start + i
        if accumulate:
            out_bridge[o] += ob
            out_body[o] += oy
        else:
            out_bridge[o] = ob
            out_body[o] = oy
        peak = peak_of(peak, ob, oy)
        probe_v[o] = vel
        probe_stick[o] = sticking
        if snap_every > 0 and ist[I_COUNTER] % snap_every == 0 and ist[I_SNAP] < snap.shape[0]:
            srow = ist[I_SNAP]
            now = ist[I_PARITY]
            pend = add_kick(q, coef, now, mact, pend)
            for j in range(snap.shape[1]):
                snap[srow, j] = q[now, j] / coef[C_SCALE, j] if j < mact else 0.0
            snap_len[srow, 0] = fst[F_LVIB]
            snap_len[srow, 1] = fst[F_XB]
            ist[I_SNAP] = srow + 1
        ist[I_COUNTER] += 1
    add_kick(q, coef, ist[I_PARITY], ist[I_MACT], pend)
    return peak


@helper
def add_kick(q, coef, cur, mact, kick):
    """The kick (N) owed to q[cur], along phi; returns 0.0 (nothing owed any more)."""
    if kick != 0.0:
        for j in range(mact):
            q[cur, j] += kick * coef[C_PHI, j]
    return 0.0


@helper(fastmath=False)
def apply_retro(q, coef, cur, nxt, mact, retro):
    """A kick ``retro`` (N) that belonged to the previous sample: into q_n, and what
    the recursion would have carried of it into q_n+1."""
    for j in range(mact):
        x = retro * coef[C_PHI, j]
        q[cur, j] += x
        q[nxt, j] += coef[C_A, j] * x


@njit(**KERNEL)
def _control_tick(phys, coef, q, ist, fst, ctl, body_state):
    """Work done every CONTROL_TICK samples: coefficients, gain target, denormals."""
    pitch = ctl[K_PITCH] + fst[F_EAR_SET]
    beta = ctl[K_BETA]
    if (ist[I_DIRTY] == 1 or abs(pitch - fst[F_PITCH]) > PITCH_EPS
            or abs(beta - fst[F_BETA]) > BETA_EPS):
        old_mact = ist[I_MACT]
        update_modes(phys, coef, ist, fst, pitch, beta)
        for j in range(ist[I_MACT]):
            q[0, j] *= coef[C_RATIO, j]
            q[1, j] *= coef[C_RATIO, j]
        for j in range(ist[I_MACT], old_mact):
            q[0, j] = 0.0
            q[1, j] = 0.0
        ist[I_DIRTY] = 0
    # dB -> linear costs a pow, so it is done per tick; the linear gain is then
    # smoothed per sample (GAIN_ALPHA) so the steps never reach the output.
    fst[F_GAIN_TGT] = math.pow(10.0, ctl[K_GAIN_DB] / 20.0)
    mact = ist[I_MACT]
    for r in range(2):
        for j in range(mact):
            if abs(q[r, j]) < DENORMAL_FLOOR:
                q[r, j] = 0.0
    # The body resonators ring down too; subnormal states would be ~100x slower.
    for r in range(body_state.shape[0]):
        for c in range(2):
            if abs(body_state[r, c]) < DENORMAL_FLOOR:
                body_state[r, c] = 0.0


@njit(**KERNEL)
def string_energy_j(phys, coef, q, ist):
    """Energy stored in the string (J), the recursion's exact invariant.

    For ``q+ = a q - b q-`` the quantity ``q^2 - a q q- + b q-^2`` shrinks by
    exactly ``b`` per sample; in scaled coordinates, times k e^(-sigma k), it is
    the mode's energy (exact for an undamped mode).
    """
    k = 1.0 / phys[P_FS]
    cur = q[ist[I_PARITY]]
    prev = q[1 - ist[I_PARITY]]
    e = 0.0
    for j in range(ist[I_MACT]):
        inv = cur[j] * cur[j] - coef[C_A, j] * cur[j] * prev[j] + coef[C_B, j] * prev[j] * prev[j]
        e += k * math.sqrt(coef[C_B, j]) * inv
    return e
