"""Re-running the seed paper's simulation conditions on this engine.

Kawano et al. ("Experimental validation of string oscillation in subharmonic
generation", ``/work/shared/seeds/000_ac6956bbc2179940.txt``) filmed a violin G
string and simulated a steel G string bowed at 10 % of its length with a deep
or a shallow pressing depth and a slow or a fast bow. They show spectra at the
node nearest the bridge (their Fig. 4b), the bow-node displacement (Fig. 4c),
a normal vs subharmonic spectrum on an f/f0 axis (Fig. 3a) and space-time maps
of the string 2 cm either side of the bow (Fig. 3d), where the bridge side is
stretched x2 in ALF while the nut side keeps an undulation at the original
period.

This module renders the same conditions with the preset ``paper-steel-g`` and
measures what those figures show, so that ``undertone paper`` can plot them and
the tests can check them. It is computation only: no plotting, no printing.

The paper gives no numbers for "deep"/"shallow" and "slow"/"fast"; the choices
below (0.8 / 0.2 mm, 0.05 / 0.2 m/s) are ours and are stated in the report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import analysis as A
from . import presets
from . import render as R
from .errors import ParameterError

PRESET_NAME = "paper-steel-g"

#: Bow distance from the bridge / string length (the paper's bow node at 10 %).
BETA = 0.1

DEEP_PRESS_MM = 0.8
SHALLOW_PRESS_MM = 0.2
SLOW_BOW_MPS = 0.05
FAST_BOW_MPS = 0.2

#: The paper simulates 0.26 s at 25 kHz; near the lower force limit the fast
#: shallow stroke needs about 2 s to leave multiple slip, so we render longer
#: and analyse only the end.
DEFAULT_DURATION_S = 3.0
DEFAULT_SAMPLE_RATE_HZ = 48000.0
MIN_DURATION_S = 0.5

#: Length of the analysed stretch at the end of each render (at most half of it).
ANALYSIS_S = 1.0

#: The paper's evaluation node is "the node closest to the bridge"; we put it
#: at 1/129 of the length (a 128-segment discretisation).
EVAL_NODE_FRACTION = 1.0 / 129.0

#: Gaussian-like high-pass of the spectra, 1 - exp(-(f/fc)^2), at f0/4.
HIGHPASS_FRACTION_OF_F0 = 0.25

#: Total length of the Hann smoothing kernel for the bow-node displacement.
#: A Hann kernel of length T has a 6 dB (half-amplitude) half-bandwidth of
#: exactly 1/T, so 1 ms gives the paper's "half-width at half maximum 1 kHz".
LOWPASS_KERNEL_S = 1.0e-3

#: Time shown in the waveform and space-time figures (the paper's ~25 ms).
WINDOW_S = 0.025
WINDOW_LEAD_S = 0.002

#: Space-time map: 2 cm either side of the bow, 1 mm apart (41 points).
SIDE_SPAN_M = 0.02
SIDE_POINTS = 20

#: Relative half-width of the band in which a line at a given frequency is
#: looked for (ALF lines sit 4 % away from the Helmholtz harmonics).
LINE_BAND_FRACTION = 0.02


@dataclass(frozen=True)
class Condition:
    """One bowing condition of the paper's Fig. 4(b)."""

    key: str
    label: str
    pressing_depth_mm: float
    speed_mps: float


DEEP_SLOW = Condition("deep-slow", "deep press, slow bow", DEEP_PRESS_MM, SLOW_BOW_MPS)
DEEP_FAST = Condition("deep-fast", "deep press, fast bow", DEEP_PRESS_MM, FAST_BOW_MPS)
SHALLOW_SLOW = Condition("shallow-slow", "shallow press, slow bow", SHALLOW_PRESS_MM, SLOW_BOW_MPS)
SHALLOW_FAST = Condition("shallow-fast", "shallow press, fast bow", SHALLOW_PRESS_MM, FAST_BOW_MPS)
CONDITIONS = (DEEP_SLOW, DEEP_FAST, SHALLOW_SLOW, SHALLOW_FAST)


@dataclass(frozen=True)
class ProbeLayout:
    """Where the probe samples the string (distances from the bridge, m)."""

    positions_m: np.ndarray
    eval_index: int
    bow_index: int
    bridge_side: np.ndarray     # indices of the points between bridge and bow
    nut_side: np.ndarray        # indices of the points between bow and nut

    @property
    def bow_m(self) -> float:
        return float(self.positions_m[self.bow_index])


