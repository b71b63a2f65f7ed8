"""The lanes kernels' numbers: how a chunk of strings is laid out in its arrays.

``lanes`` (modal rows), ``lane_f`` (per-string quantities), ``lane_i`` (per-chunk
integers) and ``body_lanes`` (resonator rows), as functions of the chunk width, with
the Python-side helpers that size and fill them. One definition, read by the
lanes kernels (``lanes_simd``, ``string_lanes``) and by the engine that allocates
the arrays. Plain numbers and numpy: nothing here imports numba. The width itself
comes from the compile target (``lanes_simd.LANES``), or from whatever built the
kernels being run.
"""

import numpy as np

from . import modal_layout as _S

GROUP = 4          # modes per loop trip, each with its own accumulators (hides FMA latency)
R_STATE0 = 0       # float64: the state rows; float32: q
R_STATE1 = 1       # float32: d = q - q-
R_A = 2            # float64: a; float32: g = 1 - b
R_B = 3            # float64: b; float32: c = 1 + b - a
R_PHI = 4
R_W = 5
ROWS = 6
# float32 modal states below this are flushed (its DENORMAL_FLOOR: 1e-200 is 0 there).
DENORMAL_FLOOR32 = 1e-30
# ... and a float32 chunk's friction kicks below this (N, some 400 dB under playing
# forces) are not added: see modal_pass.
KICK_FLOOR32_N = 1e-20


def mode_stride(width: int) -> int:
    """Values per mode in a ``lanes`` row."""
    return ROWS * width


# --- lane_f: a chunk's per-string scalars, one block of L values per quantity -----------
# The numbers below count quantities: quantity k of lane l sits at k * L + l.
(LF_KICK,     # pending friction force (N), added along phi in the next modal pass
 LF_VF,       # the modal pass's sums: sum phi (q+ - q-) (m/s), then sum w q+ (N)
 LF_BR,
 LF_VH,       # the history velocity: VF minus the modes' local response (fir_pass)
 LF_BRIDGE,   # this sample's bridge force (the body's input), N
 LF_DIRECT,   # each string's direct share of the bridge force in the body output
 LF_YB,       # the body output
 LF_VEL,      # this sample's bow-point velocity (the probe), m/s
 LF_STICK,    # 1.0 while the bow sticks this sample
 LF_STICK1,   # ... and the sample before
 LF_SLIP,     # 1.0 while the friction solve is on its slip branch (hysteresis)
 LF_SOLVE,    # 1.0 for a sounding string on the hyperbolic law (the bow pass solves it)
 LF_EVENT,    # 1.0 where the stick state changed this sample (transition_lanes)
 LF_Y,        # per string, copied from phys / fst for the bow pass: admittance (s/kg),
 LF_MUS,      # friction law constants,
 LF_MUD,
 LF_V0,
 LF_SWPHI,    # bridge force per unit kick, and per unit retro kick
 LF_SAWPHI,
 LF_INV_Z0,   # 1 / Z0: the FIR history holds F / Z0
 LF_FPREV,    # the force kicked one sample ago
 LF_DV0,      # the solve's inputs now and one, two samples ago (string_modal F_DV1..)
 LF_DV1,
 LF_DV2,
 LF_Y1,
 LF_Y2,
 LF_FN0,
 LF_FN1,
 LF_FN2,
 LF_GAIN_DB,  # the output gain (dB) F_GAIN_TGT was made for
 LF_ON,       # 1.0 while the lane's string sounds
 LF_GAIN,     # smoothed linear output gain (string_modal F_GAIN) and its target
 LF_GAIN_TGT,
 LF_PEAK,     # largest |output| this block
 LF_MIX,      # [0] bridge, [1] body: the chunk's output sums
 N_QUANTITIES) = range(36)
LF_CTL = N_QUANTITIES                  # + k: smoothed control k (string_modal K_*)
LF_TGT = LF_CTL + _S.N_CTL             # + k: its target
LF_ALPHA = LF_TGT + _S.N_CTL           # + k: its smoothing coefficient
LF_HIST = LF_ALPHA + _S.N_CTL          # + slot: the FIR ring, 2 FIR_MAX slots
LF_TAPS = LF_HIST + 2 * _S.FIR_MAX     # + m: each string's FIR tap m (P_FIR0 + m)
N_LANE_Q = LF_TAPS + _S.FIR_MAX        # quantities per chunk


def lane_f_size(width: int) -> int:
    """Values per row of ``lane_f`` for chunks of ``width`` strings."""
    return N_LANE_Q * width


# --- the body bank of a chunk's strings (float64 at either precision) ---------------------
B_B0, B_B1, B_B2, B_A1, B_A2, B_S0, B_S1 = range(7)
BODY_ROWS = 7                       # per resonator: b0 b1 b2 a1 a2, then the two states


def body_stride(width: int) -> int:
    """Values per resonator in a ``body_lanes`` row."""
    return BODY_ROWS * width


# --- lane_i: per-chunk integers (lane_f's layout is in lanes_simd) -------------------
LI_PARITY = 0          # which state row holds the current displacement (float64)
LI_GROUPS = 1          # mode groups the pass runs (GROUP modes each)
LI_EXP = 2             # lanes on the exponential friction law (solved by the scalar routine)
LI_CLOCK = 3           # the engine's sample clock (set by the caller): control ticks fall on it
LI_DIRTY = 4           # 1 while a sounding lane waits for its coefficients (I_DIRTY)
LI_HPOS = 5            # next slot of the chunk's FIR rings (string_modal I_HPOS)
LI_ON = 6              # LI_ON + l: 1 while lane l sounds


def lane_i_size(width: int) -> int:
    """Values per row of ``lane_i`` for chunks of ``width`` strings."""
    return LI_ON + width


def chunk_count(voices: int, width: int) -> int:
    return (voices + width - 1) // width


def aligned_zeros(shape, align_bytes: int = 64, dtype=np.float64):
    """Zeros whose first element sits on a cache-line boundary.

    A 64-byte vector load from an address that is not 64-byte aligned spans two
    cache lines: the modal pass ran 1.6x slower on numpy's default alignment.
    """
    count = int(np.prod(shape))
    size = np.dtype(dtype).itemsize
    buf = np.zeros(count + align_bytes // size, dtype=dtype)
    skip = (-buf.ctypes.data % align_bytes) // size
    return buf[skip:skip + count].reshape(shape)


def padded_modes(modes: int) -> int:
    return max(GROUP, (modes + GROUP - 1) // GROUP * GROUP)


def load_bodies(designs, phys, body_lanes, lane_f, width):
    """[main thread] Each string's body resonators (``body.design`` rows) into its lane.

    A string with fewer resonators than the widest leaves the rest at zero (silent).
    """
    for v, design in enumerate(designs):
        c, lane = divmod(v, width)
        for r in range(design.shape[0]):
            for k in range(_S.N_BODY_COEF):
                body_lanes[c, r * body_stride(width) + k * width + lane] = design[r, k]
        lane_f[c, LF_DIRECT * width + lane] = phys[v, _S.P_BODY_DIRECT]
