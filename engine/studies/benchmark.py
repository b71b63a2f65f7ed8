"""Speed measurements (benchmarks, not tests): per-voice cost, block times, polyphony,
start-up and memory.

Every figure is a median over repeated runs, with the spread, so a noisy virtual
machine shows as spread rather than as a wrong number. Block times are measured
the way a real-time callback sees them: one ``Engine.process`` call per block,
timed with ``perf_counter_ns``.
"""

from __future__ import annotations

import dataclasses
import gc
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from ..model import params as P
from ..model import presets
from ..runtime.engine import Engine
from ..runtime.events import EventBuffer
from ..kernels import engine_block as EB
from ..kernels import string_modal as K
from ..model.string import oversampling
from ..runtime.voice import BowedString

BLOCK = 128
RATE = 48000.0
CEILING_FRACTION = 0.5            # polyphony ceiling: p99 block time under half the period
FLOPS_PER_MODE = 9.0              # per sample: 2 passes over the modes (see string_modal)
FLOPS_FIXED = 80.0                # friction solve, smoothing, body bank, output
FMA_PORTS = 2                     # fused multiply-add units per core (x86 since Haswell, NEON)
NOTE_VELOCITY = 0.5               # 1 - s + 2 s v = 1: the note plays the controls as set
SETTLE_S = 0.5                    # untimed audio after a note-on: the attack and the ear settle

# Issue 11's cost figures: (instrument, MIDI key, label) through the engine and
# (string preset, finger stop in semitones, label) through the single-string renderer.
ISSUE11_ENGINE_NOTES = (("violin", 55, "open G3"), ("violin", 88, "stopped E6"))
ISSUE11_RENDER_NOTES = (("violin-g", 0.0, "open G3"), ("violin-e", 12.0, "stopped E6"))


