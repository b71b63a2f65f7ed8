"""The plugin-style engine: one object for offline rendering, real-time playing and hosts.

Lifecycle and threads follow CLAP:

- ``Engine(instrument)`` [main-thread]: no audio work, no allocation of audio state.
- ``activate(sample_rate_hz, max_block, channels)`` [main-thread, inactive]:
  allocates every array and compiles (or loads from cache) and warms every kernel.
- ``process(out, events)`` [audio-thread, active]: fills ``out`` (float32,
  frames x channels, 0 <= frames <= max_block), applying each event at its
  sample offset. One compiled call; never allocates.
- ``reset()`` [main-thread or audio-thread, active]: silences every voice,
  forgets per-channel / per-note controller values, keeps the parameters.
- ``deactivate()`` [main-thread, active]: releases the audio state.

Events: see ``engine.events`` (ordering and scope rules are documented there).

Bad values (issue 12, point 8): no value from a host poisons the engine.

- On the main thread the edge refuses: ``set_param`` and ``Engine(instrument)``
  raise ``ParameterError`` (one line naming the parameter, the value and its range)
  for a value that is not a finite number inside the parameter's range, or an
  unknown parameter; nothing is changed then.
- On the audio thread nothing raises: events (``EventBuffer``, raw rows, the MIDI
  translators, the JACK callback) reach the compiled block as they are, and the
  kernel sanitises them (see ``kernels.engine_block``): NaN keeps the last good
  value, +-inf is the range's end, other values are clamped into the range.

The ranges and defaults the kernel uses are arrays built here from the parameter
table (``pmin``, ``pmax``, ``efl[F_DEFAULT:]``); nothing else states them.
"""

from __future__ import annotations

import numpy as np

from ..model import body as body_mod
from ..model import params as P
from . import aot
from .backend import NumbaKernels, numba_width
from ..errors import ParameterError
from .events import EV_FIELDS, EventBuffer
from ..model.instrument import PRECISIONS, Instrument
# The layouts only (numba-free): the kernels themselves come from a back end (backend).
from ..kernels import block_layout as EB
from ..kernels import lanes_layout as SL
from ..kernels import modal_layout as K
from .string_setup import (BODY_FULL_SCALE_N, BRIDGE_FULL_SCALE_N, build_phys,
                           smoothing_coefficients)

CHORD_WINDOW_S = 0.03      # notes starting within 30 ms are one chord (double stop)
MAX_STOP_SEMITONES = 48.0
LEGATO_STOP_SEMITONES = 12.0
IDLE_LEVEL_FS = 1e-5       # -100 dBFS: a released voice below this for a window goes idle
# ... a window of a fixed grid of samples from reset (not a block: the output must not
# depend on the block size): 4 periods of the lowest open string (41.2 Hz, the double
# bass's E) and 2 of an undertone an octave below it.
IDLE_WINDOW_S = 0.1
MIDI_CHANNELS = 16
BACKENDS = ("auto", "numba", "aot")


