"""The compiled callback's layout: sizes, counters, table slots, the arrays it reaches.

One definition, read by the callback (jack_rt's kernels), by the two streams
(jack_rt.JackStream, portaudio_rt.PortAudioStream, through callback_stream), by the
MIDI ring's producer (midi_ring) and by the tests. Plain numbers only: nothing here
imports numba, so the layout costs nothing to read.
"""

import numpy as np

MAX_OUTPUTS = 64                 # Engine.activate allows 1..64 channels
BLOCK_RING = 1 << 16             # block durations kept: ~175 s at 48 kHz / 128
POST_RING = 1024                 # main -> audio event rows in flight
MISS_LOG = 256                   # latest irregular frame-time steps kept (frame, periods lost)
OFFLINE_MIDI = 256               # MIDI messages queued for an offline (warm/test) period
OFFLINE_MIDI_BYTES = 8
OFFLINE_BLOCKS = 4               # an offline period may be this many max_blocks long
MIDI_RING = 1 << 14      # rtmidi messages in flight (a burst of 10 000 in one period fits)
MIDI_RING_BYTES = 4      # channel messages are at most 3 bytes
MR_TIME = 0              # mring_t columns: arrival (the ring clock, ns), byte count
MR_SIZE = 1
MR_FIELDS = 2
MR_ROWS_PER_MSG = 2      # event rows a message may need, for the period's budget
MR_DRIFT_NS = 2000       # the period clock follows late callbacks by this much per period
# What pushing one message into the MIDI ring did (rt_kernels._mring_push_c):
MR_PUSHED = 1            # it went in
MR_DROPPED = 0           # the ring was full and the message has no note: dropped, counted
MR_WAIT = 2              # the ring was full and the message ends or starts notes: try again

# --- counters: int64, each written by one thread only ---------------------------------------
C_CALLBACKS = 0          # audio: periods processed
C_XRUNS = 1              # xrun thread: JACK xrun notifications (server-wide)
C_MIDI_EVENTS = 2        # audio: MIDI messages read from the port
C_DROPPED = 3            # audio: event rows that did not fit the period's event array
C_BLOCK_MAX_US = 4       # audio: longest period since start
C_MISSED = 5             # audio: periods skipped (frame time jumped by more than a period)
C_LAST_FRAME = 6         # audio: jack_last_frame_time of the latest period
C_FIRST_FRAME = 7        # audio: ... of the first period
C_STOP_STAGE = 8         # audio: 0 playing, 1 fading (this period), 2 silent
C_POST_TAIL = 9          # audio: rows of the post ring consumed
C_CHUNKED = 10           # audio: periods longer than max_block (processed in chunks)
C_SHUTDOWN = 11          # shutdown thread: the server went away
C_STOP_REQ = 12          # main: 1 = fade out and go silent
C_POST_HEAD = 13         # main: rows of the post ring published
C_OFFLINE = 14           # main: 1 = an offline period (no JACK calls: warm-up, tests)
C_OFFLINE_MIDI = 15      # main: MIDI messages queued for the offline period
C_MISS_EVENTS = 16       # audio: irregular frame-time steps seen (rows written to ``misses``)
# The MIDI ring (rtmidi input -> the callback; single producer, single consumer):
C_MR_HEAD = 17           # MIDI thread: messages published
C_MR_TAIL = 18           # audio: messages consumed (translated, dropped)
C_MR_DROPPED = 19        # audio: note-less messages dropped (more due than a period holds)
C_MR_FULL = 20           # MIDI thread: note-less messages dropped, the ring being full
C_MR_START_NS = 21       # audio: the current period's start on the ring clock (smoothed)
C_MR_DEFERRED = 22       # audio: periods that left note messages for the next one
C_MR_MESSAGES = 23       # audio: ring messages translated
N_COUNTERS = 24

