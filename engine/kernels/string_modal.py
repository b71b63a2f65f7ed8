"""Bowed stiff string, modal form, with an implicit stick-slip bow: the block kernel.

Model
-----
Transverse displacement of a string fixed at the bridge (x = 0) and at the
stopping finger (x = L), tension T, linear density mu, inharmonicity B::

    u(x, t) = sum_m phi_m(x) q_m(t),   phi_m(x) = sqrt(2 / (mu L)) sin(m pi x / L)
    q_m'' + 2 sigma_m q_m' + w_m^2 q_m = phi_m(x_bow) F_bow(t)

with mass-normalised shapes (so sum_m q_m'^2 / 2 is the kinetic energy in J),
``f_m = m f_1 sqrt(1 + B m^2)`` (Fletcher's stiff-string partials) and a decay
rate ``sigma(f) = sigma0 + sigma1 f^2`` fitted to T60 at two frequencies.

Each mode advances with the exact two-step recursion of a damped oscillator,
``q+ = a q - b q-`` with ``a = 2 exp(-sigma k) cos(w k)``, ``b = exp(-2 sigma k)``,
so frequency and decay are exact at any sample rate. Modes above ``fcut`` (a
fraction of Nyquist) are left out.

Bow (PHYSICS.md section 3): the bow-point velocity ``v = (q+ - q-) / 2k``
projected on ``phi(x_bow)`` is affine in this sample's friction force,
``v = v_free + Y F``. The force gain is set so that ``Y = 1 / (2 Z0)``, the
admittance of an ideal string at the bow point (a truncated modal sum would give
less, and the Schelleng limits would move). The friction law is intersected with
that line in closed form (hyperbolic law) or by a monotone Newton iteration
(exponential law); while slipping, the slip branch is kept as long as it exists
(hysteresis), never a force from the previous sample.

Bridge force ``T du/dx (0)``, tapered over the top modes so it does not ring
near Nyquist, drives a parallel bank of body resonators.

References: Woodhouse & Galluzzo, Acta Acustica 90 (2004); Bilbao, Numerical
Sound Synthesis (2009) ch. 7; Schelleng, JASA 53 (1973); Kawano et al. (the seed).
"""

import math

from numba import njit

from ._flags import KERNEL, helper

# --- phys: per-string constants (float64) -------------------------------------
P_LEN = 0          # open vibrating length (bridge to nut), m
P_F1 = 1           # open-string fundamental (the first partial), Hz
P_TENSION = 2      # N
P_MU = 3           # linear density, kg/m
P_B = 4            # inharmonicity of the open string
P_SIG0 = 5         # decay rate at 0 Hz, 1/s
P_SIG1 = 6         # decay-rate slope, 1/s per Hz^2
P_FS = 7           # sample rate, Hz
P_FCUT = 8         # highest modal frequency kept, Hz
P_MUS = 9          # static friction coefficient
P_MUD = 10         # dynamic friction coefficient (plateau)
P_V0 = 11          # friction velocity scale, m/s
P_LAW = 12         # LAW_HYPERBOLIC or LAW_EXPONENTIAL
P_TAPER = 13       # fraction of fcut where the bridge taper starts
P_BODY_DIRECT = 14  # direct (unresonated) share of the bridge force in the body output
P_BETA_MAX = 15    # cap on the effective bow position
N_PHYS = 16

LAW_HYPERBOLIC = 0
LAW_EXPONENTIAL = 1

# --- ist: integer state ---------------------------------------------------------
I_COUNTER = 0      # samples processed since reset (drives the control tick)
I_PARITY = 1       # which row of q holds the current displacement
I_MACT = 2         # modes in use
I_SLIPPING = 3     # 1 while on the slip branch
I_SNAP = 4         # next snapshot row
I_RESETS = 5       # safety resets (non-finite state); stays 0 in a healthy engine
I_DIRTY = 6        # 1 forces a coefficient update at the next sample
N_IST = 7

# --- fst: float state -----------------------------------------------------------
F_PITCH = 0        # pitch (semitones) the coefficients were computed for
F_BETA = 1         # bow_beta the coefficients were computed for
F_CGAIN = 2        # force -> modal kick gain
F_Y = 3            # bow-point admittance, s/kg
F_SWPHI = 4        # sum of bridge weight * bow shape (bridge force per unit modal kick)
F_GAIN = 5         # smoothed linear output gain
F_LVIB = 6         # current vibrating length, m
F_BETA_EFF = 7     # current effective bow position
F_XB = 8           # current bow distance from the bridge, m
F_GAIN_TGT = 9     # linear gain the smoothed gain moves toward
N_FST = 10