class Engine:
    """Bowed strings driven by events. See the module docstring for the lifecycle."""

    def __init__(self, instrument: Instrument, precision: str | None = None):
        """``precision``: the modal lanes' arithmetic, "float64" or "float32" (twice
        the strings per vector register); default the instrument's (a preset's
        ``instrument.precision``, itself "float64" unless it says otherwise)."""
        self.instrument = instrument
        precision = instrument.precision if precision is None else precision
        if precision not in PRECISIONS:
            raise ParameterError(f"precision {precision!r} is not allowed; use "
                                 f"{' or '.join(PRECISIONS)}")
        self.precision = precision
        self.lane_dtype = np.dtype(precision)
        self.kernels = None
        self.active = False
        self.sample_rate_hz = 0.0
        self.max_block = 0
        self.channels = 0
        self.prebuild_status = []
        self.gparam = np.array(P.all_defaults(), dtype=np.float64)
        where = f"instrument {instrument.name}: params"
        for key, value in instrument.params.items():
            self.gparam[P.param(key).id] = P.param(key).check(value, where=where)

    # --- lifecycle ---------------------------------------------------------
    def activate(self, sample_rate_hz: float, max_block: int, channels: int = 2,
                 max_events: int = 1024, *, backend: str = "auto") -> None:
        """[main-thread, inactive] Allocate everything and warm the kernels.

        ``backend`` (see ``runtime.backend``): "auto" runs the engine library built
        for this host (``undertone build-engine``) when there is one, else numba;
        "numba" always numba; "aot" the library or a ParameterError. ``kernels.name``
        says which runs. On a cold numba cache two forked helper processes compile
        the kernels' parts side by side (``engine.prebuild``); ``prebuild_status``
        then holds their exit statuses (empty when none was needed).
        """
        if backend not in BACKENDS:
            raise ParameterError(f"backend {backend!r} is not allowed; use "
                                 f"{', '.join(BACKENDS)}")
        if self.active:
            raise ParameterError("engine is already active; deactivate() first")
        if not (isinstance(max_block, int) and 1 <= max_block <= 65536):
            raise ParameterError(f"max_block {max_block!r} is not allowed; use 1 .. 65536")
        if not (isinstance(channels, int) and 1 <= channels <= 64):
            raise ParameterError(f"channels {channels!r} is not allowed; use 1 .. 64")
        native = aot.find(self.lane_dtype) if backend != "numba" else None
        if backend == "aot" and native is None:
            raise ParameterError(f"no engine library for this host and {self.precision} lanes "
                                 f"(it runs float64 lanes); build it with: undertone "
                                 f"build-engine")
        self._allocate(float(sample_rate_hz), max_block, channels, max_events,
                       native.width if native else numba_width(self.lane_dtype))
        self.kernels = native.bind(self) if native else None
        if self.kernels is None and backend == "aot":
            raise ParameterError(f"the engine library {native.path} does not fit this engine's "
                                 f"arrays; build it again with: undertone build-engine --force")
        if self.kernels is None:
            if native and native.width != numba_width(self.lane_dtype):
                self._allocate(float(sample_rate_hz), max_block, channels, max_events,
                               numba_width(self.lane_dtype))
            self.kernels = NumbaKernels(self)
        self.prebuild_status = self.kernels.prebuild_status
        self.kernels.init()
        self.active = True
        self._warm()

    @property
    def lane_width(self) -> int:
        """Strings per chunk of the modal lanes: the active back end's, else numba's."""
        if self.kernels is not None:
            return self.kernels.width
        return numba_width(self.lane_dtype)

    def _allocate(self, fs: float, max_block: int, channels: int, max_events: int,
                  width: int) -> None:
        """Every array of the active engine, for chunks of ``width`` strings."""
        strings = self.instrument.voice_strings()
        nv = len(strings)
        mmax = max(max(p.string.mode_count(fs) for p in strings), 1)
        designs = [body_mod.design(p.body, fs) for p in strings]
        nb = max(d.shape[0] for d in designs)
        self.phys = np.stack([build_phys(p, fs) for p in strings])
        self.coef = np.zeros((nv, K.N_COEF, mmax))
        nc = SL.chunk_count(nv, width)
        self.lanes = SL.aligned_zeros((nc, SL.padded_modes(mmax) * SL.mode_stride(width)),
                                      dtype=self.lane_dtype)
        self.lane_i = np.zeros((nc, SL.lane_i_size(width)), dtype=np.int64)
        self.lane_f = SL.aligned_zeros((nc, SL.lane_f_size(width)))
        self.ist = np.zeros((nv, K.N_IST), dtype=np.int64)
        self.fst = np.zeros((nv, K.N_FST))
        self.ctl = np.zeros((nv, K.N_CTL))
        self.tgt = np.zeros((nv, K.N_CTL))
        self.alpha = smoothing_coefficients(fs)
        self.body_lanes = SL.aligned_zeros((nc, nb * SL.body_stride(width)))
        SL.load_bodies(designs, self.phys, self.body_lanes, self.lane_f, width)
        self.vinfo = np.zeros((nv, EB.N_VINFO), dtype=np.int64)
        self.vflt = np.zeros((nv, EB.N_VFLT))
        self.vflt[:, EB.VF_OPEN_KEY] = [_midi_key(p.string.f0_hz) for p in strings]
        z_ref = self.instrument.strings[0].string.impedance_kg_s
        self.vflt[:, EB.VF_FORCE_SCALE] = [p.string.impedance_kg_s / z_ref for p in strings]
        self.vparam = np.full((nv, P.N_PARAMS), np.nan)
        self.chparam = np.full((MIDI_CHANNELS, P.N_PARAMS), np.nan)
        self.eng = np.zeros(EB.N_ENG, dtype=np.int64)
        self.eng[EB.E_MODE] = EB.MODE_POLY if self.instrument.mode == "poly" else EB.MODE_STRINGS
        self.eng[EB.E_RELEASE] = EB.RELEASE_STOP if self.instrument.release == "stop" else \
            EB.RELEASE_LIFT
        self.eng[EB.E_OUTPUT] = 1 if self.instrument.output == "bridge" else 0
        self.eng[EB.E_VOICES] = nv
        self.eng[EB.E_BOWING] = EB.BOWING_FIXED if self.instrument.bowing == "fixed" else \
            EB.BOWING_PLAYER
        self.efl = np.zeros(EB.N_EFL)
        self.efl[EB.F_CHORD_SAMPLES] = CHORD_WINDOW_S * fs
        self.efl[EB.F_MAX_STOP] = MAX_STOP_SEMITONES
        self.efl[EB.F_LEGATO_STOP] = LEGATO_STOP_SEMITONES
        self.efl[EB.F_IDLE_LEVEL] = IDLE_LEVEL_FS
        self.efl[EB.F_IDLE_WINDOW] = max(1, round(IDLE_WINDOW_S * fs))
        # The kernel's ranges and defaults, from the parameter table (its sanitising rules).
        self.efl[EB.F_DEFAULT:EB.F_DEFAULT + P.N_PARAMS] = P.all_defaults()
        self.pmin = np.array([p.min for p in P.PARAMS])
        self.pmax = np.array([p.max for p in P.PARAMS])
        self.mix_body = np.zeros(max_block)
        self.mix_bridge = np.zeros(max_block)
        self.probe_v = np.zeros((nv, max_block))
        self.probe_stick = np.zeros((nv, max_block), dtype=np.uint8)
        self.order = np.zeros(max_events, dtype=np.int64)
        self.no_events = np.zeros((1, EV_FIELDS))
        self.sample_rate_hz = fs
        self.max_block = max_block
        self.channels = channels
        self.max_events = max_events
        self._process_args = (self.order, self.phys, self.coef, self.lanes, self.lane_i,
                               self.lane_f, self.ist, self.fst, self.ctl, self.tgt, self.alpha,
                               self.body_lanes, 1.0 / BODY_FULL_SCALE_N, 1.0 / BRIDGE_FULL_SCALE_N,
                               self.vinfo, self.vflt, self.vparam, self.chparam, self.gparam,
                               self.eng, self.efl, self.pmin, self.pmax, self.mix_body,
                               self.mix_bridge, self.probe_v, self.probe_stick)

    def compile_kernels(self, channels: int = 2) -> None:
        """[main-thread] Compile (or load) and warm every kernel activate would, without
        activating this engine. For a caller about to start threads (a JACK client):
        the compile helpers fork only from a process with one thread. numba's, which
        the caller's compiled callback calls, even where an engine library exists."""
        Engine(self.instrument, self.precision).activate(48000.0, 1, channels, backend="numba")

    def _warm(self) -> None:
        out = np.zeros((1, self.channels), dtype=np.float32)
        self.process(out[:0], None)
        self.reset()

    def deactivate(self) -> None:
        """[main-thread, active] Free the audio state."""
        self.active = False

    def reset(self) -> None:
        """[main-thread or audio-thread, active] Silence every voice; parameters are kept.

        Per-channel and per-note values (controller state such as a channel's
        pitch bend) are forgotten; the global parameter values stay.
        """
        self.kernels.reset()

    # --- audio ------------------------------------------------------------------
    def process(self, out: np.ndarray, events=None) -> None:
        """[audio-thread, active] Fill ``out`` (frames x channels float32) from ``events``.

        ``events`` is an ``EventBuffer``, an (n, 7) float64 array of event rows,
        or None.
        """
        frames = out.shape[0]
        if (frames > self.max_block or out.ndim != 2 or out.shape[1] != self.channels
                or out.dtype != np.float32):
            raise ParameterError(f"output buffer of shape {out.shape} {out.dtype}; expected "
                                 f"(frames <= {self.max_block}, {self.channels}) float32")
        if isinstance(events, EventBuffer):
            rows, n = events.data, events.count
        elif events is None:
            rows, n = self.no_events, 0
        else:
            rows, n = _event_rows(events), events.shape[0]
        if n > self.order.shape[0]:
            raise ParameterError(f"{n} events in one block; at most {self.order.shape[0]}")
        self.kernels.process(frames, out, rows, n)

    # --- parameters ---------------------------------------------------------------
    def set_param(self, key, value) -> None:
        """[main-thread] Set a global parameter now (between blocks).

        ``key`` is a parameter key or id. This edge refuses rather than sanitises:
        a value that is not a finite number inside the parameter's range (NaN and
        +-inf included) raises ``ParameterError`` and leaves the engine as it was.
        (Events on the audio thread are sanitised by the kernel instead.)
        """
        p = _spec(key)
        self.gparam[p.id] = p.check(value)
        if self.active:
            self.chparam[:, p.id] = np.nan

    def param(self, key) -> float:
        return float(self.gparam[_spec(key).id])

    def params(self) -> dict:
        return {p.key: float(self.gparam[p.id]) for p in P.PARAMS}

    def save_state(self, *, name: str | None = None) -> str:
        """[main-thread] Everything a user can set, as a version-2 preset (TOML text)."""
        from ..model.preset_writer import dump_instrument

        return dump_instrument(self.instrument, self.params(), name=name)

    @property
    def voice_states(self) -> np.ndarray:
        return self.vinfo[:, EB.V_STATE].copy()

    def sounding_voices(self) -> int:
        return int(np.count_nonzero(self.vinfo[:, EB.V_STATE] != EB.IDLE))

    def __repr__(self) -> str:
        values = ", ".join(f"{p.key}={self.gparam[p.id]:.4g}" for p in P.PARAMS)
        return (f"Engine({self.instrument.name!r}, {self.instrument.mode}, "
                f"{self.instrument.voice_count} voices, {values})")