def core_clock_ghz() -> float | None:
    """The core's clock as the kernel reports it (Linux /proc/cpuinfo), or None."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("cpu MHz"):
                    return float(line.split(":")[1]) / 1000.0
    except (OSError, ValueError):
        pass
    return None


def core_peak_gflops() -> float | None:
    """float64 peak of one core for numba's target: FMA ports x lanes x 2 flops x clock
    (PHYSICS.md 7 quotes 106 for the AVX-512 Xeon); None if the clock is unknown."""
    from ..kernels import _target

    clock = core_clock_ghz()
    bits, fma = _target.vector_bits(*_target.numba_target())
    if clock is None:
        return None
    return FMA_PORTS * (bits // 64) * (2 if fma else 1) * clock


def _bowing_row(pre) -> np.ndarray:
    row = np.array(P.defaults())
    for key, value in pre.bow.items():
        row[P.param(key).id] = value
    return row


def per_voice_cost(preset_or_name="violin-g", sample_rate_hz: float = RATE, *,
                   seconds: float = 1.0, repeats: int = 5, block: int = BLOCK,
                   pitch_semitones: float = 0.0, oversample: int | None = None) -> dict:
    """ns per output sample of one bowed string (string, bow, body) in ``block``-frame calls.

    ``pitch_semitones``: the finger stop. ``oversample``: string steps per output
    sample; None takes what the renderer takes for that note (``string.oversampling``),
    so a short note's figure includes its second step.
    """
    pre = presets.load(preset_or_name) if isinstance(preset_or_name, str) else preset_or_name
    if oversample is None:
        oversample = oversampling(pre.string.f0_hz * 2.0 ** (pitch_semitones / 12.0),
                                  sample_rate_hz)
    voice = BowedString(pre)
    voice.activate(sample_rate_hz, block, oversample=oversample)
    row = _bowing_row(pre)
    row[P.PITCH] = pitch_semitones
    voice.set_controls(row)
    voice.targets[:] = row
    n_blocks = max(1, int(seconds * sample_rate_hz) // block)
    for _ in range(n_blocks // 4 + 1):   # settle into steady bowing before timing
        voice.process(block)
    times = _timed_runs(lambda: voice.process(block), n_blocks, repeats, block)
    ns = statistics.median(times)
    modes = voice.mode_count
    flops = (FLOPS_PER_MODE * modes + FLOPS_FIXED) * oversample
    peak = core_peak_gflops()
    return {
        "preset": pre.name, "sample_rate_hz": sample_rate_hz, "block": block,
        "pitch_semitones": float(pitch_semitones), "oversample": int(oversample),
        "modes": modes, "ns_per_sample": ns,
        "ns_per_sample_min": min(times), "ns_per_sample_max": max(times),
        "real_time_factor": 1e9 / (ns * sample_rate_hz), "repeats": repeats,
        "flops_per_sample": flops,
        "fraction_of_peak": None if peak is None else flops / ns / peak,
    }


def _timed_runs(step, n_blocks: int, repeats: int, block: int) -> list:
    """ns per sample of ``n_blocks`` calls of ``step``, ``repeats`` times.

    As in block_times, the garbage collector is kept out of the timed calls: the
    audio thread runs no Python.
    """
    times = []
    gc_was_on = gc.isenabled()
    gc.disable()
    try:
        for _ in range(repeats):
            t0 = time.perf_counter_ns()
            for _ in range(n_blocks):
                step()
            times.append((time.perf_counter_ns() - t0) / (n_blocks * block))
    finally:
        if gc_was_on:
            gc.enable()
    return times


def engine_voice_cost(instrument: str = "violin", key: int = 55,
                      sample_rate_hz: float = RATE, *, seconds: float = 2.0, repeats: int = 5,
                      block: int = BLOCK) -> dict:
    """ns per sample of ``Engine.process`` with one note held, the instrument at its defaults.

    The note is played at NOTE_VELOCITY (the controls as the preset sets them)
    and timed after SETTLE_S. The same engine with no note sounding is timed
    too (``idle_ns_per_sample``): the part of the cost that is not the voice's.
    """
    eng = Engine(presets.load_instrument(instrument))
    eng.activate(sample_rate_hz, block, 2, backend="numba")   # what live playing runs
    out = np.zeros((block, eng.channels), dtype=np.float32)
    n_blocks = max(1, int(seconds * sample_rate_hz) // block)
    idle = _timed_runs(lambda: eng.process(out, None), n_blocks, repeats, block)
    ev = EventBuffer(16)
    ev.note_on(0, key, NOTE_VELOCITY)
    eng.process(out, ev)
    for _ in range(int(SETTLE_S * sample_rate_hz) // block + 1):
        eng.process(out, None)
    v = _sounding_voice(eng, instrument, key)
    times = _timed_runs(lambda: eng.process(out, None), n_blocks, repeats, block)
    if not np.any(out):
        raise RuntimeError(f"{instrument} key {key}: the held note is silent; nothing to time")
    ns = statistics.median(times)
    names = eng.instrument.string_names
    return {
        "instrument": instrument, "key": int(key), "sample_rate_hz": sample_rate_hz,
        "block": block, "string": names[v] if v < len(names) else f"voice {v}",
        "pitch_semitones": float(eng.ctl[v, P.PITCH]), "modes": int(eng.ist[v, K.I_MACT]),
        "bowing": eng.instrument.bowing, "intonation": float(eng.param("intonation")),
        "ns_per_sample": ns, "ns_per_sample_min": min(times),
        "ns_per_sample_max": max(times), "idle_ns_per_sample": statistics.median(idle),
        "real_time_factor": 1e9 / (ns * sample_rate_hz), "repeats": repeats,
    }


def _sounding_voice(eng: Engine, instrument: str, key: int) -> int:
    sounding = np.flatnonzero(eng.vinfo[:, EB.V_STATE] != EB.IDLE)
    if sounding.size != 1:
        raise RuntimeError(f"{instrument} key {key}: {sounding.size} voices sound after one "
                           f"note-on; expected 1")
    return int(sounding[0])


def poly_engine(voices: int, block: int, sample_rate_hz: float = RATE,
                preset: str = "violin-g", precision: str = "float64") -> Engine:
    inst = presets.load_instrument(preset)
    inst = dataclasses.replace(inst, mode="poly", voices=voices)
    eng = Engine(inst, precision)
    eng.activate(sample_rate_hz, block, 1, backend="numba")
    return eng


def _start_notes(eng: Engine, voices: int, block: int) -> None:
    ev = EventBuffer(max(voices, 16))
    for v in range(voices):
        ev.note_on(0, 55 + (v * 5) % 24, 0.6)
    eng.process(np.zeros((block, eng.channels), dtype=np.float32), ev)


def block_times(voices: int, block: int, *, seconds: float = 1.0,
                sample_rate_hz: float = RATE, engine: Engine | None = None) -> dict:
    """Processing time of each block with ``voices`` strings sounding (all bowed)."""
    eng = engine or poly_engine(voices, block, sample_rate_hz)
    eng.reset()
    _start_notes(eng, voices, block)
    out = np.zeros((block, eng.channels), dtype=np.float32)
    for _ in range(int(0.2 * sample_rate_hz / block) + 1):   # past the attacks
        eng.process(out, None)
    n = max(10, int(seconds * sample_rate_hz / block))
    t = np.zeros(n)
    # The audio thread runs no Python (the JACK callback is a compiled cfunc), so
    # the interpreter's garbage collector is kept out of the timed blocks.
    gc_was_on = gc.isenabled()
    gc.disable()
    try:
        for i in range(n):
            t0 = time.perf_counter_ns()
            eng.process(out, None)
            t[i] = time.perf_counter_ns() - t0
    finally:
        if gc_was_on:
            gc.enable()
    period_ns = block / sample_rate_hz * 1e9
    return {"voices": voices, "block": block, "blocks": n, "period_us": period_ns / 1e3,
            "p50_us": float(np.percentile(t, 50)) / 1e3,
            "p99_us": float(np.percentile(t, 99)) / 1e3, "max_us": float(t.max()) / 1e3,
            "p99_fraction": float(np.percentile(t, 99)) / period_ns,
            "sounding": eng.sounding_voices()}


def _repeated_block_times(voices: int, block: int, *, seconds: float, repeats: int,
                          sample_rate_hz: float, preset: str = "violin-g",
                          precision: str = "float64") -> dict:
    """block_times ``repeats`` times on one engine: medians, with each run's p99 kept."""
    eng = poly_engine(voices, block, sample_rate_hz, preset, precision)
    runs = [block_times(voices, block, seconds=seconds, sample_rate_hz=sample_rate_hz,
                        engine=eng) for _ in range(repeats)]
    med = dict(runs[0])
    for key in ("p50_us", "p99_us", "max_us", "p99_fraction"):
        med[key] = statistics.median(r[key] for r in runs)
    med["blocks"] = sum(r["blocks"] for r in runs)
    med["repeats"] = repeats
    med["p99_us_runs"] = [r["p99_us"] for r in runs]
    med["sounding"] = min(r["sounding"] for r in runs)
    return med