def probe_layout(length_m: float, beta: float = BETA) -> ProbeLayout:
    """Evaluation node, bow node and the 41-point span around the bow.

    The bow point is included exactly, so the bow node needs no interpolation.
    """
    bow_m = beta * length_m
    offsets = np.linspace(-SIDE_SPAN_M, SIDE_SPAN_M, 2 * SIDE_POINTS + 1)
    span = bow_m + offsets
    if span[0] <= 0.0 or span[-1] >= length_m:
        raise ParameterError(f"the +/-{SIDE_SPAN_M * 100:g} cm span around the bow at "
                             f"{bow_m * 1000:.1f} mm does not fit on a {length_m:g} m string")
    positions = np.concatenate(([EVAL_NODE_FRACTION * length_m], span))
    first = 1
    return ProbeLayout(positions_m=positions, eval_index=0, bow_index=first + SIDE_POINTS,
                       bridge_side=np.arange(first, first + SIDE_POINTS),
                       nut_side=np.arange(first + SIDE_POINTS + 1, first + 2 * SIDE_POINTS + 1))


@dataclass
class ConditionResult:
    """Measurements and the analysed arrays of one condition.

    Arrays cover the analysed stretch only (the last ``ANALYSIS_S`` of the
    render), sampled at the full sample rate; ``start_s`` is its start time.
    """

    condition: Condition
    force_n: float
    sample_rate_hz: float
    nominal_f0_hz: float
    beta_effective: float
    start_s: float
    regime: A.RegimeResult
    audio: dict                      # analyze_audio of the evaluation node
    eval_node_m: np.ndarray          # displacement at the node nearest the bridge
    bridge: np.ndarray               # bridge-force output (full scale 2 N)
    bow_node_m: np.ndarray           # displacement at the bow point
    span_m: np.ndarray               # frames x 41 displacement around the bow
    span_positions_m: np.ndarray
    layout: ProbeLayout
    slip_onsets: np.ndarray          # sample indices into the analysed arrays
    safety_resets: int = 0

    @property
    def t0_s(self) -> float:
        return 1.0 / self.nominal_f0_hz


@dataclass
class PaperRun:
    """All four conditions, rendered with the same settings."""

    preset_name: str
    duration_s: float
    sample_rate_hz: float
    settle_s: float
    results: dict = field(default_factory=dict)   # Condition.key -> ConditionResult

    def __getitem__(self, key: str) -> ConditionResult:
        return self.results[key]


def check_duration(duration_s: float) -> float:
    """A render length long enough for the analysis, in s."""
    d = R.check_duration(duration_s)
    if d < MIN_DURATION_S:
        raise ParameterError(f"duration {d:g} s is too short for the paper's figures; "
                             f"need at least {MIN_DURATION_S:g} s")
    return d


def settle_time_s(duration_s: float) -> float:
    """Seconds discarded before analysing: all but the last ANALYSIS_S (at most half)."""
    return max(duration_s - ANALYSIS_S, 0.5 * duration_s)


def run_condition(condition: Condition, *, duration_s: float = DEFAULT_DURATION_S,
                  sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ, preset=None,
                  progress=None) -> ConditionResult:
    """Render one condition and measure its regime and spectrum.

    Parameters
    ----------
    condition : Condition
        Pressing depth and bow speed.
    duration_s : float
        Render length in s; the last ``ANALYSIS_S`` (at most half) is analysed.
    sample_rate_hz : float
        Sample rate in Hz; the string shape is probed at the same rate.
    preset : Preset, optional
        Default ``presets.load(PRESET_NAME)``.
    progress : callable, optional
        ``progress(done_samples, total_samples)`` during the render.

    Returns
    -------
    ConditionResult
    """
    duration_s = check_duration(duration_s)
    fs = R.check_sample_rate(sample_rate_hz)
    preset = presets.load(PRESET_NAME) if preset is None else preset
    layout = probe_layout(preset.string.length_m, BETA)
    controls = R.constant_controls(preset, pressing_depth_mm=condition.pressing_depth_mm,
                                   speed_mps=condition.speed_mps, beta=BETA)
    result = R.render(preset, controls, duration_s, fs, keep_probe=True, progress=progress,
                      probe=R.ProbeSpec(shape_rate_hz=fs, positions_m=layout.positions_m))
    f0 = result.nominal_f0_hz
    start = int(round(settle_time_s(duration_s) * fs))
    # one shape frame per sample; trim both to the shorter in case of rounding
    n = min(result.bridge.size, result.shape_m.shape[0])
    shape = result.shape_m[start:n]
    regime = A.classify(result.bow_velocity_mps[start:n], result.stick[start:n], fs, f0,
                        settle_s=0.0, bow_speed_mps=result.bow_speed_mps[start:n])
    eval_node = shape[:, layout.eval_index].copy()
    audio = A.analyze_audio(eval_node, fs, f0, highpass_hz=HIGHPASS_FRACTION_OF_F0 * f0)
    span_cols = np.arange(layout.bridge_side[0], layout.nut_side[-1] + 1)
    return ConditionResult(
        condition=condition, force_n=float(result.force_n[0]), sample_rate_hz=fs,
        nominal_f0_hz=f0, beta_effective=result.beta_effective, start_s=start / fs,
        regime=regime, audio=audio, eval_node_m=eval_node, bridge=result.bridge[start:n].copy(),
        bow_node_m=shape[:, layout.bow_index].copy(), span_m=shape[:, span_cols].copy(),
        span_positions_m=layout.positions_m[span_cols].copy(), layout=layout,
        slip_onsets=A.slip_onsets(result.stick[start:n]), safety_resets=result.safety_resets)


