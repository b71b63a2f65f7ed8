"""The parameter table: the one definition of every control a player or host moves.

Each parameter has a stable integer id (never reused), a key used in presets,
gesture files and the CLI, a unit, a finite range, a default inside it, and a
smoothing time: the kernel follows every control with a one-pole smoother of
that time constant, sample by sample, so that no control change clicks.

The CLI help, preset validation, gesture files and (later) MIDI mapping all read
this table; nothing else states a range. The engine hands the kernel its ranges
and defaults as arrays built from it: the kernel clamps every parameter value into
its range and keeps the last good value (or the default) for a NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import ParameterError


@dataclass(frozen=True)
class Param:
    id: int
    key: str
    name: str
    unit: str
    min: float
    max: float
    default: float
    smoothing_ms: float
    doc: str
    scope: str = "string"     # "string": a kernel control of every string; "engine": note handling

    def check(self, value, *, where: str = "") -> float:
        """Return ``value`` as a float, or raise ParameterError naming the rule."""
        prefix = f"{where}: " if where else ""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ParameterError(
                    f"{prefix}{self.key} must be a number in {self.range_text()}, got {value!r}"
                ) from None
        value = float(value)
        if not math.isfinite(value):
            raise ParameterError(
                f"{prefix}{self.key} = {value:g} is not a finite number; allowed "
                f"{self.range_text()}"
            )
        if not (self.min <= value <= self.max):
            raise ParameterError(
                f"{prefix}{self.key} = {value:g} is out of range; allowed {self.range_text()}"
            )
        return value

    def range_text(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.min:g} .. {self.max:g}{unit}"

    def format(self, value: float) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return f"{value:.6g}{unit}"


# The ids live with the kernel's layout (one definition, numba-free; the engine layer
# imports from the kernel layer, never the other way round). The index of each per-string control
# in the kernel's control arrays is its parameter id, so ids 0..N_CONTROLS-1 are dense.
from ..kernels.block_layout import (  # noqa: E402
    N_PARAMS as _KERNEL_N_PARAMS, P_BEND as PITCH_BEND, P_BETA as BOW_BETA,
    P_CONTACT as BOW_CONTACT, P_DIRECTION as BOW_DIRECTION, P_FORCE as BOW_FORCE,
    P_GAIN as OUTPUT_GAIN, P_INTONATION as INTONATION, P_PITCH as PITCH,
    P_PRESSURE_FORCE as PRESSURE_FORCE, P_SPEED as BOW_SPEED, P_VEL_SENS as VELOCITY_SENSITIVITY)
from ..kernels.modal_layout import N_CTL as _KERNEL_CONTROLS  # noqa: E402

PARAMS: tuple[Param, ...] = (
    Param(BOW_FORCE, "bow_force_n", "Bow force", "N", 0.0, 10.0, 0.5, 5.0,
          "Normal force of the bow hair on the string."),
    Param(BOW_SPEED, "bow_speed_mps", "Bow speed", "m/s", -2.0, 2.0, 0.1, 5.0,
          "Bow velocity across the string; the sign is the bow direction (+ down-bow)."),
    Param(BOW_BETA, "bow_beta", "Bow position", "", 0.01, 0.45, 0.1, 5.0,
          "Bow distance from the bridge as a fraction of the open string's length "
          "(bridge to nut). The bow stays put when a finger stops the string, so the "
          "effective beta = distance / stopped length rises with the note (capped at 0.5)."),
    Param(PITCH, "pitch_semitones", "Finger stop", "semitones", 0.0, 48.0, 0.0, 5.0,
          "How far above the open string the finger stops it; the vibrating length is "
          "L * 2**(-s/12)."),
    Param(BOW_CONTACT, "bow_contact", "Bow contact", "", 0.0, 1.0, 1.0, 3.0,
          "1 with the bow on the string, 0 lifted; the force is multiplied by it."),
    Param(OUTPUT_GAIN, "output_gain_db", "Output gain", "dB", -60.0, 12.0, 0.0, 20.0,
          "Gain applied to both outputs (body and bridge)."),
    Param(PITCH_BEND, "pitch_bend_semitones", "Pitch bend", "semitones", -48.0, 48.0, 0.0, 0.0,
          "Added to every note's finger stop (a note cannot go below its open string).",
          "engine"),
    Param(BOW_DIRECTION, "bow_direction", "Bow direction", "", -1.0, 1.0, 1.0, 0.0,
          "Sign of the bow speed for notes: +1 down-bow, -1 up-bow (values round to a sign).",
          "engine"),
    Param(VELOCITY_SENSITIVITY, "velocity_sensitivity", "Velocity sensitivity", "", 0.0, 1.0,
          0.5, 0.0, "How much note-on velocity scales the attack force and speed: gain = "
          "1 - s + 2 s v, so velocity 0.5 plays the controls as set.", "engine"),
    Param(PRESSURE_FORCE, "pressure_force_n", "Pressure force", "N", 0.0, 10.0, 3.0, 0.0,
          "Bow force of a note at full pressure expression (aftertouch, MPE pressure).",
          "engine"),
    Param(INTONATION, "intonation", "Intonation by ear", "", 0.0, 1.0, 1.0, 0.0,
          "1: each string hears the period of its own motion and moves its finger, over "
          "tens of ms, until the note is in tune (Helmholtz motion only: never an ALF, a "
          "bend or vibrato); 0: the finger stays where the note is written, and a heavy "
          "bow flattens it. Presets with fixed bowing set it to 0 unless they say "
          "otherwise.", "engine"),
)

N_CONTROLS = _KERNEL_CONTROLS   # ids 0..5 are the kernel's per-string control slots
N_PARAMS = _KERNEL_N_PARAMS
if len(PARAMS) != N_PARAMS or [p.id for p in PARAMS] != list(range(N_PARAMS)):
    raise ImportError("undertone.engine.model.params: the table must list every kernel parameter id once, "
                      "in order")
for _p in PARAMS:
    # The kernel relies on it: a finite range with the default inside (a NaN reads as it).
    if not (math.isfinite(_p.min) and math.isfinite(_p.max) and
            _p.min <= _p.default <= _p.max):
        raise ImportError(f"undertone.engine.model.params: {_p.key} needs a finite range "
                          f"with its default inside")
del _p
CONTROLS = PARAMS[:N_CONTROLS]
BY_KEY = {p.key: p for p in PARAMS}

# Derived input: the seed paper sets pressure by pressing depth; it is converted to
# a force through the string tension (PHYSICS.md section 3) and is not a control.
PRESSING_DEPTH_MAX_MM = 5.0


def param(key: str) -> Param:
    try:
        return BY_KEY[key]
    except KeyError:
        raise ParameterError(
            f"unknown parameter {key!r}; known: {', '.join(BY_KEY)}"
        ) from None


def defaults() -> list[float]:
    """Default values of the kernel controls (ids 0..N_CONTROLS-1)."""
    return [p.default for p in PARAMS[:N_CONTROLS]]


def all_defaults() -> list[float]:
    return [p.default for p in PARAMS]


def pressing_depth_to_force_n(depth_mm: float, tension_n: float, beta: float,
                              length_m: float) -> float:
    """Static bow force for a pressing depth (PHYSICS.md 3): F = T dz / (beta (1-beta) L).

    ``beta`` and ``length_m`` are those of the vibrating part of the string.
    """
    if not (0.0 <= depth_mm <= PRESSING_DEPTH_MAX_MM) or not math.isfinite(depth_mm):
        raise ParameterError(
            f"pressing depth {depth_mm:g} mm is out of range; allowed 0 .. "
            f"{PRESSING_DEPTH_MAX_MM:g} mm"
        )
    return tension_n * depth_mm * 1e-3 / (beta * (1.0 - beta) * length_m)