def polyphony_ceiling(block: int, *, seconds: float = 1.0, repeats: int = 3, limit: int = 512,
                      sample_rate_hz: float = RATE, preset: str = "violin-g",
                      precision: str = "float64") -> dict:
    """Largest voice count whose p99 block time stays under CEILING_FRACTION of the period.

    The voices are a poly engine of ``preset``'s first string at the preset's
    defaults (a string preset such as ``violin-g`` bows fixed, without the ear;
    an instrument preset such as ``violin`` bows as a player, with the ear).

    Each count is measured ``repeats`` times (``seconds`` each) and judged by the
    median of the runs' p99 (each run's p99 is kept: the spread). Doubling then
    bisection; every count tried is measured, and the answer is a count that was
    itself measured under the bound. ``precision``: the engine's modal lanes
    ("float64" or "float32").
    """
    tried = {}

    def ok(n):
        if n not in tried:
            tried[n] = _repeated_block_times(n, block, seconds=seconds, repeats=repeats,
                                             sample_rate_hz=sample_rate_hz, preset=preset,
                                             precision=precision)
        return tried[n]["p99_fraction"] < CEILING_FRACTION

    if not ok(1):
        return {"block": block, "preset": preset, "precision": precision, "ceiling": 0,
                "tried": tried}
    lo, hi = 1, 2
    while hi <= limit and ok(hi):
        lo, hi = hi, hi * 2
    hi = min(hi, limit + 1)
    while hi - lo > max(1, lo // 16):      # 1/16 resolution is enough for a ceiling
        mid = (lo + hi) // 2
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return {"block": block, "preset": preset, "precision": precision, "ceiling": lo,
            "measured": tried[lo], "tried": tried}


def memory_bytes(eng: Engine) -> dict:
    """Bytes of audio state the engine owns, in total and per voice."""
    total = sum(v.nbytes for v in vars(eng).values() if isinstance(v, np.ndarray))
    voices = eng.instrument.voice_count
    return {"instrument": eng.instrument.name, "voices": voices, "bytes": int(total),
            "bytes_per_voice": int(total / max(voices, 1))}


STARTUP_SCRIPT = """
from undertone.engine.model import presets
from undertone.engine.runtime.engine import Engine
import numpy as np
e = Engine(presets.load_instrument("violin"))
e.activate(48000, 128, 2)
e.process(np.zeros((128, 2), np.float32), None)
print("first-block", e.kernels.name, flush=True)
"""


def start_up_s(*, repeats: int = 3, cold: bool = False, helpers: bool = True,
               aot: bool = False) -> dict:
    """Seconds from spawning a fresh interpreter to its first processed block.

    ``cold``: an empty numba cache and no engine library every time (everything
    compiles); warm: the project's normal numba cache, filled first. ``aot``: the
    warm start with the engine library (``undertone build-engine``; built first if
    missing: ``built_now``, and the time in ``build_s``); without, the library is switched off
    (``UNDERTONE_AOT=0``) and numba's cache is what is loaded. ``helpers=False``
    compiles in the engine's process only (``UNDERTONE_PREBUILD=0``; see
    engine.prebuild). ``backend``: which kernels the probe ran."""
    report = {}
    if aot and not cold:
        from ..adapters import engine_lib
        from ..runtime import aot as library

        report["built_now"] = not library.built()
        t0 = time.perf_counter()
        engine_lib.build()
        report["build_s"] = time.perf_counter() - t0
    times, backends = [], set()
    for _ in range(repeats + (0 if cold else 1)):
        env = dict(os.environ)
        tmp = tempfile.mkdtemp(prefix="undertone-cold-") if cold else None
        if tmp:
            env["NUMBA_CACHE_DIR"] = tmp
            env["UNDERTONE_AOT_DIR"] = tmp     # no engine library either
        env.pop("UNDERTONE_PREBUILD", None)
        env.pop("UNDERTONE_AOT", None)
        if not helpers:
            env["UNDERTONE_PREBUILD"] = "0"
        if not aot:
            env["UNDERTONE_AOT"] = "0"
        try:
            t0 = time.perf_counter()
            out = subprocess.run([sys.executable, "-c", STARTUP_SCRIPT], env=env,
                                 capture_output=True, text=True, timeout=600)
            elapsed = time.perf_counter() - t0
        finally:
            if tmp:             # the cold run's numba cache: nothing reads it again
                shutil.rmtree(tmp, ignore_errors=True)
        if "first-block" not in out.stdout:
            raise RuntimeError(f"start-up probe failed: {out.stderr.strip()[-300:]}")
        backends.add(out.stdout.split()[-1])
        times.append(elapsed)
    if not cold:
        times = times[1:]           # the first run may have filled the cache
    report.update(seconds=statistics.median(times), min=min(times), max=max(times),
                  repeats=repeats, cold=cold, helpers=helpers, aot=aot,
                  backend="/".join(sorted(backends)))
    return report


SPIN_SCRIPT = """
import time
start = time.time()
t = time.perf_counter()
x = 0
for i in range(%d):
    x += i
print(time.perf_counter() - t, start, time.time())
"""


def _spin(copies: int, loops: int) -> list:
    """Run ``copies`` busy processes at once: [(seconds, wall start, wall end)] each."""
    procs = [subprocess.Popen([sys.executable, "-c", SPIN_SCRIPT % loops],
                              stdout=subprocess.PIPE, text=True) for _ in range(copies)]
    return [tuple(float(x) for x in p.communicate()[0].split()) for p in procs]


def parallel_cores(*, loops: int = 6_000_000, repeats: int = 3) -> dict:
    """How many cores' worth of work two busy processes get at once: 2.0 on two free
    cores, less on a shared host. The cold start's compile helpers need it (a cold
    start figure means little without it). Fastest of ``repeats`` runs each, the solo
    and pair runs interleaved so that a neighbour's burst slows both alike."""
    solos, pairs = [], []
    for _ in range(repeats):
        solos.append(_spin(1, loops)[0][0])
        pairs.append(_spin(2, loops))
    # A process sharing the machine never runs the loop faster than it runs alone, so
    # a pair process that did shows the solo runs were slowed: it bounds the solo time.
    solo = min(solos + [run[0] for pair in pairs for run in pair])
    both = min(statistics.mean(run[0] for run in pair) for pair in pairs)
    overlap = min(min(a[2], b[2]) - max(a[1], b[1]) for a, b in pairs)
    return {"cores": 2.0 * solo / both, "solo_s": solo, "together_s": both,
            "overlap_s": overlap, "repeats": repeats}


PLUGIN_CORE_KEYS = (55, 62, 69, 76)     # the violin's four open strings, held


def plugin_core(preset: str = "violin", *, block: int = BLOCK, blocks: int = 400,
                repeats: int = 5, rates=(48000.0, 96000.0), activations: int = 20,
                cpu: str = "native") -> dict:
    """The plugin's native core beside ``Engine.process``, in the same run: seconds per
    ``block``-frame block for the same instrument and notes (ut_process through
    ctypes, so the call's own cost is included), and ``ut_activate``'s time per rate
    (a host instantiates plugins often). Builds the core first (kernels cached per
    user); its build time is reported too. ``cpu``: the core's build target ("native"
    or "x86-64-v3", the portable AVX2 build)."""
    from pathlib import Path

    from ..adapters.plugin import core_ctypes, native_core, toolchain

    with tempfile.TemporaryDirectory(prefix="undertone-bench-core-") as tmp:
        t0 = time.perf_counter()
        native_core.build_core([preset], tmp, cpu=cpu, cache_dir=toolchain.kernel_cache_dir())
        build_s = time.perf_counter() - t0
        lib = core_ctypes.load(Path(tmp) / "libundertone_core.so")
        core = core_ctypes.Core(lib, preset)
        try:
            activation = {}
            for fs in rates:
                times = []
                for _ in range(activations):
                    a = time.perf_counter()
                    if core.activate(fs, native_core.UT_MAX_BLOCK) != 0:
                        raise RuntimeError(f"ut_activate failed at {fs:g} Hz")
                    times.append(time.perf_counter() - a)
                activation[f"{fs:g}"] = {"median_ms": 1e3 * statistics.median(times),
                                         "max_ms": 1e3 * max(times)}
            fs = rates[0]
            eng = Engine(presets.load_instrument(preset))
            eng.activate(fs, block, 2, backend="numba")
            core.activate(fs, block)
            ev = EventBuffer()
            for key in PLUGIN_CORE_KEYS:
                ev.note_on(0, key, NOTE_VELOCITY)
                core.event_note_on(0, 0, key, -1, NOTE_VELOCITY)
            out = np.zeros((block, 2), dtype=np.float32)
            left, right = np.zeros(block, np.float32), np.zeros(block, np.float32)
            eng.process(out, ev)
            core.process_into(left, right)
            for _ in range(int(SETTLE_S * fs / block)):      # past the attack, both alike
                eng.process(out)
                core.process_into(left, right)
            t_core, t_eng = [], []
            for _ in range(repeats):
                a = time.perf_counter()
                for _ in range(blocks):
                    core.process_into(left, right)
                b = time.perf_counter()
                for _ in range(blocks):
                    eng.process(out)
                c = time.perf_counter()
                t_core.append((b - a) / blocks)
                t_eng.append((c - b) / blocks)
        finally:
            core.close()
    core_us, eng_us = 1e6 * statistics.median(t_core), 1e6 * statistics.median(t_eng)
    return {"preset": preset, "cpu": cpu, "block": block, "sample_rate_hz": fs,
            "notes": len(PLUGIN_CORE_KEYS), "core_us": core_us, "engine_us": eng_us,
            "ratio": core_us / eng_us, "core_us_runs": [1e6 * t for t in t_core],
            "engine_us_runs": [1e6 * t for t in t_eng], "activation": activation,
            "build_s": build_s}