def run_all(*, duration_s: float = DEFAULT_DURATION_S,
            sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ, conditions=CONDITIONS,
            progress=None) -> PaperRun:
    """Render every condition; ``progress(done, total)`` counts samples over all of them."""
    duration_s = check_duration(duration_s)
    fs = R.check_sample_rate(sample_rate_hz)
    preset = presets.load(PRESET_NAME)
    run = PaperRun(PRESET_NAME, duration_s, fs, settle_time_s(duration_s))
    per = int(round(duration_s * fs))
    total = per * len(conditions)
    for i, cond in enumerate(conditions):
        report = None
        if progress is not None:
            def report(done, _n, offset=i * per):
                progress(offset + done, total)
        run.results[cond.key] = run_condition(cond, duration_s=duration_s, sample_rate_hz=fs,
                                              preset=preset, progress=report)
    return run


# --- Signal helpers ---------------------------------------------------------

def hann_lowpass(x, sample_rate_hz: float, kernel_s: float = LOWPASS_KERNEL_S) -> np.ndarray:
    """Smooth ``x`` with a unit-gain Hann kernel of total length ``kernel_s``.

    Zero phase (the kernel is centred); the ends are padded with the edge
    values so the mean level is kept there.
    """
    x = np.asarray(x, dtype=np.float64)
    n = max(3, int(round(kernel_s * sample_rate_hz)) | 1)   # odd: centred on a sample
    kernel = np.hanning(n + 2)[1:-1]                          # drop the two zero end taps
    kernel /= kernel.sum()
    half = n // 2
    padded = np.concatenate((np.full(half, x[0]), x, np.full(half, x[-1])))
    return np.convolve(padded, kernel, mode="valid")


def hann_half_gain_hz(sample_rate_hz: float, kernel_s: float = LOWPASS_KERNEL_S) -> float:
    """Frequency where :func:`hann_lowpass` has gain 1/2 (its HWHM in amplitude), Hz."""
    n = max(3, int(round(kernel_s * sample_rate_hz)) | 1)
    kernel = np.hanning(n + 2)[1:-1]
    kernel /= kernel.sum()
    nfft = 1 << 18
    gain = np.abs(np.fft.rfft(kernel, nfft))
    first = int(np.flatnonzero(gain < 0.5)[0])
    freqs = np.fft.rfftfreq(nfft, 1.0 / sample_rate_hz)
    # linear interpolation between the bins either side of 1/2
    g0, g1 = gain[first - 1], gain[first]
    return float(freqs[first - 1] + (g0 - 0.5) / (g0 - g1) * (freqs[first] - freqs[first - 1]))


def window_at_slip(res: ConditionResult, window_s: float = WINDOW_S,
                   lead_s: float = WINDOW_LEAD_S) -> tuple[int, int, int]:
    """Sample range (i0, i_slip, i1) of a window starting ``lead_s`` before a slip onset.

    The first slip onset that leaves room for the lead and the window is used,
    so tau = 0 is a real slip of the settled motion.
    """
    fs = res.sample_rate_hz
    lead = int(round(lead_s * fs))
    span = int(round(window_s * fs))
    n = res.bow_node_m.size
    for onset in res.slip_onsets:
        if onset - lead >= 0 and onset - lead + span <= n:
            return int(onset - lead), int(onset), int(onset - lead + span)
    raise ParameterError(f"{res.condition.label}: no slip onset with a {window_s * 1000:g} ms "
                         f"window in the analysed {n / fs:.3g} s")


