"""The real-time MIDI translator's arrays, built from MidiTranslator's mappings.

``kernels/midi_kernel.translate_bytes`` turns MIDI bytes into engine events
inside the audio callback; its state and mapping table are plain arrays (laid out
in ``kernels/midi_layout``, which imports no numba), made
here from the same arguments ``engine.midi.MidiTranslator`` takes (and validated
by it, so both refuse the same input with the same message). [main-thread]
"""

import numpy as np

from ..runtime import events as E
from . import translator as M
from ..model import params as P
from ..kernels import midi_layout as K


def kernel_numbers_disagree() -> list[str]:
    """The kernel's copies of engine values that differ from the engine's own (the
    MIDI numbers engine.midi imports from the kernel, and the event layout both take
    from engine_block, have one definition and need no check)."""
    pairs = {
        "PITCH_BEND_RANGE_MAX": (K.PITCH_BEND_RANGE_MAX, M.PITCH_BEND_RANGE_MAX_SEMITONES),
        "CC_NOTES_OFF": ((K.CC_ALL_NOTES_OFF,) + tuple(range(K.CC_OMNI_OFF, K.CC_POLY_ON + 1)),
                         tuple(M.CC_NOTES_OFF)),
        "CURVES": (set(K.CURVE_CODES), set(M.CURVES)),
        "TUNING": ((K.TUNING_MIN, K.TUNING_MAX), tuple(M.EXPRESSION_RANGES["tuning"][:2])),
        "N_EXPRESSIONS": (K.N_EXPRESSIONS, len(E.EXPRESSIONS)),
        "PITCH_BEND_PARAM": ((K.PITCH_BEND_PARAM_MIN, K.PITCH_BEND_PARAM_MAX),
                             (P.PARAMS[P.PITCH_BEND].min, P.PARAMS[P.PITCH_BEND].max)),
    }
    return [f"{k}: kernel {a!r}, engine {b!r}" for k, (a, b) in pairs.items() if a != b]


def build_translator(mappings=M.DEFAULT_MAPPINGS, *, pitch_bend_range_semitones: float = 2.0,
                     mpe: bool = False, mpe_bend_range_semitones: float = 48.0, reset=None):
    """Validate like :class:`.translator.MidiTranslator` (same arguments, same
    ParameterError messages) and return ``(tstate, tfloat, maps)``, reset.

    ``reset(tstate, tfloat)``: the compiled translator's reset to run (a real-time
    stream passes its back end's, so that a start with the engine library never loads
    numba); default ``midi_kernel.reset_translator``. [main-thread]"""
    wrong = kernel_numbers_disagree()
    if wrong:
        raise RuntimeError("kernels/midi_kernel.py disagrees with the engine: " + "; ".join(wrong))
    spec = M.MidiTranslator(mappings, pitch_bend_range_semitones=pitch_bend_range_semitones,
                            mpe=mpe, mpe_bend_range_semitones=mpe_bend_range_semitones)
    maps = np.zeros((len(spec.mappings), K.N_MAP_FIELDS), dtype=np.float64)
    tstate = np.zeros(K.T_SIZE, dtype=np.int64)
    tfloat = np.zeros(K.F_SIZE, dtype=np.float64)
    tstate[K.T_BY_CC:K.T_BY_CC + K.CC_COUNT] = K.NONE
    tstate[K.T_ROW_CHANNEL_PRESSURE] = K.NONE
    tstate[K.T_ROW_POLY_PRESSURE] = K.NONE
    tstate[K.T_ROW_PITCH_BEND] = K.NONE
    for row, m in enumerate(spec.mappings):
        *_, t_lo, t_hi, _unit = M.check_target(m.target)
        is_expr = m.expression_id >= 0
        maps[row, K.MAP_SOURCE] = K.SOURCE_CODES[m.kind]
        maps[row, K.MAP_CC] = m.cc
        maps[row, K.MAP_TARGET_KIND] = K.EXPRESSION if is_expr else K.PARAM
        maps[row, K.MAP_TARGET_ID] = m.expression_id if is_expr else m.param_id
        maps[row, K.MAP_MIN] = m.min
        maps[row, K.MAP_MAX] = m.max
        maps[row, K.MAP_CURVE] = K.CURVE_CODES[m.curve]
        maps[row, K.MAP_INVERT] = 1.0 if m.invert else 0.0
        maps[row, K.MAP_IS_SIGN] = 1.0 if m.is_sign else 0.0
        maps[row, K.MAP_TARGET_LO] = t_lo
        maps[row, K.MAP_TARGET_HI] = t_hi
        if m.kind == "cc":
            tstate[K.T_BY_CC + m.cc] = row
        elif m.kind == "channel_pressure":
            tstate[K.T_ROW_CHANNEL_PRESSURE] = row
        elif m.kind == "poly_pressure":
            tstate[K.T_ROW_POLY_PRESSURE] = row
        else:
            tstate[K.T_ROW_PITCH_BEND] = row
    tstate[K.T_LAYOUT] = K.LAYOUT_MAGIC
    tstate[K.T_MPE] = 1 if spec.mpe else 0
    tstate[K.T_N_MAPS] = len(spec.mappings)
    tfloat[K.F_BEND_RANGE_DEFAULT] = spec.pitch_bend_range_semitones
    tfloat[K.F_MPE_BEND_RANGE_DEFAULT] = spec.mpe_bend_range_semitones
    if reset is None:
        from ..kernels.midi_kernel import reset_translator as reset
    reset(tstate, tfloat)
    return tstate, tfloat, maps
