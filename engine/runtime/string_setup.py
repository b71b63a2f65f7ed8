"""A string's constants for the kernels: its ``phys`` row, the control smoothers' coefficients
and the output's full scale.

Shared by the one-string voice (``runtime.voice``) and the engine (``runtime.engine``).
Reads only the numba-free layouts (``kernels.modal_layout``), so building them does not
load the compiler.
"""

from __future__ import annotations

import math

import numpy as np

from ..model import params as P
from ..kernels import modal_layout as K
from ..model.presets import Preset
from ..model.bow import COUPLING_TAPER, local_response_taps
from ..model.string import cutoff_hz

# Output full scale: 1.0 in the WAV is this many newtons at the bridge, so
# ordinary playing (bridge forces of 0.1..5 N) sits well below clipping.
BRIDGE_FULL_SCALE_N = 2.0
BODY_FULL_SCALE_N = 2.0
BRIDGE_TAPER_START = 0.6   # fraction of the modal cut-off where the bridge taper begins
BETA_EFFECTIVE_MAX = 0.5


def build_phys(preset: Preset, sample_rate_hz: float, *, ear: bool = False) -> np.ndarray:
    """The kernel's per-string constants (string_modal.P_*) for a preset at a rate.

    ``ear``: the string listens to itself and corrects its intonation
    (string_modal.ear_update).
    """
    s = preset.string
    f = preset.friction
    sigma0, sigma1 = s.loss_rates()
    phys = np.zeros(K.N_PHYS)
    phys[K.P_LEN] = s.length_m
    phys[K.P_F1] = s.f0_hz
    phys[K.P_TENSION] = s.tension_n
    phys[K.P_MU] = s.linear_density_kg_m
    phys[K.P_B] = s.inharmonicity
    phys[K.P_SIG0] = sigma0
    phys[K.P_SIG1] = sigma1
    phys[K.P_FS] = sample_rate_hz
    band = cutoff_hz(sample_rate_hz)
    phys[K.P_FCUT] = band
    phys[K.P_MUS] = f.mu_s
    phys[K.P_MUD] = f.mu_d
    phys[K.P_V0] = f.v0_mps
    phys[K.P_LAW] = f.law_index
    phys[K.P_TAPER] = BRIDGE_TAPER_START
    phys[K.P_BODY_DIRECT] = preset.body.direct
    phys[K.P_BETA_MAX] = BETA_EFFECTIVE_MAX
    phys[K.P_BOW_TAPER] = COUPLING_TAPER
    phys[K.P_INV_Z0] = 1.0 / s.impedance_kg_s
    phys[K.P_EAR] = 1.0 if ear else 0.0
    taps = local_response_taps(sample_rate_hz, band, COUPLING_TAPER, K.FIR_MAX,
                               s.inharmonicity / s.f0_hz ** 2)
    phys[K.P_NFIR] = taps.size
    phys[K.P_FIR0:K.P_FIR0 + taps.size] = taps
    return phys


def smoothing_coefficients(sample_rate_hz: float) -> np.ndarray:
    return np.array([_one_pole(p.smoothing_ms, sample_rate_hz) for p in P.CONTROLS])


def _one_pole(time_ms: float, sample_rate_hz: float) -> float:
    """Per-sample coefficient of a one-pole smoother with time constant ``time_ms``."""
    if time_ms <= 0.0:
        return 1.0
    return 1.0 - math.exp(-1000.0 / (time_ms * sample_rate_hz))