def _spec(key) -> P.Param:
    """The table's entry for a parameter key or id; ParameterError for anything else."""
    if isinstance(key, str):
        return P.param(key)
    if isinstance(key, (int, np.integer)) and not isinstance(key, bool) and \
            0 <= key < P.N_PARAMS:
        return P.PARAMS[int(key)]
    raise ParameterError(f"unknown parameter {key!r}; use a key ({', '.join(P.BY_KEY)}) "
                         f"or an id 0 .. {P.N_PARAMS - 1}")


def _midi_key(freq_hz: float) -> float:
    return 69.0 + 12.0 * np.log2(freq_hz / 440.0)


def _event_rows(events) -> np.ndarray:
    """``events`` as the kernels take them, or a ParameterError: the compiled block and
    its parts (kernels.part_table) are built for writable C-ordered float64 rows, and
    another layout would need a compile on the audio thread."""
    if not (isinstance(events, np.ndarray) and events.dtype == np.float64 and events.ndim == 2
            and events.shape[1] == EV_FIELDS and events.flags.c_contiguous
            and events.flags.writeable):
        shape = getattr(events, "shape", None)
        dtype = getattr(events, "dtype", type(events).__name__)
        raise ParameterError(f"events of shape {shape} {dtype}; expected an EventBuffer, None "
                             f"or a writable C-ordered (n, {EV_FIELDS}) float64 array")
    return events
