"""Offline rendering: drive a string through the same block kernel the real-time path uses.

``render`` runs any control source (constant bowing or a gesture) block by
block. Results do not depend on the block size: controls are evaluated per
absolute sample and the kernel's control tick runs on its own sample clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ..model import params as P
from ..errors import ParameterError
from ..kernels import modal_layout as K
from ..model.presets import Preset
from ..model.string import oversampling

if TYPE_CHECKING:
    from .voice import BowedString

DEFAULT_BLOCK = 512
SAMPLE_RATE_MIN_HZ = 16000.0
SAMPLE_RATE_MAX_HZ = 192000.0
DURATION_MAX_S = 3600.0


@dataclass(frozen=True)
class ProbeSpec:
    """What a probe records besides the per-sample bow velocity and stick state.

    ``shape_rate_hz``: how often the string shape is sampled; ``positions_m``:
    where (distance from the bridge, m). Points beyond the finger read 0.
    """

    shape_rate_hz: float = 4000.0
    positions_m: np.ndarray | None = None


@dataclass
class RenderResult:
    sample_rate_hz: float
    body: np.ndarray
    bridge: np.ndarray
    nominal_f0_hz: float                      # at the end of the render
    beta_effective: float
    safety_resets: int
    bow_velocity_mps: np.ndarray | None = None
    stick: np.ndarray | None = None
    bow_speed_mps: np.ndarray | None = None
    force_n: np.ndarray | None = None
    pitch_semitones: np.ndarray | None = None
    open_f0_hz: float = 0.0
    shape_m: np.ndarray | None = None
    shape_positions_m: np.ndarray | None = None
    shape_times_s: np.ndarray | None = None
    shape_bow_m: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def nominal_f0_between(self, start_s: float, end_s: float) -> float:
        """Nominal f0 of the note held over a stretch (median finger stop there)."""
        if self.pitch_semitones is None:
            return self.nominal_f0_hz
        a, b = int(start_s * self.sample_rate_hz), int(end_s * self.sample_rate_hz)
        return self.open_f0_hz * 2.0 ** (float(np.median(self.pitch_semitones[a:b])) / 12.0)

    def output(self, which: str) -> np.ndarray:
        return self.body if which == "body" else self.bridge

    def probe_arrays(self) -> dict:
        """Arrays for the probe file (.npz), with units in the key names."""
        d = {
            "sample_rate_hz": np.float64(self.sample_rate_hz),
            "nominal_f0_hz": np.float64(self.nominal_f0_hz),
            "beta_eff": np.float64(self.beta_effective),
            "bow_velocity_mps": self.bow_velocity_mps,
            "stick": self.stick,
            "bow_speed_mps": self.bow_speed_mps,
            "bow_force_n": self.force_n,
        }
        if self.shape_m is not None:
            d.update(shape_m=self.shape_m, shape_positions_m=self.shape_positions_m,
                     shape_times_s=self.shape_times_s, shape_bow_m=self.shape_bow_m,
                     shape_rate_hz=np.float64(self.meta.get("shape_rate_hz", 0.0)))
        return d


def check_sample_rate(rate) -> float:
    try:
        rate = float(rate)
    except (TypeError, ValueError):
        raise ParameterError(f"sample rate must be a number in Hz, got {rate!r}") from None
    if not (SAMPLE_RATE_MIN_HZ <= rate <= SAMPLE_RATE_MAX_HZ) or rate != round(rate):
        raise ParameterError(f"sample rate {rate:g} Hz is not allowed; use a whole number in "
                             f"{SAMPLE_RATE_MIN_HZ:g} .. {SAMPLE_RATE_MAX_HZ:g} Hz")
    return rate


def check_duration(duration_s) -> float:
    try:
        d = float(duration_s)
    except (TypeError, ValueError):
        raise ParameterError(f"duration must be a number of seconds, got {duration_s!r}") from None
    if not (math.isfinite(d) and 0.0 < d <= DURATION_MAX_S):
        raise ParameterError(f"duration {d:g} s is out of range; allowed 0 < d <= "
                             f"{DURATION_MAX_S:g} s")
    return d


def render(preset: Preset, controls, duration_s: float, sample_rate_hz: float = 48000.0, *,
           block_size: int = DEFAULT_BLOCK, probe: ProbeSpec | None = None,
           keep_probe: bool = False, progress=None, voice: BowedString | None = None
           ) -> RenderResult:
    """Render ``duration_s`` of ``preset`` bowed as ``controls`` says.

    ``controls`` has ``initial()`` (the starting control row) and
    ``fill(start, out)`` (targets for absolute samples start..start+len(out)).
    ``progress(done_samples, total_samples)`` is called after each block.
    ``keep_probe`` keeps bow velocity, stick state, bow speed and force per
    sample; a ``probe`` also samples the string shape.
    """
    fs = check_sample_rate(sample_rate_hz)
    n_total = int(round(check_duration(duration_s) * fs))
    if not (isinstance(block_size, int) and 1 <= block_size <= 65536):
        raise ParameterError(f"block size {block_size!r} is not allowed; use 1 .. 65536 frames")
    keep_probe = keep_probe or probe is not None
    snap_every = 0
    capacity = 0
    if probe is not None:
        snap_every = max(1, int(round(fs / probe.shape_rate_hz)))
        capacity = n_total // snap_every + 1
    if voice is None:
        pitch = float(controls.initial()[P.PITCH])
        from .voice import BowedString     # numba's one-string kernel: loaded when rendering

        voice = BowedString(preset)
        voice.activate(fs, block_size, snapshot_every=snap_every, snapshot_capacity=capacity,
                       oversample=oversampling(preset.string.f0_hz * 2.0 ** (pitch / 12.0), fs))
    voice.set_controls(controls.initial())
    voice.reset()
    body = np.zeros(n_total)
    bridge = np.zeros(n_total)
    if keep_probe:
        vel = np.zeros(n_total)
        stick = np.zeros(n_total, dtype=np.uint8)
        speed = np.zeros(n_total)
        force = np.zeros(n_total)
        pitch = np.zeros(n_total)
    done = 0
    while done < n_total:
        n = min(block_size, n_total - done)
        targets = voice.targets[:n]
        controls.fill(done, targets)
        if keep_probe:
            speed[done:done + n] = targets[:, P.BOW_SPEED]
            force[done:done + n] = targets[:, P.BOW_FORCE] * targets[:, P.BOW_CONTACT]
            pitch[done:done + n] = targets[:, P.PITCH]
        voice.process(n)
        body[done:done + n] = voice.out_body[:n]
        bridge[done:done + n] = voice.out_bridge[:n]
        if keep_probe:
            vel[done:done + n] = voice.probe_v[:n]
            stick[done:done + n] = voice.probe_stick[:n]
        done += n
        if progress is not None:
            progress(done, n_total)
    length = voice.vibrating_length_m
    result = RenderResult(
        sample_rate_hz=fs, body=body, bridge=bridge,
        nominal_f0_hz=preset.string.f0_hz * preset.string.length_m / length,
        beta_effective=voice.beta_effective, safety_resets=voice.safety_resets,
        open_f0_hz=preset.string.f0_hz)
    if keep_probe:
        result.bow_velocity_mps = vel
        result.stick = stick
        result.bow_speed_mps = speed
        result.force_n = force
        result.pitch_semitones = pitch
    if probe is not None:
        _attach_shapes(result, voice, preset, probe, snap_every)
    return result


def _attach_shapes(result: RenderResult, voice: BowedString, preset: Preset,
                   probe: ProbeSpec, snap_every: int) -> None:
    """String displacement u(x, t) = sum_m phi_m(x) q_m(t) at the probe positions."""
    rows = int(voice.ist[K.I_SNAP])
    q = voice.snap[:rows]
    lengths = voice.snap_len[:rows, 0]
    positions = probe.positions_m
    if positions is None:
        positions = np.linspace(0.0, preset.string.length_m, 129)
    positions = np.asarray(positions, dtype=np.float64)
    m = np.arange(1, q.shape[1] + 1)
    shape = np.zeros((rows, positions.size))
    mu = preset.string.linear_density_kg_m
    for length in np.unique(lengths):
        sel = lengths == length
        phi = np.sqrt(2.0 / (mu * length)) * np.sin(np.outer(m, positions) * math.pi / length)
        phi[:, positions > length] = 0.0
        shape[sel] = q[sel] @ phi
    result.shape_m = shape
    result.shape_positions_m = positions
    result.shape_times_s = np.arange(rows) * snap_every / result.sample_rate_hz
    result.shape_bow_m = voice.snap_len[:rows, 1].copy()
    result.meta["shape_rate_hz"] = result.sample_rate_hz / snap_every


def constant_controls(preset: Preset, *, force_n=None, pressing_depth_mm=None, speed_mps=None,
                      beta=None, pitch_semitones=0.0, contact=1.0, gain_db=0.0):
    """Control row for steady bowing, with pressing depth converted to force."""
    from .gesture import ConstantControls

    bow = preset.bow
    values = np.array(P.defaults(), dtype=np.float64)
    values[P.BOW_SPEED] = P.PARAMS[P.BOW_SPEED].check(
        bow.get("bow_speed_mps", P.PARAMS[P.BOW_SPEED].default) if speed_mps is None else speed_mps)
    values[P.BOW_BETA] = P.PARAMS[P.BOW_BETA].check(
        bow.get("bow_beta", P.PARAMS[P.BOW_BETA].default) if beta is None else beta)
    values[P.PITCH] = P.PARAMS[P.PITCH].check(pitch_semitones)
    values[P.BOW_CONTACT] = P.PARAMS[P.BOW_CONTACT].check(contact)
    values[P.OUTPUT_GAIN] = P.PARAMS[P.OUTPUT_GAIN].check(gain_db)
    if pressing_depth_mm is not None:
        s = preset.string
        length = s.vibrating_length_m(values[P.PITCH])
        beta_eff = min(values[P.BOW_BETA] * s.length_m / length, 0.5)
        force_n = P.pressing_depth_to_force_n(float(pressing_depth_mm), s.tension_n,
                                              beta_eff, length)
    if force_n is None:
        force_n = bow.get("bow_force_n", P.PARAMS[P.BOW_FORCE].default)
    values[P.BOW_FORCE] = P.PARAMS[P.BOW_FORCE].check(force_n)
    return ConstantControls(values)