# --- coef rows ----------------------------------------------------------------
C_A = 0
C_B = 1
C_PHI = 2          # mode shape at the bow point
C_W = 3            # bridge-force weight
C_F = 4            # modal frequency, Hz (for probes)
N_COEF = 5

# --- body: per resonator, transposed direct form II ----------------------------
B_B0 = 0
B_B1 = 1
B_B2 = 2
B_A1 = 3
B_A2 = 4
N_BODY_COEF = 5

# --- control slots (same numbers as engine.params ids) ---------------------------
K_FORCE = 0
K_SPEED = 1
K_BETA = 2
K_PITCH = 3
K_CONTACT = 4
K_GAIN_DB = 5
N_CTL = 6

CONTROL_TICK = 16          # samples between coefficient updates (on the global clock)
PITCH_EPS = 1e-7           # semitones: smaller changes keep the coefficients
BETA_EPS = 1e-8
LIMIT_KNEE = 0.95          # output soft limiter: linear below, tanh above, |y| < 1
STATE_LIMIT = 1e3          # |bridge force| in N beyond which the state is declared broken
DENORMAL_FLOOR = 1e-200    # modal amplitudes below this are flushed (no subnormal slow-down)
GAIN_ALPHA = 0.02          # per-sample one-pole toward the tick's linear gain (~1 ms at 48 kHz)