# --- the table handed to the callback as its void* --------------------------------------------
T_FN_PORT_GET_BUFFER = 0
T_FN_MIDI_EVENT_COUNT = 1
T_FN_MIDI_EVENT_GET = 2
T_FN_GET_TIME = 3
T_FN_LAST_FRAME_TIME = 4
T_CLIENT = 5
T_MIDI_PORT = 6          # 0: no MIDI input
T_N_OUT = 7
T_MAX_BLOCK = 8
T_BLOCK_RING = 9
T_POST_RING = 10
# Slots 11..16: the clock (block times of the PortAudio callback, the MIDI ring's period
# clock for both; _native.ring_clock) and the stream's rate.
T_FN_CLOCK = 11          # the clock function's address (0: no clock, durations not measured)
T_CLOCK_ID = 12          # CLOCK_GETTIME: the clock id; QPC: the counter's frequency, Hz
T_RATE_HZ = 13           # the stream's sample rate, frames per second
T_TIMESPEC = 14          # two words: the audio thread's struct timespec (or QPC's count)
T_CLOCK_KIND = 16        # CLOCK_GETTIME or QPC
T_OUT_PORT = 17          # T_OUT_PORT + c: output port c
T_ARRAYS = T_OUT_PORT + MAX_OUTPUTS
DESC = 4                 # per array: address, shape[0], shape[1], shape[2]

# (name, dtype, ndim): every array the callback reaches, in table order
ARRAYS = (
    ("ctr", np.int64, 1), ("ring", np.int64, 1), ("misses", np.int64, 2),
    ("fconst", np.float64, 1),
    ("out", np.float32, 2), ("events", np.float64, 2), ("chunk", np.float64, 2),
    ("post", np.float64, 2), ("midi_ev", np.int64, 1),
    ("omidi_len", np.int64, 2), ("omidi", np.uint8, 2), ("oout", np.float32, 2),
    ("mring_t", np.int64, 2), ("mring_b", np.uint8, 2),
    ("tstate", np.int64, 1), ("tfloat", np.float64, 1), ("maps", np.float64, 2),
    ("order", np.int64, 1), ("phys", np.float64, 2), ("coef", np.float64, 3),
    ("lanes", np.float64, 2), ("lane_i", np.int64, 2), ("lane_f", np.float64, 2),
    ("ist", np.int64, 2), ("fst", np.float64, 2),
    ("ctl", np.float64, 2), ("tgt", np.float64, 2), ("alpha", np.float64, 1),
    ("body_lanes", np.float64, 2), ("vinfo", np.int64, 2),
    ("vflt", np.float64, 2), ("vparam", np.float64, 2), ("chparam", np.float64, 2),
    ("gparam", np.float64, 1), ("eng", np.int64, 1), ("efl", np.float64, 1),
    ("pmin", np.float64, 1), ("pmax", np.float64, 1), ("mix_body", np.float64, 1),
    ("mix_bridge", np.float64, 1), ("probe_v", np.float64, 2),
    ("probe_stick", np.uint8, 2),
)
_SLOT = {name: T_ARRAYS + DESC * i for i, (name, _, _) in enumerate(ARRAYS)}
TABLE_SIZE = T_ARRAYS + DESC * len(ARRAYS)
# Engine arrays, by the attribute names Engine.activate gives them.
ENGINE_ARRAYS = tuple(name for name, _, _ in ARRAYS[ARRAYS.index(("order", np.int64, 1)):])

