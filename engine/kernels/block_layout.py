"""The engine block's numbers: event rows, parameter ids, the voice and engine arrays.

One definition, read by ``engine_block`` (the compiled block), by the engine layer
(``engine.events``, ``model.params``, ``runtime.engine``) and by the adapters. Plain
numbers: nothing here imports numba, so reading them does not load the compiler.
"""

# --- event columns and kinds (same numbers as engine.events) ---------------------
EV_OFFSET = 0
EV_KIND = 1
EV_CHANNEL = 2
EV_KEY = 3
EV_NOTE_ID = 4
EV_PARAM = 5
EV_VALUE = 6
EV_FIELDS = 7
NOTE_ON = 1
NOTE_OFF = 2
PARAM = 3
EXPRESSION = 4
ALL_NOTES_OFF = 5
ALL_SOUND_OFF = 6
EXPR_PRESSURE = 0
EXPR_BRIGHTNESS = 1
EXPR_TUNING = 2

# --- parameter ids: the one definition (engine.params names them and adds ranges,
# defaults and units; the ids of the kernel controls are their slots in string_modal) --
P_FORCE = 0
P_SPEED = 1
P_BETA = 2
P_PITCH = 3
P_CONTACT = 4
P_GAIN = 5
P_BEND = 6
P_DIRECTION = 7
P_VEL_SENS = 8
P_PRESSURE_FORCE = 9
P_INTONATION = 10
N_PARAMS = 11

# --- vinfo: per-voice integers ---------------------------------------------------------
V_STATE = 0        # IDLE, HELD or RELEASED
V_NOTE_ID = 1
V_KEY = 2
V_CHANNEL = 3
V_SERIAL = 4       # note-on serial number (age)
V_START = 5        # absolute sample of the note-on
N_VINFO = 6
IDLE = 0
HELD = 1
RELEASED = 2

# --- vflt: per-voice floats ---------------------------------------------------------------
VF_VELOCITY = 0
VF_PRESSURE = 1    # -1: not set
VF_BRIGHT = 2      # -1: not set
VF_TUNING = 3      # semitones
VF_OPEN_KEY = 4    # fractional MIDI key of the open string
VF_PEAK = 5        # peak |output| since the last idle-grid point (F_IDLE_WINDOW)
VF_FORCE_SCALE = 6  # player's bowing: this string's Z0 over the instrument's lowest string's
N_VFLT = 7

# --- eng: engine integers; efl: engine floats -----------------------------------------------
E_MODE = 0         # MODE_STRINGS or MODE_POLY
E_RELEASE = 1      # RELEASE_LIFT or RELEASE_STOP
E_OUTPUT = 2       # 0 body, 1 bridge
E_SERIAL = 3       # note-ons so far
E_SAMPLE = 4       # samples processed since reset
E_VOICES = 5       # voices in use
E_BOWING = 6       # BOWING_PLAYER or BOWING_FIXED
N_ENG = 7
MODE_STRINGS = 0
MODE_POLY = 1
RELEASE_LIFT = 0
RELEASE_STOP = 1
BOWING_PLAYER = 0
BOWING_FIXED = 1

F_CHORD_SAMPLES = 0    # notes starting this close together are a chord (double stop)
F_MAX_STOP = 1         # semitones a string can be stopped
F_LEGATO_STOP = 2      # a legato line stays on its string up to this stop
F_IDLE_LEVEL = 3       # a released voice quieter than this (full scale) goes idle
F_IDLE_WINDOW = 4      # ... for one whole window of this many samples of a fixed grid
F_DEFAULT = 5          # efl[F_DEFAULT + id]: parameter id's default (from the parameter table)
N_EFL = F_DEFAULT + N_PARAMS

BRIGHT_BETA_FAR = 0.25     # brightness 0: the bow this far from the bridge (beta)
BRIGHT_BETA_NEAR = 0.03    # brightness 1: this close

DEFAULT_VELOCITY = 0.5     # a note-on's velocity that is not a number: the controls as set
TUNING_RANGE = 48.0        # the tuning expression's range, semitones either way
WHOLE_LIMIT = 9007199254740992.0   # 2**53: larger event fields are no ids (np.int64 of
                                   # NaN, inf or beyond 2**63 is undefined)
