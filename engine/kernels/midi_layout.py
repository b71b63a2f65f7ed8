"""The compiled MIDI translator's numbers: MIDI bytes, the ``maps`` / ``tstate`` /
``tfloat`` layouts (described in ``midi_kernel``) and the translation's constants.

One definition, read by ``midi_kernel`` (the compiled translator), by the Python
translator (``midi.translator``) and by ``midi.rt_tables``, which fills the arrays.
Plain numbers: nothing here imports numba, so reading them does not load the
compiler.
"""

# The event row layout and kinds, and the pitch-bend parameter id, as the engine block has them.
from .block_layout import (ALL_NOTES_OFF, ALL_SOUND_OFF, EV_CHANNEL, EV_FIELDS, EV_KEY,  # noqa: F401
                           EV_KIND, EV_NOTE_ID, EV_OFFSET, EV_PARAM, EV_VALUE, EXPR_TUNING,
                           EXPRESSION, NOTE_OFF, NOTE_ON, N_PARAMS, PARAM,
                           P_BEND as P_PITCH_BEND)

# --- MIDI status bytes (high nibble; the low nibble is the channel) -----------------
STATUS_NOTE_OFF = 0x80
STATUS_NOTE_ON = 0x90
STATUS_POLY_PRESSURE = 0xA0
STATUS_CONTROL_CHANGE = 0xB0
STATUS_PROGRAM_CHANGE = 0xC0
STATUS_CHANNEL_PRESSURE = 0xD0
STATUS_PITCH_BEND = 0xE0
STATUS_SYSTEM = 0xF0          # 0xF0..0xFF: system messages, ignored
STATUS_BIT = 0x80             # set in a status byte, clear in a data byte
STATUS_TYPE_MASK = 0xF0
STATUS_CHANNEL_MASK = 0x0F
DATA_BITS = 7                 # pitch bend: value = lsb | msb << 7
MSG_LEN_SHORT = 2             # program change, channel pressure
MSG_LEN_LONG = 3              # every other channel message

# MIDI numbers the compiled translator reads; engine/midi.py imports them from here
# (one definition: the engine layer reads the kernel layer, never the other way).
N_CHANNELS = 16
N_KEYS = 128
MIDI_DATA_MAX = 127.0                        # 7-bit data byte
PITCH_BEND_MIN = -8192                       # mido's pitchwheel range
PITCH_BEND_MAX = 8191
PITCH_BEND_OFFSET = -PITCH_BEND_MIN          # 14-bit value 8192 is bend 0
RELEASE_VELOCITY_DEFAULT = 64                # note-on velocity 0 = note-off velocity 64
RETRIGGER_RELEASE_VELOCITY = 0               # old note ended by a second note-on
RPN_PBS_MSB, RPN_PBS_LSB = 0, 0              # RPN 0: pitch-bend sensitivity
RPN_NULL_MSB, RPN_NULL_LSB = 127, 127
CENTS_PER_SEMITONE = 100.0
MPE_MASTER_CHANNEL = 0                       # lower zone: master 0, members 1..15
MPE_BEND_RANGE_MAX = 96.0                    # semitones; MPE 1.0 allows up to 96
CC_COUNT = N_KEYS                            # controller numbers 0..127

CC_DATA_ENTRY_MSB = 6
CC_DATA_ENTRY_LSB = 38
CC_NRPN_LSB = 98
CC_NRPN_MSB = 99
CC_RPN_LSB = 100
CC_RPN_MSB = 101
CC_SUSTAIN = 64              # the pedals that hold notes (the live MIDI ring never drops them)
CC_SOSTENUTO = 66
CC_ALL_SOUND_OFF = 120          # 120..127: channel mode messages
CC_RESET_ALL_CONTROLLERS = 121
CC_ALL_NOTES_OFF = 123
CC_OMNI_OFF = 124                            # 124..127 end all notes too
CC_POLY_ON = 127

