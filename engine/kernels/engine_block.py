"""One engine block as a single compiled call: events, voice allocation, strings, mix.

This is the engine's per-block work (``Engine.process``) compiled into one
function, so that an audio callback -- even one that never takes the GIL --
makes exactly one call per block. It splits the block at event offsets, applies
each event at its sample (note on/off with string or voice assignment,
parameter changes at global / channel / note scope, note expressions, all
notes/sound off), and advances every sounding string with
``string_lanes.process_chunk`` (a chunk of strings per call, in SIMD lanes).

All arrays are owned by ``engine.engine.Engine``; nothing here allocates.

No value a host sends can poison the engine (issue 12, point 8). Every value is
sanitised where it enters the engine's state, here, so the API, the MIDI mapping,
the JACK callback and anything else that writes event rows are covered alike:

- parameter values: NaN keeps the value the scope had (a note's, a channel's or
  the global one: the last good value), +-inf is the range's end, finite values
  are clamped into the range. The ranges (``pmin``, ``pmax``) and defaults
  (``efl[F_DEFAULT + id]``) are arrays the engine builds from the parameter table;
  a global value that is not a number (an array written directly) reads as the
  default;
- note-on: a key that is not a MIDI key 0..127 (NaN, +-inf included) starts no
  note; a NaN velocity is DEFAULT_VELOCITY (the controls as set), +-inf its ends;
- note expressions: NaN keeps the note's last value, +-inf the range's ends;
- event kinds, channels, keys, note and parameter ids that are NaN, +-inf or beyond
  2**53 are -1 (nothing / any); a NaN offset applies at 0, first, like a negative one.

The checks are plain IEEE comparisons and ``math.isnan``: the kernels' fastmath
flags (``_flags.FASTMATH``) never assume finite math, which tests/test_fuzz.py checks.
"""

import math

import numpy as np
from numba import njit, types

from ._flags import KERNEL, PART, helper
from . import string_lanes as SL
from . import string_modal as S
from .part_table import by_address

# The layout: one definition, numba-free (block_layout).
from .block_layout import *  # noqa: E402,F401,F403


@helper
def sanitise(x, lo, hi, fallback):
    """``x`` clamped into [lo, hi]: NaN is ``fallback``, +-inf the range's ends."""
    if math.isnan(x):
        return fallback
    x = lo if lo > x else x
    return hi if hi < x else x


@helper
def whole(x):
    """An event's integer field (kind, channel, key, note id, parameter id): -1 (none,
    any) for NaN, +-inf and magnitudes beyond 2**53."""
    if not (-WHOLE_LIMIT < x < WHOLE_LIMIT):
        return np.int64(-1)
    return np.int64(x)


@helper
def effective(v, pid, vinfo, vparam, chparam, gparam, efl, pmin, pmax):
    """A parameter's value for voice v: note scope, else channel scope, else global
    (NaN marks a note or channel value as not set). Always inside the parameter's
    range; a global value that is not a number reads as the default."""
    val = vparam[v, pid]
    if math.isnan(val):
        ch = vinfo[v, V_CHANNEL]
        if 0 <= ch < chparam.shape[0]:
            val = chparam[ch, pid]
        if math.isnan(val):
            val = gparam[pid]
    return sanitise(val, pmin[pid], pmax[pid], efl[F_DEFAULT + pid])


