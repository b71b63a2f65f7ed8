"""The one-string kernel's numbers: the layouts of its arrays and its constants.

``phys`` (per-string constants), ``ist`` / ``fst`` (integer and float state),
``coef`` rows, body resonator rows and the control slots, with the constants the
kernel's physics uses. One definition, read by ``string_modal`` and the lanes
kernels, and by the model and engine layers that build these arrays. Plain numbers:
nothing here imports numba, so reading them does not load the compiler.
"""

# --- phys: per-string constants (float64) -------------------------------------
P_LEN = 0          # open vibrating length (bridge to nut), m
P_F1 = 1           # open-string fundamental (the first partial), Hz
P_TENSION = 2      # N
P_MU = 3           # linear density, kg/m
P_B = 4            # inharmonicity of the open string
P_SIG0 = 5         # decay rate at 0 Hz, 1/s
P_SIG1 = 6         # decay-rate slope, 1/s per Hz^2
P_FS = 7           # sample rate, Hz
P_FCUT = 8         # top of the modal band, Hz
P_MUS = 9          # static friction coefficient
P_MUD = 10         # dynamic friction coefficient (plateau)
P_V0 = 11          # friction velocity scale, m/s
P_LAW = 12         # LAW_HYPERBOLIC or LAW_EXPONENTIAL
P_TAPER = 13       # fraction of fcut where the bridge taper starts
P_BODY_DIRECT = 14  # direct (unresonated) share of the bridge force in the body output
P_BETA_MAX = 15    # cap on the effective bow position
P_BOW_TAPER = 16   # fraction of fcut where the bow coupling (and the FIR's pulse) roll off
P_INV_Z0 = 17      # 1 / Z0, s/kg (the FIR history holds F / Z0)
P_EAR = 18         # intonation by ear: 1 on, 0 off
P_NFIR = 19        # taps of the local-response FIR, lag 0 included
P_FIR0 = 20        # P_FIR0 + m: the FIR's tap m, times 1/Z0 a velocity per newton
FIR_MAX = 64       # taps at most (300 us at 192 kHz is 58)
N_PHYS = P_FIR0 + FIR_MAX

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
I_STICK = 7        # 1 if the last sample stuck
I_HPOS = 8         # next slot of the FIR history ring
I_EAR_OK = 9       # slip intervals in a row that looked like Helmholtz motion
I_REL_N = 10       # sample of the last release (the string's own clock)
N_IST = 11

# --- fst: float state -----------------------------------------------------------
F_PITCH = 0        # pitch (semitones, ear correction included) the coefficients were made for
F_BETA = 1         # bow_beta the coefficients were computed for
F_SAWPHI = 2       # sum a w phi: bridge force at n+1 per unit retro kick at n-1
F_Y = 3            # bow-point admittance seen by this sample's force, s/kg
F_SWPHI = 4        # sum of bridge weight * bow shape (bridge force per unit kick)
F_GAIN = 5         # smoothed linear output gain
F_LVIB = 6         # current vibrating length, m
F_BETA_EFF = 7     # current effective bow position
F_XB = 8           # current bow distance from the bridge, m
F_GAIN_TGT = 9     # linear gain the smoothed gain moves toward
F_DV1 = 10         # the friction solve's inputs one and two samples ago: relative free
F_DV2 = 11         # velocity (m/s), admittance (s/kg), normal force (N); events are
F_Y1 = 12          # located from them (event_forces)
F_Y2 = 13
F_FN1 = 14
F_FN2 = 15
F_FPREV = 16       # force kicked one sample ago, N
F_REL_TAU = 17     # the last release was this many samples before I_REL_N
F_EAR = 18         # the ear's finger correction, semitones (+ sharpens)
F_EAR_SET = 19     # the correction the coefficients use (moves in EAR_STEP steps)
N_FST = 20

# --- coef rows ----------------------------------------------------------------
C_A = 0
C_B = 1
C_PHI = 2          # bow coupling in scaled coordinates (kick per N and read-out)
C_W = 3            # bridge-force weight in scaled coordinates
C_F = 4            # modal frequency, Hz (for probes)
C_SCALE = 5        # lambda: scaled coordinate per metre of modal amplitude
C_RATIO = 6        # new / old lambda of the last update: a state kept across it is scaled by it
N_COEF = 7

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
# A control's one-pole smoother takes its target once within this of it (in the control's
# own unit). Toward 0 it would otherwise only approach it: a bow force fading to 0 N
# sticks at a float64 subnormal (5.9e-322) and keeps kicking subnormal values into the
# modes for ever. 1e-30 N or m/s is nothing audible, and above float32's subnormals.
CTL_SNAP = 1e-30
GAIN_ALPHA = 0.02          # per-sample one-pole toward the tick's linear gain (~1 ms at 48 kHz)

# The ear (intonation like a player's): each slip interval that is within EAR_GATE of
# the intended period is one period of Helmholtz motion; its error moves the finger
# with time constant EAR_TIME_S (tens of ms, as a player corrects). Anything else
# (ALF, multiple slips, a transient) holds the finger where it is.
EAR_GATE = 0.06            # |interval / intended period - 1| below this counts
EAR_TIME_S = 0.04
EAR_SETTLE = 2             # intervals in a row before the ear acts
EAR_RANGE = 1.0            # semitones the finger may move
EAR_STEP = 0.002           # semitones: the coefficients follow in steps (retunes cost trig)