@njit(**KERNEL)
def update_modes(phys, coef, ist, fst, pitch_st, beta_open):
    """Recompute modal coefficients for a stopped length and bow position.

    Sets the active mode count, the bow admittance and the force gain. Modes
    that drop out (a rising note) are zeroed by the caller's ``q`` handling.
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
    z0 = math.sqrt(tension * mu)
    norm = math.sqrt(2.0 / (mu * length))
    fcut = phys[P_FCUT]
    taper0 = phys[P_TAPER] * fcut
    mmax = coef.shape[1]
    mact = 0
    sum_phi2 = 0.0
    sum_wphi = 0.0
    for j in range(mmax):
        m = j + 1.0
        f = m * f1 * math.sqrt(1.0 + inharm * m * m)
        if f >= fcut:
            break
        sigma = phys[P_SIG0] + phys[P_SIG1] * f * f
        coef[C_A, j] = 2.0 * math.exp(-sigma * k) * math.cos(2.0 * math.pi * f * k)
        coef[C_B, j] = math.exp(-2.0 * sigma * k)
        phi = norm * math.sin(m * math.pi * beta_eff)
        coef[C_PHI, j] = phi
        taper = 1.0
        if f > taper0:
            taper = 0.5 + 0.5 * math.cos(math.pi * (f - taper0) / (fcut - taper0))
        coef[C_W, j] = tension * norm * m * math.pi / length * taper
        coef[C_F, j] = f
        sum_phi2 += phi * phi
        sum_wphi += coef[C_W, j] * phi
        mact = j + 1
    for j in range(mact, mmax):
        for r in range(N_COEF):
            coef[r, j] = 0.0
    ist[I_MACT] = mact
    # Gain chosen so that the bow sees Y = 1/(2 Z0) (see module docstring).
    cgain = k / (z0 * sum_phi2) if sum_phi2 > 0.0 else 0.0
    fst[F_CGAIN] = cgain
    fst[F_Y] = cgain * sum_phi2 / (2.0 * k)
    fst[F_SWPHI] = sum_wphi
    fst[F_PITCH] = pitch_st
    fst[F_BETA] = beta_open
    fst[F_LVIB] = length
    fst[F_BETA_EFF] = beta_eff
    fst[F_XB] = beta_eff * length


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


@njit(**KERNEL)
def clear_state(q, body_state, ist):
    q[:, :] = 0.0
    body_state[:, :] = 0.0
    ist[I_SLIPPING] = 0


@njit(**KERNEL)
def process_block(n, phys, coef, q, ist, fst, ctl, alpha, targets, t_base, t_stride,
                  body, body_state, body_scale, bridge_scale,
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
    Every ``snap_every`` samples (0: never) the modal state is copied into the
    next row of ``snap``, with the vibrating length and bow distance (m) in
    ``snap_len[row, 0:2]``.
    """
    inv2k = 0.5 * phys[P_FS]
    mu_s = phys[P_MUS]
    mu_d = phys[P_MUD]
    v0 = phys[P_V0]
    law = int(phys[P_LAW])
    direct = phys[P_BODY_DIRECT]
    nbody = body.shape[0]
    peak = 0.0
    for i in range(n):
        row = t_base + i * t_stride
        for c in range(N_CTL):
            ctl[c] += alpha[c] * (targets[row, c] - ctl[c])
        if ist[I_COUNTER] % CONTROL_TICK == 0 or ist[I_DIRTY] == 1:
            _control_tick(phys, coef, q, ist, fst, ctl, body_state)
        # 2-D indexing, not row views: a view made per sample costs two atomic
        # reference-count updates, which was half the per-sample time.
        par = ist[I_PARITY]
        old = 1 - par
        mact = ist[I_MACT]
        vf = 0.0
        br = 0.0
        for j in range(mact):
            t = coef[C_A, j] * q[par, j] - coef[C_B, j] * q[old, j]
            vf += coef[C_PHI, j] * (t - q[old, j])
            br += coef[C_W, j] * t
            q[old, j] = t
        vfree = vf * inv2k
        force = ctl[K_FORCE] * clamp(ctl[K_CONTACT], 0.0, 1.0)
        vbow = ctl[K_SPEED]
        f_str, sticking, slipping = friction_force(
            vfree - vbow, fst[F_Y], force, mu_s, mu_d, v0, law, ist[I_SLIPPING])
        ist[I_SLIPPING] = slipping
        g = fst[F_CGAIN] * f_str
        for j in range(mact):
            q[old, j] += g * coef[C_PHI, j]
        bridge = br + g * fst[F_SWPHI]
        ist[I_PARITY] = 1 - par
        # Body: parallel resonators driven by the bridge force.
        yb = direct * bridge
        for r in range(nbody):
            y = body[r, B_B0] * bridge + body_state[r, 0]
            body_state[r, 0] = body[r, B_B1] * bridge - body[r, B_A1] * y + body_state[r, 1]
            body_state[r, 1] = body[r, B_B2] * bridge - body[r, B_A2] * y
            yb += y
        if not (abs(bridge) < STATE_LIMIT and abs(yb) < STATE_LIMIT):
            # Never let a broken state reach the output (kernels clamp, never raise).
            clear_state(q, body_state, ist)
            ist[I_RESETS] += 1
            bridge = 0.0
            yb = 0.0
            vfree = vbow
            f_str = 0.0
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
        probe_v[o] = vfree + fst[F_Y] * f_str
        probe_stick[o] = sticking
        if snap_every > 0 and ist[I_COUNTER] % snap_every == 0 and ist[I_SNAP] < snap.shape[0]:
            srow = ist[I_SNAP]
            now = q[ist[I_PARITY]]
            for j in range(snap.shape[1]):
                snap[srow, j] = now[j]
            snap_len[srow, 0] = fst[F_LVIB]
            snap_len[srow, 1] = fst[F_XB]
            ist[I_SNAP] = srow + 1
        ist[I_COUNTER] += 1
    return peak


@njit(**KERNEL)
def _control_tick(phys, coef, q, ist, fst, ctl, body_state):
    """Work done every CONTROL_TICK samples: coefficients, gain target, denormals."""
    pitch = ctl[K_PITCH]
    beta = ctl[K_BETA]
    if (ist[I_DIRTY] == 1 or abs(pitch - fst[F_PITCH]) > PITCH_EPS
            or abs(beta - fst[F_BETA]) > BETA_EPS):
        old_mact = ist[I_MACT]
        update_modes(phys, coef, ist, fst, pitch, beta)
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
def string_energy_j(coef, q, ist, sample_rate_hz):
    """Energy stored in the string (J), the recursion's exact invariant.

    For ``q+ = a q - b q-`` the quantity ``q^2 - a q q- + b q-^2`` shrinks by
    exactly ``b`` per sample; divided by ``2 k^2`` it is the mode's energy.
    """
    k = 1.0 / sample_rate_hz
    cur = q[ist[I_PARITY]]
    prev = q[1 - ist[I_PARITY]]
    e = 0.0
    for j in range(ist[I_MACT]):
        e += cur[j] * cur[j] - coef[C_A, j] * cur[j] * prev[j] + coef[C_B, j] * prev[j] * prev[j]
    return e / (2.0 * k * k)
