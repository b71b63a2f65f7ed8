"""The instrument body: a parallel bank of resonators driven by the bridge force.

Each body mode is a band-pass resonator (centre frequency, Q, peak gain),
designed with the bilinear transform so it is stable at any sample rate; a
direct share of the bridge force adds the unresonated high end. Typical violin
modes (Jansson; Bissinger, JASA 2008): A0 ~275 Hz, CBR ~420 Hz, B1- ~470 Hz,
B1+ ~550 Hz, and the broad "bridge hill" around 2.5 kHz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..kernels import modal_layout as K


@dataclass(frozen=True)
class BodyMode:
    freq_hz: float
    q: float
    gain: float


@dataclass(frozen=True)
class BodySpec:
    modes: tuple[BodyMode, ...]
    direct: float


def design(body: BodySpec, sample_rate_hz: float) -> np.ndarray:
    """Biquad coefficients (rows: b0 b1 b2 a1 a2) for the kernel's body bank.

    Modes at or above 0.45 fs are left silent rather than aliased.
    """
    coef = np.zeros((max(len(body.modes), 1), K.N_BODY_COEF))
    for r, mode in enumerate(body.modes):
        if mode.freq_hz >= 0.45 * sample_rate_hz:
            continue
        w0 = 2.0 * math.pi * mode.freq_hz / sample_rate_hz
        alpha = math.sin(w0) / (2.0 * mode.q)
        a0 = 1.0 + alpha
        coef[r, K.B_B0] = mode.gain * alpha / a0
        coef[r, K.B_B1] = 0.0
        coef[r, K.B_B2] = -mode.gain * alpha / a0
        coef[r, K.B_A1] = -2.0 * math.cos(w0) / a0
        coef[r, K.B_A2] = (1.0 - alpha) / a0
    return coef
