"""One bowed string: owns the kernel's state arrays and drives the block kernel.

Lifecycle (CLAP-like): constructing does no audio work; ``activate`` allocates
every array and compiles (or loads) every kernel; ``process`` never allocates;
``reset`` silences the string and keeps the controls.
"""

from __future__ import annotations

import math

import numpy as np

from ..model import body as body_mod
from ..model import params as P
from ..kernels import string_modal as K
from ..model.presets import Preset
from ..errors import ParameterError
from .string_setup import (BODY_FULL_SCALE_N, BRIDGE_FULL_SCALE_N, build_phys,
                           smoothing_coefficients)


class BowedString:
    """A single bowed string with body, in SI units.

    Parameters
    ----------
    preset : Preset
        String, friction and body description.
    """

    def __init__(self, preset: Preset):
        self.preset = preset
        self.sample_rate_hz = 0.0
        self.max_block = 0
        self.active = False

    # --- lifecycle -------------------------------------------------------
    def activate(self, sample_rate_hz: float, max_block: int, *,
                 snapshot_every: int = 0, snapshot_capacity: int = 0,
                 oversample: int = 1) -> None:
        """[main-thread, inactive] Allocate state for ``max_block`` frames and warm kernels.

        ``oversample`` (1 or 2; ``string.oversampling`` says which a note needs):
        string steps per output frame. The string, bow and body then run at that
        multiple of the rate, the controls are held for each frame's steps, and
        every output is the first step's of its frame (the modes' band ends at
        19 kHz, so nothing aliases).
        """
        if oversample not in (1, 2):
            raise ParameterError(f"oversample {oversample!r} is not allowed; use 1 or 2")
        self.oversample = int(oversample)
        fs = float(sample_rate_hz) * self.oversample
        s = self.preset.string
        phys = build_phys(self.preset, fs)
        self.phys = phys
        mmax = max(s.mode_count(fs), 1)
        self.coef = np.zeros((K.N_COEF, mmax))
        self.q = np.zeros((2, mmax))
        self.ist = np.zeros(K.N_IST, dtype=np.int64)
        self.fst = np.zeros(K.N_FST)
        self.ctl = np.array(P.defaults(), dtype=np.float64)
        self.alpha = smoothing_coefficients(fs)
        self.body = body_mod.design(self.preset.body, fs)
        self.body_state = np.zeros((self.body.shape[0], 2))
        self.hist = np.zeros(2 * K.FIR_MAX)
        self.targets = np.zeros((max_block, P.N_CONTROLS))
        self.out_body = np.zeros(max_block)
        self.out_bridge = np.zeros(max_block)
        self.probe_v = np.zeros(max_block)
        self.probe_stick = np.zeros(max_block, dtype=np.uint8)
        if self.oversample == 1:     # the kernel writes the outputs directly
            self._targets, self._body, self._bridge = self.targets, self.out_body, self.out_bridge
            self._v, self._stick = self.probe_v, self.probe_stick
        else:
            steps = self.oversample * max_block
            self._targets = np.zeros((steps, P.N_CONTROLS))
            self._body = np.zeros(steps)
            self._bridge = np.zeros(steps)
            self._v = np.zeros(steps)
            self._stick = np.zeros(steps, dtype=np.uint8)
        self.snapshot_every = int(snapshot_every) * self.oversample
        self.snap = np.zeros((snapshot_capacity, mmax))
        self.snap_len = np.zeros((snapshot_capacity, 2))
        self.sample_rate_hz = float(sample_rate_hz)
        self.internal_rate_hz = fs
        self.max_block = int(max_block)
        self.set_controls(self.ctl)
        self._warm()
        self.active = True

    def deactivate(self) -> None:
        """[main-thread, active] Release the state arrays."""
        self.active = False

    def reset(self) -> None:
        """[main-thread or audio-thread, active] Silence the string; controls are kept."""
        K.clear_state(self.q, self.body_state, self.ist, self.fst, self.hist)
        self.ist[K.I_COUNTER] = 0
        self.ist[K.I_SNAP] = 0
        self.ist[K.I_DIRTY] = 1

    def set_controls(self, values) -> None:
        """[main-thread] Jump every control to ``values`` (no smoothing): a starting state."""
        self.ctl[:] = values
        self.fst[K.F_GAIN] = self.fst[K.F_GAIN_TGT] = 10.0 ** (self.ctl[P.OUTPUT_GAIN] / 20.0)
        self.ist[K.I_DIRTY] = 1
        K.update_modes(self.phys, self.coef, self.ist, self.fst,
                       self.ctl[P.PITCH], self.ctl[P.BOW_BETA])

    def _warm(self) -> None:
        """Compile or load every kernel now, so the first block does no JIT work."""
        self.process(0)
        K.string_energy_j(self.phys, self.coef, self.q, self.ist)
        K.soft_limit(0.0)

    # --- audio ---------------------------------------------------------------
    def process(self, n: int) -> None:
        """[audio-thread, active] Advance ``n`` frames toward ``self.targets[:n]``.

        Results are in ``out_body``, ``out_bridge``, ``probe_v`` and
        ``probe_stick`` (first ``n`` entries).
        """
        r = self.oversample
        if r > 1:
            # each frame's targets for each of its steps (a broadcast copy, no allocation)
            self._targets[:n * r].reshape(n, r, P.N_CONTROLS)[:] = self.targets[:n, None, :]
        K.process_block(n * r, self.phys, self.coef, self.q, self.ist, self.fst, self.ctl,
                        self.alpha, self._targets, 0, 1, self.body, self.body_state,
                        1.0 / BODY_FULL_SCALE_N, 1.0 / BRIDGE_FULL_SCALE_N, self.hist,
                        self._body, self._bridge, 0, False, self._v, self._stick,
                        self.snapshot_every, self.snap, self.snap_len)
        if r > 1:
            self.out_body[:n] = self._body[:n * r:r]
            self.out_bridge[:n] = self._bridge[:n * r:r]
            self.probe_v[:n] = self._v[:n * r:r]
            self.probe_stick[:n] = self._stick[:n * r:r]

    # --- inspection ------------------------------------------------------------
    def energy_j(self) -> float:
        """[main-thread] Energy stored in the string, J."""
        return float(K.string_energy_j(self.phys, self.coef, self.q, self.ist))

    @property
    def mode_count(self) -> int:
        return int(self.ist[K.I_MACT])

    @property
    def admittance_s_kg(self) -> float:
        return float(self.fst[K.F_Y])

    @property
    def vibrating_length_m(self) -> float:
        return float(self.fst[K.F_LVIB])

    @property
    def beta_effective(self) -> float:
        return float(self.fst[K.F_BETA_EFF])

    @property
    def safety_resets(self) -> int:
        return int(self.ist[K.I_RESETS])

    def pluck(self, beta: float, amplitude_m: float) -> None:
        """[main-thread] Start from a triangular displacement (zero velocity).

        The peak ``amplitude_m`` is at ``beta`` of the current vibrating length.
        """
        length = self.vibrating_length_m
        mact = self.mode_count
        m = np.arange(1, mact + 1)
        norm = math.sqrt(2.0 / (self.preset.string.linear_density_kg_m * length))
        coeff = 2.0 * amplitude_m * np.sin(m * math.pi * beta) / (m ** 2 * math.pi ** 2
                                                                  * beta * (1.0 - beta))
        scaled = coeff / norm * self.coef[K.C_SCALE, :mact]      # the kernel's coordinates
        self.q[:, :] = 0.0
        self.q[0, :mact] = scaled
        self.q[1, :mact] = scaled

    def modal_amplitudes_m(self) -> np.ndarray:
        """[main-thread] Each mode's current amplitude q_m in physical units."""
        mact = self.mode_count
        return self.q[self.ist[K.I_PARITY], :mact] / self.coef[K.C_SCALE, :mact]

    def __repr__(self) -> str:
        values = ", ".join(f"{p.key}={self.ctl[p.id]:.4g}" for p in P.CONTROLS) if self.active else ""
        return f"BowedString({self.preset.name!r}, {values})"