S_CTR = _SLOT["ctr"]
S_RING = _SLOT["ring"]
S_MISSES = _SLOT["misses"]
S_FCONST = _SLOT["fconst"]
S_OUT = _SLOT["out"]
S_EVENTS = _SLOT["events"]
S_CHUNK = _SLOT["chunk"]
S_POST = _SLOT["post"]
S_MIDI_EV = _SLOT["midi_ev"]
S_OMIDI_LEN = _SLOT["omidi_len"]
S_OMIDI = _SLOT["omidi"]
S_OOUT = _SLOT["oout"]
S_MRING_T = _SLOT["mring_t"]
S_MRING_B = _SLOT["mring_b"]
S_TSTATE = _SLOT["tstate"]
S_TFLOAT = _SLOT["tfloat"]
S_MAPS = _SLOT["maps"]
S_ORDER = _SLOT["order"]
S_PHYS = _SLOT["phys"]
S_COEF = _SLOT["coef"]
S_LANES = _SLOT["lanes"]
S_LANE_I = _SLOT["lane_i"]
S_LANE_F = _SLOT["lane_f"]
S_IST = _SLOT["ist"]
S_FST = _SLOT["fst"]
S_CTL = _SLOT["ctl"]
S_TGT = _SLOT["tgt"]
S_ALPHA = _SLOT["alpha"]
S_BODY_LANES = _SLOT["body_lanes"]
S_VINFO = _SLOT["vinfo"]
S_VFLT = _SLOT["vflt"]
S_VPARAM = _SLOT["vparam"]
S_CHPARAM = _SLOT["chparam"]
S_GPARAM = _SLOT["gparam"]
S_ENG = _SLOT["eng"]
S_EFL = _SLOT["efl"]
S_PMIN = _SLOT["pmin"]
S_PMAX = _SLOT["pmax"]
S_MIX_BODY = _SLOT["mix_body"]
S_MIX_BRIDGE = _SLOT["mix_bridge"]
S_PROBE_V = _SLOT["probe_v"]
S_PROBE_STICK = _SLOT["probe_stick"]

FC_BODY_SCALE = 0
FC_BRIDGE_SCALE = 1
N_FCONST = 2

U32_MASK = 0xFFFFFFFF
OM_TIME = 0              # omidi_len columns: frame in the period, byte count
OM_SIZE = 1

# --- the C entries (rt_kernels.ENTRIES), by key: their exported names in the engine library --
ENTRY_NAMES = {
    "jack_process": "ute_jack_process",
    "jack_process_f32": "ute_jack_process_f32",  # float32 lanes (numba only)
    "jack_xrun": "ute_jack_xrun",
    "jack_shutdown": "ute_jack_shutdown",
    "jack_silent": "ute_jack_silent",
    "pa_process": "ute_pa_process",
    "pa_process_f32": "ute_pa_process_f32",
    "pa_finished": "ute_pa_finished",
    "post": "ute_post",
    "mring_push": "ute_mring_push",
    "translator_reset": "ute_translator_reset",
}
# ... and their C signatures, (result, arguments), in the type codes below: the one
# definition the compiled side (numba types) and the calling side (ctypes) both read.
# JACK: process int(uint32_t nframes, void *table), xrun int(void *counters), shutdown
# void(void *counters), silent void(const char *message) (jack/types.h). PortAudio:
# PaStreamCallback int(const void *in, void *out, unsigned long frames, const
# PaStreamCallbackTimeInfo*, PaStreamCallbackFlags, void *table), finished void(void
# *table) (portaudio.h). The rings' sides: post int64(ctr, post, post_rows, rows, n),
# mring_push int64(ctr, mt, mb, rows, t_ns, msg, size), translator_reset void(tstate,
# n, tfloat, n).
_JACK_PROCESS = ("i32", ("u32", "ptr"))
_PA_PROCESS = ("i32", ("ptr", "ptr", "ulong", "ptr", "ulong", "ptr"))
ENTRY_SIGNATURES = {
    "jack_process": _JACK_PROCESS,
    "jack_process_f32": _JACK_PROCESS,
    "jack_xrun": ("i32", ("ptr",)),
    "jack_shutdown": ("void", ("ptr",)),
    "jack_silent": ("void", ("ptr",)),
    "pa_process": _PA_PROCESS,
    "pa_process_f32": _PA_PROCESS,
    "pa_finished": ("void", ("ptr",)),
    "post": ("i64", ("ptr", "ptr", "i64", "ptr", "i64")),
    "mring_push": ("i64", ("ptr", "ptr", "ptr", "i64", "i64", "ptr", "i64")),
    "translator_reset": ("void", ("ptr", "i64", "ptr", "i64")),
}
LIBRARY_PRECISION = "float64"    # the engine library holds the float64 entries only


def library_entry(key: str) -> bool:
    """Whether the engine library holds entry ``key`` (not the float32 twins)."""
    return not key.endswith("_f32")