# Copies of engine-layer values (checked by engine.midi_rt.kernel_numbers_disagree).
PITCH_BEND_RANGE_MAX = 48.0                  # params: pitch_bend_semitones max
N_EXPRESSIONS = 3                            # events.EXPRESSIONS: pressure, brightness, tuning
PITCH_BEND_PARAM_MIN = -48.0                 # params: pitch_bend_semitones range
PITCH_BEND_PARAM_MAX = 48.0
TUNING_MIN, TUNING_MAX = -96.0, 96.0         # midi.EXPRESSION_RANGES["tuning"], semitones
NONE = -1                                    # no channel / key / note id / param / row

# --- maps: one row per mapping ------------------------------------------------------------
MAP_SOURCE = 0
MAP_CC = 1
MAP_TARGET_KIND = 2
MAP_TARGET_ID = 3
MAP_MIN = 4
MAP_MAX = 5
MAP_CURVE = 6
MAP_INVERT = 7
MAP_IS_SIGN = 8
MAP_TARGET_LO = 9
MAP_TARGET_HI = 10
N_MAP_FIELDS = 11

SRC_CC = 0
SRC_CHANNEL_PRESSURE = 1
SRC_POLY_PRESSURE = 2
SRC_PITCH_BEND = 3
SOURCE_CODES = {"cc": SRC_CC, "channel_pressure": SRC_CHANNEL_PRESSURE,
                "poly_pressure": SRC_POLY_PRESSURE, "pitch_bend": SRC_PITCH_BEND}

CURVE_LINEAR = 0
CURVE_EXPONENTIAL = 1
CURVE_SQUARED = 2
CURVE_CODES = {"linear": CURVE_LINEAR, "exponential": CURVE_EXPONENTIAL,
               "squared": CURVE_SQUARED}

# --- tstate layout ------------------------------------------------------------------------
N_SLOTS = N_EXPRESSIONS + N_PARAMS          # MPE member-state slot codes
N_NOTE_CELLS = N_CHANNELS * N_KEYS
LAYOUT_MAGIC = 0x4D49444B0001               # "MIDK", layout version 1

T_LAYOUT = 0
T_MPE = 1
T_N_MAPS = 2
T_NEXT_NOTE_ID = 3
T_DROPPED = 4
T_ROW_CHANNEL_PRESSURE = 5
T_ROW_POLY_PRESSURE = 6
T_ROW_PITCH_BEND = 7
T_BY_CC = 8
T_RPN_MSB = T_BY_CC + CC_COUNT
T_RPN_LSB = T_RPN_MSB + N_CHANNELS
T_BEND_SEMIS = T_RPN_LSB + N_CHANNELS
T_NOTE_ID = T_BEND_SEMIS + N_CHANNELS
T_NOTE_NEXT = T_NOTE_ID + N_NOTE_CELLS
T_NOTE_PREV = T_NOTE_NEXT + N_NOTE_CELLS
T_NOTE_HEAD = T_NOTE_PREV + N_NOTE_CELLS
T_NOTE_TAIL = T_NOTE_HEAD + N_CHANNELS
T_MEMBER_COUNT = T_NOTE_TAIL + N_CHANNELS
T_MEMBER_ORDER = T_MEMBER_COUNT + N_CHANNELS
T_MEMBER_PRESENT = T_MEMBER_ORDER + N_CHANNELS * N_SLOTS
T_SIZE = T_MEMBER_PRESENT + N_CHANNELS * N_SLOTS

# --- tfloat layout ------------------------------------------------------------------------
F_BEND_RANGE_DEFAULT = 0
F_MPE_BEND_RANGE_DEFAULT = 1
F_BEND = 2
F_BEND_RANGE = F_BEND + N_CHANNELS
F_MEMBER_VALUE = F_BEND_RANGE + N_CHANNELS
F_SIZE = F_MEMBER_VALUE + N_CHANNELS * N_SLOTS