# --- Space-time analysis ----------------------------------------------------

@dataclass(frozen=True)
class SideResult:
    """Periodicity of the string on one side of the bow (mean over its points).

    Attributes
    ----------
    side : str
        "bridge" or "nut".
    period_s, period_ratio : float
        Autocorrelation period of the side-averaged displacement and that
        period / T0 (searched from 0.7 T0, the same rule as ``classify``).
    periodicity : float
        Normalised autocorrelation at that period.
    corr_at_t0 : float
        Largest normalised autocorrelation within +/-10 % of T0: how much
        the side repeats after one original period.
    level_fundamental_db : float
        Line at 1/P of the motion (P the bow's slip period), dB re the
        side's strongest line.
    level_second_db : float
        Line at 2/P: for ALF-2 this is f0 * 2/(2 - beta), the component of
        the original period; for Helmholtz it is 2 f0.
    rms_m : float
        RMS of the side-averaged displacement (mean removed), m.
    """

    side: str
    period_s: float
    period_ratio: float
    periodicity: float
    corr_at_t0: float
    level_fundamental_db: float
    level_second_db: float
    rms_m: float

    @property
    def second_minus_fundamental_db(self) -> float:
        return self.level_second_db - self.level_fundamental_db


@dataclass(frozen=True)
class SpaceTimeResult:
    """Both sides of the bow for one condition, with the bow's slip period P."""

    motion_period_s: float
    motion_period_ratio: float
    bridge: SideResult
    nut: SideResult


def _corr_near(x: np.ndarray, lag_s: float, fs: float, tolerance: float = 0.1) -> float:
    """Largest normalised autocorrelation of x for lags within +/-tolerance of lag_s."""
    x = x - x.mean()
    lo = int(math.floor(lag_s * (1.0 - tolerance) * fs))
    hi = int(math.ceil(lag_s * (1.0 + tolerance) * fs))
    best = -1.0
    for k in range(lo, hi + 1):
        a, b = x[:-k], x[k:]
        denom = math.sqrt(float(a @ a) * float(b @ b))
        if denom > 0.0:
            best = max(best, float(a @ b) / denom)
    return best


def _line_level_db(x: np.ndarray, fs: float, freq_hz: float, highpass_hz: float) -> float:
    band = LINE_BAND_FRACTION * freq_hz
    return A.band_level_db(x, fs, freq_hz - band, freq_hz + band, highpass_hz=highpass_hz)


def side_result(side: str, x: np.ndarray, fs: float, f0_hz: float, motion_period_s: float
                ) -> SideResult:
    """Measure one side-averaged displacement signal (see :class:`SideResult`)."""
    t0 = 1.0 / f0_hz
    period_s, strength = A.autocorr_period_s(
        x, fs, min_period_s=A.CLASSIFY_MIN_PERIOD_RATIO * t0,
        max_period_s=(A.ALF_MAX_K + A.ALF_RATIO_ABOVE) * t0)
    highpass = HIGHPASS_FRACTION_OF_F0 * f0_hz
    return SideResult(
        side=side, period_s=float(period_s), period_ratio=float(period_s / t0),
        periodicity=float(strength), corr_at_t0=_corr_near(x, t0, fs),
        level_fundamental_db=_line_level_db(x, fs, 1.0 / motion_period_s, highpass),
        level_second_db=_line_level_db(x, fs, 2.0 / motion_period_s, highpass),
        rms_m=float(np.std(x)))


def space_time(res: ConditionResult) -> SpaceTimeResult:
    """Compare the string 2 cm on the bridge side of the bow with 2 cm on the nut side.

    Each side's displacement is averaged over its 20 points (the paper
    integrates its video along the string over the same spans), then its
    autocorrelation period, its resemblance after one T0 and the levels of
    the first two lines of the motion are measured. The motion's period P is
    the bow-point period from ``classify`` (T0 if that found none).
    """
    fs = res.sample_rate_hz
    period = res.regime.period_s if math.isfinite(res.regime.period_s) else res.t0_s
    n_bridge = res.layout.bridge_side.size
    bridge = res.span_m[:, :n_bridge].mean(axis=1)
    nut = res.span_m[:, n_bridge + 1:].mean(axis=1)
    return SpaceTimeResult(
        motion_period_s=float(period), motion_period_ratio=float(period / res.t0_s),
        bridge=side_result("bridge", bridge, fs, res.nominal_f0_hz, period),
        nut=side_result("nut", nut, fs, res.nominal_f0_hz, period))