@helper
def compose(v, tgt, vinfo, vflt, vparam, chparam, gparam, eng, efl, pmin, pmax, phys):
    """Kernel control targets of voice v from its note, its expressions and the parameters.

    With the player's bowing the bow position is a fraction of the stopped length
    (the kernel's is of the open string) and the force is scaled by the string's
    impedance over the lowest string's: every note lands where the controls would
    put the lowest open string in its Schelleng diagram (F / F_max and beta the
    same). The ear (intonation) is switched per voice here too.
    """
    held = vinfo[v, V_STATE] == HELD
    s = effective(v, P_VEL_SENS, vinfo, vparam, chparam, gparam, efl, pmin, pmax)
    vel_gain = 1.0 - s + 2.0 * s * vflt[v, VF_VELOCITY]
    force = effective(v, P_FORCE, vinfo, vparam, chparam, gparam, efl, pmin, pmax)
    if vflt[v, VF_PRESSURE] >= 0.0:
        force = vflt[v, VF_PRESSURE] * effective(v, P_PRESSURE_FORCE, vinfo, vparam, chparam,
                                                 gparam, efl, pmin, pmax)
    direction = effective(v, P_DIRECTION, vinfo, vparam, chparam, gparam, efl, pmin, pmax)
    sign = -1.0 if direction < 0.0 else 1.0
    speed = (sign * effective(v, P_SPEED, vinfo, vparam, chparam, gparam, efl, pmin, pmax)
             * vel_gain)
    beta = effective(v, P_BETA, vinfo, vparam, chparam, gparam, efl, pmin, pmax)
    if vflt[v, VF_BRIGHT] >= 0.0:
        b = vflt[v, VF_BRIGHT]
        beta = BRIGHT_BETA_FAR + (BRIGHT_BETA_NEAR - BRIGHT_BETA_FAR) * b
    pitch = (vinfo[v, V_KEY]
             + effective(v, P_BEND, vinfo, vparam, chparam, gparam, efl, pmin, pmax)
             + vflt[v, VF_TUNING] - vflt[v, VF_OPEN_KEY])
    contact = 1.0
    if not held:
        if eng[E_RELEASE] == RELEASE_LIFT:
            contact = 0.0
        else:
            speed = 0.0
    ear = effective(v, P_INTONATION, vinfo, vparam, chparam, gparam, efl, pmin, pmax)
    phys[v, S.P_EAR] = 1.0 if ear >= 0.5 else 0.0
    tgt[v, P_FORCE] = force * vel_gain
    tgt[v, P_SPEED] = speed
    tgt[v, P_BETA] = beta
    tgt[v, P_PITCH] = pitch
    tgt[v, P_CONTACT] = contact
    tgt[v, P_GAIN] = effective(v, P_GAIN, vinfo, vparam, chparam, gparam, efl, pmin, pmax)
    for c in range(S.N_CTL):
        # Clamped into the ranges; NaN (only from arrays written directly) the default.
        tgt[v, c] = sanitise(tgt[v, c], pmin[c], pmax[c], efl[F_DEFAULT + c])
    if eng[E_BOWING] == BOWING_PLAYER:
        # After the clamps: the ranges are the player's, the kernel's values follow.
        tgt[v, P_FORCE] *= vflt[v, VF_FORCE_SCALE]
        tgt[v, P_BETA] *= math.pow(2.0, -tgt[v, P_PITCH] / 12.0)


@helper
def find_note(note_id, channel, key, vinfo, want_state):
    """Voice holding the note (by id when given, else channel + key), or -1."""
    for v in range(vinfo.shape[0]):
        if vinfo[v, V_STATE] != want_state:
            continue
        if note_id >= 0:
            if vinfo[v, V_NOTE_ID] == note_id:
                return v
        elif vinfo[v, V_KEY] == key and (channel < 0 or vinfo[v, V_CHANNEL] == channel):
            return v
    return -1


OPEN_CHUNK_SEMITONES = 3.0   # a free voice in an empty chunk counts as a chunk this far off


@helper
def _chunk_fit(key, vinfo, nvoices, L):
    """The idle voice whose chunk of ``L`` strings sounds nearest to ``key``, or -1.

    A chunk's modal pass runs as many modes as its lowest string needs, for all
    its lanes: a high note beside a low one pays for the low one's modes. So a
    new note goes where the lowest sounding key is nearest its own (in
    semitones); an empty chunk is taken only when none is within
    OPEN_CHUNK_SEMITONES.
    """
    best = -1
    best_cost = 1e9
    for c in range((nvoices + L - 1) // L):
        free = -1
        lowest = 1e9
        end = (c + 1) * L
        if nvoices < end:
            end = nvoices
        for v in range(c * L, end):
            if vinfo[v, V_STATE] == IDLE:
                if free < 0:
                    free = v
            else:
                if vinfo[v, V_KEY] < lowest:
                    lowest = vinfo[v, V_KEY]
        if free < 0:
            continue
        cost = OPEN_CHUNK_SEMITONES if lowest == 1e9 else abs(key - lowest)
        if cost < best_cost:
            best, best_cost = free, cost
    return best


@njit(**PART)
def allocate_poly(key, vinfo, nvoices, lanes):
    """An idle voice (in the chunk that fits ``key``), else the oldest released, else
    the oldest held."""
    v = _chunk_fit(key, vinfo, nvoices, SL.lanes_of(lanes))
    if v >= 0:
        return v
    best = -1
    for want in (RELEASED, HELD):
        for v in range(nvoices):
            if vinfo[v, V_STATE] == want:
                if best < 0 or vinfo[v, V_SERIAL] < vinfo[best, V_SERIAL]:
                    best = v
        if best >= 0:
            return best
    return 0


@helper
def allocate_string(key, now, vinfo, vflt, efl, nstrings):
    """The string a violinist would use for ``key``.

    First position: the string with the smallest stop >= 0. A legato line (a
    held note older than a chord) stays on its string while the stop is small.
    A double stop (notes starting together) takes the next free string that
    reaches the note. An occupied string is otherwise reused: a finger change.
    Returns -1 if no string reaches the note.
    """
    chord = efl[F_CHORD_SAMPLES]
    # Legato: the most recent held note, if it began before this chord window.
    last = -1
    for v in range(nstrings):
        if vinfo[v, V_STATE] == HELD and (last < 0 or vinfo[v, V_SERIAL] > vinfo[last, V_SERIAL]):
            last = v
    if last >= 0 and now - vinfo[last, V_START] > chord:
        stop = key - vflt[last, VF_OPEN_KEY]
        if -0.1 <= stop <= efl[F_LEGATO_STOP]:
            return last
    best = -1
    best_stop = 1e9
    for v in range(nstrings):
        stop = key - vflt[v, VF_OPEN_KEY]
        if -0.1 <= stop <= efl[F_MAX_STOP] and stop < best_stop:
            best, best_stop = v, stop
    if best < 0:
        return -1
    busy_in_chord = (vinfo[best, V_STATE] == HELD and now - vinfo[best, V_START] <= chord)
    if not busy_in_chord:
        return best
    # Double stop: the free-est string with the next-smallest stop.
    alt = -1
    alt_stop = 1e9
    for v in range(nstrings):
        stop = key - vflt[v, VF_OPEN_KEY]
        if v == best or not (-0.1 <= stop <= efl[F_MAX_STOP]):
            continue
        in_chord = vinfo[v, V_STATE] == HELD and now - vinfo[v, V_START] <= chord
        if not in_chord and stop < alt_stop:
            alt, alt_stop = v, stop
    return alt if alt >= 0 else best


@helper
def start_note(v, ev, now, vinfo, vflt, vparam, eng):
    was = vinfo[v, V_STATE]
    eng[E_SERIAL] += 1
    vinfo[v, V_STATE] = HELD
    vinfo[v, V_NOTE_ID] = whole(ev[EV_NOTE_ID])
    vinfo[v, V_KEY] = whole(ev[EV_KEY])
    vinfo[v, V_CHANNEL] = whole(ev[EV_CHANNEL])
    vinfo[v, V_SERIAL] = eng[E_SERIAL]
    vinfo[v, V_START] = now
    vflt[v, VF_VELOCITY] = sanitise(ev[EV_VALUE], 0.0, 1.0, DEFAULT_VELOCITY)
    vflt[v, VF_PRESSURE] = -1.0
    vflt[v, VF_BRIGHT] = -1.0
    vflt[v, VF_TUNING] = 0.0
    vparam[v, :] = np.nan
    return was


@njit(**KERNEL)
def silence_voice(v, vinfo, lanes, lane_f, body_lanes, ist, fst, ctl):
    vinfo[v, V_STATE] = IDLE
    SL.clear_lane(v, lanes, lane_f, body_lanes, ist, fst)
    ctl[v, P_CONTACT] = 0.0
    ist[v, S.I_DIRTY] = 1


@njit(**PART)
def apply_event(ev, now, tgt, vinfo, vflt, vparam, chparam, gparam, eng, efl, pmin, pmax,
                lanes, lane_f, body_lanes, ist, fst, ctl, phys):
    kind = whole(ev[EV_KIND])
    nv = eng[E_VOICES]
    # The voices lo .. hi-1 the event touches get their targets composed again, in
    # one loop at the end: one call site of compose (each inlined call is a copy of
    # its code and of its arrays' reference counting). One exit, no early returns:
    # each return would release the 17 arrays again.
    lo = 0
    hi = 0
    fresh = False
    ch = -1
    if kind == NOTE_ON:
        key = ev[EV_KEY]
        if 0.0 <= key <= 127.0:       # no MIDI key (NaN and +-inf included): no note
            if eng[E_MODE] == MODE_POLY:
                v = allocate_poly(key, vinfo, nv, lanes)
            else:
                v = allocate_string(key, now, vinfo, vflt, efl, nv)
            if v >= 0:
                fresh = start_note(v, ev, now, vinfo, vflt, vparam, eng) == IDLE
                lo, hi = v, v + 1
    elif kind == NOTE_OFF:
        v = find_note(whole(ev[EV_NOTE_ID]), whole(ev[EV_CHANNEL]), whole(ev[EV_KEY]), vinfo,
                      HELD)
        if v >= 0:
            vinfo[v, V_STATE] = RELEASED
            lo, hi = v, v + 1
    elif kind == PARAM:
        pid = whole(ev[EV_PARAM])
        # NaN: the scope keeps its last good value
        if 0 <= pid < gparam.shape[0] and not math.isnan(ev[EV_VALUE]):
            value = S.clamp(ev[EV_VALUE], pmin[pid], pmax[pid])     # +-inf: the range's end
            note_id = whole(ev[EV_NOTE_ID])
            ch = whole(ev[EV_CHANNEL])
            if note_id >= 0:
                v = find_note(note_id, -1, -1, vinfo, HELD)
                if v < 0:
                    v = find_note(note_id, -1, -1, vinfo, RELEASED)
                if v >= 0:
                    vparam[v, pid] = value
            elif 0 <= ch < chparam.shape[0]:
                chparam[ch, pid] = value
            else:
                gparam[pid] = value
                chparam[:, pid] = np.nan
            lo, hi = 0, nv
    elif kind == EXPRESSION:
        v = find_note(whole(ev[EV_NOTE_ID]), whole(ev[EV_CHANNEL]), whole(ev[EV_KEY]), vinfo,
                      HELD)
        if v >= 0 and not math.isnan(ev[EV_VALUE]):     # NaN: the note keeps its last value
            e = whole(ev[EV_PARAM])
            if e == EXPR_PRESSURE:
                vflt[v, VF_PRESSURE] = S.clamp(ev[EV_VALUE], 0.0, 1.0)
            elif e == EXPR_BRIGHTNESS:
                vflt[v, VF_BRIGHT] = S.clamp(ev[EV_VALUE], 0.0, 1.0)
            elif e == EXPR_TUNING:
                vflt[v, VF_TUNING] = S.clamp(ev[EV_VALUE], -TUNING_RANGE, TUNING_RANGE)
            lo, hi = v, v + 1
    elif kind == ALL_NOTES_OFF or kind == ALL_SOUND_OFF:
        ch = whole(ev[EV_CHANNEL])
        lo, hi = 0, nv
    for v in range(lo, hi):
        if kind == PARAM or kind == ALL_NOTES_OFF or kind == ALL_SOUND_OFF:
            if vinfo[v, V_STATE] == IDLE:
                continue
            if kind != PARAM:
                if ch >= 0 and vinfo[v, V_CHANNEL] != ch:
                    continue
                if kind == ALL_SOUND_OFF:
                    silence_voice(v, vinfo, lanes, lane_f, body_lanes, ist, fst, ctl)
                elif vinfo[v, V_STATE] == HELD:
                    vinfo[v, V_STATE] = RELEASED
        compose(v, tgt, vinfo, vflt, vparam, chparam, gparam, eng, efl, pmin, pmax, phys)
    if fresh:
        # A fresh stroke: the finger and bow are placed, not slid there.
        v = lo
        for c in (P_FORCE, P_SPEED, P_BETA, P_PITCH, P_GAIN):
            ctl[v, c] = tgt[v, c]
        ctl[v, P_CONTACT] = 0.0
        ist[v, S.I_DIRTY] = 1


@helper
def sort_key(ev):
    """The event's offset for sorting: a NaN offset sorts first (it applies at 0)."""
    x = ev[EV_OFFSET]
    return -math.inf if math.isnan(x) else x


@helper
def sort_events(events, n, order):
    """Stable insertion sort of event indices by offset (n is small; no allocation)."""
    for i in range(n):
        order[i] = i
    for i in range(1, n):
        j = i
        while j > 0 and sort_key(events[order[j - 1]]) > sort_key(events[order[j]]):
            order[j - 1], order[j] = order[j], order[j - 1]
            j -= 1


@helper
def mark_sounding(c, lane_i, vinfo, nvoices, L):
    """Mark which lanes of chunk ``c`` (``L`` strings) hold a sounding string;
    returns how many do."""
    sounding = 0
    for lane in range(L):
        v = c * L + lane
        on = 1 if v < nvoices and vinfo[v, V_STATE] != IDLE else 0
        lane_i[c, SL.LI_ON + lane] = on
        sounding += on
    return sounding


@helper
def event_offset(ev, frames):
    """The event's sample offset, clamped into the block (NaN: 0, as below 0)."""
    x = ev[EV_OFFSET]
    if not (x >= 1.0):
        return np.int64(0)
    last = frames - 1 if frames > 0 else 0
    if x >= last:
        return np.int64(last)
    return np.int64(x)


@njit(**KERNEL)
def init_voices(gparam, phys, coef, lanes, lane_i, ist, fst, ctl, tgt):
    """[activation] Every voice's controls from the global parameters, its modes and
    its lane coefficients, then each chunk's groups. (Engine.activate and the native
    core's ut_activate both run this.)"""
    nv = ctl.shape[0]
    for v in range(nv):
        for k in range(S.N_CTL):
            ctl[v, k] = gparam[k]
        ctl[v, P_CONTACT] = 0.0
        for k in range(ctl.shape[1]):
            tgt[v, k] = ctl[v, k]
        fst[v, S.F_GAIN] = 1.0
        fst[v, S.F_GAIN_TGT] = 1.0
        S.update_modes(phys[v], coef[v], ist[v], fst[v], ctl[v, P_PITCH], ctl[v, P_BETA])
        L = SL.lanes_of(lanes)
        SL.load_coefficients(v // L, v % L, coef.shape[2], coef[v], lanes)
    for c in range(lane_i.shape[0]):
        SL.update_groups(c, lanes, lane_i, ist, nv)


@njit(**KERNEL)
def reset_engine(vinfo, vflt, vparam, chparam, eng, lanes, lane_i, lane_f, body_lanes, ist,
                 fst, ctl):
    """Silence every voice and forget per-channel and per-note values; the global
    parameters stay. The idle grid and the sample clock start again at 0.
    (Engine.reset and the native core's ut_reset both run this.)"""
    for v in range(ctl.shape[0]):
        silence_voice(v, vinfo, lanes, lane_f, body_lanes, ist, fst, ctl)
        vflt[v, VF_PEAK] = 0.0
    for c in range(lane_i.shape[0]):
        lane_i[c, SL.LI_CLOCK] = 0      # the control ticks' clock (engine_process sets it)
    vparam[:] = np.nan
    chparam[:] = np.nan
    eng[E_SAMPLE] = 0
    eng[E_SERIAL] = 0


# engine_process reaches its parts through the part table (part_table): it compiles
# without them, and nothing below it is optimised again inside it.
process_chunk_by_address = by_address(SL.process_chunk)
apply_event_by_address = by_address(apply_event)
silence_voice_by_address = by_address(silence_voice)


@helper
def idle_died_away(nv, vinfo, vflt, ctl, efl, lanes, lane_f, body_lanes, ist, fst):
    """At a point of the idle grid: released strings, bow off, whose output stayed
    under the idle level for the whole window stop costing time; every string's
    window peak starts again."""
    for v in range(nv):
        if (vinfo[v, V_STATE] == RELEASED and ctl[v, P_CONTACT] < 1e-3
                and vflt[v, VF_PEAK] < efl[F_IDLE_LEVEL]):
            silence_voice_by_address(v, vinfo, lanes, lane_f, body_lanes, ist, fst, ctl)
        vflt[v, VF_PEAK] = 0.0


@njit(**KERNEL)
def engine_process(frames, out, events, n_events, order, phys, coef, lanes, lane_i, lane_f,
                   ist, fst, ctl, tgt, alpha, body_lanes, body_scale, bridge_scale, vinfo,
                   vflt, vparam, chparam, gparam, eng, efl, pmin, pmax, mix_body, mix_bridge,
                   probe_v, probe_stick):
    """Fill ``out[:frames, :]`` (float32) applying ``events[:n_events]`` at their offsets."""
    mix_body[:frames] = 0.0
    mix_bridge[:frames] = 0.0
    sort_events(events, n_events, order)
    # The strings run from event to event, and stop at the points of a fixed grid of
    # samples (counted from reset) where released strings that died away go idle:
    # decided per window of the grid, not per call, so the output does not depend on
    # the block size. One call site for the chunks' pass keeps engine_process one
    # compiled level above process_chunk (each level re-optimizes everything below
    # it on a cold start).
    nv = eng[E_VOICES]
    window = max(np.int64(efl[F_IDLE_WINDOW]), np.int64(1))
    pos = np.int64(0)
    i = 0
    while True:
        ev_at = frames if i == n_events else event_offset(events[order[i]], frames)
        grid_at = pos + window - (eng[E_SAMPLE] + pos) % window
        end = min(ev_at, grid_at, frames)
        if end > pos:
            for c in range(lane_i.shape[0]):
                if mark_sounding(c, lane_i, vinfo, nv, SL.lanes_of(lanes)) > 0:
                    # Control ticks on the engine's clock, not the chunk's: a string's
                    # ticks then do not depend on which strings share its chunk.
                    lane_i[c, SL.LI_CLOCK] = eng[E_SAMPLE] + pos
                    process_chunk_by_address(
                        end - pos, pos, c, phys, coef, lanes, lane_i, lane_f, ist, fst, ctl,
                        alpha, tgt, body_lanes, body_scale, bridge_scale, mix_body, mix_bridge,
                        probe_v, probe_stick, vflt, np.int64(VF_PEAK), nv)
            pos = end
            if pos == grid_at:
                idle_died_away(nv, vinfo, vflt, ctl, efl, lanes, lane_f, body_lanes, ist, fst)
        if i < n_events and ev_at == pos:
            apply_event_by_address(events[order[i]], eng[E_SAMPLE] + pos, tgt, vinfo, vflt,
                                   vparam, chparam, gparam, eng, efl, pmin, pmax, lanes,
                                   lane_f, body_lanes, ist, fst, ctl, phys)
            i += 1
        elif pos >= frames:
            break
    mix = mix_bridge if eng[E_OUTPUT] == 1 else mix_body
    for i in range(frames):
        y = S.soft_limit(mix[i])
        for c in range(out.shape[1]):
            out[i, c] = y
    eng[E_SAMPLE] += frames



# engine_process's parts compiled on their own (_flags.PART, not helpers), so that a
# cold start can compile them side by side: runtime.prebuild gives each tuple to a
# helper process, which compiles it in order, first waiting for what it needs from
# the other, while the engine compiles engine_process (it calls its parts by
# address, part_table, so it needs none of them compiled). Split by measured serial
# compile times (docs/plans/issue14.md, step 6): about 4.5 s each on the
# development VM, and neither helper waits for the other: the parts a part calls
# directly (silence_voice, allocate_poly) are in its own helper, earlier. A small
# kernel reached from two processes (soft_limit: output_lanes and engine_process)
# may be compiled in both.
PREBUILD = ((SL.transition_lanes, SL.retune, SL.output_lanes, SL.exponential_lanes,
             init_voices),
            (silence_voice, allocate_poly, apply_event, SL.process_chunk, reset_engine))
PREBUILD_NEEDS = {}
# The parts' arguments are engine_process's arguments of the same name, or these,
# which engine_process and its parts compute.
PART_OWN_TYPES = {name: types.int64 for name in ("start", "n", "now", "c", "v", "lane", "o",
                                                  "peak_col", "nvoices")}
PART_OWN_TYPES.update(ev=types.float64[::1], peak=types.float64[:, ::1], key=types.float64)
